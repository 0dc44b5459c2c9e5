"""Hostile-user sweep: well over 108 bad inputs and faults across every command, each run as a real
`sbmvtrack` subprocess on a small synthetic benchmark and a tiny checkpoint. Prints one JSON object:

    {"tried": N, "clear": c, "tracebacks": t, "unclear": u, "losses": l, "not_run": k,
     "by_command": {...}, "problems": [{"case", "status", "code", "stderr"}, ...]}

A case is *clear* when the exit status is the expected one, the answer is one ``error:`` line (or,
for reports and warnings, the expected line) naming the file, key or path, and no Python traceback
is printed. A *loss* is a protected file that changed or vanished, or a temp / partial file left
where only whole files may be. Run as root, real tmpfs mounts give the read-only and disk-full cases
(otherwise they are counted as not run).

    .venv/bin/python benchmarks/bad_input_sweep.py [--repo PATH] [--keep] [--only SUBSTRING]

``--repo`` runs another checkout's `sbmvtrack` (e.g. the code before a fix) on the same cases.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.foundation.lifetime import is_running, spawned_workers  # this checkout's, whichever --repo is swept
from sbmvtrack.foundation.timing import host_stamp

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 180


# ----------------------------------------------------------------------------------------------
# The world the cases run in
# ----------------------------------------------------------------------------------------------


@dataclass
class Ctx:
    repo: Path
    work: Path
    env: dict
    mounts: list[Path] = field(default_factory=list)
    can_mount: bool = False

    @property
    def tiny(self) -> str:
        return str(self.repo / "configs" / "sbmvtrack_tiny.yaml")

    @property
    def synth(self) -> Path:
        return self.work / "assets" / "synth"

    @property
    def root(self) -> Path:
        return self.synth / "test"

    def seq_frames(self, root: Path | None = None, seq: str = "synth_001") -> Path:
        return (root or self.root) / "data_seq" / "UAV123" / seq

    def asset(self, name: str) -> Path:
        return self.work / "assets" / name

    def cli(self, *argv: str, timeout: float = TIMEOUT) -> tuple[int, str, str]:
        proc = subprocess.run([sys.executable, "-m", "sbmvtrack.cli", *argv], cwd=self.work, env=self.env,
                              capture_output=True, text=True, timeout=timeout)
        return proc.returncode, proc.stdout, proc.stderr

    # -- tmpfs mounts (root only) ----------------------------------------------------------------

    def tmpfs(self, path: Path, size: str = "4m", read_only: bool = False, free_bytes: int | None = None) -> Path:
        path.mkdir(parents=True, exist_ok=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)
        self.mounts.append(path)
        if free_bytes is not None:
            fill(path, free_bytes)
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)
        return path

    def unmount_all(self) -> None:
        for path in reversed(self.mounts):
            subprocess.run(["umount", str(path)], check=False)
        self.mounts.clear()


def fill(folder: Path, leave: int) -> None:
    """Fill a mount until about ``leave`` bytes stay free."""
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    with open(folder / ".filler", "wb") as f:
        f.write(b"\0" * max(0, free - leave))


def _check_mounts(work: Path) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    probe = work / "mount-probe"
    probe.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(probe)],
                        capture_output=True).returncode == 0
    if ok:
        subprocess.run(["umount", str(probe)], check=False)
    return ok


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo the-sweep-ran-code",))


def build_assets(ctx: Ctx) -> None:
    """Benchmark, checkpoints (good, other config, code, damaged), a finished test run, a trained run."""
    import pickle

    from sbmvtrack.data.synthetic import generate_synthetic
    from sbmvtrack.foundation.config.loading import load_config
    from sbmvtrack.models import build_model
    from sbmvtrack.models.checkpoint import save_inference_model

    assets = ctx.work / "assets"
    assets.mkdir(parents=True)
    plan = BenchmarkPlan(n_train=1, n_test=2, seed=3, test_frames=10, train_frames=12)
    generate_synthetic(ctx.synth, plan, workers=1)
    cfg = load_config(ctx.tiny)
    torch.manual_seed(0)
    save_inference_model(assets / "tiny.pt", build_model(cfg.model).eval(), cfg)
    other = load_config(ctx.tiny, ["model.embed_dims=[16, 32, 64, 96]"])
    save_inference_model(assets / "other.pt", build_model(other.model).eval(), other)
    torch.save({"model": _Evil()}, assets / "evil.pt")
    with open(assets / "evil.pkl", "wb") as f:
        pickle.dump({"model": _Evil()}, f)
    good = (assets / "tiny.pt").read_bytes()
    (assets / "truncated.pt").write_bytes(good[: len(good) // 2])
    (assets / "text.pt").write_text("these are not weights\n")
    (assets / "empty.pt").write_bytes(b"")
    (assets / "empty_run").mkdir()
    long = assets / "long_frames"  # 240 frames: long enough to interrupt a track run
    long.mkdir()
    frames = sorted(ctx.seq_frames().glob("*.jpg"))
    for i in range(240):
        shutil.copyfile(frames[i % len(frames)], long / f"{i + 1:06d}.jpg")
    code, out, err = ctx.cli(*test_args(ctx, assets / "results" / "tiny"))
    assert code == 0, err
    code, out, err = ctx.cli(*train_args(ctx, assets / "run"))
    assert code == 0, err


def train_args(ctx: Ctx, out: Path, *sets: str, config: str | None = None) -> list[str]:
    base = [f"data.datasets.0.root={ctx.synth}", "data.num_workers=0", "train.batch_size=2", "data.pairs_per_epoch=2",
            "train.max_steps=1", "train.epochs=1", "train.ckpt_every_minutes=0", "train.device=cpu"]
    return ["train", config or ctx.tiny, "--output", str(out), *[a for s in (*base, *sets) for a in ("--set", s)]]


def test_args(ctx: Ctx, out: Path, *extra: str, root: Path | None = None, dataset: str = "synthetic",
              ckpt: Path | None = None) -> list[str]:
    return ["test", ctx.tiny, "--checkpoint", str(ckpt or ctx.asset("tiny.pt")), "--dataset", dataset, "--root",
            str(root or ctx.root), "--output", str(out), "--threads", "1", "--device", "cpu", *extra]


def track_args(ctx: Ctx, *extra: str, source: Path | None = None, ckpt: Path | None = None,
               init: str = "100,60,30,30") -> list[str]:
    return ["track", str(source or ctx.seq_frames()), f"--init={init}", "--checkpoint",
            str(ckpt or ctx.asset("tiny.pt")), "--threads", "1", *extra]


def profile_args(ctx: Ctx, *extra: str, config: str | None = None) -> list[str]:
    return ["profile", config or ctx.tiny, "--runs", "0", "--tracking-frames", "0", *extra]


# ----------------------------------------------------------------------------------------------
# Cases
# ----------------------------------------------------------------------------------------------

Argv = Callable[[Ctx, Path], list[str]]


@dataclass
class Case:
    name: str
    argv: Argv | None
    needle: str | Callable[[Ctx, Path], str]  # must appear in the answer line
    code: int = 2
    kind: str = "error"  # error | report (needle in stdout) | warning (exit 0 + warning line) | custom
    setup: Callable[[Ctx, Path], None] | None = None
    clean: Callable[[Ctx, Path], list[Path]] | None = None  # folders where no temp / partial file may stay
    check: Callable[[Ctx, Path], str] | None = None  # '' or what was lost
    run: Callable[[Ctx, Path], tuple[str, int, str]] | None = None  # custom: (status, code, text)
    mount: bool = False  # needs tmpfs mounts

    @property
    def command(self) -> str:
        return self.name.split(":")[0]


def copy_bench(ctx: Ctx, d: Path) -> Path:
    return Path(shutil.copytree(ctx.root, d / "bench"))


def copy_frames(ctx: Ctx, d: Path) -> Path:
    return Path(shutil.copytree(ctx.seq_frames(), d / "frames"))


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def anno(root: Path, seq: str = "synth_001") -> Path:
    return root / "anno" / "UAV123" / f"{seq}.txt"


def keep_rows(path: Path, n: int) -> None:
    path.write_text("\n".join(path.read_text().splitlines()[:n]) + "\n")


def bad_line(path: Path, lineno: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = text
    path.write_text("\n".join(lines) + "\n")


def unchanged(path_fn: Callable[[Ctx, Path], Path], content: bytes) -> Callable[[Ctx, Path], str]:
    def check(ctx: Ctx, d: Path) -> str:
        path = path_fn(ctx, d)
        return "" if path.is_file() and path.read_bytes() == content else f"{path} changed or vanished"

    return check


def absent(path_fn: Callable[[Ctx, Path], Path]) -> Callable[[Ctx, Path], str]:
    def check(ctx: Ctx, d: Path) -> str:
        path = path_fn(ctx, d)
        return f"{path} was written" if path.exists() else ""

    return check


def _profile_cases() -> list[Case]:
    P = profile_args  # noqa: N806
    return [
        Case("profile: missing config", lambda c, d: P(c, config=str(d / "nope.yaml")), "nope.yaml"),
        Case("profile: invalid YAML", lambda c, d: P(c, config=str(write(d / "c.yaml", "model: [1,\n"))),
             "invalid YAML"),
        Case("profile: config is a list", lambda c, d: P(c, config=str(write(d / "c.yaml", "- 1\n- 2\n"))),
             "must be a mapping"),
        Case("profile: unknown key", lambda c, d: P(c, config=str(write(d / "c.yaml", "model:\n  embed_dimz: 3\n"))),
             "model.embed_dimz"),
        Case("profile: wrong type", lambda c, d: P(c, config=str(write(d / "c.yaml", "train:\n  batch_size: x\n"))),
             "train.batch_size"),
        Case("profile: --set num_heads=7", lambda c, d: P(c, "--set", "model.num_heads=7"), "model.num_heads"),
        Case("profile: --set search_size=100", lambda c, d: P(c, "--set", "model.search_size=100"),
             "model.search_size"),
        Case("profile: --set template_size=60", lambda c, d: P(c, "--set", "model.template_size=60"),
             "model.template_size"),
        Case("profile: --set head_channels=12", lambda c, d: P(c, "--set", "model.head_channels=12"),
             "model.head_channels"),
        Case("profile: --set eval_layout=up", lambda c, d: P(c, "--set", "model.eval_layout=up"), "model.eval_layout"),
        Case("profile: --set without =", lambda c, d: P(c, "--set", "model.num_heads"), "expected key=value"),
        Case("profile: --set bad YAML", lambda c, d: P(c, "--set", "model.depths=[1,"), "not valid YAML"),
        Case("profile: --set unknown key", lambda c, d: P(c, "--set", "model.wings=2"), "model.wings"),
        Case("profile: --set energy negative", lambda c, d: P(c, "--set", "energy.e_ac_pj=-1"), "energy.e_ac_pj"),
        Case("profile: checkpoint missing", lambda c, d: P(c, "--checkpoint", str(d / "none.pt")), "none.pt"),
        Case("profile: checkpoint of another config", lambda c, d: P(c, "--checkpoint", str(c.asset("other.pt"))),
             "it was trained with model.embed_dims"),
        Case("profile: malicious checkpoint", lambda c, d: P(c, "--checkpoint", str(c.asset("evil.pt"))),
             "holds pickled code"),
        Case("profile: malicious plain pickle", lambda c, d: P(c, "--checkpoint", str(c.asset("evil.pkl"))),
             "holds pickled code"),
        Case("profile: truncated checkpoint", lambda c, d: P(c, "--checkpoint", str(c.asset("truncated.pt"))),
             "truncated.pt"),
        Case("profile: text file as checkpoint", lambda c, d: P(c, "--checkpoint", str(c.asset("text.pt"))),
             "text.pt"),
        Case("profile: empty checkpoint", lambda c, d: P(c, "--checkpoint", str(c.asset("empty.pt"))), "empty.pt"),
        Case("profile: run folder without weights", lambda c, d: P(c, "--checkpoint", str(c.asset("empty_run"))),
             "empty_run"),
        Case("profile: --device cuda", lambda c, d: P(c, "--device", "cuda"), "--device cuda"),
        Case("profile: --device bogus", lambda c, d: P(c, "--device", "gpu0"), "--device"),
        Case("profile: --threads -2", lambda c, d: P(c, "--threads", "-2"), "--threads"),
        Case("profile: --runs -1", lambda c, d: ["profile", c.tiny, "--runs", "-1"], "--runs"),
    ]


def _verify_cases() -> list[Case]:
    def V(name: str, root_fn: Callable[[Ctx, Path], Path], *extra: str) -> Argv:  # noqa: N802
        return lambda c, d: ["data", "verify", name, "--root", str(root_fn(c, d)), *extra]

    bench = lambda c, d: d / "bench"  # noqa: E731
    frame5 = lambda c, d: c.seq_frames(d / "bench") / "000005.jpg"  # noqa: E731
    return [
        Case("verify: unknown dataset", V("uav999", lambda c, d: c.root), "uav999"),
        Case("verify: root missing", V("synthetic", lambda c, d: d / "nope"), "nope"),
        Case("verify: root is a file", V("synthetic", lambda c, d: write(d / "f.txt", "x")), "f.txt"),
        Case("verify: wrong layout", V("uav123", lambda c, d: c.synth), "anno/UAV123"),
        Case("verify: another benchmark's root", V("uav123", lambda c, d: c.root), "no sequence of uav123"),
        Case("verify: truncated JPEG", V("synthetic", bench), lambda c, d: f"{frame5(c, d)}: truncated JPEG",
             code=1, kind="report", setup=lambda c, d: (copy_bench(c, d), truncate(frame5(c, d)))),
        Case("verify: garbage frame", V("synthetic", bench), lambda c, d: f"{frame5(c, d)}: not a JPEG", code=1,
             kind="report", setup=lambda c, d: (copy_bench(c, d), frame5(c, d).write_bytes(b"garbage"))),
        Case("verify: empty frame", V("synthetic", bench), lambda c, d: f"{frame5(c, d)}: empty file", code=1,
             kind="report", setup=lambda c, d: (copy_bench(c, d), frame5(c, d).write_bytes(b""))),
        Case("verify: missing frame", V("synthetic", bench), "missing", code=1, kind="report",
             setup=lambda c, d: (copy_bench(c, d), frame5(c, d).unlink())),
        Case("verify: fewer rows than frames", V("synthetic", bench), "10 images, but", code=1, kind="report",
             setup=lambda c, d: keep_rows(anno(copy_bench(c, d)), 8)),
        Case("verify: more rows than frames", V("synthetic", bench), "synth_001", code=1, kind="report",
             setup=lambda c, d: anno(copy_bench(c, d)).write_text(anno(c.root).read_text() * 2)),
        Case("verify: non-number in a row", V("synthetic", bench), "synth_001.txt:3", code=1, kind="report",
             setup=lambda c, d: bad_line(anno(copy_bench(c, d)), 3, "1,2,x,4")),
        Case("verify: wrong column count", V("synthetic", bench), "synth_001.txt:2", code=1, kind="report",
             setup=lambda c, d: bad_line(anno(copy_bench(c, d)), 2, "1,2,3")),
        Case("verify: bad attribute file", V("synthetic", bench), "att/synth_001.txt", code=1, kind="report",
             setup=lambda c, d: write(copy_bench(c, d) / "anno" / "UAV123" / "att" / "synth_001.txt", "1,0\n")),
        Case("verify: got10k split missing", V("got10k", lambda c, d: c.synth, "--split", "val"), "val/list.txt"),
        Case("verify: benchmark split", V("synthetic", lambda c, d: c.root, "--split", "train"), "has no split"),
        Case("verify: absence.label short", V("synthetic_train", lambda c, d: d / "synth"), "absence.label", code=1,
             kind="report", setup=lambda c, d: keep_rows(Path(shutil.copytree(c.synth, d / "synth")) / "train"
                                                       / "GOT-10k_Train_000001" / "absence.label", 5)),
    ]


def _synth_cases() -> list[Case]:
    def synth_full(c: Ctx, d: Path) -> tuple[str, int, str]:
        out = c.tmpfs(d / "disk", size="8m", free_bytes=150_000)  # 40 frames need about 1 MB
        code, so, se = c.cli("data", "synth", str(out), "--train", "0", "--test", "1", "--frames", "40")
        status = classify_error(code, so, se, 2, "the disk is full")
        if status != "clear":
            return status, code, se
        (out / ".filler").unlink()  # space freed: the rerun must clean the partial output itself
        code, so, se = c.cli("data", "synth", str(out), "--train", "0", "--test", "1", "--frames", "40")
        ok = code == 0 and "replacing it" in se and "Traceback" not in so + se
        return ("clear" if ok else "traceback" if "Traceback" in so + se else "unclear"), code, se

    return [
        Case("synth: OUT is a file", lambda c, d: ["data", "synth", str(write(d / "out", "x"))], "is a file"),
        Case("synth: foreign folder", lambda c, d: ["data", "synth", str(d / "f"), "--test", "1", "--train", "0"],
             "is not a synthetic set", setup=lambda c, d: write(d / "f" / "test" / "mine.txt", "keep"),
             check=unchanged(lambda c, d: d / "f" / "test" / "mine.txt", b"keep")),
        Case("synth: --frames 1", lambda c, d: ["data", "synth", str(d / "o"), "--frames", "1"], "--frames"),
        Case("synth: --train -1", lambda c, d: ["data", "synth", str(d / "o"), "--train", "-1"], "--train"),
        Case("synth: --seed -1", lambda c, d: ["data", "synth", str(d / "o"), "--seed", "-1"], "--seed"),
        Case("synth: read-only OUT", lambda c, d: ["data", "synth", str(c.tmpfs(d / "ro", read_only=True) / "o"),
                                                  "--test", "1", "--train", "0"], "read-only", mount=True),
        Case("synth: full disk, then a rerun", None, "", kind="custom", run=synth_full, mount=True),
    ]


def _train_cases() -> list[Case]:
    T = train_args  # noqa: N806
    run = lambda c, d: d / "run"  # noqa: E731

    def resume_past_broken(c: Ctx, d: Path) -> tuple[str, int, str]:
        out = Path(shutil.copytree(c.asset("run"), d / "run"))
        good = sorted((out / "checkpoints").glob("ckpt_*.pt"))[-1]
        broken = out / "checkpoints" / "ckpt_e0001_s000000009.pt"
        broken.write_bytes(b"damaged")
        code, so, se = c.cli(*T(c, out), "--resume")
        summary = json.loads((out / "summary.json").read_text())
        ok = (code == 0 and f"skipping unreadable checkpoint: {broken}" in se and summary["checkpoint"] == str(good)
              and "Traceback" not in so + se)
        return ("clear" if ok else "traceback" if "Traceback" in so + se else "unclear"), code, se

    def all_frames_broken(c: Ctx, d: Path) -> None:
        synth = Path(shutil.copytree(c.synth, d / "synth"))
        for frame in (synth / "train").rglob("*.jpg"):
            truncate(frame)

    return [
        Case("train: batch_size=-4", lambda c, d: T(c, run(c, d), "train.batch_size=-4"), "train.batch_size",
             check=absent(run)),
        Case("train: batch_size=0", lambda c, d: T(c, run(c, d), "train.batch_size=0"), "train.batch_size",
             check=absent(run)),
        Case("train: embed_dims.9=3", lambda c, d: T(c, run(c, d), "model.embed_dims.9=3"), "model.embed_dims"),
        Case("train: batch_size.x=3", lambda c, d: T(c, run(c, d), "train.batch_size.x=3"), "train.batch_size.x"),
        Case("train: datasets.5.root", lambda c, d: T(c, run(c, d), "data.datasets.5.root=/x"), "data.datasets"),
        Case("train: data root missing", lambda c, d: T(c, run(c, d), "data.datasets.0.root=/nonexistent"),
             "/nonexistent", check=absent(run)),
        Case("train: device=cuda", lambda c, d: T(c, run(c, d), "train.device=cuda"), "train.device",
             check=absent(run)),
        Case("train: device=gpu", lambda c, d: T(c, run(c, d), "train.device=gpu"), "train.device"),
        Case("train: --output is a file", lambda c, d: T(c, write(d / "run", "keep")), "is a file",
             check=unchanged(lambda c, d: d / "run", b"keep")),
        Case("train: --output read-only", lambda c, d: T(c, c.tmpfs(d / "ro", read_only=True) / "run"), "read-only",
             mount=True),
        Case("train: full disk at checkpoint", lambda c, d: T(c, c.tmpfs(d / "disk", size="3m") / "run"),
             "the disk is full", mount=True, clean=lambda c, d: [d / "disk"]),
        Case("train: epochs=-1", lambda c, d: T(c, run(c, d), "train.epochs=-1"), "train.epochs", check=absent(run)),
        Case("train: lr_head=.nan", lambda c, d: T(c, run(c, d), "train.lr_head=.nan"), "train.lr_head"),
        Case("train: amp=fp32", lambda c, d: T(c, run(c, d), "train.amp=fp32"), "train.amp"),
        Case("train: amp=fp16 on CPU", lambda c, d: T(c, run(c, d), "train.amp=fp16"), "fp16"),
        Case("train: pairs < batch", lambda c, d: T(c, run(c, d), "data.pairs_per_epoch=1"), "pairs_per_epoch"),
        Case("train: max_steps=0", lambda c, d: T(c, run(c, d), "train.max_steps=0"), "train.max_steps"),
        Case("train: unknown dataset", lambda c, d: T(c, run(c, d), "data.datasets.0.name=imagenet"),
             "data.datasets[0].name"),
        Case("train: root null, no paths file", lambda c, d: T(c, run(c, d), "data.datasets.0.root=null"),
             "has no root"),
        Case("train: --paths missing", lambda c, d: [*T(c, run(c, d), "data.datasets.0.root=null"), "--paths",
                                                     str(d / "paths.yaml")], "paths.yaml"),
        Case("train: name with a slash", lambda c, d: T(c, run(c, d), "name=a/b"), "name"),
        Case("train: checkpoints without --resume", lambda c, d: T(c, Path(shutil.copytree(c.asset("run"), d / "r"))),
             "already holds checkpoints"),
        Case("train: base chain loops", lambda c, d: T(c, run(c, d), config=str(write(d / "a.yaml", "base: a.yaml\n"))),
             "chain loops"),
        Case("train: base missing", lambda c, d: T(c, run(c, d), config=str(write(d / "a.yaml", "base: gone.yaml\n"))),
             "gone.yaml"),
        Case("train: every training frame truncated",
             lambda c, d: T(c, run(c, d), f"data.datasets.0.root={d / 'synth'}", "train.max_steps=2"),
             "could not be read", setup=all_frames_broken),
        Case("train: resume past an unloadable checkpoint", None, "", kind="custom", run=resume_past_broken),
    ]


def _test_cases() -> list[Case]:
    E = test_args  # noqa: N806
    out = lambda c, d: d / "out"  # noqa: E731

    def full_disk(c: Ctx, d: Path) -> list[str]:
        info = (c.asset("results") / "tiny" / "run_info.json").stat().st_size
        disk = c.tmpfs(d / "disk", size="1m", free_bytes=info + 4096)
        return E(c, disk / "out")

    def sigkill_workers(c: Ctx, d: Path) -> tuple[str, int, str]:
        proc = subprocess.Popen([sys.executable, "-m", "sbmvtrack.cli", *E(c, d / "out", "--workers", "2")],
                                cwd=c.work, env=c.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        workers: list[int] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and len(workers) < 2:
            workers = spawned_workers(proc.pid)
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 5
        while any(is_running(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = [p for p in workers if is_running(p)]
        for p in left:  # leave the machine as it was
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)
        ok = len(workers) == 2 and not left
        return ("clear" if ok else "unclear"), -9, f"workers {workers}, alive after 5 s: {left}"

    bench = lambda c, d: d / "bench"  # noqa: E731
    return [
        Case("test: another benchmark's root", lambda c, d: E(c, out(c, d), dataset="uav123"), "no sequence of uav123",
             check=absent(out)),
        Case("test: root missing", lambda c, d: E(c, out(c, d), root=d / "nope"), "nope"),
        Case("test: checkpoint missing", lambda c, d: E(c, out(c, d), ckpt=d / "none.pt"), "none.pt"),
        Case("test: checkpoint of another config", lambda c, d: E(c, out(c, d), ckpt=c.asset("other.pt")),
             "it was trained with model.embed_dims"),
        Case("test: malicious checkpoint", lambda c, d: E(c, out(c, d), ckpt=c.asset("evil.pt")), "holds pickled code"),
        Case("test: --output is a file", lambda c, d: E(c, write(d / "out", "keep")), "is a file",
             check=unchanged(lambda c, d: d / "out", b"keep")),
        Case("test: --output read-only", lambda c, d: E(c, c.tmpfs(d / "ro", read_only=True) / "out"), "read-only",
             mount=True),
        Case("test: --device cuda", lambda c, d: [*E(c, out(c, d))[:-2], "--device", "cuda"], "--device cuda"),
        Case("test: --workers 0", lambda c, d: E(c, out(c, d), "--workers", "0"), "--workers"),
        Case("test: --threads -2", lambda c, d: E(c, out(c, d), "--threads", "-2"), "--threads"),
        Case("test: unknown sequence", lambda c, d: E(c, out(c, d), "--sequences", "nope"), "nope"),
        Case("test: truncated frame", lambda c, d: E(c, out(c, d), root=bench(c, d)), "000005.jpg",
             setup=lambda c, d: truncate(c.seq_frames(copy_bench(c, d)) / "000005.jpg"),
             clean=lambda c, d: [out(c, d)]),
        Case("test: garbage frame", lambda c, d: E(c, out(c, d), root=bench(c, d)), "000003.jpg",
             setup=lambda c, d: (c.seq_frames(copy_bench(c, d)) / "000003.jpg").write_bytes(b"x"),
             clean=lambda c, d: [out(c, d)]),
        Case("test: missing frame", lambda c, d: E(c, out(c, d), root=bench(c, d)), "missing",
             setup=lambda c, d: (c.seq_frames(copy_bench(c, d)) / "000003.jpg").unlink(), check=absent(out)),
        Case("test: fewer rows than frames", lambda c, d: E(c, out(c, d), root=bench(c, d)), "synth_001.txt has 8 rows",
             setup=lambda c, d: keep_rows(anno(copy_bench(c, d)), 8), check=absent(out)),
        Case("test: malformed annotation", lambda c, d: E(c, out(c, d), root=bench(c, d)), "synth_001.txt:4",
             setup=lambda c, d: bad_line(anno(copy_bench(c, d)), 4, "a,b,c,d"), check=absent(out)),
        Case("test: no valid first box", lambda c, d: E(c, out(c, d), root=bench(c, d)), "synth_001",
             setup=lambda c, d: bad_line(anno(copy_bench(c, d)), 1, "NaN,NaN,NaN,NaN")),
        Case("test: another run's folder", lambda c, d: [*E(c, Path(shutil.copytree(c.asset("results") / "tiny",
                                                                                  d / "o"))), "--int-boxes"],
             "different run"),
        Case("test: full disk", full_disk, "the disk is full", mount=True, clean=lambda c, d: [d / "disk"]),
        Case("test: SIGKILL with --workers 2", None, "", kind="custom", run=sigkill_workers),
    ]


def _eval_cases() -> list[Case]:
    def Ev(*extra: str, results: Callable[[Ctx, Path], Path] | None = None) -> Argv:  # noqa: N802
        return lambda c, d: ["eval", str((results or (lambda c, d: c.asset("results") / "tiny"))(c, d)),
                             "--dataset", "synthetic", "--root", str(c.root), *extra]

    res = lambda c, d: d / "res"  # noqa: E731
    copy = lambda c, d: shutil.copytree(c.asset("results") / "tiny", d / "res")  # noqa: E731
    return [
        Case("eval: results folder missing", Ev(results=lambda c, d: d / "nope"), "nope"),
        Case("eval: result file missing", Ev(results=res), "synth_002.txt",
             setup=lambda c, d: (Path(copy(c, d)) / "synth_002.txt").unlink()),
        Case("eval: result file short", Ev(results=res), "synth_001.txt",
             setup=lambda c, d: keep_rows(Path(copy(c, d)) / "synth_001.txt", 5)),
        Case("eval: malformed result line", Ev(results=res), "synth_001.txt:2",
             setup=lambda c, d: bad_line(Path(copy(c, d)) / "synth_001.txt", 2, "1;2;x;4")),
        Case("eval: --plots is a file", lambda c, d: Ev("--plots", str(write(d / "p.png", "keep")))(c, d), "--plots",
             check=unchanged(lambda c, d: d / "p.png", b"keep")),
        Case("eval: --plots read-only", lambda c, d: Ev("--plots", str(c.tmpfs(d / "ro", read_only=True) / "p"))(c, d),
             "read-only", mount=True),
        Case("eval: another benchmark's root", lambda c, d: ["eval", str(c.asset("results") / "tiny"), "--dataset",
                                                              "uav123", "--root", str(c.root)],
             "no sequence of uav123"),
        Case("eval: unknown sequence", Ev("--sequences", "nope"), "nope"),
        Case("eval: unknown dataset", lambda c, d: ["eval", str(d), "--dataset", "uav999", "--root", str(d)],
             "uav999"),
    ]


def _energy_cases() -> list[Case]:
    res = lambda c, d: str(c.asset("results") / "tiny")  # noqa: E731
    return [
        Case("energy: results folder missing", lambda c, d: ["energy", str(d / "nope")], "nope"),
        Case("energy: not a test folder", lambda c, d: ["energy", str(d)], "run_info"),
        Case("energy: --output is a folder", lambda c, d: ["energy", res(c, d), "--output", str(d)], "--output"),
        Case("energy: --output read-only", lambda c, d: ["energy", res(c, d), "--output",
                                                         str(c.tmpfs(d / "ro", read_only=True) / "e.json")],
             "read-only", mount=True),
        Case("energy: --plots is a file", lambda c, d: ["energy", res(c, d), "--plots", str(write(d / "p", "k"))],
             "--plots", check=unchanged(lambda c, d: d / "p", b"k")),
        Case("energy: --dataset without --root", lambda c, d: ["energy", res(c, d), "--dataset", "synthetic"],
             "--root"),
        Case("energy: corrupt run_info.json", lambda c, d: ["energy", str(d / "res")], "run_info.json",
             setup=lambda c, d: write(Path(shutil.copytree(c.asset("results") / "tiny", d / "res")) / "run_info.json",
                                      "{not json")),
        Case("energy: --output full disk", lambda c, d: ["energy", res(c, d), "--output",
                                                         str(c.tmpfs(d / "disk", size="64k", free_bytes=0) / "e.json")],
             "the disk is full", mount=True, clean=lambda c, d: [d / "disk"]),
    ]


def _track_cases() -> list[Case]:
    Tr = track_args  # noqa: N806
    res = lambda c, d: d / "boxes.txt"  # noqa: E731

    def interrupt(c: Ctx, d: Path) -> tuple[str, int, str]:
        results = d / "boxes.txt"
        partial = Path(f"{results}.partial")
        proc = subprocess.Popen([sys.executable, "-m", "sbmvtrack.cli", *Tr(c, "--results", str(results),
                                                                          source=c.asset("long_frames"))],
                                cwd=c.work, env=c.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if partial.exists() and len(partial.read_text().splitlines()) >= 20:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        so, se = proc.communicate(timeout=60)
        kept = len(partial.read_text().splitlines()) if partial.exists() else 0
        ok = proc.returncode == 130 and kept >= 20 and not results.exists() and str(partial) in se
        return ("clear" if ok else "traceback" if "Traceback" in so + se else "unclear"), proc.returncode, se

    def mode_of_video(c: Ctx, d: Path) -> tuple[str, int, str]:
        out = d / "a.mp4"
        code, so, se = c.cli(*Tr(c, "--out", str(out)))
        mode = out.stat().st_mode & 0o777 if out.exists() else None
        umask = os.umask(0)
        os.umask(umask)
        ok = code == 0 and mode == 0o666 & ~umask
        return ("clear" if ok else "unclear"), code, f"mode {oct(mode) if mode else None}"

    frames = lambda c, d: d / "frames"  # noqa: E731
    return [
        Case("track: source missing", lambda c, d: Tr(c, source=d / "nope.mp4"), "nope.mp4"),
        Case("track: source is a text file", lambda c, d: Tr(c, source=write(d / "v.mp4", "text")), "v.mp4"),
        Case("track: empty folder", lambda c, d: Tr(c, source=Path(tempfile.mkdtemp(dir=d))), "no .jpg"),
        Case("track: --results is a folder", lambda c, d: Tr(c, "--results", str(d)), "--results"),
        Case("track: --results read-only", lambda c, d: Tr(c, "--results", str(c.tmpfs(d / "ro", read_only=True)
                                                                              / "b.txt")), "read-only", mount=True),
        Case("track: --results on a full disk", lambda c, d: Tr(c, "--results", str(c.tmpfs(d / "disk", size="64k",
                                                                                           free_bytes=0) / "b.txt")),
             "the disk is full", mount=True, check=absent(lambda c, d: d / "disk" / "b.txt")),
        Case("track: --threads -2", lambda c, d: Tr(c, "--threads", "-2"), "--threads"),
        Case("track: --init -5,10,30,30", lambda c, d: ["track", str(c.seq_frames()), "--init", "-5,10,30,30",
                                                        "--checkpoint", str(c.asset("tiny.pt"))], "outside the first"),
        Case("track: --init 1,2,3", lambda c, d: Tr(c, init="1,2,3"), "--init"),
        Case("track: --init zero width", lambda c, d: Tr(c, init="1,2,0,4"), "--init"),
        Case("track: --init outside", lambda c, d: Tr(c, init="630,350,30,30"), "outside the first frame"),
        Case("track: --fps -5", lambda c, d: Tr(c, "--fps", "-5", "--out", str(d / "a.mp4")), "--fps"),
        Case("track: --device cuda", lambda c, d: Tr(c, "--device", "cuda"), "--device cuda"),
        Case("track: --out unknown container", lambda c, d: Tr(c, "--out", str(d / "a.xyz")), "a.xyz"),
        Case("track: --out is a folder", lambda c, d: Tr(c, "--out", str(d)), "--out"),
        Case("track: --results same as --out", lambda c, d: Tr(c, "--out", str(d / "x.mp4"), "--results",
                                                               str(d / "x.mp4")), "same file"),
        Case("track: truncated frame in a folder", lambda c, d: Tr(c, "--results", str(res(c, d)), source=frames(c, d)),
             "000005.jpg (truncated JPEG", kind="warning",
             setup=lambda c, d: truncate(copy_frames(c, d) / "000005.jpg")),
        Case("track: garbage frame in a folder", lambda c, d: Tr(c, "--results", str(res(c, d)), source=frames(c, d)),
             "000005.jpg (corrupt", kind="warning",
             setup=lambda c, d: (copy_frames(c, d) / "000005.jpg").write_bytes(b"\xff\xd8garbage\xff\xd9")),
        Case("track: frame missing from a folder", lambda c, d: Tr(c, "--results", str(res(c, d)),
                                                                   source=frames(c, d)),
             "frame number(s) missing", kind="warning", setup=lambda c, d: (copy_frames(c, d) / "000004.jpg").unlink()),
        Case("track: first frame broken", lambda c, d: Tr(c, "--results", str(res(c, d)), source=frames(c, d)),
             "000001.jpg", setup=lambda c, d: truncate(copy_frames(c, d) / "000001.jpg"), check=absent(res)),
        Case("track: frames of different sizes", lambda c, d: Tr(c, source=frames(c, d)), "000002.jpg",
             setup=lambda c, d: shutil.copyfile(c.seq_frames(c.root, "synth_002") / "000001.jpg",
                                                copy_frames(c, d) / "000002.jpg")),
        Case("track: malicious checkpoint", lambda c, d: Tr(c, ckpt=c.asset("evil.pt")), "holds pickled code"),
        Case("track: checkpoint of another config", lambda c, d: Tr(c, "--config", c.tiny, ckpt=c.asset("other.pt")),
             "it was trained with model.embed_dims"),
        Case("track: checkpoint missing", lambda c, d: Tr(c, ckpt=d / "none.pt"), "none.pt"),
        Case("track: unknown backend", lambda c, d: Tr(c, "--backend", "tensorrt"), "--backend"),
        Case("track: interrupted keeps its boxes", None, "", kind="custom", run=interrupt),
        Case("track: annotated video file mode", None, "", kind="custom", run=mode_of_video),
    ]


def _export_cases() -> list[Case]:
    return [
        Case("export: checkpoint missing", lambda c, d: ["export", str(d / "none.pt"), "--onnx", str(d / "m.onnx")],
             "none.pt"),
        Case("export: --onnx is a folder", lambda c, d: ["export", str(c.asset("tiny.pt")), "--onnx", str(d)],
             "--onnx"),
        Case("export: malicious checkpoint", lambda c, d: ["export", str(c.asset("evil.pt")), "--onnx",
                                                           str(d / "m.onnx")], "holds pickled code"),
    ]


def _cli_cases() -> list[Case]:
    return [
        Case("cli: unknown command", lambda c, d: ["fly"], "invalid choice"),
        Case("cli: no command", lambda c, d: [], "required"),
        Case("cli: data without a subcommand", lambda c, d: ["data"], "required"),
    ]


def all_cases() -> list[Case]:
    return [*_profile_cases(), *_verify_cases(), *_synth_cases(), *_train_cases(), *_test_cases(), *_eval_cases(),
            *_energy_cases(), *_track_cases(), *_export_cases(), *_cli_cases()]


# ----------------------------------------------------------------------------------------------
# Running and judging
# ----------------------------------------------------------------------------------------------


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("error:") or ": error: " in line]


def classify_error(code: int, stdout: str, stderr: str, expected: int, needle: str) -> str:
    if "Traceback" in stdout + stderr:
        return "traceback"
    lines = error_lines(stderr)
    return "clear" if code == expected and len(lines) == 1 and needle in lines[0] else "unclear"


def judge(case: Case, ctx: Ctx, d: Path) -> tuple[str, int, str]:
    if case.run is not None:
        return case.run(ctx, d)
    code, out, err = ctx.cli(*case.argv(ctx, d))
    needle = case.needle(ctx, d) if callable(case.needle) else case.needle
    if "Traceback" in out + err:
        return "traceback", code, err
    if case.kind == "error":
        return classify_error(code, out, err, case.code, needle), code, err
    if case.kind == "report":
        return ("clear" if code == case.code and needle in out + err else "unclear"), code, out + err
    warned = [line for line in err.splitlines() if line.startswith("warning:") and needle in line]
    return ("clear" if code == 0 and warned else "unclear"), code, err


def leftovers(folder: Path) -> list[str]:
    """Temp files of an atomic write, or .partial files, that a finished command left behind."""
    if not folder.exists():
        return []
    return [str(p) for p in folder.rglob("*") if p.is_file() and p.name != ".filler"
            and ((p.name.startswith(".") and ".tmp" in p.name) or p.name.endswith(".partial"))]


def digest(folder: Path) -> dict[str, str]:
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def run_case(case: Case, ctx: Ctx, index: int) -> dict:
    d = ctx.work / "cases" / f"{index:03d}"
    d.mkdir(parents=True)
    record = {"case": case.name}
    if case.mount and not ctx.can_mount:
        return {**record, "status": "not_run", "why": "needs root and tmpfs mounts"}
    try:
        if case.setup is not None:
            case.setup(ctx, d)
        status, code, text = judge(case, ctx, d)
        lost = [case.check(ctx, d)] if case.check else []
        for folder in case.clean(ctx, d) if case.clean else []:
            lost.extend(leftovers(folder))
        lost = [x for x in lost if x]
    except subprocess.TimeoutExpired:
        status, code, text, lost = "unclear", None, f"timed out after {TIMEOUT} s", []
    finally:
        ctx.unmount_all()
    last = [line for line in text.splitlines() if line.strip()][-3:]
    return {**record, "status": status, "code": code, "answer": " | ".join(last)[:400], "lost": lost}


def main() -> int:
    from sbmvtrack.foundation.runtime import set_threads

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repo", default=str(REPO), help="checkout whose sbmvtrack runs the cases")
    parser.add_argument("--keep", action="store_true", help="keep the work folder (printed)")
    parser.add_argument("--only", default=None, help="run the cases whose name contains this")
    args = parser.parse_args()
    repo = Path(args.repo).resolve()
    work = Path(tempfile.mkdtemp(prefix="sbmvtrack-sweep-"))
    env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1", "SBMVTRACK_LOG_DIR": str(work / "logs")}
    ctx = Ctx(repo, work, env, can_mount=_check_mounts(work))
    set_threads(1)
    start = time.perf_counter()
    try:
        build_assets(ctx)
        before = digest(work / "assets")
        cases = [c for c in all_cases() if args.only is None or args.only in c.name]
        records = [run_case(case, ctx, i) for i, case in enumerate(cases)]
        after = digest(work / "assets")
        changed = sorted(p for p in before if after.get(p) != before[p])
    finally:
        ctx.unmount_all()
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    counts = {s: sum(r["status"] == s for r in records) for s in ("clear", "traceback", "unclear", "not_run")}
    by_command: dict[str, dict[str, int]] = {}
    for r in records:
        entry = by_command.setdefault(r["case"].split(":")[0], {"tried": 0, "clear": 0})
        if r["status"] != "not_run":
            entry["tried"] += 1
            entry["clear"] += r["status"] == "clear"
    losses = sum(bool(r.get("lost")) for r in records) + len(changed)
    print(json.dumps({
        "repo": str(repo), "host": host_stamp(), "cases": len(records), "tried": len(records) - counts["not_run"],
        "clear": counts["clear"], "tracebacks": counts["traceback"], "unclear": counts["unclear"],
        "losses": losses, "not_run": counts["not_run"], "shared_assets_changed": changed,
        "by_command": by_command, "seconds": round(time.perf_counter() - start, 1),
        "problems": [r for r in records if r["status"] not in ("clear", "not_run") or r.get("lost")],
        "work": str(work) if args.keep else None,
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
