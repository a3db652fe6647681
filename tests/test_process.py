"""The training process's settings: glibc's allocator serves an update's tensors from its heap,
where freed memory stays to be reused, rather than mapping fresh pages for each."""

import platform
import subprocess
import sys

import pytest

glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's"
)

#: In a fresh process (no test before has moved glibc's adaptive threshold): allocate a 24 MiB
#: tensor and print "<keep_freed_memory()> <bytes of it that glibc mapped with mmap>"
#: (mallinfo2's hblkhd, glibc 2.33 and later).
PROBE = """
import ctypes, sys, torch
from conseq.learn.process import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "kept" else None
class Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
        "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Mallinfo2
before = libc.mallinfo2().hblkhd
x = torch.empty(6 * 1024 * 1024)
print(kept, libc.mallinfo2().hblkhd - before)
"""


def probe(side: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, side], capture_output=True, text=True, check=True)
    kept, mapped = out.stdout.split()
    return kept, int(mapped)


@glibc_only
def test_update_sized_tensors_come_from_the_heap():
    _, untuned = probe("default")
    kept, tuned = probe("kept")
    assert untuned >= 24 * 2**20  # glibc's default: mapped afresh, and unmapped when freed
    assert kept == "True"
    assert tuned == 0  # from the heap, where it stays for the next update once freed
