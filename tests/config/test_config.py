import copy

import pytest

from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import config_from_tree, load_config, model_preset, save_config
from sbmvtrack.foundation.config.schema import MODEL_PRESETS
from sbmvtrack.foundation.errors import ConfigError


def test_unknown_key_names_key_and_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("model:\n  embed_dimz: [1, 2, 3, 4]\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*'model\.embed_dimz'"):
        load_config(path)


def test_wrong_type_names_key(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("train:\n  batch_size: sixteen\n")
    with pytest.raises(ConfigError, match="'train.batch_size' must be an integer"):
        load_config(path)


def test_override_and_unknown_override():
    cfg = load_config("configs/sbmvtrack_tiny.yaml", ["train.batch_size=4", "loss.ewsb.mode='off'"])
    assert cfg.train.batch_size == 4 and cfg.loss.ewsb.mode == "off"
    with pytest.raises(ConfigError, match="'train.bogus'"):
        load_config("configs/sbmvtrack_tiny.yaml", ["train.bogus=1"])


def test_saved_config_round_trips(tmp_path):
    for name in ("sbmvtrack", "sbmvtrack_tiny"):  # the tiny one holds "off" strings (amp, mvtm.mode)
        cfg = load_config(f"configs/{name}.yaml")
        save_config(cfg, tmp_path / "resolved.yaml")
        assert load_config(tmp_path / "resolved.yaml") == cfg


def test_paper_configs_hold_the_paper_settings():
    cfg = load_config("configs/sbmvtrack.yaml")
    assert (cfg.train.batch_size, cfg.train.epochs, cfg.data.pairs_per_epoch) == (16, 300, 60000)
    assert (cfg.train.lr_head, cfg.train.lr_backbone, cfg.train.weight_decay) == (6e-4, 6e-5, 1e-4)
    assert (cfg.train.warmup_epochs, cfg.train.lr_drop_epoch) == (5, 240)
    assert (cfg.model.template_size, cfg.model.search_size, cfg.model.timesteps, cfg.model.neuron_levels) == (
        128, 256, 1, 4)
    assert (cfg.model.template_factor, cfg.model.search_factor) == (2.0, 4.0)
    assert cfg.loss.ewsb.r_tar == 0.12 and cfg.loss.mvtm.lambda_con == 0.5


# ----------------------------------------------------------------------------------------------
# Booleans: YAML 1.1 reads a bare off / on / no / yes as a boolean
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("override", ["loss.mvtm.mode=off", "loss.ewsb.mode=off", "train.amp=off",
                                      "loss.mvtm.mode=Off"])
def test_a_choice_key_takes_its_own_name_that_yaml_reads_as_a_boolean(override):
    key = override.split("=")[0]
    cfg = to_dict(load_config("configs/sbmvtrack.yaml", [override]))  # its modes are 'both' and 'full', amp 'bf16'
    section, name = key.rsplit(".", 1)
    for part in section.split("."):
        cfg = cfg[part]
    assert cfg[name] == "off"


@pytest.mark.parametrize("override", ["name=no", "model.pretrained=off", "train.device=on"])
def test_a_boolean_given_to_a_string_key_without_choices_fails_naming_the_key(override):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"--set {override}: key '{key}' must be a string, got (True|False); quote"):
        load_config(None, [override])


@pytest.mark.parametrize("override", ["train.compile_mode=on", "loss.mvtm.mode=yes", "loss.ewsb.mode=none"])
def test_a_name_that_is_not_a_choice_fails_naming_the_key_and_the_choices(override):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"--set {override}: key '{key}' must be one of .*, got (True|'none')"):
        load_config(None, [override])


def test_a_bare_off_in_a_file_is_the_choice_off_as_is_a_quoted_one(tmp_path):
    bare = tmp_path / "bare.yaml"
    bare.write_text("loss:\n  mvtm: {mode: off}\n  ewsb: {mode: off}\ntrain: {amp: off}\n")
    cfg = load_config(bare)
    assert (cfg.loss.mvtm.mode, cfg.loss.ewsb.mode, cfg.train.amp) == ("off", "off", "off")
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("loss:\n  mvtm: {mode: on}\n")
    with pytest.raises(ConfigError, match=r"wrong\.yaml: key 'loss\.mvtm\.mode' must be one of off, rec, con, both, "
                                          r"got True"):
        load_config(wrong)
    quoted = tmp_path / "quoted.yaml"
    quoted.write_text('loss:\n  mvtm: {mode: "off"}\ntrain: {amp: \'off\'}\n')
    cfg = load_config(quoted)
    assert cfg.loss.mvtm.mode == "off" and cfg.train.amp == "off"
    for text in ('loss.mvtm.mode="off"', "loss.mvtm.mode='off'"):  # quoted, it is the string as well
        assert load_config(None, [text]).loss.mvtm.mode == "off"


def test_negative_pairs_with_mvtm_fail_at_load_naming_the_key(tmp_path):
    """A rule across sections: negative pairs need MVTM off; the error names the file and the key at load,
    not at the first training step."""
    both = tmp_path / "both.yaml"
    both.write_text("loss:\n  mvtm: {mode: both}\ndata: {negative_prob: 0.25}\n")
    with pytest.raises(ConfigError, match=r"both\.yaml: key 'data\.negative_prob' needs loss\.mvtm\.mode off, "
                                          r"not 'both' .*, got 0\.25"):
        load_config(both)
    with pytest.raises(ConfigError, match=r"--set data\.negative_prob=0\.5: key 'data\.negative_prob' needs"):
        load_config(None, ["loss.mvtm.mode=rec", "data.negative_prob=0.5"])
    assert load_config(both, ["loss.mvtm.mode=off"]).data.negative_prob == 0.25
    assert load_config(None, ["data.negative_prob=0"]).loss.mvtm.mode == "both"  # no negatives: MVTM stays


def test_boolean_keys_stay_booleans():
    cfg = load_config(None, ["train.tensorboard=yes", "tracker.hann_window=off", "model.firing_init=false"])
    assert cfg.train.tensorboard is True and cfg.tracker.hann_window is False and cfg.model.firing_init is False
    with pytest.raises(ConfigError, match="key 'train.tensorboard' must be true or false, got 'maybe'"):
        load_config(None, ["train.tensorboard=maybe"])


# ----------------------------------------------------------------------------------------------
# SBMVTrack-S through `base:`, and configs stored before the crop factors moved to model.*
# ----------------------------------------------------------------------------------------------

# to_dict(load_config("configs/sbmvtrack_s.yaml")) from before `base:` inheritance, when the file repeated all of
# sbmvtrack.yaml and the crop factors were kept on both data and tracker (the layout of the configs
# stored in checkpoints and run_info.json files of that time).
S_CONFIG_BEFORE = {
    "name": "sbmvtrack_s",
    "model": {"embed_dims": [32, 64, 128, 192], "num_heads": 8, "mlp_ratio": 4, "depths": [6, 2], "neuron_levels": 4,
              "timesteps": 1, "neuron_leak": 0.5, "template_size": 128, "search_size": 256, "head_channels": 256,
              "train_layout": "random", "eval_layout": "column_left", "pretrained": None, "firing_init": True},
    "loss": {
        "tracking": {"giou_weight": 2.0, "l1_weight": 5.0, "focal_alpha": 2.0, "focal_beta": 4.0,
                     "heatmap_min_overlap": 0.7, "regress_at": "peak"},
        "ewsb": {"mode": "full", "weight": 1.0, "r_tar": 0.12, "lambda_budget": 1.0, "lambda_sat": 0.5, "tau_sat": 0.9,
                 "alpha": 10.0},
        "mvtm": {"mode": "both", "weight": 1.0, "lambda_con": 0.5, "mask_ratio": 0.3, "mask_block": 16,
                 "search_mask": "cox", "tap_sigma": 0.25, "proj_hidden": 256, "proj_dim": 128, "stop_grad": "none"}},
    "data": {
        "datasets": [{"name": "lasot", "root": None, "split": "train", "ratio": 1.0, "chunks": None},
                     {"name": "got10k", "root": None, "split": "vottrain", "ratio": 1.0, "chunks": None},
                     {"name": "coco", "root": None, "split": "train2017", "ratio": 1.0, "chunks": None},
                     {"name": "trackingnet", "root": None, "split": None, "ratio": 1.0, "chunks": list(range(12))}],
        "pairs_per_epoch": 60000, "max_gap": 200, "template_factor": 2.0, "search_factor": 4.0, "scale_jitter": 0.25,
        "center_jitter": 3.0, "gray_prob": 0.05, "flip_prob": 0.5, "view_flip_prob": 0.5, "brightness": 0.2,
        "max_pad_fraction": 0.9, "num_workers": 8, "max_bad_image_rate": 0.05, "persistent_workers": True,
        "prefetch_factor": 4, "val_datasets": [], "val_pairs": 1000},
    "train": {"batch_size": 16, "accum_steps": 1, "lr_scaling": "none", "lr_base_batch": 16, "epochs": 300,
              "lr_head": 0.0006, "lr_backbone": 6e-05, "weight_decay": 0.0001, "warmup_epochs": 5.0,
              "lr_drop_epoch": 240, "lr_gamma": 0.1, "grad_clip": 0.1, "amp": "bf16", "seed": 42, "device": "auto",
              "ckpt_every_epochs": 1, "ckpt_every_minutes": 30.0, "keep_checkpoints": 3, "log_every": 10,
              "max_nan_steps": 20, "max_steps": None, "max_minutes": None, "tensorboard": False,
              "ddp_find_unused_parameters": False, "sync_bn": False, "channels_last": False, "compile": False,
              "compile_backend": "inductor", "compile_mode": None, "deterministic": False},
    "tracker": {"template_factor": 2.0, "search_factor": 4.0, "update_interval": 25, "update_threshold": 0.7,
                "min_box_size": 2.0, "hann_window": True, "window_power": 1.0, "size_update_rate": 1.0},
    "energy": {"e_mac_pj": 4.6, "e_ac_pj": 0.9},
}


# Options added since, at the defaults that keep what a config trained before (no new draw, same init).
ADDED_SINCE = {"model": {"embedding_init_std": 0.02, "head_stride": 16},
               "data": {"channel_shuffle_prob": 0.0, "negative_prob": 0.0, "near_crop_prob": 0.0,
                        "near_center_jitter": 1.0, "generators": []},
               "train": {"init_from": None}}


def _factors_moved_to_model(tree: dict) -> dict:
    """``tree`` (the old layout) in today's, by hand: its crop factors taken from data and tracker into
    model, and the options added since at their defaults."""
    out = copy.deepcopy(tree)
    for key in ("template_factor", "search_factor"):
        value = out["data"].pop(key)
        assert out["tracker"].pop(key) == value
        out["model"][key] = value
    for section, values in ADDED_SINCE.items():
        out[section].update(values)
    return out


def test_s_config_loads_to_the_values_it_had_before_it_used_base():
    assert to_dict(load_config("configs/sbmvtrack_s.yaml")) == _factors_moved_to_model(S_CONFIG_BEFORE)


def test_s_config_states_only_what_differs_from_the_paper_config():
    s, paper = to_dict(load_config("configs/sbmvtrack_s.yaml")), to_dict(load_config("configs/sbmvtrack.yaml"))
    assert (s.pop("name"), paper.pop("name")) == ("sbmvtrack_s", "sbmvtrack")
    assert (s["model"].pop("embed_dims"), paper["model"].pop("embed_dims")) == ([32, 64, 128, 192], [48, 96, 192, 240])
    assert s == paper


def test_a_config_stored_in_the_old_layout_loads_with_the_factors_at_model():
    old = copy.deepcopy(S_CONFIG_BEFORE)
    for section in ("data", "tracker"):
        old[section].update(template_factor=1.5, search_factor=5.0)
    cfg = config_from_tree(old, "model.pt (stored config)")
    assert (cfg.model.template_factor, cfg.model.search_factor) == (1.5, 5.0)
    assert to_dict(cfg) == _factors_moved_to_model(old)
    assert to_dict(config_from_tree(to_dict(cfg))) == to_dict(cfg)  # today's layout is left as it is
    partial = {"data": {"search_factor": 5.0}}  # a stored tree compares in today's layout, defaults filled in
    assert to_dict(config_from_tree(partial, validate=False))["model"]["search_factor"] == 5.0


def test_old_copies_of_a_crop_factor_must_agree(tmp_path):
    old = copy.deepcopy(S_CONFIG_BEFORE)
    old["tracker"]["search_factor"] = 5.0
    with pytest.raises(ConfigError, match=r"model\.pt: key 'model\.search_factor' is given twice with different "
                                          r"values \(data\.search_factor=4\.0, tracker\.search_factor=5\.0\)"):
        config_from_tree(old, "model.pt")
    path = tmp_path / "old.yaml"
    path.write_text("data: {search_factor: 4.0}\nmodel: {search_factor: 4.5}\n")
    with pytest.raises(ConfigError, match=r"old\.yaml: key 'model\.search_factor' is given twice"):
        load_config(path)


def test_old_factor_keys_in_a_file_and_on_the_command_line(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("data: {template_factor: 1.5, search_factor: 5.0}\ntracker: {search_factor: 5.0}\n")
    child = tmp_path / "child.yaml"
    child.write_text("base: base.yaml\ntracker: {template_factor: 1.5}\n")
    cfg = load_config(child)
    assert (cfg.model.template_factor, cfg.model.search_factor) == (1.5, 5.0)
    cfg = load_config(child, ["tracker.search_factor=3.0"])
    assert cfg.model.search_factor == 3.0
    with pytest.raises(ConfigError, match=r"--set data\.search_factor=-1: key 'model\.search_factor' must be > 0"):
        load_config(child, ["data.search_factor=-1"])


# `model: {preset: <name>}`: a registered tracker's network, stated once (config/schema.py: MODEL_PRESETS)


def test_a_preset_is_the_complete_model_section_and_the_file_keys_override_it(tmp_path):
    tiny = to_dict(model_preset("sbmvtrack_tiny"))
    assert to_dict(load_config("configs/sbmvtrack_tiny.yaml"))["model"] == tiny
    base = tmp_path / "base.yaml"
    base.write_text("model: {timesteps: 3, neuron_leak: 0.25}\n")
    child = tmp_path / "child.yaml"
    child.write_text("base: base.yaml\nmodel: {preset: sbmvtrack_tiny, timesteps: 2}\n")
    # the preset replaces the base's model keys; the file's own keys beside it win
    assert to_dict(load_config(child))["model"] == {**tiny, "timesteps": 2}
    assert "preset" not in to_dict(load_config(child))["model"]  # a loading directive, like base


def test_an_override_of_a_preset_list_leaves_the_preset_as_it_was():
    load_config("configs/sbmvtrack_tiny.yaml", ["model.embed_dims.2=32"])
    assert MODEL_PRESETS["sbmvtrack_tiny"]["embed_dims"] == [8, 16, 64, 96]
    assert load_config("configs/sbmvtrack_tiny.yaml").model.embed_dims == [8, 16, 64, 96]


def test_an_unknown_preset_fails_naming_the_file_and_the_trackers(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("model: {preset: sbmvtrack_xl}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: key 'model\.preset' must name a registered tracker "
                                          r"\(sbmvtrack, sbmvtrack_s, sbmvtrack_tiny, sbmvtrack_release\), got "
                                          r"'sbmvtrack_xl'"):
        load_config(path)
