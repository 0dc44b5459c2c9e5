"""Each release variant changes what its header says and nothing else: a lever of issue 33 is measured against
the release run with every other key equal (the network, seed, steps and schedule)."""

from __future__ import annotations

import pytest

from sbmvtrack.foundation.config.coerce import flatten, to_dict
from sbmvtrack.foundation.config.loading import load_config

RELEASE = "configs/sbmvtrack_release.yaml"
DEBIAN_POOL = [{"name": "dead_leaves", "ratio": 0.5}, {"name": "photo_collage_debian", "ratio": 0.5}]

VARIANTS = {
    "configs/sbmvtrack_release_debian.yaml": {"data.generators": DEBIAN_POOL},
    "configs/sbmvtrack_release_stride8.yaml": {"model.head_stride": 8},
    "configs/sbmvtrack_release_debian_stride8.yaml": {"data.generators": DEBIAN_POOL, "model.head_stride": 8},
}


def _keys(path: str) -> dict:
    return flatten(to_dict(load_config(path)))


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_release_variant_differs_from_the_release_run_only_by_its_lever(variant):
    release, changed = _keys(RELEASE), _keys(variant)
    differs = {key for key in release if release[key] != changed[key]} - {"name"}
    assert differs == set(VARIANTS[variant])
    assert {key: changed[key] for key in differs} == VARIANTS[variant]
