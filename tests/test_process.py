"""The training process's settings: glibc's allocator keeps the memory an update frees."""

import platform
import resource

import pytest
import torch

from conseq.learn.process import keep_freed_memory, prepare_cpu_process

glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's"
)


@glibc_only
def test_freed_tensors_are_reused_without_page_faults():
    prepare_cpu_process()
    assert keep_freed_memory()
    x = torch.randn(8, 256, 128)  # 1 MiB, well above glibc's initial mmap threshold
    alive = []
    for _ in range(20):  # the heap grows to the loop's peak once
        alive.append(x * 2.0)
        if len(alive) > 4:
            alive.clear()
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for _ in range(200):
        alive.append(x * 2.0)
        if len(alive) > 4:
            alive.clear()
    faults = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before
    # Untuned, glibc gives freed products back and faults them in again: about 4,000 faults here.
    assert faults < 100, faults
