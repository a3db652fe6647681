"""Which vector instructions each library of a speed figure runs in this process, and the
one-thread rate of a 1024 x 1024 matrix product in float32 and bfloat16 [GFLOP/s]: the check that
``benchmarks/as_avx2.sh`` limited them (torch ``AVX2``; Inductor ``avx2`` code compiled for
``x86-64-v3``; numpy's loops ``X86_V3`` at most; oneDNN, MKL and XLA limited by their settings;
bfloat16 products emulated at about 1 GFLOP/s)::

    .venv/bin/python benchmarks/show_isa.py [--json] [--no-rates]
    benchmarks/as_avx2.sh .venv/bin/python benchmarks/show_isa.py [--json] [--no-rates]
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import torch

from conseq.learn.precision import onednn_limit, onednn_limited_below_bfloat16, resolve


def numpy_simd() -> list[str]:
    """numpy's dispatch targets that run here (numpy 2.4: ``X86_V3``, ``X86_V4``, ...; earlier:
    ``AVX2``, ``AVX512F``, ...)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]


def report(rates: bool = True) -> dict:
    """The instruction sets (and the settings that limit the libraries that report none), and with
    ``rates`` the rates of bench_step's 1024 x 1024 product on one thread (about 5 s where
    bfloat16 is emulated)."""
    from torch._inductor import config as inductor_config
    from torch._inductor.cpu_vec_isa import pick_vec_isa

    torch.set_num_threads(1)
    vec_isa = pick_vec_isa()
    isas = {
        "torch": torch.backends.cpu.get_cpu_capability(),
        "inductor": str(vec_isa) if vec_isa else "none",
        "inductor_march": inductor_config.cpp.march or "native",
        "numpy": numpy_simd(),
        "numpy_version": np.__version__,
        "onednn_limit": onednn_limit() or "none",
        "onednn_bfloat16": "emulated" if onednn_limited_below_bfloat16() else "as the CPU has it",
        "mkl_limit": os.environ.get("MKL_ENABLE_INSTRUCTIONS", "none"),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE", "auto"),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "precision_auto": resolve("auto"),
    }
    if not rates:
        return isas
    from bench_step import matmul_rate  # benchmarks/bench_step.py (imports SB3: only when timing)

    return {
        **isas,
        "float32_gflops": round(matmul_rate(torch.float32) / 1e9, 1),
        "bfloat16_gflops": round(matmul_rate(torch.bfloat16) / 1e9, 1),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("::")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--no-rates", action="store_true", help="instruction sets only, no products timed")
    args = parser.parse_args(argv)
    result = report(rates=not args.no_rates)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:18s} {value}")


if __name__ == "__main__":
    main()
