"""The shared experiment pipeline's caches (sbmvtrack/apps/experiments.py): reuse under an equal identity,
rebuild naming what changed, and the thread count restored after training."""

import json

import pytest
import torch

from sbmvtrack.apps.experiments import (
    IDENTITY,
    SyntheticData,
    folder_cache,
    identity_path_of,
    json_cache,
    json_text,
    results_identity,
    synthetic_data,
    training_identity,
)
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.identity import identity_changes
from sbmvtrack.foundation.runtime import threads_for


def test_identity_changes_name_the_leaf_keys():
    old = {"version": "1", "config": {"train": {"seed": 1, "lr": 2}}, "gone": 1}
    new = {"version": "1", "config": {"train": {"seed": 2, "lr": 2}}, "added": 0}
    assert identity_changes(old, new) == ["config.train.seed", "added", "gone"]
    assert identity_changes(old, new, keys=["version"]) == []


def test_a_json_cache_is_reused_under_its_identity_and_rebuilt_naming_the_change(tmp_path, capsys):
    path = tmp_path / "lambda.json"
    calls = []

    def build():
        calls.append(1)
        return {"value": len(calls), "undefined": float("nan")}

    value, check = json_cache(path, {"seed": 0, "fraction": 0.1}, "lambda", build)
    assert check.status == "new" and value == {"value": 1, "undefined": None}
    value, check = json_cache(path, {"seed": 0, "fraction": 0.1}, "lambda", build)
    assert check.reused and value["value"] == 1 and len(calls) == 1
    value, check = json_cache(path, {"seed": 0, "fraction": 0.2}, "lambda", build)
    assert check.status == "rebuilt: fraction changed" and value["value"] == 2
    assert "[cache] lambda: rebuilt: fraction changed" in capsys.readouterr().err
    identity_path_of(path).unlink()  # a file without its identity (a build cut short) is never reused
    assert json_cache(path, {"seed": 0, "fraction": 0.2}, "lambda", build)[1].status == "rebuilt: no stored identity"


def test_a_folder_cache_resumes_an_unfinished_build_and_empties_a_changed_one(tmp_path):
    folder = tmp_path / "train"
    done = lambda d: (d / "final").is_file()  # noqa: E731
    assert folder_cache(folder, {"seed": 0}, "training", done).status == "new"
    (folder / "ckpt").write_text("step 10")
    assert folder_cache(folder, {"seed": 0}, "training", done).status == "resumed"
    assert (folder / "ckpt").is_file()
    (folder / "final").write_text("weights")
    assert folder_cache(folder, {"seed": 0}, "training", done).reused
    check = folder_cache(folder, {"seed": 1}, "training", done)
    assert check.status == "rebuilt: seed changed"
    assert sorted(p.name for p in folder.iterdir()) == [IDENTITY]


def test_json_text_is_strict_json():
    text = json_text({"a": float("inf"), "b": [1.0, float("nan")], "c": (1, 2)})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {"a": None, "b": [1.0, None], "c": [1, 2]}


def test_the_training_identity_has_seeds_and_data_but_not_the_tracker(tmp_path):
    cfg = load_config("configs/sbmvtrack_tiny.yaml", [f"data.datasets.0.root={tmp_path}"])
    other_rate = load_config("configs/sbmvtrack_tiny.yaml", [f"data.datasets.0.root={tmp_path}",
                                                             "tracker.size_update_rate=0.5"])
    other_seed = load_config("configs/sbmvtrack_tiny.yaml", [f"data.datasets.0.root={tmp_path}", "train.seed=7"])
    before = training_identity(cfg)
    assert identity_changes(before, training_identity(other_rate)) == []
    assert identity_changes(before, training_identity(other_seed)) == ["config.train.seed"]
    (tmp_path / "synthetic.json").write_text("{}")  # the data set's manifest: new data
    assert identity_changes(before, training_identity(cfg)) == ["data_manifests"]


def test_weights_and_tracks_are_not_reused_across_cpu_kernels(tmp_path, monkeypatch):
    """The same checkpoint tracks other boxes on other kernels (docs/model_card.md: the shipped file's
    synthetic val 55.8 on AVX2 kernels, 46.3 on AVX-512 ones), so a training or a results folder made under
    one dispatch level is rebuilt, never reused, under another."""
    cfg = load_config("configs/sbmvtrack_tiny.yaml", [f"data.datasets.0.root={tmp_path}"])
    ckpt = tmp_path / "weights.pt"
    ckpt.write_bytes(b"weights")
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    train_before, results_before = training_identity(cfg), results_identity(cfg, ckpt, tmp_path, "synthetic")
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert identity_changes(train_before, training_identity(cfg)) == ["kernels.dispatch_env.ONEDNN_MAX_CPU_ISA"]
    assert identity_changes(results_before, results_identity(cfg, ckpt, tmp_path, "synthetic")) == [
        "kernels.dispatch_env.ONEDNN_MAX_CPU_ISA"]


def test_the_thread_count_is_restored_after_training_also_on_an_error():
    torch.set_num_threads(2)
    with pytest.raises(RuntimeError, match="boom"), threads_for(1):
        assert torch.get_num_threads() == 1
        raise RuntimeError("boom")
    assert torch.get_num_threads() == 2


def test_synthetic_data_is_reused_only_for_the_same_generation(tmp_path, capsys):
    spec = SyntheticData(BenchmarkPlan(n_train=1, n_val=0, n_test=1, train_frames=4, test_frames=4))
    out, check = synthetic_data(tmp_path / "data", spec, workers=1)
    assert check.status == "new"
    frame = next((out / "test").rglob("*.jpg"))
    stamp = frame.stat().st_mtime_ns
    assert synthetic_data(out, spec, workers=1)[1].reused and frame.stat().st_mtime_ns == stamp
    longer = SyntheticData(BenchmarkPlan(n_train=1, n_val=0, n_test=1, train_frames=4, test_frames=5))
    assert synthetic_data(out, longer, workers=1)[1].status == "rebuilt: plan.test_frames changed"
    assert len(list(next((out / "test" / "data_seq").rglob("synth_001")).glob("*.jpg"))) == 5
    assert "[cache] synthetic data: rebuilt: plan.test_frames changed" in capsys.readouterr().err


def _make_data(out: str, plan_kw: dict, queue) -> None:
    spec = SyntheticData(BenchmarkPlan(**plan_kw))
    queue.put(synthetic_data(out, spec, workers=1)[1].status)


def test_two_processes_asking_for_one_data_folder_make_it_once(tmp_path):
    """The second waits on the folder's lock and reuses what the first made, instead of deleting the frames
    the first is writing (two evaluation jobs of one session crashed so)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    plan_kw = {"n_train": 2, "n_val": 1, "n_test": 1, "train_frames": 6, "test_frames": 6}
    jobs = [ctx.Process(target=_make_data, args=(str(tmp_path / "data"), plan_kw, queue)) for _ in range(2)]
    for job in jobs:
        job.start()
    for job in jobs:
        job.join(timeout=120)
    assert [job.exitcode for job in jobs] == [0, 0]
    assert sorted(queue.get(timeout=5) for _ in jobs) == ["new", "reused"]
    manifest = json.loads((tmp_path / "data" / "synthetic.json").read_text())
    assert len(manifest["sequences"]) == 4
