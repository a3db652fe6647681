"""Every benchmark script still imports and parses its options (``--help``): no script rots unseen.

The measurements themselves are long (they are what docs/benchmarks.md reports); this runs each
script's command line up to its usage message, in this process.
"""

from __future__ import annotations

import runpy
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
