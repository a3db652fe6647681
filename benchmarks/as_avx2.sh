#!/usr/bin/env bash
# Run a command as on an AVX2-only CPU (the developers' 2-core EPYC that issue 29's targets name):
# every library whose code paths decide this project's speed figures is limited to AVX2, so a
# machine with AVX-512 (and native bfloat16) measures the instruction set of one without it.
# The clock, caches and memory stay this machine's; benchmarks/show_isa.py says what each
# library runs. Usage, from the repository root:
#
#     benchmarks/as_avx2.sh .venv/bin/python benchmarks/show_isa.py
#     benchmarks/as_avx2.sh .venv/bin/conseq study --preset strong --out out/strong-avx2
set -euo pipefail
export ATEN_CPU_CAPABILITY=avx2                      # torch's kernels; Inductor's vector code (Vectorized<float>)
export TORCHINDUCTOR_CPP_MARCH=x86-64-v3             # the compiler's target for Inductor's C++ (else -march=native)
export ONEDNN_MAX_CPU_ISA=AVX2 DNNL_MAX_CPU_ISA=AVX2 # oneDNN: bfloat16 products emulated, as there
export MKL_ENABLE_INSTRUCTIONS=AVX2                  # MKL: torch's float32 products
export OPENBLAS_CORETYPE=Haswell                     # numpy's OpenBLAS
# numpy's dispatched loops (numpy 2.4 names the AVX-512 groups X86_V4 ..., earlier ones AVX512F ...)
export NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_SKX"
export XLA_FLAGS="--xla_cpu_max_isa=AVX2${XLA_FLAGS:+ $XLA_FLAGS}"  # JAX's compiled programs (sbx)
exec "$@"
