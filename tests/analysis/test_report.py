"""The comparison report: several result folders, per-sequence / per-attribute values, JSON, plots, errors."""

import json

import numpy as np
import pytest

from sbmvtrack.analysis import plots
from sbmvtrack.analysis.report import format_attribute_tables, format_table, to_json, write_plots
from sbmvtrack.analysis.scoring import evaluate_results_dir
from sbmvtrack.data.datasets.base import Sequence
from sbmvtrack.evaluation.results import ResultFileError, write_boxes


def _sequences():
    gt_a = np.array([[10, 10, 20, 20]] * 4, float)
    gt_b = np.array([[50, 50, 10, 10], [52, 50, 10, 10], [np.nan] * 4], float)
    return [
        Sequence("a", [f"a/{i}.jpg" for i in range(4)], gt_a, np.ones(4, bool), "toy", {"small": False}),
        Sequence("b", [f"b/{i}.jpg" for i in range(3)], gt_b, [True, True, False], "toy", {"small": True}),
    ]


def _results(tmp_path):
    seqs = _sequences()
    perfect, poor = tmp_path / "perfect", tmp_path / "poor"
    for seq in seqs:
        write_boxes(perfect / f"{seq.name}.txt", np.nan_to_num(seq.boxes, nan=5.0))
        shifted = np.nan_to_num(seq.boxes, nan=5.0) + [5, 0, 0, 0]
        (poor / f"{seq.name}.txt").parent.mkdir(exist_ok=True)
        # a foreign tracker writing tab-separated ints
        (poor / f"{seq.name}.txt").write_text("".join("\t".join(str(int(v)) for v in r) + "\n" for r in shifted))
    return seqs, perfect, poor


def test_report_values_table_and_json(tmp_path):
    seqs, perfect, poor = _results(tmp_path)
    evals = [evaluate_results_dir(d, seqs, "exclude-invalid") for d in (perfect, poor)]
    assert [e.name for e in evals] == ["perfect", "poor"]
    # perfect: every valid frame is exact -> AUC 20/21 (theta = 1 is never exceeded)
    assert evals[0].summary.success_auc == pytest.approx(20 / 21)
    # poor, sequence a: frames 1-3 shifted by 5 px on a 20 px box -> IoU 15*20 / (2*400 - 300) = 0.6
    a = evals[1].sequences["a"]
    assert a.success_curve[11] == pytest.approx(1.0)  # theta 0.55
    assert a.success_curve[12] == pytest.approx(1 / 4)  # theta 0.6: IoU 0.6 is not > 0.6
    doc = to_json(evals, seqs, "toy", "exclude-invalid", False, attributes=True)
    json.dumps(doc, allow_nan=False)  # strict JSON
    assert doc["convention"] == "exclude-invalid" and doc["sequences"] == 2
    entry = doc["trackers"]["poor"]
    assert set(entry) >= {"success_auc", "precision", "norm_precision", "sequences", "attributes"}
    assert entry["sequences"]["b"]["counted_frames"] == 2 and entry["sequences"]["b"]["frames"] == 3
    assert entry["success_auc"] == pytest.approx(100 * evals[1].summary.success_auc, abs=1e-3)
    assert entry["attributes"]["small"]["sequences"] == 1
    assert entry["attributes"]["small"]["success_auc"] == entry["sequences"]["b"]["success_auc"]
    table = format_table(evals, "toy", "exclude-invalid")
    assert "invalid-GT convention: exclude-invalid" in table
    assert table.index("perfect") < table.index("poor")  # sorted by AUC
    attrs = format_attribute_tables(evals, seqs, "exclude-invalid")
    assert "small (1)" in attrs and "exclude-invalid" in attrs


def test_convention_changes_the_score_of_invalid_frames(tmp_path):
    seqs, perfect, _ = _results(tmp_path)
    excl = evaluate_results_dir(perfect, seqs, "exclude-invalid").sequences["b"]
    ost = evaluate_results_dir(perfect, seqs, "ostrack").sequences["b"]
    assert excl.success_curve[0] == pytest.approx(1.0)
    assert ost.success_curve[0] == pytest.approx(2 / 3)  # the NaN frame is a miss, still counted


def test_missing_and_short_result_files_are_clear_errors(tmp_path):
    seqs, perfect, _ = _results(tmp_path)
    (perfect / "b.txt").unlink()
    with pytest.raises(ResultFileError, match="missing result file b.txt for sequence 'b'"):
        evaluate_results_dir(perfect, seqs, "ostrack")
    (perfect / "b.txt").write_text("1,2,3,4\n")
    with pytest.raises(ResultFileError, match=r"b\.txt: 1 boxes, but the sequence has 3 frames"):
        evaluate_results_dir(perfect, seqs, "ostrack")
    with pytest.raises(ResultFileError, match="results folder not found"):
        evaluate_results_dir(tmp_path / "nope", seqs, "ostrack")


def test_plots_are_png_files(tmp_path):
    seqs, perfect, poor = _results(tmp_path)
    evals = [evaluate_results_dir(d, seqs, "ostrack") for d in (perfect, poor)]
    written = write_plots(evals, seqs, tmp_path / "plots", "toy", "ostrack", attributes=True)
    names = sorted(p.name for p in written)
    assert names == sorted(["success.png", "precision.png", "norm_precision.png", "success_small.png"])
    plots.bar_plot(["stem", "stage1"], [0.2, 0.1], tmp_path / "plots" / "bar.png", "rates", "SFR")
    plots.scatter_plot([("ours", 4.4, 70.0), ("other", 8.1, 60.3)], tmp_path / "plots" / "scatter.png",
                       highlight=["ours"])
    for p in list(written) + [tmp_path / "plots" / "bar.png", tmp_path / "plots" / "scatter.png"]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="2 labels for 1 values"):
        plots.bar_plot(["a", "b"], [1.0], tmp_path / "x.png")
