"""The ablation study command (sbmvtrack/apps/study/) at its smoke setting: tables, logs, caches keyed by
identity (reuse, rerun on a changed plan or recipe), bad plans, and the published tables."""

import json
import math
import shutil
from pathlib import Path

import pytest

from sbmvtrack.apps.study.plan import StudyError, read_plan, variant_config
from sbmvtrack.apps.study.run import StudySettings, run_study
from sbmvtrack.apps.study.tables import aggregate, format_tables, mean_sd
from sbmvtrack.training.logger import LOG_NAME, read_log

ABLATIONS = Path(__file__).resolve().parents[2] / "configs" / "ablations"
DOCS = ABLATIONS.parent.parent / "docs" / "study"
FULL_MODEL = ABLATIONS.parent / "sbmvtrack.yaml"
RECIPE = ABLATIONS.parent / "sbmvtrack_tiny.yaml"
VARIANTS = ["baseline", "ewsb"]
SEEDS = {"baseline": [0, 1], "ewsb": [0]}  # baseline asks for 2 seeds in its plan, the run for 1


def _small_plan(folder: Path, recipe: Path = RECIPE, fraction: float = 0.1, rate: float = 0.5) -> Path:
    """A two-variant plan over the repository's recipe and ablation files (the real plan is checked below)."""
    folder.mkdir(exist_ok=True)
    for name in ("baseline.yaml", "ewsb_only.yaml"):  # their base is the full model, named absolutely
        text = (ABLATIONS / name).read_text().replace("base: ../sbmvtrack.yaml", f"base: {FULL_MODEL}")
        (folder / name).write_text(text)
    (folder / "study.yaml").write_text(
        f"recipe: {recipe}\nfull_model: {FULL_MODEL}\n"
        f"tracker_set: ['tracker.size_update_rate={rate}']\newsb_grad_fraction: {fraction}\n"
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
    blob = run_study(plan, out, StudySettings(seeds=1, smoke=True))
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


def _statuses(blob: dict) -> dict[str, str]:
    """Every cache's status in a study's ``reuse`` record, by name ('runs/ewsb/seed0/training': ...)."""
    reuse = blob["reuse"]
    out = {k: v for k, v in reuse.items() if k != "runs"}
    out.update({f"runs/{run}/{step}": status for run, steps in reuse["runs"].items() for step, status in steps.items()})
    return out


def test_study_resumes_without_retraining(study):
    plan, out, blob = study
    assert set(_statuses(blob).values()) == {"new"}
    before = _mtimes(out)
    assert len(before) == 2 * 3
    again = run_study(plan, out, StudySettings(seeds=1, smoke=True))
    assert _mtimes(out) == before and again["variants"] == blob["variants"]
    assert set(_statuses(again).values()) == {"reused"} and len(_statuses(again)) == 2 + 3 * 3
    # a run interrupted after training (no result yet) is tested again, not retrained
    run = out / "runs" / "ewsb" / "seed0"
    first = json.loads((run / "result.json").read_text())
    (run / "result.json").unlink()
    shutil.rmtree(run / "results")
    model = run / "train" / "model_final.pt"
    trained = model.stat().st_mtime_ns
    third = run_study(plan, out, StudySettings(seeds=1, smoke=True))
    assert model.stat().st_mtime_ns == trained
    assert json.loads((run / "result.json").read_text()) == first
    assert third["reuse"]["runs"]["ewsb/seed0"] == {"training": "reused", "results": "new", "result": "new"}


@pytest.fixture
def copied(study, tmp_path):
    """A copy of the finished study to change inputs of; its data stay the original's (same root)."""
    _, out, _ = study
    copy = tmp_path / "out"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("data"))
    return copy, out / "data"


def _changed(blob: dict, changed: dict[str, str]) -> None:
    """Caches in ``changed`` (name -> the field named in their status) were rebuilt; all others reused."""
    for name, status in _statuses(blob).items():
        if name in changed:
            assert status.startswith("rebuilt: ") and changed[name] in status, (name, status)
        else:
            assert status == "reused", (name, status)


def test_a_changed_tracker_setting_retests_without_retraining(copied, tmp_path, capsys):
    out, data = copied
    before = _mtimes(out)
    blob = run_study(_small_plan(tmp_path / "plan", rate=0.25), out, StudySettings(seeds=1, smoke=True, data=data))
    runs = ("baseline/seed0", "baseline/seed1", "ewsb/seed0")
    rate = "config.tracker.size_update_rate"
    _changed(blob, {f"runs/{r}/{step}": rate for r in runs for step in ("results", "result")})
    after = _mtimes(out)
    assert all(after[k] == t for k, t in before.items() if k.endswith("model_final.pt"))
    assert all(after[k] != t for k, t in before.items() if k.endswith("result.json"))
    assert "results: rebuilt: config.tracker.size_update_rate changed" in capsys.readouterr().err


def test_a_changed_gradient_fraction_recalibrates_and_retrains_only_the_scaled_rows(copied, tmp_path, capsys):
    out, data = copied
    blob = run_study(_small_plan(tmp_path / "plan", fraction=0.2), out, StudySettings(seeds=1, smoke=True, data=data))
    weight = "config.loss.ewsb.weight"
    _changed(blob, {"ewsb_lambda": "fraction", "runs/ewsb/seed0/training": weight,
                    "runs/ewsb/seed0/results": weight, "runs/ewsb/seed0/result": weight})
    assert blob["ewsb_lambda"]["fraction"] == 0.2
    assert blob["variants"]["ewsb"]["ewsb_weight"] == pytest.approx(blob["ewsb_lambda"]["lambda_scaled"])
    assert "ewsb lambda: rebuilt: fraction changed" in capsys.readouterr().err


def test_a_changed_recipe_retrains(copied, tmp_path):
    out, data = copied
    recipe = tmp_path / "recipe.yaml"
    text = RECIPE.read_text()
    assert "  lr_head: 2.0e-3\n" in text
    recipe.write_text(text.replace("  lr_head: 2.0e-3\n", "  lr_head: 1.0e-3\n"))
    run = StudySettings(seeds=1, smoke=True, data=data, only=("baseline",))
    blob = run_study(_small_plan(tmp_path / "plan", recipe=recipe), out, run)
    lr = "config.train.lr_head"
    _changed(blob, {f"runs/baseline/seed{k}/{step}": lr for k in (0, 1) for step in ("training", "results", "result")})


def test_study_json_is_strict_json_and_the_sd_is_the_sample_sd(study):
    _, out, blob = study

    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    assert json.loads((out / "study.json").read_text(), parse_constant=refuse)["variants"] == blob["variants"]
    a, b = (r["success_auc"] for r in blob["runs"] if r["variant"] == "baseline")
    assert a != b
    assert blob["variants"]["baseline"]["success_auc"] == pytest.approx([(a + b) / 2, abs(a - b) / math.sqrt(2)])


def test_mean_sd_is_the_sample_sd():
    assert mean_sd([1.0, 2.0, 4.0]) == pytest.approx((7 / 3, math.sqrt(7 / 3)))  # ddof=1: sum of squares / 2
    assert mean_sd([5.0]) == (5.0, 0.0)
    runs = [{"variant": "v", "seed": s, "ewsb_weight": 1.0, "success_auc": x, "precision": 1.0,
             "occlusion_success_auc": None, "avg_sfr": 0.1, "energy_mj": 0.1, "energy_mj_full_model": 1.0,
             "train_last_log": {"r_ew": 0.2}} for s, x in enumerate([1.0, 2.0, 4.0])]
    row = aggregate(runs)["v"]
    assert row["success_auc"] == pytest.approx((7 / 3, math.sqrt(7 / 3))) and row["occlusion_success_auc"] is None
    assert row["precision"] == (1.0, 0.0) and row["seeds"] == [0, 1, 2]


def test_the_published_tables_agree_with_the_published_study_json():
    blob = json.loads((DOCS / "study.json").read_text())
    published = {k: {c: v for c, v in row.items() if c != "ewsb_mode"} for k, row in blob["variants"].items()}
    assert json.loads(json.dumps(aggregate(blob["runs"]))) == published  # each row's mean and s.d. of its runs
    text = format_tables(read_plan(ABLATIONS), blob["variants"], blob["ewsb_lambda"], blob["seeds"])
    assert (DOCS / "tables.md").read_text() == text + "\n"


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


def test_every_plan_key_and_ablation_key_is_checked(tmp_path):
    plan = _small_plan(tmp_path / "plan")
    text = (plan / "study.yaml").read_text()
    (plan / "study.yaml").write_text(text + "seed: 3\n")
    with pytest.raises(StudyError, match=r"study.yaml: unknown key 'seed' \(allowed here: ewsb_grad_fraction, "):
        read_plan(plan)
    for key, value in (("recipe", "missing.yaml"), ("full_model", "missing.yaml")):
        (plan / "study.yaml").write_text(text.replace(f"{key}: ", f"{key}: {value} #"))
        with pytest.raises(StudyError, match=f"study.yaml: {key}: file not found"):
            read_plan(plan)
    (plan / "bad.yaml").write_text("train: {epochs: 0}\n")
    (plan / "study.yaml").write_text(text.replace(f"recipe: {RECIPE}", "recipe: bad.yaml"))
    with pytest.raises(StudyError, match=r"study.yaml: recipe: .*bad.yaml: key 'train.epochs' must be >= 1"):
        read_plan(plan)
    (plan / "study.yaml").write_text(text.replace("rows: [['0.12', ewsb]]}", "rows: [['0.12', ewsb]], note: x}"))
    with pytest.raises(StudyError, match=r"study.yaml: unknown key 'tables\[1\]\.note'"):
        read_plan(plan)
    (plan / "study.yaml").write_text(text)
    ablation = (plan / "baseline.yaml").read_text()
    (plan / "baseline.yaml").write_text(ablation.replace(f"base: {FULL_MODEL}", f"base: {RECIPE}"))
    with pytest.raises(StudyError, match=r"baseline.yaml: key 'base' is .*not the plan's full_model"):
        read_plan(plan)
    (plan / "baseline.yaml").write_text(ablation + "train: {epochs: 2}\n")
    with pytest.raises(StudyError, match=r"baseline.yaml: unknown key 'train' .*the study reads only an ablation"):
        read_plan(plan)
    (plan / "baseline.yaml").write_text(ablation)
    baseline = read_plan(plan).variants["baseline"]
    assert baseline.name == "ablation_baseline" and baseline.loss == {"ewsb": {"mode": "off"}, "mvtm": {"mode": "off"}}
    assert variant_config(read_plan(plan), baseline, tmp_path, seed=0).name == "ablation_baseline-baseline"


@pytest.mark.parametrize("change, message", [
    (("ewsb_grad_fraction: 0.1", "ewsb_grad_fraction: -1"), r"key 'ewsb_grad_fraction' must be > 0, got -1"),
    (("ewsb_grad_fraction: 0.1\n", ""), r"missing key 'ewsb_grad_fraction'"),
    (("ewsb_lambda: scaled", "ewsb_lambda: often"), r"key 'variants.ewsb.ewsb_lambda' must be one of paper, scaled"),
    (("seeds: 2", "seeds: -1"), r"key 'variants.baseline.seeds' must be >= 0, got -1"),
    (("seeds: 2", "seeds: two"), r"key 'variants.baseline.seeds' must be an integer, got 'two'"),
    (("tracker_set: ['", "tracker_set: ['x', '"), r"key 'tracker_set' must hold 'key=value' strings; item 0 is not"),
    (("rows: [['0.12', ewsb]]", "rows: [['0.12']]"), r"key 'tables\[1\].rows' must hold \[label, variant\] pairs"),
])
def test_plan_keys_are_read_by_the_config_loader_and_its_rules(tmp_path, change, message):
    plan = _small_plan(tmp_path / "plan")
    text = (plan / "study.yaml").read_text()
    assert change[0] in text
    (plan / "study.yaml").write_text(text.replace(change[0], change[1]))
    with pytest.raises(StudyError, match=rf"study.yaml: {message}"):
        read_plan(plan)


def test_an_ablation_file_takes_a_bare_off_as_the_choice_off(tmp_path):
    plan = _small_plan(tmp_path / "plan")
    ablation = (plan / "baseline.yaml").read_text()
    assert 'mode: "off"' in ablation
    (plan / "baseline.yaml").write_text(ablation.replace('mode: "off"', "mode: off"))
    read = read_plan(plan)
    cfg = variant_config(read, read.variants["baseline"], tmp_path, seed=0)
    assert (cfg.loss.ewsb.mode, cfg.loss.mvtm.mode) == ("off", "off")
