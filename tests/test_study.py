"""The ablation study command (sbmvtrack/study.py) at its smoke setting: tables, logs, resume, bad plans."""

import json
import shutil
from pathlib import Path

import pytest

from sbmvtrack.study import StudyError, read_plan, run_study, variant_config
from sbmvtrack.training.logger import LOG_NAME, read_log

ABLATIONS = Path(__file__).resolve().parent.parent / "configs" / "ablations"
VARIANTS = ["baseline", "ewsb"]
SEEDS = {"baseline": [0, 1], "ewsb": [0]}  # baseline asks for 2 seeds in its plan, the run for 1


def _small_plan(folder: Path) -> Path:
    """A two-variant plan over the repository's recipe and ablation files (the real plan is checked below)."""
    folder.mkdir()
    for name in ("baseline.yaml", "ewsb_only.yaml"):
        shutil.copy(ABLATIONS / name, folder / name)
    (folder / "study.yaml").write_text(
        f"recipe: {ABLATIONS.parent / 'sbmvtrack_tiny.yaml'}\nfull_model: {ABLATIONS.parent / 'sbmvtrack.yaml'}\n"
        "tracker_set: ['tracker.size_update_rate=0.5']\newsb_grad_fraction: 0.1\n"
        "variants:\n  baseline: {config: baseline.yaml, seeds: 2}\n"
        "  ewsb: {config: ewsb_only.yaml, ewsb_lambda: scaled}\n"
        "tables:\n  - {name: components, title: 'Table 2', rows: [[baseline, baseline], [EWSB, ewsb]]}\n"
        "  - {name: r_tar, title: 'Table 4', rows: [['0.12', ewsb]]}\n")
    return folder


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    plan = _small_plan(root / "plan")
    out = root / "out"
    blob = run_study(plan, out, seeds=1, smoke=True)
    return plan, out, blob


def _mtimes(out: Path) -> dict[str, int]:
    files = [*out.glob("runs/*/seed*/train/model_final.pt"), *out.glob("runs/*/seed*/result.json")]
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in files}


def test_the_repository_plan_reads_and_covers_the_paper_tables():
    plan = read_plan(ABLATIONS)
    assert [t.name for t in plan.tables] == ["components", "budget", "r_tar", "lambda_con"]
    assert {"baseline", "ewsb", "ewsb_paper", "mvtm", "mvtm_stopgrad", "ewsb_mvtm"} <= set(plan.variants)
    assert plan.variants["ewsb"].ewsb_lambda == "scaled" and plan.variants["ewsb_paper"].ewsb_lambda == "paper"


def test_study_writes_one_table_per_paper_table_with_every_run(study):
    plan_dir, out, blob = study
    plan = read_plan(plan_dir)
    text = (out / "tables.md").read_text()
    for table in plan.tables:
        assert f"### {table.title}" in text
    assert sorted((r["variant"], r["seed"]) for r in blob["runs"]) == [(v, s) for v in VARIANTS for s in SEEDS[v]]
    for key in VARIANTS:
        row = blob["variants"][key]
        assert row["seeds"] == SEEDS[key]
        mean, sd = row["energy_mj"]
        runs = [r["energy_mj"] for r in blob["runs"] if r["variant"] == key]
        assert mean == pytest.approx(sum(runs) / len(runs)) and (sd > 0) == (len(runs) > 1)
    assert (out / "power_accuracy.png").stat().st_size > 0
    # the scaled lambda is the stated gradient fraction, and the EWSB row trains with it
    lam = blob["ewsb_lambda"]
    assert lam["lambda_scaled"] == pytest.approx(lam["fraction"] * lam["grad_norm_track"] / lam["grad_norm_ewsb"])
    assert blob["variants"]["ewsb"]["ewsb_weight"] == pytest.approx(lam["lambda_scaled"])
    assert "| baseline | off | 2 |" in text and "| EWSB | " in text


def test_r_ew_and_saturation_are_logged_with_ewsb_off(study):
    _, out, _ = study
    for key in VARIANTS:
        records = [r for r in read_log(out / "runs" / key / "seed0" / "train" / LOG_NAME) if "r_ew" in r]
        assert records and all(r["r_ew"] > 0 and r["saturation"] > 0 for r in records)
    base = read_log(out / "runs" / "baseline" / "seed0" / "train" / LOG_NAME)
    assert all(r.get("loss_ewsb", 0) == 0 for r in base)  # logged, but no loss term


def test_study_resumes_without_retraining(study):
    plan, out, blob = study
    before = _mtimes(out)
    assert len(before) == 2 * 3
    again = run_study(plan, out, seeds=1, smoke=True)
    assert _mtimes(out) == before and again["variants"] == blob["variants"]
    # a run interrupted after training (no result yet) is tested again, not retrained
    run = out / "runs" / "ewsb" / "seed0"
    first = json.loads((run / "result.json").read_text())
    (run / "result.json").unlink()
    shutil.rmtree(run / "results")
    model = run / "train" / "model_final.pt"
    trained = model.stat().st_mtime_ns
    run_study(plan, out, seeds=1, smoke=True)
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
