"""The whole study: its data, the calibration, every (variant, seed) job and the written outputs."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.apps.experiments import FULL, SMOKE, CacheCheck, json_text, synthetic_data
from sbmvtrack.apps.study.calibration import calibrated_lambda
from sbmvtrack.apps.study.jobs import Job, run_job
from sbmvtrack.apps.study.plan import PLAN_FILE, Plan, StudyError, read_plan, variant_config
from sbmvtrack.apps.study.tables import aggregate, format_tables, power_accuracy_plot
from sbmvtrack.energy.accounting import layer_table
from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.fileio import write_text_atomic
from sbmvtrack.models import build_model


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
