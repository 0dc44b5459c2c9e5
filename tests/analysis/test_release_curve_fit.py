"""benchmarks/release_curve.py's second validation set (FRESH_VAL) and its larger one-step figure (--fit)."""

from __future__ import annotations

import numpy as np
import pytest

from sbmvtrack.apps.experiments import (
    FRESH_VAL,
    FULL,
    LARGE_VAL,
    THIRD_VAL,
    VALIDATION_SETS,
    one_step_pairs_cached,
)
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.evaluation.diagnostics import one_step_pairs, one_step_tracking


def test_the_fresh_validation_set_is_a_draw_of_its_own(benchmark_script):
    """A seed of its own (spawn keys [seed, stream, index]) keeps every FRESH_VAL sequence apart from the
    demo's splits and LARGE_VAL, which earlier choices read; its results and rows have names of their own."""
    assert set(VALIDATION_SETS) == {"large", "fresh", "confirm", "third"} and VALIDATION_SETS["fresh"] is FRESH_VAL
    assert VALIDATION_SETS["third"] is THIRD_VAL
    seeds = {name: {spec.plan.seed for spec in specs.values()} for name, specs in VALIDATION_SETS.items()}
    assert all(len(s) == 1 for s in seeds.values()) and len(set().union(*seeds.values())) == len(seeds)
    assert seeds["large"] == {FULL.photo.plan.seed} == {FULL.synthetic.plan.seed}  # the demo's draw
    assert all(FRESH_VAL[b].plan.n_val > LARGE_VAL[b].plan.n_val for b in LARGE_VAL)
    assert FRESH_VAL["photo"].generator == "photo" and FRESH_VAL["synthetic"].generator == "synthetic"
    rc = benchmark_script("release_curve")
    assert rc.large_val_split("photo") == "large_photo_val"  # the cached results of earlier sessions
    assert rc.large_val_split("photo", "fresh") != rc.large_val_split("photo", "large")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    generate_synthetic(out, BenchmarkPlan(n_train=3, n_test=0, n_val=2, seed=3, train_frames=12, test_frames=12),
                       workers=1)
    return out


def test_fit_rows_track_every_training_sequence_and_the_validation_split(tiny_checkpoint, bench, tmp_path, capsys,
                                                                        benchmark_script):
    cfg, model, ckpt = tiny_checkpoint
    rc = benchmark_script("release_curve")
    rows = rc.fit_rows([ckpt], bench, bench, tmp_path / "curve", "fresh")
    one_step = rows[0]["one_step"]
    assert set(one_step) == {"photo_train_all", "fresh_photo_val"}
    train = list(build_dataset("synthetic_train", bench))
    assert len(train) == 3
    assert one_step["photo_train_all"] == one_step_tracking(model, cfg, train, stride=10).to_dict()
    val = list(build_dataset("synthetic", bench / "val"))
    assert one_step["fresh_photo_val"] == one_step_tracking(model, cfg, val, stride=10).to_dict()
    capsys.readouterr()
    assert rc.fit_rows([ckpt], bench, bench, tmp_path / "curve", "fresh") == rows
    assert "fit row tiny.pt: reused" in capsys.readouterr().err  # cached under the checkpoint's identity
    # the tracked pairs are kept, so one_step_breakdown.py splits the same gain without tracking them again
    pairs = one_step_pairs_cached(ckpt, bench / "val", "synthetic", tmp_path / "curve", "fresh_photo_val", 10)
    assert "fresh_photo_val pairs tiny.pt: reused" in capsys.readouterr().err
    fresh = one_step_pairs(model, cfg, val, stride=10)
    for name in ("pred", "gt", "stay", "owner", "score"):
        assert np.array_equal(getattr(pairs, name), getattr(fresh, name)), name
        assert getattr(pairs, name).dtype == getattr(fresh, name).dtype, name
    assert pairs.summary().to_dict() == one_step["fresh_photo_val"]
    other = one_step_pairs_cached(ckpt, bench / "val", "synthetic", tmp_path / "curve", "fresh_photo_val", 5)
    assert "fresh_photo_val pairs tiny.pt: new" in capsys.readouterr().err and len(other.pred) > len(pairs.pred)
