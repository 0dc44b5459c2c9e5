"""The environment that runs a process at a lower CPU dispatch level than the host offers.

Every x86-64 host this project runs on (AVX2, AVX-512, AMX) can dispatch at least this level, so a
result computed under it must equal the one computed natively wherever the code is meant to be
ISA-independent (generated data), and the kernel-sensitive tests are run a second time under it
(``make test-lowisa``) to see, from one host, what another CPU would compute.
"""

from __future__ import annotations

import os

LOWER_DISPATCH_ENV: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "default",  # torch's own vectorized kernels: scalar path
    "ONEDNN_MAX_CPU_ISA": "SSE41",  # oneDNN convolutions and matmuls
    "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",  # MKL (torch's BLAS on x86)
    "OPENBLAS_CORETYPE": "Nehalem",  # numpy's and OpenCV's OpenBLAS
    # OpenCV's dispatched kernels (the names it knows; those a host lacks are ignored with a warning)
    "OPENCV_CPU_DISABLE": "AVX512-ICL,AVX512-CLX,AVX512-SKX,AVX512F,AVX_VNNI,AVX2,FMA3,FP16,AVX",
    "OPENCV_IPP": "disabled",  # Intel IPP inside OpenCV
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",  # numpy: its x86-64-v2 baseline only
}


# The kernels of the AVX2 host the release runs were trained on (Makefile AVX2_KERNELS): under this cap an
# AVX-512 host computes that host's weights bit for bit (docs/model_card.md, tenth session).
AVX2_DISPATCH_ENV: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
}


def lower_dispatch_environ() -> dict[str, str]:
    """This process's environment with :data:`LOWER_DISPATCH_ENV` applied (for a subprocess)."""
    return {**os.environ, **LOWER_DISPATCH_ENV}
