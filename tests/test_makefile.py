"""The Makefile runs every job whose figures are published (the demos, the release trainings, the study) on
the same torch kernels, those of an AVX2 host, so its tables and weights do not depend on the host's ISA."""

from __future__ import annotations

import re
from pathlib import Path

from tests.dispatch import AVX2_DISPATCH_ENV

MAKEFILE = Path(__file__).resolve().parents[1] / "Makefile"
PUBLISHED_JOBS = re.compile(r"/sbmvtrack (demo|train|study)\b|bench_demo_seeds")


def test_the_cap_is_the_one_the_tests_train_under():
    """tests/training/test_same_weights.py checks its pin under AVX2_DISPATCH_ENV: the Makefile's cap."""
    line = next(x for x in MAKEFILE.read_text(encoding="utf-8").splitlines() if x.startswith("AVX2_KERNELS :="))
    assert dict(item.split("=", 1) for item in line.partition(":=")[2].split()) == AVX2_DISPATCH_ENV


def test_every_published_job_runs_under_the_avx2_cap():
    recipes = [line.strip() for line in MAKEFILE.read_text(encoding="utf-8").splitlines()
               if line.startswith("\t") and PUBLISHED_JOBS.search(line)]
    jobs = {PUBLISHED_JOBS.search(line).group(0) for line in recipes}
    assert jobs == {"/sbmvtrack demo", "/sbmvtrack train", "/sbmvtrack study", "bench_demo_seeds"}, recipes
    assert len(recipes) >= 7  # 3 demos, demo-long, study, the release_training define and stage 2
    uncapped = [line for line in recipes if not line.startswith("$(AVX2_KERNELS) ")]
    assert not uncapped, f"run without the AVX2 cap: {uncapped}"
