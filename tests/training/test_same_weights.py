"""A short release training gives the same weights as the code it was pinned with, bit for bit.

A refactor of the trainer must not change what it computes: the run goes through ``sbmvtrack train``
in a subprocess (so that its one thread does not leak into this process) and the sha256 of the final
weights is compared with a pin recorded from the trainer before it was split into parts (issue 32).
Weights depend on the CPU's kernel dispatch level, so the run is capped at AVX2 kernels
(tests/dispatch.AVX2_DISPATCH_ENV, the Makefile's AVX2_KERNELS): the pin then holds on AVX2 and AVX-512
hosts of one CPU model alike. On a host with no pin for its capped capability and model the test skips,
naming both.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch

from sbmvtrack.foundation.timing import cpu_model
from tests.dispatch import AVX2_DISPATCH_ENV

REPO = Path(__file__).resolve().parents[2]
RELEASE = "configs/sbmvtrack_release_first.yaml"
# 4 steps of batch 4: one short epoch of the release recipe (its network, data and schedule)
ARGS = ["--threads", "1", "--set", "train.max_steps=4", "--set", "train.batch_size=4",
        "--set", "data.pairs_per_epoch=16"]
# host (torch's CPU capability, CPU model name) -> sha256 of the weights, recorded from the pre-split trainer
PINS = {
    ("AVX2", "AMD EPYC"): "3c1c5c9028778a4531060b1d503bb9748f2bb40dba4f596286b56ed06229b8dd",
}
TRAIN = "import sys; from sbmvtrack import cli; sys.exit(cli.main(sys.argv[1:]))"


def capped_env() -> dict[str, str]:
    return {**os.environ, **AVX2_DISPATCH_ENV, "OMP_NUM_THREADS": "1"}


def host() -> tuple[str, str]:
    """torch's CPU capability under the AVX2 cap (in a subprocess: it is fixed when torch loads), and the model."""
    done = subprocess.run([sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
                          env=capped_env(), capture_output=True, text=True, timeout=120, check=True)
    return done.stdout.strip(), cpu_model()


def weights_sha256(path: Path) -> str:
    """sha256 of the model's state_dict tensors, their raw bytes concatenated in key order."""
    state = torch.load(path, map_location="cpu", weights_only=True)["model"]
    digest = hashlib.sha256()
    for key in sorted(state):
        digest.update(state[key].detach().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def train_short(out: Path, source: Path = REPO) -> Path:
    """``sbmvtrack train`` of the release config from ``source``'s code; returns model_final.pt."""
    env = {**capped_env(), "PYTHONPATH": str(source)}
    done = subprocess.run([sys.executable, "-c", TRAIN, "train", RELEASE, "--output", str(out), *ARGS],
                          cwd=source, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"sbmvtrack train failed:\n{done.stderr[-4000:]}"
    return out / "model_final.pt"


def test_short_release_training_gives_the_pinned_weights(tmp_path):
    here = host()
    if here not in PINS:
        pytest.skip(f"no weights pin for this host {here}; pinned: {sorted(PINS)}")
    assert weights_sha256(train_short(tmp_path / "run")) == PINS[here]


if __name__ == "__main__":  # record a pin: python tests/training/test_same_weights.py [SOURCE_ROOT]
    root = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else REPO
    with tempfile.TemporaryDirectory() as tmp:
        print(host(), weights_sha256(train_short(Path(tmp) / "run", root)))
