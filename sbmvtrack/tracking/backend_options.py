"""The names of the inference backends and precisions, and their command-line flags (no torch import:
the command line parses before it loads anything heavy). What they do: :mod:`sbmvtrack.tracking.backends`."""

from __future__ import annotations

import argparse

EXACT_BACKENDS = ("eager", "compile", "onnxruntime")  # fp32, 0 flipped spikes in the parity tests
BACKENDS = (*EXACT_BACKENDS, "auto")  # auto: the fastest exact one measured on this host (cached)
PRECISIONS = ("fp32", "bf16")


def add_backend_arguments(parser: argparse.ArgumentParser, several: bool = False) -> None:
    """``--backend`` (one, or ``several`` to compare side by side) and ``--precision``."""
    if several:
        parser.add_argument("--backend", nargs="+", default=["eager"], choices=BACKENDS,
                            help="backends to time side by side, beside the unfused eager baseline (default: eager)")
    else:
        parser.add_argument("--backend", default="eager", choices=BACKENDS,
                            help="inference backend (default eager; every backend runs the BN-folded, fused network; "
                                 "auto: the fastest exact fp32 backend measured on this host, cached per host "
                                 "and config)")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS,
                        help="bf16: spike-fed convs in bf16 (NI-LIF rounding stays fp32); accepted only on CPUs with "
                             "AMX-BF16 or AVX512-BF16 where it is measured faster")
