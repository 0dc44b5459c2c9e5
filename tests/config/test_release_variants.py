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


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_release_variant_differs_from_the_first_recipe_only_by_its_lever(variant):
    first, changed = _keys(FIRST), _keys(variant)
    differs = {key for key in first if first[key] != changed[key]} - {"name"}
    assert differs == set(VARIANTS[variant])
    assert {key: changed[key] for key in differs} == VARIANTS[variant]
