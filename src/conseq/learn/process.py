"""The process settings the training loop's CPU arithmetic runs fastest under.

Two are set, once per process, by :func:`prepare_cpu_process`:

- **Denormal floats flushed to zero.** Without it, the tiny gradients late in training drive
  SB3's update and ours into the CPU's slow path alike.
- **glibc's allocator keeps the memory a step frees.** glibc hands each allocation above its
  mmap threshold (128 KiB at start, raised as large blocks come back) fresh pages from the
  kernel, and gives the heap's free top back to it above its trim threshold. An update allocates
  and frees tens of activations and gradients of 0.1-3 MB each. So, untuned, every update faults
  its memory in again: 340-1,460 page faults per step of the strong study's populations, and
  1.02-1.06x of a compiled step's time, 1.06-1.16x of an eager one's (float32,
  ``benchmarks/bench_allocator.py``, docs/benchmarks.md). Raising both thresholds keeps that
  memory in the process, to be reused from the next update on. The process holds its peak heap
  for as long as it runs; the replay's buffers (above 32 MiB) are mapped as before.

Both are process-wide. The allocator's setting changes no number a run computes; flushing
denormals can (it is part of how every conseq run computes, and always was). The commands that
train, evaluate or report call :func:`prepare_cpu_process`; the Python API (``conseq.run.train``,
``TrainedPolicy``) leaves the process as it finds it, so a script calls it itself.
"""

from __future__ import annotations

import ctypes
import functools
import platform

import torch

#: mallopt's parameter numbers (glibc's malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3

#: Allocations at or below this size come from the heap, and are reused there once freed [bytes]:
#: the ceiling of glibc's own adaptive threshold on 64-bit systems (DEFAULT_MMAP_THRESHOLD_MAX).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: Free memory at the heap's top up to this size stays in the process [bytes].
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024


@functools.cache
def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds (see the module's docstring); True where both
    were set, False where the C library is not glibc (macOS, musl) or glibc refused one."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    mallopt = ctypes.CDLL("libc.so.6").mallopt  # glibc's soname on every Linux it runs on
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    accepted = [
        mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
    ]
    return all(accepted)


def prepare_cpu_process() -> None:
    """Denormals flushed to zero and glibc's allocator keeping freed memory, for this process."""
    torch.set_flush_denormal(True)
    keep_freed_memory()
