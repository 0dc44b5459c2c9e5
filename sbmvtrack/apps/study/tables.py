"""The study's tables: mean and sample s.d. over seeds, one table per paper table, and the power-accuracy
plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sbmvtrack.analysis.plots import scatter_plot
from sbmvtrack.apps.study.plan import Plan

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
