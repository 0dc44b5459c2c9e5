"""``sbmvtrack config show``: the resolved config of a YAML file or a checkpoint, loadable again, and the keys
that make it differ from the defaults."""

from __future__ import annotations

import yaml

from sbmvtrack.cli import main
from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import load_config

DEBIAN = "configs/sbmvtrack_release_debian.yaml"


def shown(capsys, argv: list[str]) -> dict:
    assert main(["config", "show", *argv]) == 0
    return yaml.safe_load(capsys.readouterr().out)


def test_a_yaml_config_is_shown_resolved_and_loads_back_as_the_same(capsys, tmp_path):
    tree = shown(capsys, [DEBIAN, "--set", "tracker.window_power=2"])
    cfg = load_config(DEBIAN, ["tracker.window_power=2"])
    assert tree == to_dict(cfg)
    assert tree["model"]["embed_dims"] == [24, 48, 96, 128]  # from the base chain's model preset
    (tmp_path / "shown.yaml").write_text(yaml.safe_dump(tree), encoding="utf-8")
    assert load_config(tmp_path / "shown.yaml") == cfg


def test_changed_lists_only_the_keys_that_differ_from_the_defaults(capsys):
    changed = shown(capsys, [DEBIAN, "--changed"])
    assert changed["name"] == "sbmvtrack_release_debian"
    assert [g["name"] for g in changed["data.generators"]] == ["dead_leaves", "photo_collage_debian"]
    assert changed["train.lr_drop_epoch"] == 13
    assert "tracker.window_power" not in changed and "model.search_factor" not in changed  # defaults
    assert "tracker.window_power" in shown(capsys, [DEBIAN, "--changed", "--set", "tracker.window_power=0.5"])


def test_a_checkpoint_shows_the_config_it_was_trained_with(capsys, tiny_checkpoint):
    cfg, _, path = tiny_checkpoint
    assert shown(capsys, [str(path)]) == to_dict(cfg)


def test_a_bad_override_is_refused_naming_the_key(capsys):
    assert main(["config", "show", DEBIAN, "--set", "tracker.window_power=0"]) == 2
    assert "tracker.window_power" in capsys.readouterr().err
