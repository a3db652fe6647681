"""precision = "auto": bfloat16 only where the device has it natively, recorded in config.json."""

import json

import pytest
import torch

from conseq.learn import precision
from conseq.run.config import ConfigError, load_config
from conseq.run.train import Trainer


@pytest.fixture(autouse=True)
def _onednn_unlimited(monkeypatch):
    """These tests set the CPU's capabilities; a shell from benchmarks/as_avx2.sh must not decide."""
    for name in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize(
    "capabilities, expected",
    [
        ({"avx2": True}, "float32"),
        ({"avx2": True, "avx512_f": True}, "float32"),  # AVX-512 without BF16 emulates it
        ({"avx512_bf16": True}, "bfloat16"),
        ({"amx_bf16": True}, "bfloat16"),
    ],
)
def test_auto_picks_bfloat16_only_where_the_cpu_has_it_natively(monkeypatch, capabilities, expected):
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: capabilities)
    assert precision.resolve("auto") == expected
    assert precision.resolve("float32") == "float32" and precision.resolve("bfloat16") == "bfloat16"


@pytest.mark.parametrize("variable", ["ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"])
def test_auto_takes_float32_where_onednn_is_limited_below_bfloat16(monkeypatch, variable):
    """benchmarks/as_avx2.sh limits oneDNN to AVX2, where bfloat16 products are emulated (about
    1 GFLOP/s) on a chip with AVX-512 BF16."""
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"avx512_bf16": True})
    monkeypatch.setenv(variable, "avx2")
    assert precision.resolve("auto") == "float32"
    monkeypatch.setenv(variable, "AVX512_CORE_BF16")
    assert precision.resolve("auto") == "bfloat16"


def test_a_run_records_the_precision_auto_chose(tmp_path, monkeypatch):
    for capabilities, expected in (({"avx2": True}, "float32"), ({"avx512_bf16": True}, "bfloat16")):
        monkeypatch.setattr(torch.cpu, "get_capabilities", lambda c=capabilities: c)
        config = load_config(assignments=["precision=auto", "sac.hidden=[8]", "episodes=1"])
        trainer = Trainer(config, tmp_path / expected)
        trainer.start()
        assert trainer.config.precision == expected
        assert json.loads((tmp_path / expected / "config.json").read_text())["precision"] == expected


def test_the_shipped_configs_ask_for_auto():
    assert load_config("strong").precision == "auto"
    with pytest.raises(ConfigError, match="unknown precision 'half'; valid: auto, float32, bfloat16"):
        load_config(assignments=["precision=half"])
