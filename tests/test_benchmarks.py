"""Every benchmark script still imports and parses its options (``--help``): no script rots unseen.

The measurements themselves are long (they are what docs/benchmarks.md reports); this runs each
script's command line up to its usage message, in this process.
"""

from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = sorted(p for p in BENCHMARKS.glob("*.py") if "argparse" in p.read_text())
MODULES = sorted(p for p in BENCHMARKS.glob("*.py") if p not in SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_shows_its_usage(script, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    with pytest.raises(SystemExit) as exit_:
        runpy.run_path(str(script), run_name="__main__")
    assert exit_.value.code == 0
    assert "usage:" in capsys.readouterr().out


@pytest.mark.parametrize("module", MODULES, ids=lambda p: p.name)
def test_module_imports(module, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    namespace = runpy.run_path(str(module), run_name="benchmark_under_test")
    assert any(
        callable(v) and getattr(v, "__module__", None) == "benchmark_under_test" for v in namespace.values()
    )


def test_paired_evals_pairs_agents_by_seed(tmp_path, monkeypatch, capsys):
    """benchmarks/paired_evals.py matches agents by training seed across files and prints the
    paired difference; files of other episodes are one line, exit 2."""
    import json

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    from paired_evals import main

    def write(name, successes, eval_seed=2_000_000):
        agents = {str(s): {"success": v} for s, v in successes.items()}
        data = {"task": "reach", "eval_seed": eval_seed, "modes": {"deterministic": {"agents": agents}}}
        (tmp_path / name).write_text(json.dumps(data))
        return str(tmp_path / name)

    a = [write("a1.json", {0: 0.99, 1: 0.98}), write("a2.json", {2: 0.97})]
    b = [write("b.json", {2: 0.99, 1: 0.98, 0: 1.0})]
    assert main(["--a", *a, "--b", *b]) == 0
    out = capsys.readouterr().out
    assert "seed 2: 97.0 -> 99.0 %" in out and "B - A, paired: 1.00 [" in out
    held_out = write("c.json", {0: 1.0}, eval_seed=7_000_000)
    assert main(["--a", *a, "--b", held_out]) == 2


def _has_avx2() -> bool:
    try:
        return " avx2 " in f" {Path('/proc/cpuinfo').read_text()} ".replace("\n", " ")
    except OSError:
        return False


@pytest.mark.skipif(not _has_avx2(), reason="needs an x86 CPU with AVX2 (Linux)")
def test_as_avx2_limits_every_library_to_avx2():
    """benchmarks/as_avx2.sh: torch's kernels, Inductor's code and numpy's loops at AVX2, and
    precision "auto" at float32 (oneDNN's bfloat16 emulated), whatever this CPU has."""
    command = ["bash", str(BENCHMARKS / "as_avx2.sh"), sys.executable, str(BENCHMARKS / "show_isa.py")]
    out = subprocess.run([*command, "--json", "--no-rates"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    isa = json.loads(out.stdout)
    assert isa["torch"] == "AVX2" and isa["inductor"] == "avx2" and isa["inductor_march"] == "x86-64-v3"
    assert not [name for name in isa["numpy"] if "512" in name or name == "X86_V4"], isa["numpy"]
    assert isa["onednn_bfloat16"] == "emulated" and isa["precision_auto"] == "float32"
    assert isa["mkl_limit"] == "AVX2" and isa["xla_flags"].startswith("--xla_cpu_max_isa=AVX2")


def test_xla_on_one_thread_keeps_the_flags_already_set(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    from peers import ONE_THREAD_XLA, xla_on_one_thread

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    xla_on_one_thread()
    assert os.environ["XLA_FLAGS"] == ONE_THREAD_XLA
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2")  # benchmarks/as_avx2.sh
    xla_on_one_thread()
    assert os.environ["XLA_FLAGS"] == f"--xla_cpu_max_isa=AVX2 {ONE_THREAD_XLA}"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")  # the user's own threading
    xla_on_one_thread()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true"
