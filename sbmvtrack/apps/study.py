"""`sbmvtrack study`: the paper's ablations (Tables 2-6) at CPU scale, on the synthetic UAV benchmark.

A study is described by ``study.yaml`` in the ablation folder (configs/ablations/study.yaml): a recipe
(the demo's fixed-step tiny config), the variants (each = one ablation config's ``loss`` section merged on
the recipe, plus overrides) and the tables that list them. For every variant and seed it

1. trains the recipe for its fixed number of optimizer steps (1 torch thread, so the weights depend on the
   seed only, never on the machine's load), into ``OUTPUT/runs/<variant>/seed<k>/train``;
2. tracks the held-out **test** split of the synthetic benchmark (nothing in the study is chosen on it:
   the tracker setting is the demo's validation choice, the scaled lambda is a fixed gradient fraction);
3. scores it (success AUC, precision, success on the POC / FOC occlusion sequences) and estimates its
   energy from the measured firing rates, for the tiny model and for the full model at those rates;

and writes ``tables.md`` (one table per paper table, mean +- sample s.d. over seeds), ``study.json`` (strict
JSON: an undefined number is null) and ``power_accuracy.png``.

Every output is cached under its identity (sbmvtrack/apps/experiments.py): the data, the lambda calibration
(``ewsb_lambda.json``), and per (variant, seed) the training run, the test results and ``result.json``.
Each is reused only when the config (seeds included), the data manifest, the package version and, for
results, the checkpoint's hash are unchanged; otherwise it is rebuilt, with one line naming what changed
(``study.json`` records 'reused' or why under ``reuse``). An interrupted training resumes from its newest
checkpoint. A change of the tracker settings alone re-tests without retraining.

An ablation file contributes its ``loss`` section and its ``name``; its ``base`` must be the plan's
``full_model`` (the file is a loss change of that model), and any other key is refused naming the file.

Scaled lambda_EWSB: a few hundred CPU steps are too few for the paper's lambda_EWSB = 1 to move the rates
(its gradient is ~1e-4 of the tracking loss's), so the study also runs EWSB with lambda chosen such that,
at step 0 of one calibration run, ||grad(lambda L_EWSB)|| = ``ewsb_grad_fraction`` x ||grad(L_track)||
(gradients over the network's parameters, first training batch). Rows say which lambda they use.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sbmvtrack.analysis.energy_analysis import analyze_run
from sbmvtrack.analysis.metrics import summarize
from sbmvtrack.analysis.plots import scatter_plot
from sbmvtrack.apps.demo import FULL, SMOKE
from sbmvtrack.apps.experiments import (
    TRAIN_THREADS,
    CacheCheck,
    json_cache,
    json_text,
    run_split,
    score,
    synthetic_data,
    train_model,
    training_identity,
)
from sbmvtrack.energy.accounting import LayerCost, layer_table
from sbmvtrack.energy.formula import estimate_for_config
from sbmvtrack.foundation.config.coerce import from_dict, to_dict
from sbmvtrack.foundation.config.loading import (
    apply_overrides,
    config_from_tree,
    derive,
    load_config,
    merge_tree,
    read_yaml,
)
from sbmvtrack.foundation.config.rules import above, at_least, checked, list_of, one_of
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.errors import ConfigError, SbmvtrackError
from sbmvtrack.foundation.fileio import write_text_atomic
from sbmvtrack.foundation.identity import json_sha256
from sbmvtrack.foundation.runtime import threads_for
from sbmvtrack.models import build_model
from sbmvtrack.training.batches import epoch_batches
from sbmvtrack.training.components import build_components
from sbmvtrack.training.distributed import DistInfo
from sbmvtrack.training.logger import LOG_NAME, read_log
from sbmvtrack.training.seeding import rank_seed, seed_everything

PLAN_FILE = "study.yaml"
RESULT = "result.json"
LAMBDA_FILE = "ewsb_lambda.json"
OCCLUSION = ("POC", "FOC")  # UAV123 partial / full occlusion attributes
CALIBRATION_VARIANT = "ewsb"


@dataclass(frozen=True)
class Variant:
    key: str
    config: Path
    ewsb_lambda: str  # 'paper' | 'scaled'
    overrides: tuple[str, ...]
    min_seeds: int = 0  # this variant runs max(--seeds, min_seeds) seeds
    loss: dict = dataclasses.field(default_factory=dict)  # the ablation file's own loss keys
    name: str | None = None  # the ablation file's run name


@dataclass(frozen=True)
class Table:
    name: str
    title: str
    rows: tuple[tuple[str, str], ...]  # (label, variant key)


@dataclass(frozen=True)
class Plan:
    folder: Path
    recipe: Path
    full_model: Path
    overrides: tuple[str, ...]
    tracker_overrides: tuple[str, ...]
    ewsb_grad_fraction: float
    variants: dict[str, Variant]
    tables: tuple[Table, ...]


class StudyError(SbmvtrackError, ValueError):
    """A study plan that cannot be run; the message names the file and key."""


# ----------------------------------------------------------------------------------------------
# The plan file and the ablation files it names, as the config loader reads them: the same builder
# and rules as a config, so an unknown, missing or ill-typed key fails naming the file and the key.
# ----------------------------------------------------------------------------------------------

_OVERRIDES = list_of(None, lambda text, _s: None if "=" in text else "no '='", "'key=value' strings")
_ROWS = list_of(None, lambda row, _s: None if len(row) == 2 else "not a pair", "[label, variant] pairs")


@dataclass
class VariantEntry:
    """A variant of the plan: its ablation file (relative to the plan's folder) and how it trains."""

    config: str
    ewsb_lambda: str = checked("paper", one_of("paper", "scaled"))
    set: list[str] = checked(factory=list, rule=_OVERRIDES)
    seeds: int = checked(0, at_least(0))  # this variant runs max(--seeds, seeds) seeds


@dataclass
class TableEntry:
    name: str
    title: str
    rows: list[list[str]] = checked(rule=_ROWS)  # [label, variant key]


@dataclass
class PlanFile:
    """``study.yaml``; file names are relative to its folder."""

    recipe: str  # the config every variant trains
    full_model: str  # the config each ablation file is a loss change of (its `base`)
    ewsb_grad_fraction: float = checked(rule=above(0))
    variants: dict[str, VariantEntry]
    tables: list[TableEntry]
    set: list[str] = checked(factory=list, rule=_OVERRIDES)
    tracker_set: list[str] = checked(factory=list, rule=_OVERRIDES)


@dataclass
class AblationFile:
    """The keys of an ablation file the study reads: ``loss`` is merged on the recipe; ``base`` must be
    the plan's full_model (the file is a loss change of that model, which the study moves onto the
    recipe); ``name`` names the variant's runs. Any other key would change what the file trains alone
    but not in the study, so it is refused."""

    loss: dict[str, Any] | None = None
    base: str | None = None
    name: str | None = None


def _read(cls: type, path: Path, missing: str | None = None, hint: str = "") -> Any:
    """Section ``cls`` read from YAML file ``path``; ``hint`` follows the message of an unknown key."""
    tree = read_yaml(path, StudyError, missing)
    try:
        return from_dict(cls, tree, str(path))
    except ConfigError as err:
        unknown = hint and (err.body or "").startswith("unknown key")
        raise StudyError(f"{err}; {hint}" if unknown else str(err)) from err


def _variant(folder: Path, path: Path, key: str, entry: VariantEntry) -> Variant:
    config = folder / entry.config
    if not config.is_file():
        raise StudyError(f"{path}: variants.{key}.config: file not found: {config}")
    return Variant(key, config, entry.ewsb_lambda, tuple(entry.set), entry.seeds)


def _table(path: Path, i: int, entry: TableEntry, variants: dict[str, Variant]) -> Table:
    for j, (_, key) in enumerate(entry.rows):
        if key not in variants:
            raise StudyError(f"{path}: tables.{i}.rows.{j}: unknown variant '{key}' (have: {', '.join(variants)})")
    return Table(entry.name, entry.title, tuple((label, key) for label, key in entry.rows))


def _config_file(folder: Path, path: Path, key: str, name: str) -> Path:
    """The config file the plan names under ``key``: it exists and loads."""
    config = folder / name
    if not config.is_file():
        raise StudyError(f"{path}: {key}: file not found: {config}")
    try:
        load_config(config)
    except ConfigError as err:
        raise StudyError(f"{path}: {key}: {err}") from err
    return config


def read_ablation(variant: Variant, full_model: Path) -> Variant:
    """``variant`` with its ablation file's ``loss`` and ``name``; any other key, or a ``base`` other than
    the plan's full model, is refused naming the file and the key."""
    own = _read(AblationFile, variant.config, hint="the study reads only an ablation file's loss, base and "
                                                    "name: put other changes in the variant's `set`")
    same_model = own.base is not None and (variant.config.parent / own.base).resolve() == full_model.resolve()
    if own.base is not None and not same_model:
        raise StudyError(f"{variant.config}: key 'base' is {own.base!r}, not the plan's full_model {full_model}: "
                         "the study moves the file's loss section onto the recipe, which holds only for a loss change "
                         "of it")
    return dataclasses.replace(variant, loss=own.loss or {}, name=own.name)


def read_plan(folder: str | Path) -> Plan:
    """The study plan ``folder/study.yaml``: every key checked, every file it names checked to exist (and
    the configs to load)."""
    folder = Path(folder)
    path = folder / PLAN_FILE
    spec = _read(PlanFile, path, f"{path}: no study plan (see configs/ablations/{PLAN_FILE})")
    variants = {key: _variant(folder, path, key, entry) for key, entry in spec.variants.items()}
    tables = tuple(_table(path, i, entry, variants) for i, entry in enumerate(spec.tables))
    if CALIBRATION_VARIANT not in variants and any(v.ewsb_lambda == "scaled" for v in variants.values()):
        raise StudyError(f"{path}: scaled lambda needs the calibration variant '{CALIBRATION_VARIANT}'")
    recipe, full = (_config_file(folder, path, key, getattr(spec, key)) for key in ("recipe", "full_model"))
    variants = {key: read_ablation(v, full) for key, v in variants.items()}
    return Plan(folder, recipe, full, tuple(spec.set), tuple(spec.tracker_set), spec.ewsb_grad_fraction, variants,
                tables)


# ----------------------------------------------------------------------------------------------
# Configs
# ----------------------------------------------------------------------------------------------


def variant_config(plan: Plan, variant: Variant, data_root: Path, seed: int, extra: tuple[str, ...] = (),
                   ewsb_weight: float | None = None) -> Config:
    """The recipe with the variant's own ``loss`` keys merged on top, then the plan's and the variant's
    overrides; named after the ablation file's ``name`` and the variant."""
    overrides = [f"data.datasets.0.root={data_root}", "train.max_minutes=null", f"train.seed={seed}",
                 *plan.overrides, *plan.tracker_overrides, *variant.overrides, *extra]
    name = f"{variant.name}-{variant.key}" if variant.name else f"study_{variant.key}"
    tree = merge_tree(to_dict(load_config(plan.recipe)), {"loss": variant.loss, "name": name})
    try:
        apply_overrides(tree, overrides)  # after the ablation's loss keys: a row's `set` wins over its file
        cfg = config_from_tree(tree, f"{plan.recipe} + loss of {variant.config} + overrides")
    except ConfigError as err:
        raise StudyError(str(err)) from err
    if variant.ewsb_lambda == "scaled" and cfg.loss.ewsb.mode != "off":
        if ewsb_weight is None:
            raise StudyError(f"variant '{variant.key}' needs the calibrated lambda_EWSB")
        cfg = derive(cfg, {"loss.ewsb.weight": ewsb_weight}, source=f"study variant '{variant.key}'")
    return cfg


# ----------------------------------------------------------------------------------------------
# Scaled lambda_EWSB
# ----------------------------------------------------------------------------------------------


def gradient_norms(cfg: Config) -> dict[str, float]:
    """||grad L_track|| and ||grad L_EWSB|| (lambda 1) over the network's parameters at step 0.

    The network, its firing-band init and the first training batch are exactly those of a training run
    of ``cfg`` (same seeds); nothing is trained.
    """

    seed_everything(cfg.train.seed)
    info = DistInfo(rank=0, world_size=1, local_rank=0, device=torch.device(cfg.train.device))
    comps = build_components(cfg, None, info, cfg.train.batch_size)
    seed_everything(rank_seed(cfg.train.seed, 0))
    comps.objective.set_seed(rank_seed(cfg.train.seed, 0))
    batch = next(iter(epoch_batches(comps.loader, comps.dataset, 0, 0)))
    track, ewsb, _ = comps.objective.loss_terms(comps.model, batch)
    params = [p for p in comps.model.parameters() if p.requires_grad]

    def norm(loss: torch.Tensor) -> float:
        grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        return float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads if g is not None)))

    return {"track": norm(track.total), "ewsb": norm(ewsb.total)}


def calibrated_lambda(plan: Plan, data_root: Path, out: Path, extra: tuple[str, ...] = ()) -> tuple[dict, CacheCheck]:
    """The scaled lambda_EWSB, cached in ``out/ewsb_lambda.json`` under the calibration run's identity;
    ``extra``: the runs' extra overrides."""
    cfg = variant_config(plan, plan.variants[CALIBRATION_VARIANT], data_root, 0, extra, ewsb_weight=1.0)
    lambda_paper = load_config(plan.recipe).loss.ewsb.weight
    identity = {**training_identity(cfg), "fraction": plan.ewsb_grad_fraction, "lambda_paper": lambda_paper}

    def calibrate() -> dict:
        with threads_for(TRAIN_THREADS):
            norms = gradient_norms(cfg)
        if not norms["ewsb"] > 0:
            raise StudyError("EWSB has no gradient at step 0 (every rate at its target?): cannot scale lambda")
        return {"fraction": plan.ewsb_grad_fraction, "grad_norm_track": norms["track"],
                "grad_norm_ewsb": norms["ewsb"],
                "lambda_scaled": plan.ewsb_grad_fraction * norms["track"] / norms["ewsb"],
                "lambda_paper": lambda_paper,
                "calibrated_on": f"variant '{CALIBRATION_VARIANT}', seed 0, first training batch, step 0"}

    return json_cache(out / LAMBDA_FILE, identity, "ewsb lambda", calibrate)


# ----------------------------------------------------------------------------------------------
# One (variant, seed)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    variant: str
    seed: int
    config: dict  # to_dict(Config), picklable
    run_dir: str
    data_root: str
    full_table: list  # the full model's layer table rows (accounting.LayerCost as dicts)


def full_model_energy(full_table: list, tiny_rates: dict[str, float], cfg: Config) -> float:
    """mJ / frame of the full model with every neuron at the tiny model's rate for the same position.

    Names match position by position, except transformer blocks, which the full model has more of: a
    block neuron takes the mean rate of that neuron over the tiny model's blocks of the same stage.
    """

    def role(name: str) -> str:
        parts = name.split(".")
        if len(parts) > 2 and parts[1].startswith("block") and parts[2].isdigit():
            return ".".join(parts[:2] + parts[3:])
        return name

    by_role: dict[str, list[float]] = {}
    for name, r in tiny_rates.items():
        by_role.setdefault(role(name), []).append(r)
    table = [LayerCost(**row) for row in full_table]
    rates = {}
    for row in table:
        if row.fed_by is not None:
            found = by_role.get(role(row.fed_by))
            if not found:
                raise StudyError(f"no tiny-model rate for the full model's neuron '{row.fed_by}'")
            rates[row.fed_by] = sum(found) / len(found)
    est = estimate_for_config(table, rates, cfg)
    return est.energy_mj


def _last_logged(run_dir: Path) -> dict:
    records = [r for r in read_log(run_dir / LOG_NAME) if "r_ew" in r]
    last = records[-1] if records else {}
    return {k: last.get(k) for k in ("step", "r_ew", "saturation", "mvtm_spread", "loss_mvtm", "loss_track")}


def run_job(job: Job) -> dict:
    """Train, test and score one (variant, seed): each step reused when its identity is unchanged, an
    interrupted one resumed. Returns {'result': result.json's content, 'reuse': step -> status}."""
    run_dir = Path(job.run_dir)
    cfg = config_from_tree(job.config, f"study variant {job.variant}")
    trained = train_model(cfg, run_dir / "train")
    test_root = Path(job.data_root) / "test"
    tested = run_split(cfg, trained.checkpoint, test_root, run_dir / "results", workers=1)
    identity = {"results": tested.identity, "full_model": json_sha256(job.full_table), "occlusion": list(OCCLUSION)}
    result, check = json_cache(run_dir / RESULT, identity, "result",
                               lambda: _score_run(job, cfg, run_dir, test_root))
    return {"result": result, "reuse": {"training": trained.check.status, "results": tested.check.status,
                                        "result": check.status}}


def _score_run(job: Job, cfg: Config, run_dir: Path, test_root: Path) -> dict:
    results = run_dir / "results"
    (ev,), sequences = score({job.variant: results}, test_root)
    occluded = [ev.sequences[s.name] for s in sequences if any(s.attributes.get(a) for a in OCCLUSION)]
    run = analyze_run(results, job.variant)
    return {
        "variant": job.variant, "seed": job.seed,
        "success_auc": 100 * ev.summary.success_auc, "precision": 100 * ev.summary.precision,
        "occlusion_success_auc": 100 * summarize(occluded).success_auc if occluded else None,
        "occlusion_sequences": len(occluded),
        "avg_sfr": run.avg_sfr, "energy_mj": run.estimate.energy_mj,
        "energy_mj_full_model": full_model_energy(job.full_table, run.rates, cfg),
        "ewsb_weight": cfg.loss.ewsb.weight, "train_last_log": _last_logged(run_dir / "train"),
    }


# ----------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------

COLUMNS = (("success_auc", "success AUC", 1), ("precision", "P@20", 1), ("occlusion_success_auc", "AUC POC/FOC", 1),
           ("avg_sfr", "Avg SFR", 3), ("energy_mj", "mJ tiny", 4), ("energy_mj_full_model", "mJ full", 2))


def mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value)."""
    arr = np.asarray(values, dtype=float)
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else 0.0


def aggregate(results: list[dict]) -> dict[str, dict]:
    """variant -> {column: (mean, sd), 'seeds': n, ...} over its seeds."""
    by_variant: dict[str, list[dict]] = {}
    for r in results:
        by_variant.setdefault(r["variant"], []).append(r)
    out = {}
    for key, rs in by_variant.items():
        row = {"seeds": sorted(r["seed"] for r in rs), "ewsb_weight": rs[0]["ewsb_weight"]}
        for col, _, _ in COLUMNS:
            vals = [r[col] for r in rs if r[col] is not None]
            row[col] = mean_sd(vals) if vals else None
        logged = [r["train_last_log"].get("r_ew") for r in rs if r["train_last_log"].get("r_ew") is not None]
        row["train_r_ew"] = mean_sd(logged) if logged else None
        out[key] = row
    return out


def _cell(value: tuple[float, float] | None, digits: int) -> str:
    return "-" if value is None else f"{value[0]:.{digits}f} ± {value[1]:.{digits}f}"


def format_tables(plan: Plan, agg: dict[str, dict], lam: dict | None, seeds: int) -> str:
    head = "| row | lambda_EWSB | seeds | " + " | ".join(c[1] for c in COLUMNS) + " | train r_ew (last log) |"
    lines = [f"Mean ± sample s.d. over the seeds of each row ({seeds} unless the row says otherwise); held-out "
             "synthetic **test** split; energy per frame (tiny: the trained model; full: the paper's 10M "
             "configuration at the tiny model's measured rates)."]
    if lam:
        lines.append(f"Scaled lambda_EWSB = {lam['lambda_scaled']:.4g}: at step 0 its gradient norm is "
                     f"{lam['fraction']:g} x the tracking loss's ({lam['grad_norm_ewsb']:.4g} vs "
                     f"{lam['grad_norm_track']:.4g} at lambda 1; {lam['calibrated_on']}); paper lambda_EWSB = "
                     f"{lam['lambda_paper']:g}.")
    for table in plan.tables:
        lines += ["", f"### {table.title}", "", head, "|" + "---|" * (len(COLUMNS) + 4)]
        for label, key in table.rows:
            row = agg.get(key)
            if row is None:
                lines.append(f"| {label} | (not run) |" + " |" * (len(COLUMNS) + 2))
                continue
            variant = plan.variants[key]
            weight = row["ewsb_weight"]
            lam_text = "off" if row["ewsb_mode"] == "off" else f"{weight:.4g} ({variant.ewsb_lambda})"
            cells = " | ".join(_cell(row[c], d) for c, _, d in COLUMNS)
            lines.append(f"| {label} | {lam_text} | {len(row['seeds'])} | {cells} | {_cell(row['train_r_ew'], 3)} |")
    return "\n".join(lines)


def power_accuracy_plot(plan: Plan, agg: dict[str, dict], path: Path) -> None:
    points = [(key, row["energy_mj"][0], row["success_auc"][0]) for key, row in agg.items()]
    scatter_plot(points, path, "Study: accuracy vs. estimated energy (tiny model, test split)",
                 "energy per frame (mJ)", "success AUC (%)", highlight=("baseline",))


# ----------------------------------------------------------------------------------------------
# The whole study
# ----------------------------------------------------------------------------------------------


def full_layer_table(plan: Plan) -> list[dict]:
    model = build_model(load_config(plan.full_model).model).eval()
    return [dataclasses.asdict(row) for row in layer_table(model)]


def study_data(output: Path, settings) -> tuple[Path, CacheCheck]:
    """The synthetic benchmark of the demo's ``settings`` under ``output/data``."""
    return synthetic_data(output / "data", settings.synthetic)


@dataclass(frozen=True)
class StudySettings:
    """How much of a study plan runs, and how."""

    seeds: int = 2  # training seeds per variant (0 .. N-1; a variant may ask for more)
    jobs: int = 1  # (variant, seed) runs in parallel, 1 thread each
    only: tuple[str, ...] | None = None  # these variant keys (default: all)
    data: Path | None = None  # an existing synthetic benchmark folder (default: generate one)
    smoke: bool = False  # a seconds-long run at a tiny setting (tests)


def run_study(folder: Path, output: Path, run: StudySettings) -> dict:
    """The plan in ``folder`` trained, tested and tabulated into ``output``; every finished output of an
    unchanged identity is reused."""
    seeds, jobs, only, data, smoke = run.seeds, run.jobs, run.only, run.data, run.smoke
    plan = read_plan(folder)
    keys = list(plan.variants) if not only else only
    unknown = [k for k in keys if k not in plan.variants]
    if unknown:
        raise StudyError(f"--only: unknown variant(s) {', '.join(unknown)} (have: {', '.join(plan.variants)})")
    settings = SMOKE if smoke else FULL
    extra = settings.overrides
    output.mkdir(parents=True, exist_ok=True)
    reuse: dict = {}
    if data is None:
        data, check = study_data(output, settings)
        reuse["data"] = check.status
    needs_scale = any(plan.variants[k].ewsb_lambda == "scaled" for k in keys)
    lam = None
    if needs_scale:
        lam, check = calibrated_lambda(plan, data, output, extra)
        reuse["ewsb_lambda"] = check.status
    full_table = full_layer_table(plan)
    todo = []
    modes = {}
    for key in keys:
        for seed in range(max(seeds, plan.variants[key].min_seeds)):
            cfg = variant_config(plan, plan.variants[key], data, seed, extra,
                                 lam["lambda_scaled"] if lam else None)
            modes[key] = cfg.loss.ewsb.mode
            todo.append(Job(key, seed, to_dict(cfg), str(output / "runs" / key / f"seed{seed}"), str(data),
                            full_table))
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            done = list(pool.map(run_job, todo))
    else:
        done = [run_job(job) for job in todo]
    results = [d["result"] for d in done]
    reuse["runs"] = {f"{job.variant}/seed{job.seed}": d["reuse"] for job, d in zip(todo, done, strict=True)}
    agg = aggregate(results)
    for key, row in agg.items():
        row["ewsb_mode"] = modes[key]
    text = format_tables(plan, agg, lam, seeds)
    blob = {"plan": str(folder / PLAN_FILE), "seeds": seeds, "smoke": smoke, "ewsb_lambda": lam,
            "variants": agg, "runs": results, "reuse": reuse}
    write_text_atomic(output / "study.json", json_text(blob))
    write_text_atomic(output / "tables.md", text + "\n")
    power_accuracy_plot(plan, agg, output / "power_accuracy.png")
    print(text)
    return json.loads(json_text(blob))
