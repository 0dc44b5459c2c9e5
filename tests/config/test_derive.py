"""Deriving a config variant in code (config.derive, config.with_overrides) meets the load-time rules."""

import pytest

from sbmvtrack.foundation.config.loading import derive, load_config, with_overrides
from sbmvtrack.foundation.config.schema import Config, DatasetSpec
from sbmvtrack.foundation.errors import ConfigError


def test_derive_sets_the_key_and_leaves_the_original():
    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    damped = derive(cfg, {"tracker.size_update_rate": 0.5, "loss.ewsb.weight": 0.25})
    assert damped.tracker.size_update_rate == 0.5 and damped.loss.ewsb.weight == 0.25
    assert cfg.tracker.size_update_rate == 1.0 and damped.model == cfg.model
    assert with_overrides(cfg, ["tracker.size_update_rate=0.25"]).tracker.size_update_rate == 0.25


@pytest.mark.parametrize("key,value,why", [
    ("tracker.size_update_rate", 1.5, "must be between 0 and 1, got 1.5"),
    ("tracker.min_box_size", 0.0, "must be > 0, got 0.0"),
    ("loss.ewsb.weight", -1.0, "must be >= 0, got -1.0"),
    ("model.search_size", 100, "must be 2 x model.template_size"),
    ("loss.ewsb.mode", "half", "must be one of"),
    ("tracker.size_update_rat", 0.5, "unknown key 'tracker.size_update_rat'"),
])
def test_a_derived_bad_value_is_refused_naming_the_key(key, value, why):
    with pytest.raises(ConfigError, match=f"derived config: .*{why}") as err:
        derive(Config(), {key: value})
    assert key in str(err.value)
    with pytest.raises(ConfigError, match=f"--set {key}={value}: .*{why}"):
        with_overrides(Config(), [f"{key}={value}"])


def test_a_section_derives_under_its_own_name():
    model = derive(Config().model, {"pretrained": None}, "model")
    assert model == Config().model
    with pytest.raises(ConfigError, match="key 'model.neuron_levels' must be >= 1, got 0"):
        derive(Config().model, {"neuron_levels": 0}, "model")
    data = derive(Config().data, {"datasets": [DatasetSpec(name="uav123", root="/x")], "val_pairs": 3}, "data")
    assert data.datasets == [DatasetSpec(name="uav123", root="/x")] and data.val_pairs == 3
    with pytest.raises(ConfigError, match=r"key 'data.datasets\[0\].ratio' must be > 0"):
        derive(Config().data, {"datasets": [DatasetSpec(ratio=0.0)]}, "data")
