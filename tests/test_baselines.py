"""OpenCV reference trackers: each (tracker, sequence) in a fresh process, so reruns give the same boxes."""

from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.evaluation.baselines import run_opencv
from sbmvtrack.evaluation.results import read_boxes


def test_mil_reruns_give_identical_boxes(tmp_path):
    generate_synthetic(tmp_path / "data", n_train=0, n_test=2, seed=5, frames=12, workers=1)
    sequences = list(build_dataset("synthetic", tmp_path / "data" / "test"))
    for run in ("a", "b"):
        fps = run_opencv("mil", sequences, tmp_path / run, workers=1)  # in one process these would differ
        assert fps > 0
    for seq in sequences:
        a, b = (read_boxes(tmp_path / run / f"{seq.name}.txt") for run in ("a", "b"))
        assert a.shape == (len(seq), 4) and (a == b).all()
