"""Every bad config value fails when the config is loaded, naming the key and where it came from: the
file it is in, or the ``--set`` that gave it."""

from __future__ import annotations

import re

import pytest
import yaml

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.errors import ConfigError

# dotted key, a bad value (YAML text), what the message says about it
BAD_VALUES = [
    ("train.amp", "fp32", "must be one of off, bf16, fp16"),
    ("tracker.size_update_rate", "7", "must be between 0 and 1"),
    ("name", "no", "must be a string, got False"),  # not 'off': YAML reads a bare no as false
    ("tracker.min_box_size", "0", "must be > 0"),  # a zero-size box collapses the next search region
    ("tracker.update_interval", "0", "must be >= 1"),
    ("train.compile_mode", "fast", "must be one of default, reduce-overhead, max-autotune"),
    ("train.lr_scaling", "sqrt", "must be one of none, linear"),
    ("train.device", "gpu", "must be auto, cpu, cuda or cuda:N"),
    ("data.gray_prob", "1.5", "must be between 0 and 1"),
    ("data.datasets", "[{name: lasot, split: train, chunks: [0]}]", "is for dataset trackingnet only"),
    ("data.datasets", "[{name: imagenet}]", "must be one of"),
    ("model.num_heads", "7", "must divide the attention widths"),
    ("model.search_size", "200", "must be 2 x model.template_size"),
    ("model.search_factor", "0", "must be > 0"),
    ("model.eval_layout", "random", "must be one of"),
    ("loss.ewsb.mode", "half", "must be one of off, unweighted, weighted, full"),
    ("loss.mvtm.stop_grad", "always", "must be one of"),
    ("energy.e_mac_pj", "-1", "must be >= 0"),
]
IDS = [f"{key}={value}" for key, value, _ in BAD_VALUES]


def bad_key(key: str, value: str) -> str:
    """The key the message names: a list item's own key when the bad value sits inside a list."""
    return "data.datasets[0].chunks" if "chunks" in value else "data.datasets[0].name" if "imagenet" in value else key


def nested(key: str, value: str) -> dict:
    tree: dict = {}
    node = tree
    *sections, last = key.split(".")
    for section in sections:
        node = node.setdefault(section, {})
    node[last] = yaml.safe_load(value)
    return tree


@pytest.mark.parametrize("key,value,why", BAD_VALUES, ids=IDS)
def test_a_bad_value_in_a_file_fails_at_load_naming_the_file_and_key(tmp_path, key, value, why):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(nested(key, value)))
    with pytest.raises(ConfigError, match=rf"bad\.yaml: key '{re.escape(bad_key(key, value))}' {re.escape(why)}"):
        load_config(path)


@pytest.mark.parametrize("key,value,why", BAD_VALUES, ids=IDS)
def test_a_bad_override_fails_at_load_naming_the_override_and_key(key, value, why):
    text = f"{key}={value}"
    with pytest.raises(ConfigError, match=rf"--set {re.escape(text)}: key '{re.escape(bad_key(key, value))}' "
                                          rf"{re.escape(why)}"):
        load_config("configs/sbmvtrack_tiny.yaml", [text])


def test_a_bad_value_in_a_base_file_names_the_merged_file(tmp_path):
    (tmp_path / "root.yaml").write_text("train: {amp: fp32}\n")
    child = tmp_path / "child.yaml"
    child.write_text("base: root.yaml\nname: child\n")
    with pytest.raises(ConfigError, match=r"child\.yaml: key 'train\.amp' must be one of"):
        load_config(child)


def test_the_good_values_next_to_the_bad_ones_load():
    cfg = load_config("configs/sbmvtrack_tiny.yaml", [
        "train.compile_mode=max-autotune", "tracker.size_update_rate=0.5", "tracker.min_box_size=0.5",
        "data.datasets=[{name: trackingnet, chunks: [0, 3]}]", "train.amp=bf16", "name=no_mvtm"])
    assert cfg.train.compile_mode == "max-autotune" and cfg.tracker.size_update_rate == 0.5
    assert cfg.data.datasets[0].chunks == [0, 3] and cfg.name == "no_mvtm"
