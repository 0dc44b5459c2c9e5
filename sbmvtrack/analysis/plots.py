"""PNG plots (matplotlib's Agg canvas, no pyplot global state): OPE curves, generic bar / scatter plots
and the energy report's plots built on them.

The OPE plots take already computed curves (see :mod:`sbmvtrack.analysis.metrics`), the energy plots
an analysed run (see :mod:`sbmvtrack.analysis.energy_analysis`); nothing here computes a metric.
Every file is written atomically.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from sbmvtrack.analysis.metrics import (
    IOU_THRESHOLDS,
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS,
)
from sbmvtrack.foundation.fileio import write_bytes_atomic

if TYPE_CHECKING:
    from sbmvtrack.analysis.energy_analysis import RunEnergy


def _new_axes(title: str, xlabel: str, ylabel: str, width: float = 6.0, grid_axis: str = "both",
              title_size: float | None = None) -> tuple[Figure, object]:
    fig = Figure(figsize=(width, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_title(title, fontsize=title_size)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, axis=grid_axis, alpha=0.3)
    return fig, ax


def save_figure(fig: Figure, path: str | os.PathLike) -> None:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    write_bytes_atomic(path, buf.getvalue())


def _curve_plot(
    curves: dict[str, np.ndarray], x: np.ndarray, headline: dict[str, float], path: str | os.PathLike,
    title: str, xlabel: str, ylabel: str,
) -> None:
    fig, ax = _new_axes(title, xlabel, ylabel)
    for name in sorted(curves, key=lambda n: -headline[n]):
        ax.plot(x, 100.0 * np.asarray(curves[name]), label=f"{name} [{headline[name]:.1f}]", linewidth=1.8)
    ax.set_xlim(float(x[0]), float(x[-1]))
    ax.set_ylim(0, 100)
    if curves:
        ax.legend(loc="lower left" if x[-1] <= 1 else "lower right", fontsize=8)
    save_figure(fig, path)


def success_plot(curves: dict[str, np.ndarray], path: str | os.PathLike, title: str = "Success plot") -> None:
    """``curves``: tracker -> success curve over IOU_THRESHOLDS (0..1); legend shows AUC (0-100)."""
    auc = {n: 100.0 * float(np.mean(c)) for n, c in curves.items()}
    _curve_plot(curves, IOU_THRESHOLDS, auc, path, title, "Overlap threshold", "Success rate (%)")


def _percent_at(curves: dict[str, np.ndarray], thresholds: np.ndarray, threshold: float) -> dict[str, float]:
    """Each tracker's curve value at ``threshold`` (one of ``thresholds``), in percent: the legend's figure."""
    at = int(np.flatnonzero(thresholds == threshold)[0])
    return {n: 100.0 * float(c[at]) for n, c in curves.items()}


def precision_plot(
    curves: dict[str, np.ndarray], path: str | os.PathLike, title: str = "Precision plot"
) -> None:
    """``curves``: tracker -> precision curve over PRECISION_THRESHOLDS; legend shows precision at 20 px."""
    head = _percent_at(curves, PRECISION_THRESHOLDS, 20.0)
    _curve_plot(curves, PRECISION_THRESHOLDS, head, path, title, "Location error threshold (px)",
                "Precision (%)")


def norm_precision_plot(
    curves: dict[str, np.ndarray], path: str | os.PathLike, title: str = "Normalized precision plot"
) -> None:
    head = _percent_at(curves, NORM_PRECISION_THRESHOLDS, 0.2)
    _curve_plot(curves, NORM_PRECISION_THRESHOLDS, head, path, title, "Normalized location error threshold",
                "Normalized precision (%)")


def bar_plot(
    labels: Sequence[str], values: Sequence[float], path: str | os.PathLike, title: str = "",
    ylabel: str = "", value_format: str | None = "{:.2f}", *, colors: Sequence[str] | None = None,
    legend: dict[str, str] | None = None, reference: tuple[float, str] | None = None,
) -> None:
    """Generic labelled bar chart (e.g. per-layer firing rates, per-tracker energy).

    ``colors``: one per bar (default all blue), ``legend``: label -> colour entries explaining them,
    ``reference``: (value, label) of a dashed horizontal line; ``value_format`` None: no value labels.
    The figure widens with the number of bars, so that every bar keeps its tick label.
    """
    if len(labels) != len(values):
        raise ValueError(f"bar_plot: {len(labels)} labels for {len(values)} values")
    if colors is not None and len(colors) != len(values):
        raise ValueError(f"bar_plot: {len(colors)} colours for {len(values)} values")
    fig, ax = _new_axes(title, "", ylabel, width=max(6.0, 0.12 * len(labels) + 2.0), grid_axis="y")
    pos = np.arange(len(labels))
    bars = ax.bar(pos, values, color=list(colors) if colors is not None else "tab:blue")
    crowded, many = len(labels) > 20, len(labels) > 6
    ax.set_xticks(pos, list(labels), rotation=90 if crowded else 60 if many else 0,
                  ha="center" if crowded or not many else "right",
                  fontsize=5 if crowded else 7 if len(labels) > 12 else 9)
    if value_format is not None and len(labels) <= 20:
        ax.bar_label(bars, labels=[value_format.format(v) for v in values], fontsize=7)
    handles = []
    if reference is not None:
        handles.append(ax.axhline(reference[0], color="k", linestyle="--", linewidth=1, label=reference[1]))
    handles += [Patch(color=color, label=label) for label, color in (legend or {}).items()]
    if handles:
        ax.legend(handles=handles, fontsize=7, ncol=2)
    save_figure(fig, path)


def scatter_plot(
    points: Sequence[tuple[str, float, float]], path: str | os.PathLike, title: str = "",
    xlabel: str = "", ylabel: str = "", highlight: Sequence[str] = (), *, muted: Sequence[str] = (),
    xlim: tuple[float, float] | None = None, ylim: tuple[float, float] | None = None,
    title_size: float | None = None,
) -> None:
    """Generic labelled scatter (e.g. power vs. accuracy): ``points`` = (label, x, y).

    ``highlight``ed labels are red stars, ``muted`` ones hollow grey (e.g. numbers reported elsewhere,
    not measured here), the rest blue dots.
    """
    fig, ax = _new_axes(title, xlabel, ylabel, title_size=title_size)
    for label, x, y in points:
        if label in muted:
            ax.scatter([x], [y], s=50, facecolors="none", edgecolors="tab:gray", zorder=2)
            ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, -10), fontsize=8, color="tab:gray")
            continue
        star = label in highlight
        ax.scatter([x], [y], s=90 if star else 40, marker="*" if star else "o",
                   color="tab:red" if star else "tab:blue", zorder=3)
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if xlim is not None:
        ax.set_xlim(*xlim)
    if ylim is not None:
        ax.set_ylim(*ylim)
    save_figure(fig, path)


# ----------------------------------------------------------------------------------------------
# Energy report (`sbmvtrack energy --plots`)
# ----------------------------------------------------------------------------------------------


def firing_rate_plot(run: RunEnergy, path: str | os.PathLike) -> None:
    """Bar chart of per-layer (per NI-LIF neuron) rates, coloured by stage, with the Avg SFR line."""
    from sbmvtrack.energy.accounting import stage_of  # imports torch: only for this plot, not for `sbmvtrack eval`

    names = list(run.rates)  # the recorder's order: the order the neurons fire in the forward pass
    stages = [stage_of(n) for n in names]
    palette = {s: f"C{i % 10}" for i, s in enumerate(dict.fromkeys(stages))}
    bar_plot([n.removeprefix("backbone.") for n in names], [run.rates[n] for n in names], path,
             f"Per-layer firing rates: {run.name} on {run.dataset} ({len(run.sequences)} sequences)",
             "firing rate (normalized 0..1)", value_format=None, colors=[palette[s] for s in stages],
             legend=palette, reference=(run.avg_sfr, f"Avg SFR {run.avg_sfr:.3f}"))


def power_accuracy_plot(runs: list[RunEnergy], dataset: str, path: str | os.PathLike,
                        with_paper: bool = False) -> None:
    """Fig. 1 style: success AUC over mJ per frame, measured runs as stars, paper numbers hollow grey."""
    from sbmvtrack.analysis.energy_analysis import paper_points

    measured = [(f"{r.name} ({r.estimate.energy_mj:.2f} mJ, {100.0 * r.success_auc:.1f})", r.estimate.energy_mj,
                 100.0 * r.success_auc) for r in runs]
    paper = paper_points(dataset) if with_paper else []
    xs = [x for _, x, _ in measured + paper]
    ys = [y for _, _, y in measured + paper]
    note = "; hollow grey: paper's reported numbers" if paper else ""
    scatter_plot(measured + paper, path, f"Power-accuracy on {dataset}{note}", "estimated energy per frame (mJ)",
                 "success AUC (%)", highlight=[label for label, _, _ in measured],
                 muted=[label for label, _, _ in paper],
                 xlim=(0.0, 1.3 * max(xs)),  # power starts at zero, as in the paper's Fig. 1
                 ylim=(max(0.0, min(ys) - 10.0), min(100.0, max(ys) + 10.0)), title_size=9)


def _file_safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def write_energy_plots(runs: list[RunEnergy], out_dir: str | os.PathLike, with_paper: bool = False) -> list[Path]:
    """A firing-rate plot per run and a power-accuracy plot per dataset with a scored run."""
    out_dir = Path(out_dir)
    written = []
    for run in runs:
        path = out_dir / f"firing_rates_{_file_safe(run.dataset)}_{_file_safe(run.name)}.png"
        firing_rate_plot(run, path)
        written.append(path)
    for dataset in sorted({r.dataset for r in runs}):
        scored = [r for r in runs if r.dataset == dataset and r.success_auc is not None
                  and math.isfinite(r.success_auc)]
        if scored:
            path = out_dir / f"power_accuracy_{_file_safe(dataset)}.png"
            power_accuracy_plot(scored, dataset, path, with_paper)
            written.append(path)
    return written
