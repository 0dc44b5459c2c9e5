"""Strict training configs: unknown keys and bad values fail naming the key and the file; ``base:``
inheritance; the paper's training settings; the ablation configs of Tables 2-6."""

from __future__ import annotations

from pathlib import Path

import pytest

from sbmvtrack.cli import main
from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.errors import ConfigError

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_unknown_train_key_names_key_and_file(tmp_path):
    f = write(tmp_path / "c.yaml", "train:\n  batch_size: 8\n  lr_headd: 0.1\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: unknown key 'train\.lr_headd'"):
        load_config(f)


def test_unknown_and_bad_overrides_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key 'train\.warmup'"):
        load_config(None, ["train.warmup=3"])
    with pytest.raises(ConfigError, match=r"key 'train\.batch_size' must be an integer"):
        load_config(None, ["train.batch_size=big"])
    with pytest.raises(ConfigError, match=r"key 'train\.grad_clip' must be a number"):
        load_config(None, ["train.grad_clip=[1]"])
    with pytest.raises(ConfigError, match="expected key=value"):
        load_config(None, ["train.batch_size"])


def test_override_of_a_train_key_and_null(tmp_path):
    cfg = load_config(CONFIGS / "sbmvtrack_tiny.yaml", ["train.max_steps=7", "train.lr_head=2.0e-3"])
    assert cfg.train.max_steps == 7 and cfg.train.lr_head == 2.0e-3
    assert load_config(None, ["train.max_steps=null"]).train.max_steps is None


def test_train_command_reports_config_errors_before_making_the_run_folder(tmp_path, capsys):
    f = write(tmp_path / "bad.yaml", "train:\n  epochz: 3\n")
    assert main(["train", str(f), "--output", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "bad.yaml" in err and "train.epochz" in err
    assert not (tmp_path / "run").exists()


def test_base_inheritance_merges_and_stays_strict(tmp_path):
    write(tmp_path / "root.yaml", "name: root\ntrain:\n  batch_size: 8\n  epochs: 7\nloss:\n  ewsb: {r_tar: 0.2}\n")
    (tmp_path / "sub").mkdir()
    write(tmp_path / "sub" / "mid.yaml", "base: ../root.yaml\ntrain:\n  epochs: 9\n")
    child = write(tmp_path / "sub" / "child.yaml", "base: mid.yaml\nname: child\nloss:\n  ewsb: {mode: weighted}\n")
    cfg = load_config(child, ["train.lr_head=0.5"])
    assert cfg.name == "child" and cfg.train.batch_size == 8 and cfg.train.epochs == 9
    assert cfg.loss.ewsb.mode == "weighted" and cfg.loss.ewsb.r_tar == 0.2  # sections merge key by key
    assert cfg.train.lr_head == 0.5
    assert "base" not in to_dict(cfg)


def test_base_errors_name_the_file(tmp_path):
    write(tmp_path / "root.yaml", "train:\n  nope: 1\n")
    child = write(tmp_path / "child.yaml", "base: root.yaml\n")
    with pytest.raises(ConfigError, match=r"root\.yaml: unknown key 'train\.nope'"):
        load_config(child)
    missing = write(tmp_path / "orphan.yaml", "base: gone.yaml\n")
    with pytest.raises(ConfigError, match=r"config file not found: .*gone\.yaml \(base of .*orphan\.yaml\)"):
        load_config(missing)
    write(tmp_path / "a.yaml", "base: b.yaml\n")
    write(tmp_path / "b.yaml", "base: a.yaml\n")
    with pytest.raises(ConfigError, match="chain loops"):
        load_config(tmp_path / "a.yaml")
    bad = write(tmp_path / "bad.yaml", "base: [x]\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: key 'base' must be the path"):
        load_config(bad)


@pytest.mark.parametrize("name", ["sbmvtrack", "sbmvtrack_s"])
def test_paper_training_settings(name):
    cfg = load_config(CONFIGS / f"{name}.yaml")
    t, d = cfg.train, cfg.data
    assert (t.batch_size, t.epochs, d.pairs_per_epoch) == (16, 300, 60000)
    assert (t.lr_head, t.lr_backbone, t.weight_decay) == (6e-4, 6e-5, 1e-4)
    assert (t.warmup_epochs, t.lr_drop_epoch, t.lr_gamma) == (5, 240, 0.1)
    assert t.grad_clip > 0
    assert sorted(s.name for s in d.datasets) == ["coco", "got10k", "lasot", "trackingnet"]
    assert {s.ratio for s in d.datasets} == {1.0}


# file -> (ewsb mode, r_tar, mvtm mode, lambda_con)
ABLATIONS = {
    "baseline": ("off", 0.12, "off", 0.5),
    "ewsb_only": ("full", 0.12, "off", 0.5),
    "mvtm_only": ("off", 0.12, "both", 0.5),
    "budget_unweighted": ("unweighted", 0.12, "off", 0.5),
    "budget_weighted_nosat": ("weighted", 0.12, "off", 0.5),
    **{f"rtar_{r}": ("full", float(r), "off", 0.5) for r in ("0.08", "0.10", "0.12", "0.14", "0.16")},
    "mvtm_rec_only": ("off", 0.12, "rec", 0.5),
    "mvtm_con_only": ("off", 0.12, "con", 0.5),
    **{f"lambda_con_{v}": ("off", 0.12, "both", float(v)) for v in ("0.1", "0.5", "1.0", "1.5")},
}


def test_every_ablation_file_is_listed():
    # study.yaml is the study's plan (`sbmvtrack study`), not a training config
    assert sorted(p.stem for p in (CONFIGS / "ablations").glob("*.yaml") if p.stem != "study") == sorted(ABLATIONS)


@pytest.mark.parametrize("stem", sorted(ABLATIONS))
def test_ablation_config_is_the_paper_config_but_its_loss_terms(stem):
    ewsb, r_tar, mvtm, lambda_con = ABLATIONS[stem]
    expected = load_config(CONFIGS / "sbmvtrack.yaml", [
        f"name=ablation_{stem}", f"loss.ewsb.mode='{ewsb}'", f"loss.ewsb.r_tar={r_tar}",
        f"loss.mvtm.mode='{mvtm}'", f"loss.mvtm.lambda_con={lambda_con}"])
    assert to_dict(load_config(CONFIGS / "ablations" / f"{stem}.yaml")) == to_dict(expected)
