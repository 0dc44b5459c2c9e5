"""Each release variant changes what its header says and nothing else: a lever of issue 33 is measured against
the first release recipe with every other key equal (the network widths, seed, steps and schedule), and the
shipped recipe is that recipe with both levers."""

from __future__ import annotations

import pytest

from sbmvtrack.foundation.config.coerce import flatten, to_dict
from sbmvtrack.foundation.config.loading import load_config

FIRST = "configs/sbmvtrack_release_first.yaml"
DEBIAN_POOL = [{"name": "dead_leaves", "ratio": 0.5}, {"name": "photo_collage_debian", "ratio": 0.5}]

VARIANTS = {
    "configs/sbmvtrack_release_debian.yaml": {"data.generators": DEBIAN_POOL},
    "configs/sbmvtrack_release_stride8.yaml": {"model.head_stride": 8},
    "configs/sbmvtrack_release.yaml": {"data.generators": DEBIAN_POOL, "model.head_stride": 8},
}


def _keys(path: str) -> dict:
    return flatten(to_dict(load_config(path)))


def _changed(base: str, path: str) -> dict:
    """The keys of ``path``'s config that differ from ``base``'s (its name aside), with their new values."""
    before, after = _keys(base), _keys(path)
    return {key: after[key] for key in before if before[key] != after[key] and key != "name"}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_release_variant_differs_from_the_first_recipe_only_by_its_lever(variant):
    assert _changed(FIRST, variant) == VARIANTS[variant]


TUNE_STAGE = {"data.pairs_per_epoch": 8000, "train.init_from": "release/tune/start_s14000.pt",
              "train.epochs": 8, "train.lr_head": 2.0e-4, "train.lr_backbone": 2.0e-4, "train.warmup_epochs": 0.1,
              "train.lr_drop_epoch": 8, "train.keep_checkpoints": 0}


def test_the_tuning_stage_is_the_shipped_recipe_at_its_last_rate_from_the_shipped_weights():
    """configs/sbmvtrack_release_tune.yaml changes the stage (start, length, rate) and no data or network key, so
    each of its levers is the one --set that a branch adds."""
    assert _changed("configs/sbmvtrack_release.yaml", "configs/sbmvtrack_release_tune.yaml") == TUNE_STAGE
    # the last rate of the release run: its rate after the x0.1 drop
    assert TUNE_STAGE["train.lr_head"] == pytest.approx(_keys("configs/sbmvtrack_release.yaml")["train.lr_head"] * 0.1)


PHOTO_STAGE = {"data.datasets": [{"name": "synthetic_train", "root": "runs/release_data/photo", "split": "train",
                                  "ratio": 1.0, "chunks": None}],
               "data.generators": [{"name": "dead_leaves", "ratio": 1.0},
                                   {"name": "photo_collage_debian", "ratio": 1.0}],
               "data.near_crop_prob": 0.5}  # near_center_jitter 1.0 is the default


def test_the_photo_tuning_stage_adds_the_photo_sequences_to_the_near_crop_mix():
    """configs/sbmvtrack_release_tune_photo.yaml (the shipped file since the seventeenth session) is the tuning
    stage with the near-crop mix of the branches before it and the photo benchmark's training split as a third
    source, a third of the pairs each; nothing of the network or the schedule changes."""
    assert _changed("configs/sbmvtrack_release_tune.yaml", "configs/sbmvtrack_release_tune_photo.yaml") == PHOTO_STAGE
