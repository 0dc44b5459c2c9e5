"""The ablation study command (sbmvtrack/study.py) at its smoke setting: tables, logs, resume, bad plans."""

import json
import shutil
from pathlib import Path

import pytest

from sbmvtrack.study import StudyError, read_plan, run_study, variant_config
from sbmvtrack.training.logger import LOG_NAME, read_log

ABLATIONS = Path(__file__).resolve().parent.parent / "configs" / "ablations"
VARIANTS = ["baseline", "ewsb"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    blob = run_study(ABLATIONS, out, seeds=2, only=VARIANTS, smoke=True)
    return out, blob


def _mtimes(out: Path) -> dict[str, int]:
    files = [*out.glob("runs/*/seed*/train/model_final.pt"), *out.glob("runs/*/seed*/result.json")]
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in files}


def test_study_writes_one_table_per_paper_table_with_every_run(study):
    out, blob = study
    plan = read_plan(ABLATIONS)
    text = (out / "tables.md").read_text()
    for table in plan.tables:
        assert f"### {table.title}" in text
    assert sorted((r["variant"], r["seed"]) for r in blob["runs"]) == [(v, s) for v in sorted(VARIANTS) for s in (0, 1)]
    for key in VARIANTS:
        row = blob["variants"][key]
        assert row["seeds"] == [0, 1]
        mean, sd = row["energy_mj"]
        runs = [r["energy_mj"] for r in blob["runs"] if r["variant"] == key]
        assert mean == pytest.approx(sum(runs) / 2) and sd >= 0
    assert (out / "power_accuracy.png").stat().st_size > 0
    # the scaled lambda is the stated gradient fraction, and the EWSB row trains with it
    lam = blob["ewsb_lambda"]
    assert lam["lambda_scaled"] == pytest.approx(lam["fraction"] * lam["grad_norm_track"] / lam["grad_norm_ewsb"])
    assert blob["variants"]["ewsb"]["ewsb_weight"] == pytest.approx(lam["lambda_scaled"])
    assert "| baseline | off | 2 |" in text


def test_r_ew_and_saturation_are_logged_with_ewsb_off(study):
    out, _ = study
    for key in VARIANTS:
        records = [r for r in read_log(out / "runs" / key / "seed0" / "train" / LOG_NAME) if "r_ew" in r]
        assert records and all(r["r_ew"] > 0 and r["saturation"] > 0 for r in records)
    base = read_log(out / "runs" / "baseline" / "seed0" / "train" / LOG_NAME)
    assert all(r.get("loss_ewsb", 0) == 0 for r in base)  # logged, but no loss term


def test_study_resumes_without_retraining(study):
    out, blob = study
    before = _mtimes(out)
    assert len(before) == 2 * 2 * len(VARIANTS)
    again = run_study(ABLATIONS, out, seeds=2, only=VARIANTS, smoke=True)
    assert _mtimes(out) == before and again["variants"] == blob["variants"]
    # a run interrupted after training (no result yet) is tested again, not retrained
    run = out / "runs" / "ewsb" / "seed1"
    first = json.loads((run / "result.json").read_text())
    (run / "result.json").unlink()
    shutil.rmtree(run / "results")
    model = run / "train" / "model_final.pt"
    trained = model.stat().st_mtime_ns
    run_study(ABLATIONS, out, seeds=2, only=VARIANTS, smoke=True)
    assert model.stat().st_mtime_ns == trained
    assert json.loads((run / "result.json").read_text()) == first


def test_variant_config_merges_only_the_ablation_loss_and_the_overrides(tmp_path):
    plan = read_plan(ABLATIONS)
    recipe = variant_config(plan, plan.variants["baseline"], tmp_path, seed=3)
    stop = variant_config(plan, plan.variants["mvtm_stopgrad"], tmp_path, seed=0)
    assert recipe.loss.ewsb.mode == "off" and recipe.loss.mvtm.mode == "off" and recipe.train.seed == 3
    assert recipe.model.embed_dims == [8, 16, 64, 96]  # the tiny recipe's model, not the ablation's base
    assert stop.loss.mvtm.mode == "both" and stop.loss.mvtm.stop_grad == "both"
    assert stop.loss.mvtm.proj_dim == recipe.loss.mvtm.proj_dim  # the recipe's MVTM sizes stay
    with pytest.raises(StudyError, match="calibrated"):
        variant_config(plan, plan.variants["ewsb"], tmp_path, seed=0)


def test_bad_plan_names_the_file_and_key(tmp_path):
    for name in ("baseline.yaml", "ewsb_only.yaml"):
        shutil.copy(ABLATIONS / name, tmp_path / name)
    plan = tmp_path / "study.yaml"
    plan.write_text("recipe: x.yaml\nfull_model: y.yaml\newsb_grad_fraction: 0.1\n"
                    "variants:\n  baseline: {config: baseline.yaml}\n"
                    "tables:\n  - {name: t, title: T, rows: [[base, nope]]}\n")
    with pytest.raises(StudyError, match=r"study.yaml: tables.0.rows.0: unknown variant 'nope'"):
        read_plan(tmp_path)
    plan.write_text("recipe: x.yaml\nfull_model: y.yaml\newsb_grad_fraction: 0.1\n"
                    "variants:\n  baseline: {config: missing.yaml}\ntables: []\n")
    with pytest.raises(StudyError, match=r"variants.baseline.config: file not found"):
        read_plan(tmp_path)
