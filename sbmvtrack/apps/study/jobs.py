"""One (variant, seed): trained, tracked on the test split, scored and its energy estimated."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.analysis.energy_analysis import analyze_run
from sbmvtrack.analysis.metrics import summarize
from sbmvtrack.apps.experiments import json_cache, run_split, score, train_model
from sbmvtrack.apps.study.plan import StudyError
from sbmvtrack.energy.accounting import LayerCost
from sbmvtrack.energy.formula import estimate_for_config
from sbmvtrack.foundation.config.loading import config_from_tree
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.identity import json_sha256
from sbmvtrack.training.logger import LOG_NAME, read_log

RESULT = "result.json"
OCCLUSION = ("POC", "FOC")  # UAV123 partial / full occlusion attributes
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
