"""The reports of `sbmvtrack eval`: OPE comparison tables, JSON and plots of one or more result folders.

Each RESULTS_DIR holds one ``<seq>.txt`` box file per sequence (ours from ``sbmvtrack test``, or any
other tracker's, comma / tab / space separated); the tracker's name is the folder's name. The
names pytracking and OSTrack write are read too (``uav_<seq>.txt`` on UAV123 and UAV123@10fps, see
:mod:`sbmvtrack.evaluation.results`); a folder holding both names for one sequence is an error.
Output: a comparison table (success AUC, precision @20 px, normalized precision @0.2, all 0-100),
optional per-attribute tables, PNG plots, or with ``--json`` a single JSON object::

    {"dataset": str, "convention": str, "uav_tag": bool, "sequences": int,
     "trackers": {name: {"results_dir": str, "success_auc": float, "precision": float,
                         "norm_precision": float, "scored_sequences": int,
                         "sequences": {seq: {"success_auc", "precision", "norm_precision",
                                             "frames", "counted_frames"}},
                         "attributes": {attr: {"sequences", "success_auc", "precision",
                                               "norm_precision"}}}}}   # attributes: --attributes only

Values are 0-100; a score that is undefined (no counted frame) is ``null``. The invalid-GT
convention (see :mod:`sbmvtrack.analysis.metrics`) is named in every output. Under ``ostrack``
the pytracking ``uav`` tag (invalid GT frames count as precision hits) applies to the UAV123 family
(``uav123``, ``uav123_10fps``), whose annotations mark absent targets with NaN rows; the other
benchmarks count those frames as precision misses, as the OSTrack/AVTrack readers tag them.
"""

from __future__ import annotations

import math
from pathlib import Path

from sbmvtrack.analysis import plots
from sbmvtrack.analysis.metrics import Summary, summarize
from sbmvtrack.analysis.scoring import TrackerEvaluation, convention_label
from sbmvtrack.data.datasets.base import Sequence


def attribute_summaries(ev: TrackerEvaluation, sequences: list[Sequence]) -> dict[str, tuple[int, Summary]]:
    """attribute -> (number of sequences having it, summary over those sequences)."""
    names = sorted({a for s in sequences for a in s.attributes})
    out = {}
    for attr in names:
        members = [ev.sequences[s.name] for s in sequences if s.attributes.get(attr)]
        if members:
            out[attr] = (len(members), summarize(members))
    return out


def _pct(value: float) -> float | None:
    return None if not math.isfinite(value) else round(100.0 * value, 3)


def _fmt(value: float) -> str:
    return "  n/a" if not math.isfinite(value) else f"{100.0 * value:5.1f}"


def format_table(evals: list[TrackerEvaluation], dataset: str, label: str) -> str:
    width = max([7] + [len(e.name) for e in evals])
    n = len(next(iter(evals)).sequences) if evals else 0
    lines = [f"dataset: {dataset}  sequences: {n}  invalid-GT convention: {label}",
             f"{'tracker':<{width}}  Succ.AUC  Prec@20  NormPrec@0.2"]
    def rank(e: TrackerEvaluation) -> float:
        auc = e.summary.success_auc
        return -auc if math.isfinite(auc) else 1.0

    for e in sorted(evals, key=rank):
        s = e.summary
        lines.append(f"{e.name:<{width}}  {_fmt(s.success_auc):>8}  {_fmt(s.precision):>7}  "
                     f"{_fmt(s.norm_precision):>12}")
    return "\n".join(lines)


def format_attribute_tables(evals: list[TrackerEvaluation], sequences: list[Sequence], label: str) -> str:
    per = {e.name: attribute_summaries(e, sequences) for e in evals}
    attrs = sorted({a for table in per.values() for a in table})
    if not attrs:
        return "no sequence attributes in this dataset"
    width = max(len(a) for a in attrs) + 6
    col = max([12] + [len(e.name) for e in evals])
    head = f"{'attribute (seqs)':<{width}}" + "".join(f"  {e.name:>{col}}" for e in evals)
    lines = [f"per-attribute Succ.AUC / Prec@20 (invalid-GT convention: {label})", head]
    for attr in attrs:
        count = next(t[attr][0] for t in per.values() if attr in t)
        row = f"{f'{attr} ({count})':<{width}}"
        for e in evals:
            s = per[e.name][attr][1]
            row += f"  {_fmt(s.success_auc).strip() + ' / ' + _fmt(s.precision).strip():>{col}}"
        lines.append(row)
    return "\n".join(lines)


def _summary_json(s: Summary) -> dict:
    return {"success_auc": _pct(s.success_auc), "precision": _pct(s.precision),
            "norm_precision": _pct(s.norm_precision)}


def to_json(
    evals: list[TrackerEvaluation], sequences: list[Sequence], dataset: str, convention: str, uav_tag: bool,
    attributes: bool,
) -> dict:
    trackers = {}
    for e in evals:
        entry = {"results_dir": str(e.results_dir), **_summary_json(e.summary),
                 "scored_sequences": e.summary.n_scored, "sequences": {}}
        for name, s in e.sequences.items():
            entry["sequences"][name] = {**_summary_json(s), "frames": s.n_frames,
                                        "counted_frames": s.n_counted}
        if attributes:
            entry["attributes"] = {a: {"sequences": n, **_summary_json(s)}
                                   for a, (n, s) in attribute_summaries(e, sequences).items()}
        trackers[e.name] = entry
    return {"dataset": dataset, "convention": convention_label(convention, uav_tag), "uav_tag": uav_tag,
            "sequences": len(sequences), "trackers": trackers}


def write_plots(evals: list[TrackerEvaluation], sequences: list[Sequence], out_dir: str | Path, dataset: str,
                label: str, attributes: bool) -> list[Path]:
    out_dir = Path(out_dir)
    tail = f"{dataset}, {label}"
    written = [out_dir / "success.png", out_dir / "precision.png", out_dir / "norm_precision.png"]
    plots.success_plot({e.name: e.summary.success_curve for e in evals}, written[0], f"Success plot ({tail})")
    plots.precision_plot({e.name: e.summary.precision_curve for e in evals}, written[1],
                         f"Precision plot ({tail})")
    plots.norm_precision_plot({e.name: e.summary.norm_precision_curve for e in evals}, written[2],
                              f"Normalized precision plot ({tail})")
    if attributes:
        per = {e.name: attribute_summaries(e, sequences) for e in evals}
        for attr in sorted({a for t in per.values() for a in t}):
            path = out_dir / f"success_{attr}.png"
            plots.success_plot({n: t[attr][1].success_curve for n, t in per.items() if attr in t}, path,
                               f"Success plot: {attr} ({tail})")
            written.append(path)
    return written
