"""The precision of a run's matrix products: float32, bfloat16, or ``auto``.

bfloat16 halves the bytes a matrix product moves, and on CPUs with native bfloat16 instructions
(AVX-512 BF16 or AMX) it runs about twice as fast as float32. Elsewhere torch emulates it: on an
AVX2-only CPU a 1024 x 1024 bfloat16 matrix product runs at about 0.8 GFLOP/s on one thread
against about 50 GFLOP/s in float32 (docs/benchmarks.md), a 60-70x trap. ``auto`` therefore
picks bfloat16 only where the device reports native support, and float32 everywhere else; the
run's ``config.json`` records the precision that was chosen, never ``auto``. A CPU whose oneDNN
(torch's bfloat16 products) is limited below AVX-512 BF16 by ``ONEDNN_MAX_CPU_ISA`` or
``DNNL_MAX_CPU_ISA`` (``benchmarks/as_avx2.sh`` does so) emulates it too, whatever the chip has.
"""

from __future__ import annotations

import contextlib
import os

import torch

#: Precisions a config may name.
PRECISIONS = ("auto", "float32", "bfloat16")

#: oneDNN's instruction-set limits (its ``*_MAX_CPU_ISA`` values) without bfloat16 dot products
#: (``AVX2_VNNI_2`` converts to and from bfloat16 but has no bfloat16 dot product; AVX-512 BF16 and
#: AMX have them).
ONEDNN_ISAS_WITHOUT_BF16 = frozenset(
    {"SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2", "AVX512_CORE", "AVX512_CORE_VNNI"}
)


def onednn_limit() -> str:
    """The instruction set the environment limits oneDNN to (``ONEDNN_MAX_CPU_ISA``, else
    ``DNNL_MAX_CPU_ISA``), upper case; "" where it sets none."""
    return (os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or "").strip().upper()


def onednn_limited_below_bfloat16() -> bool:
    """Whether the environment limits oneDNN to an instruction set without bfloat16 products."""
    return onednn_limit() in ONEDNN_ISAS_WITHOUT_BF16


def native_bfloat16(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` computes bfloat16 matrix products natively (not emulated): a CPU with
    AVX-512 BF16 or AMX-BF16 whose oneDNN is not limited below them, or a CUDA GPU that torch says
    supports bfloat16."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if onednn_limited_below_bfloat16():
        return False
    capabilities = torch.cpu.get_capabilities()
    return bool(capabilities.get("avx512_bf16") or capabilities.get("amx_bf16"))


def resolve(precision: str, device: str | torch.device = "cpu") -> str:
    """The concrete precision (``float32`` or ``bfloat16``) that ``precision`` stands for on
    ``device``: ``auto`` becomes bfloat16 where it is native, float32 elsewhere."""
    if precision != "auto":
        return precision
    return "bfloat16" if native_bfloat16(device) else "float32"


def autocast(precision: str, device: torch.device):
    """The context the learner's updates run in: bfloat16 autocast for ``bfloat16``, nothing
    for ``float32`` (``precision`` must already be resolved)."""
    if precision == "bfloat16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
