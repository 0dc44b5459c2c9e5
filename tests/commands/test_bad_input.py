"""Every bad input gets a clear message: each case of the hostile-user sweep, in-process
through ``sbmvtrack.cli.main``. A clear answer is: the expected exit status, exactly one ``error:``
line naming the file, key or path, no Python traceback, and no lost or partial file.

Faults that need an OS condition are simulated where the suite may not create it: a full disk by a
file whose ``write`` raises ENOSPC (as the kernel does), a read-only folder by a ``mkstemp`` that
raises EROFS. `benchmarks/bad_input_sweep.py` runs the same kind of cases (and real read-only and
full tmpfs mounts, where it may) as subprocesses.
"""

from __future__ import annotations

import errno
import fnmatch
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.data import synthetic
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.foundation import fileio
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.lifetime import is_running, spawned_workers
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model

TINY = "configs/sbmvtrack_tiny.yaml"
REPO = Path(__file__).resolve().parents[2]
SEQ = "synth_001"


# ----------------------------------------------------------------------------------------------
# Shared fixtures: one small synthetic benchmark, one tiny checkpoint (saved the way the trainer
# saves model_final.pt), one of another config, a malicious pickle, one finished `test` run.
# ----------------------------------------------------------------------------------------------


@dataclass
class World:
    base: Path
    synth: Path  # data synth output: train/ (GOT-10k layout) and test/ (UAV123 layout)
    ckpt: Path
    other_ckpt: Path  # a checkpoint of another config (wider stem)
    evil: Path  # a pickle that runs code when unpickled without weights_only
    results: Path  # a finished `sbmvtrack test` folder of `synth`

    @property
    def root(self) -> Path:
        return self.synth / "test"

    def frames(self, root: Path | None = None, seq: str = SEQ) -> Path:
        return (root or self.root) / "data_seq" / "UAV123" / seq

    def bench_copy(self, dest: Path) -> Path:
        """A copy of the test benchmark to damage."""
        shutil.copytree(self.root, dest)
        return dest


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo this-ran",))


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> World:
    base = tmp_path_factory.mktemp("bad_input")
    synth = base / "synth"
    plan = BenchmarkPlan(n_train=1, n_test=2, seed=3, test_frames=10, train_frames=12)
    synthetic.generate_synthetic(synth, plan, workers=1)
    cfg = load_config(TINY)
    torch.manual_seed(0)
    ckpt = save_inference_model(base / "tiny.pt", build_model(cfg.model).eval(), cfg)
    other_cfg = load_config(TINY, ["model.embed_dims=[16, 32, 64, 96]"])
    other = save_inference_model(base / "other.pt", build_model(other_cfg.model).eval(), other_cfg)
    evil = base / "evil.pt"
    torch.save({"model": _Evil()}, evil)
    results = base / "results" / "tiny"
    torch.set_num_threads(1)
    assert main(["test", TINY, "--checkpoint", str(ckpt), "--dataset", "synthetic", "--root", str(synth / "test"),
                 "--output", str(results), "--threads", "1", "--device", "cpu"]) == 0
    return World(base, synth, ckpt, other, evil, results)


def train_args(world: World, out: Path, *sets: str) -> list[str]:
    """A one-step CPU training run of the tiny config on the synthetic training set."""
    base_sets = [f"data.datasets.0.root={world.synth}", "data.num_workers=0", "train.batch_size=2",
                 "data.pairs_per_epoch=2", "train.max_steps=1", "train.epochs=1", "train.ckpt_every_minutes=0",
                 "train.device=cpu"]
    return ["train", TINY, "--output", str(out), *[a for s in (*base_sets, *sets) for a in ("--set", s)]]


def track_args(world: World, *extra: str, source: Path | None = None, ckpt: Path | None = None) -> list[str]:
    return ["track", str(source or world.frames()), "--init", "100,60,30,30", "--checkpoint", str(ckpt or world.ckpt),
            "--threads", "1", *extra]


def bench_args(world: World, out: Path, *extra: str, root: Path | None = None, dataset: str = "synthetic",
              ckpt: Path | None = None) -> list[str]:
    return ["test", TINY, "--checkpoint", str(ckpt or world.ckpt), "--dataset", dataset, "--root",
            str(root or world.root), "--output", str(out), "--threads", "1", "--device", "cpu", *extra]


def error_line(capsys, code: int, expected_code: int = 2) -> str:
    """Check a clear answer and return its one error line."""
    out, err = capsys.readouterr()
    errors = [line for line in err.splitlines() if line.startswith("error:") or ": error: " in line]
    assert code == expected_code and len(errors) == 1 and "Traceback" not in out + err, (code, out, err)
    return errors[0]


def usage_error(capsys, argv: list[str]) -> str:
    """argparse refuses the command line: status 2 and one line naming the option."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return error_line(capsys, exc.value.code)


def files_under(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")} if folder.exists() else set()


def temp_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*") if p.name.endswith(".tmp") or ".tmp." in p.name]


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


@pytest.fixture
def read_only(monkeypatch, tmp_path):
    """A folder in which creating a file fails with EROFS, as on a read-only mount."""
    folder = tmp_path / "ro"
    folder.mkdir()
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):  # noqa: A002 - tempfile's own keyword
        if dir is not None and Path(dir).resolve().is_relative_to(folder.resolve()):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    return folder


class _FullFile:
    """A file whose writes fail as on a full disk (the kernel's OSError names no file)."""

    def __init__(self, file):
        self._file = file

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()

    def __getattr__(self, name):
        return getattr(self._file, name)


@pytest.fixture
def full_disk(monkeypatch):
    """full_disk('ckpt_*.pt'): atomic writes of matching targets hit ENOSPC inside the writer."""

    def arm(pattern: str) -> None:
        class Full(fileio._RecordingFile):
            def __init__(self, file, path):
                super().__init__(_FullFile(file) if fnmatch.fnmatch(path.name, pattern) else file, path)

        monkeypatch.setattr(fileio, "_RecordingFile", Full)

    return arm


# ----------------------------------------------------------------------------------------------
# Config values and --set paths (train), checked before anything is built
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("setting, needle", [
    ("train.batch_size=-4", "key 'train.batch_size' must be >= 1, got -4"),  # was ValueError in the DataLoader
    ("train.batch_size=0", "key 'train.batch_size' must be >= 1, got 0"),  # was ZeroDivisionError
    ("model.embed_dims.9=3", "'model.embed_dims' has 4 item(s), so there is no 'model.embed_dims.9'"),  # IndexError
    ("train.batch_size.x=3", "'train.batch_size' holds the value"),  # was TypeError
    ("train.epochs=-1", "key 'train.epochs' must be >= 1, got -1"),  # was exit 0 + an untrained model
    ("model.num_heads=7", "key 'model.num_heads' must divide"),
    ("loss.ewsb.mode=half", "key 'loss.ewsb.mode' must be one of off, unweighted, weighted, full"),
    ("train.device=gpu", "key 'train.device' must be auto, cpu, cuda or cuda:N"),
    ("data.datasets=[{name: nope}]", "key 'data.datasets[0].name' must be one of"),
    ("train.lr_head=[1", "--set train.lr_head=[1: the value is not valid YAML"),
])
def test_train_refuses_a_bad_setting_before_any_work(world, tmp_path, capsys, setting, needle):
    out = tmp_path / "run"
    line = error_line(capsys, main(train_args(world, out, setting)))
    assert needle in line and not out.exists()


def test_train_with_a_missing_data_root_names_it(world, tmp_path, capsys):
    out = tmp_path / "run"
    line = error_line(capsys, main(train_args(world, out, "data.datasets.0.root=/nonexistent")))
    assert "dataset root does not exist: /nonexistent" in line and not out.exists()


def test_train_on_cuda_without_cuda_says_so(world, tmp_path, capsys, no_cuda):
    line = error_line(capsys, main(train_args(world, tmp_path / "run", "train.device=cuda")))
    assert "train.device cuda: CUDA is not available" in line and not (tmp_path / "run").exists()


def test_train_output_that_is_a_file(world, tmp_path, capsys):
    out = tmp_path / "run.txt"
    out.write_text("keep me")
    line = error_line(capsys, main(train_args(world, out)))
    assert f"--output {out}: is a file; a folder is needed" in line and out.read_text() == "keep me"


def test_train_output_on_a_read_only_folder(world, capsys, read_only):
    line = error_line(capsys, main(train_args(world, read_only / "run")))
    assert f"cannot write in {read_only}: the file system is read-only (EROFS)" in line
    assert files_under(read_only) == set()


def test_full_disk_during_a_checkpoint_save_says_so(world, tmp_path, capsys, full_disk):
    out = tmp_path / "run"
    full_disk("ckpt_*.pt")  # torch.save turns the ENOSPC into "RuntimeError: ... unexpected pos"
    line = error_line(capsys, main(train_args(world, out)))
    assert "checkpoints/ckpt_e0001_s000000001.pt: the disk is full (ENOSPC)" in line
    assert (out / "config.yaml").is_file() and not temp_files(out) and not (out / "model_final.pt").exists()


def test_resume_past_an_unloadable_checkpoint_names_the_one_it_used(world, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(train_args(world, out)) == 0
    good = out / "checkpoints" / "ckpt_e0001_s000000001.pt"
    broken = out / "checkpoints" / "ckpt_e0001_s000000009.pt"
    broken.write_bytes(b"not a checkpoint")
    capsys.readouterr()
    assert main([*train_args(world, out), "--resume"]) == 0
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["checkpoint"] == str(good) and f"checkpoint: {good}" in err and f"skipping unreadable " \
        f"checkpoint: {broken}" in err and "Traceback" not in err


# ----------------------------------------------------------------------------------------------
# profile, and checkpoints of another config or with code in them
# ----------------------------------------------------------------------------------------------


def test_profile_with_a_missing_config(capsys, tmp_path):
    line = error_line(capsys, main(["profile", str(tmp_path / "nope.yaml"), "--runs", "0"]))
    assert f"config file not found: {tmp_path / 'nope.yaml'}" in line


def test_profile_with_a_bad_head_count(capsys):
    line = error_line(capsys, main(["profile", TINY, "--set", "model.num_heads=7", "--runs", "0"]))
    assert "--set model.num_heads=7: key 'model.num_heads' must divide the attention widths" in line


@pytest.mark.parametrize("command", ["profile", "test", "track"])
def test_a_checkpoint_of_another_config_is_one_line(world, tmp_path, capsys, command):
    if command == "profile":
        argv = ["profile", TINY, "--checkpoint", str(world.other_ckpt), "--runs", "0", "--tracking-frames", "0"]
    elif command == "test":
        argv = bench_args(world, tmp_path / "out", ckpt=world.other_ckpt)
    else:
        argv = track_args(world, "--config", TINY, ckpt=world.other_ckpt)
    line = error_line(capsys, main(argv))
    assert (f"{world.other_ckpt}: weights do not match" in line and "it was trained with model.embed_dims=[16, 32, "
            "64, 96], the config given has model.embed_dims=[8, 16, 64, 96]" in line and len(line) < 600)


@pytest.mark.parametrize("command", ["profile", "test", "track"])
def test_a_checkpoint_holding_code_is_refused_without_bad_advice(world, tmp_path, capsys, command):
    if command == "profile":
        argv = ["profile", TINY, "--checkpoint", str(world.evil), "--runs", "0"]
    elif command == "test":
        argv = bench_args(world, tmp_path / "out", ckpt=world.evil)
    else:
        argv = track_args(world, ckpt=world.evil)
    line = error_line(capsys, main(argv))
    assert (f"{world.evil}: refused: the file holds pickled code" in line and "posix.system" in line
            and "weights_only" not in line)


# ----------------------------------------------------------------------------------------------
# track
# ----------------------------------------------------------------------------------------------


def test_track_results_that_is_a_folder(world, tmp_path, capsys):
    line = error_line(capsys, main(track_args(world, "--results", str(tmp_path))))
    assert f"--results {tmp_path}: is a folder; a file name is needed" in line


def test_track_results_on_a_read_only_folder(world, capsys, read_only):
    line = error_line(capsys, main(track_args(world, "--results", str(read_only / "boxes.txt"))))
    assert f"--results {read_only / 'boxes.txt'}: cannot write in {read_only}: the file system is read-only" in line


def test_track_video_output_that_is_a_folder(world, tmp_path, capsys):
    line = error_line(capsys, main(track_args(world, "--out", str(tmp_path))))
    assert f"--out {tmp_path}: is a folder" in line


@pytest.mark.parametrize("argv_tail, needle", [
    (["--threads", "-2"], "argument --threads: must be >= 1, got -2"),
    (["--fps", "-5"], "argument --fps: must be > 0, got -5"),  # was "OpenCV has no writer for '.mp4'"
    (["--threads", "two"], "argument --threads: expected an integer, got 'two'"),
])
def test_track_refuses_bad_numbers(world, capsys, argv_tail, needle):
    assert needle in usage_error(capsys, track_args(world, *argv_tail))


def test_a_negative_init_box_is_read_as_a_box(world, capsys):
    argv = track_args(world)
    argv[argv.index("--init") + 1] = "-5,10,30,30"  # argparse alone says "expected one argument"
    line = error_line(capsys, main(argv))
    assert "--init -5,10,30,30 lies outside the first frame" in line


def test_track_on_cuda_without_cuda_blames_the_device(world, capsys, no_cuda):
    line = error_line(capsys, main(track_args(world, "--device", "cuda")))
    assert "--device cuda: CUDA is not available" in line and "checkpoint" not in line


def test_track_writes_results_incrementally(world, tmp_path, capsys, monkeypatch):
    from sbmvtrack.tracking.online import OnlineTracker

    calls = {"n": 0}
    real = OnlineTracker.track

    def track(self, frame):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(self, frame)

    monkeypatch.setattr(OnlineTracker, "track", track)
    res = tmp_path / "boxes.txt"
    code = main(track_args(world, "--results", str(res)))
    err = capsys.readouterr().err
    partial = Path(f"{res}.partial")
    assert (code == 130 and not res.exists() and len(partial.read_text().splitlines()) == 5
            and f"the 5 boxes tracked before the stop are in {partial}" in err and "Traceback" not in err)


def test_track_full_disk_names_the_results_file(world, tmp_path, capsys, monkeypatch):
    from sbmvtrack.tracking import video

    res = tmp_path / "boxes.txt"
    monkeypatch.setattr(video, "open", lambda *a, **k: _FullFile(open(*a, **k)), raising=False)
    line = error_line(capsys, main(track_args(world, "--results", str(res))))
    assert f"{res}.partial: the disk is full (ENOSPC)" in line and not res.exists()


def test_annotated_video_has_the_usual_file_mode(world, tmp_path, capsys):
    out = tmp_path / "annotated.mp4"
    assert main(track_args(world, "--out", str(out))) == 0
    assert out.stat().st_mode & 0o777 == fileio.default_file_mode() and "Traceback" not in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# Broken data: truncated frames, frames missing, annotation rows, the wrong root
# ----------------------------------------------------------------------------------------------


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_verify_reports_a_truncated_frame(world, tmp_path, capsys):
    root = world.bench_copy(tmp_path / "bench")
    frame = world.frames(root) / "000005.jpg"
    _truncate(frame)
    code = main(["data", "verify", "synthetic", "--root", str(root)])
    out = capsys.readouterr().out
    assert code == 1 and f"{frame}: truncated JPEG (no end-of-image marker)" in out and "PROBLEMS FOUND" in out


def test_test_stops_at_a_truncated_frame_naming_it(world, tmp_path, capsys):
    root = world.bench_copy(tmp_path / "bench")
    frame = world.frames(root) / "000005.jpg"
    _truncate(frame)
    out = tmp_path / "out"
    line = error_line(capsys, main(bench_args(world, out, root=root)))
    assert f"cannot read image (truncated JPEG (no end-of-image marker)): {frame}" in line and not temp_files(out)


def test_track_warns_about_a_truncated_frame_and_keeps_one_box_per_file(world, tmp_path, capsys):
    folder = tmp_path / "frames"
    shutil.copytree(world.frames(), folder)
    _truncate(folder / "000005.jpg")
    res = tmp_path / "boxes.txt"
    code = main(track_args(world, "--results", str(res), source=folder))
    err = capsys.readouterr().err
    warned = [line for line in err.splitlines() if line.startswith("warning:")]
    assert (code == 0 and len(warned) == 1 and f"{folder / '000005.jpg'} (truncated JPEG" in warned[0]
            and len(res.read_text().splitlines()) == 10 and "Premature end" not in err)


def test_track_warns_about_a_frame_missing_from_the_folder(world, tmp_path, capsys):
    folder = tmp_path / "frames"
    shutil.copytree(world.frames(), folder)
    (folder / "000004.jpg").unlink()
    res = tmp_path / "boxes.txt"
    code = main(track_args(world, "--results", str(res), source=folder))
    err = capsys.readouterr().err
    assert (code == 0 and f"warning: {folder}: 1 frame number(s) missing between 1 and 10 (4)" in err
            and len(res.read_text().splitlines()) == 9)


def _drop_rows(root: Path, keep: int) -> Path:
    anno = root / "anno" / "UAV123" / f"{SEQ}.txt"
    anno.write_text("\n".join(anno.read_text().splitlines()[:keep]) + "\n")
    return anno


def test_verify_reports_fewer_annotation_rows_than_frames(world, tmp_path, capsys):
    root = world.bench_copy(tmp_path / "bench")
    _drop_rows(root, 8)
    code = main(["data", "verify", "synthetic", "--root", str(root)])
    out = capsys.readouterr().out
    assert code == 1 and f"{world.frames(root)}: 10 images, but {root}/anno/UAV123/{SEQ}.txt has 8 rows" in out


def test_test_refuses_fewer_annotation_rows_than_frames_before_tracking(world, tmp_path, capsys):
    root = world.bench_copy(tmp_path / "bench")
    _drop_rows(root, 8)
    out = tmp_path / "out"
    line = error_line(capsys, main(bench_args(world, out, root=root)))
    assert f"10 images, but {root}/anno/UAV123/{SEQ}.txt has 8 rows" in line and not out.exists()


def test_got10k_test_split_single_row_is_the_documented_exception(world):
    seq_dir = world.synth / "train" / "GOT-10k_Train_000001"
    single = world.base / "got_test" / "test"
    shutil.copytree(seq_dir, single / seq_dir.name)
    gt = single / seq_dir.name / "groundtruth.txt"
    gt.write_text(gt.read_text().splitlines()[0] + "\n")
    seq = build_dataset("got10k", single.parent, split="test")[0]
    assert len(seq) == 12 and np.isnan(seq.boxes[1:]).all()


@pytest.mark.parametrize("command", ["test", "eval"])
def test_a_root_without_sequences_of_the_dataset_is_an_error(world, tmp_path, capsys, command):
    if command == "test":
        argv = bench_args(world, tmp_path / "out", dataset="uav123")
    else:
        argv = ["eval", str(world.results), "--dataset", "uav123", "--root", str(world.root)]
    line = error_line(capsys, main(argv))
    assert f"uav123: no sequence of uav123 under {world.root}" in line and not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------------------
# test, eval, energy outputs
# ----------------------------------------------------------------------------------------------


def test_test_output_that_is_a_file(world, tmp_path, capsys):
    out = tmp_path / "out"
    out.write_text("keep me")
    line = error_line(capsys, main(bench_args(world, out)))
    assert f"--output {out}: is a file" in line and out.read_text() == "keep me"


def test_test_on_cuda_without_cuda(world, tmp_path, capsys, no_cuda):
    argv = bench_args(world, tmp_path / "out")
    argv[argv.index("--device") + 1] = "cuda"
    line = error_line(capsys, main(argv))
    assert "--device cuda: CUDA is not available" in line and not (tmp_path / "out").exists()


def test_full_disk_during_test_names_the_file(world, tmp_path, capsys, full_disk):
    out = tmp_path / "out"
    full_disk(f"{SEQ}_time.txt")
    line = error_line(capsys, main(bench_args(world, out)))
    assert f"{out / (SEQ + '_time.txt')}: the disk is full (ENOSPC)" in line
    assert not temp_files(out) and not (out / f"{SEQ}.txt").exists()  # the sequence is not marked finished


def test_eval_plots_given_a_file(world, tmp_path, capsys):
    plots = tmp_path / "plots.png"
    plots.write_bytes(b"keep")
    line = error_line(capsys, main(["eval", str(world.results), "--dataset", "synthetic", "--root", str(world.root),
                                    "--plots", str(plots)]))
    assert f"--plots {plots}: is a file; a folder is needed" in line and plots.read_bytes() == b"keep"


def test_energy_output_given_a_folder(world, tmp_path, capsys):
    line = error_line(capsys, main(["energy", str(world.results), "--output", str(tmp_path)]))
    assert f"--output {tmp_path}: is a folder; a file name is needed" in line


def test_energy_output_on_a_read_only_folder(world, capsys, read_only):
    line = error_line(capsys, main(["energy", str(world.results), "--output", str(read_only / "e.json")]))
    assert "the file system is read-only (EROFS)" in line and files_under(read_only) == set()


@pytest.mark.parametrize("argv_tail, needle", [
    (["--workers", "0"], "argument --workers: must be >= 1, got 0"),
    (["--threads", "-1"], "argument --threads: must be >= 1, got -1"),
])
def test_test_refuses_bad_numbers(world, tmp_path, capsys, argv_tail, needle):
    assert needle in usage_error(capsys, bench_args(world, tmp_path / "out", *argv_tail))


# ----------------------------------------------------------------------------------------------
# data synth
# ----------------------------------------------------------------------------------------------


def test_synth_on_a_full_disk_then_a_rerun_cleans_its_own_partial_output(tmp_path, capsys, monkeypatch):
    out = tmp_path / "synth"
    written = {"n": 0}

    def open_filling_up(*args, **kwargs):
        written["n"] += 1
        file = open(*args, **kwargs)
        return _FullFile(file) if written["n"] > 3 else file  # the 4th frame finds the disk full

    monkeypatch.setattr(synthetic.writer, "open", open_filling_up, raising=False)
    line = error_line(capsys, main(["data", "synth", str(out), "--train", "0", "--test", "1", "--frames", "6"]))
    assert f"{out}/test/data_seq/UAV123/synth_001/000004.jpg: the disk is full (ENOSPC)" in line
    monkeypatch.undo()  # space freed
    assert main(["data", "synth", str(out), "--train", "0", "--test", "1", "--frames", "6"]) == 0
    err = capsys.readouterr().err
    assert "unfinished output of an earlier run; replacing it" in err
    assert len(build_dataset("synthetic", out / "test")[0]) == 6 and not (out / synthetic.PARTIAL).exists()


def test_synth_errors_go_to_stderr(tmp_path, capsys):
    foreign = tmp_path / "foreign"
    (foreign / "test").mkdir(parents=True)
    (foreign / "test" / "mine.txt").write_text("keep me")
    code = main(["data", "synth", str(foreign), "--train", "0", "--test", "1"])
    out, err = capsys.readouterr()
    assert (code == 2 and out == "" and "is not a synthetic set" in err
            and (foreign / "test" / "mine.txt").read_text() == "keep me")


# ----------------------------------------------------------------------------------------------
# The boundary itself: unexpected errors, --debug
# ----------------------------------------------------------------------------------------------


def test_an_unexpected_error_prints_one_line_and_logs_the_traceback(capsys, monkeypatch, tmp_path):
    from sbmvtrack.apps import profile_report as profile

    monkeypatch.setenv("SBMVTRACK_LOG_DIR", str(tmp_path / "logs"))
    monkeypatch.setattr(profile, "profile_model", lambda *a, **k: 1 / 0)
    line = error_line(capsys, main(["profile", TINY, "--runs", "0"]), expected_code=1)
    logs = list((tmp_path / "logs").glob("crash-*.log"))
    assert (len(logs) == 1 and f"the traceback is in {logs[0]}" in line and "ZeroDivisionError" in line
            and "Traceback (most recent call last)" in logs[0].read_text())


def test_debug_shows_the_traceback(monkeypatch):
    from sbmvtrack.apps import profile_report as profile

    monkeypatch.setattr(profile, "profile_model", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        main(["profile", TINY, "--runs", "0", "--debug"])


# ----------------------------------------------------------------------------------------------
# Worker processes die with their parent
# ----------------------------------------------------------------------------------------------


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="process table read from /proc (Linux)")
def test_sigkill_of_test_with_two_workers_leaves_no_live_worker(world, tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "sbmvtrack.cli", *bench_args(world, out, "--workers", "2")],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline, workers = time.monotonic() + 120, []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = spawned_workers(proc.pid)
            if len(workers) == 2:
                break
            time.sleep(0.01)
        assert len(workers) == 2, "the run did not start two workers"
        before = files_under(out)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    deadline = time.monotonic() + 5
    while any(is_running(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    # An orphan would still run after 5 s, or have written its sequence's files.
    assert not [p for p in workers if is_running(p)] and not {f for f in files_under(out) - before
                                                          if not f.startswith(".")}


def test_an_error_raised_in_a_dataloader_worker_is_one_line(capsys):
    from sbmvtrack.cli import run_command
    from sbmvtrack.data.images import BadImageRateError

    class Broken(torch.utils.data.Dataset):
        def __len__(self):
            return 4

        def __getitem__(self, i):
            raise BadImageRateError("20 of 20 images could not be read; last: /data/x.jpg (truncated JPEG)")

    loader = torch.utils.data.DataLoader(Broken(), num_workers=1)  # torch re-raises it with the worker's traceback
    line = error_line(capsys, run_command(lambda args: next(iter(loader)), None, []))
    assert line == "error: 20 of 20 images could not be read; last: /data/x.jpg (truncated JPEG)"
