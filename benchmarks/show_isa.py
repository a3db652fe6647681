"""Which vector instructions each library of a speed figure runs in this process, and the
one-thread rate of a 1024 x 1024 matrix product in float32 and bfloat16 [GFLOP/s]: the check that
``benchmarks/as_avx2.sh`` limited them (torch ``AVX2``, Inductor ``avx2``, numpy without
``X86_V4``, bfloat16 products emulated at about 1 GFLOP/s)::

    .venv/bin/python benchmarks/show_isa.py [--json] [--no-rates]
    benchmarks/as_avx2.sh .venv/bin/python benchmarks/show_isa.py [--json] [--no-rates]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from conseq.learn.precision import resolve


def matmul_rate(dtype: torch.dtype, size: int = 1024, repeats: int = 3) -> float:
    """GFLOP/s of one ``size`` x ``size`` product on one thread (best of ``repeats``)."""
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def numpy_simd() -> list[str]:
    """numpy's dispatch targets that run here (``X86_V3``, ``X86_V4``, ...)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]


def report(rates: bool = True) -> dict:
    """The instruction sets, and with ``rates`` the product rates (about 5 s where bfloat16 is
    emulated)."""
    from torch._inductor.cpu_vec_isa import pick_vec_isa

    torch.set_num_threads(1)
    isas = {
        "torch": torch.backends.cpu.get_cpu_capability(),
        "inductor": str(pick_vec_isa()) or "none",
        "numpy": numpy_simd(),
        "numpy_version": np.__version__,
        "precision_auto": resolve("auto"),
    }
    if not rates:
        return isas
    return {
        **isas,
        "float32_gflops": round(matmul_rate(torch.float32), 1),
        "bfloat16_gflops": round(matmul_rate(torch.bfloat16, repeats=1), 1),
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
            print(f"{key:16s} {value}")


if __name__ == "__main__":
    main()
