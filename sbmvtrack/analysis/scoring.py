"""Scoring one results folder against a benchmark's ground truth (OPE): the part of ``sbmvtrack eval``
that the energy report and the experiment pipelines share, kept apart from the report's plots and
tables so that those can import the energy analysis without a cycle."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.analysis.metrics import SequenceScores, Summary, evaluate_sequence, summarize
from sbmvtrack.data.datasets.base import Sequence
from sbmvtrack.evaluation.results import ResultFileError, find_box_file, read_boxes

UAV_TAG_DATASETS = frozenset({"uav123", "uav123_10fps"})


@dataclass
class TrackerEvaluation:
    name: str
    results_dir: Path
    sequences: dict[str, SequenceScores]
    summary: Summary


def convention_label(convention: str, uav_tag: bool) -> str:
    return f"{convention} (uav tag)" if convention == "ostrack" and uav_tag else convention


def evaluate_results_dir(
    results_dir: str | Path, sequences: list[Sequence], convention: str, uav_tag: bool = False,
    name: str | None = None,
) -> TrackerEvaluation:
    """Score every sequence's box file in ``results_dir``; a missing, doubled or short file is an error."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise ResultFileError(f"results folder not found: {results_dir}")
    scores = {}
    for seq in sequences:
        path = find_box_file(results_dir, seq.dataset, seq.name)
        pred = read_boxes(path, expected_len=len(seq))
        scores[seq.name] = evaluate_sequence(pred, seq.boxes, convention, uav_tag, name=seq.name)
    return TrackerEvaluation(name or results_dir.name, results_dir, scores, summarize(list(scores.values())))
