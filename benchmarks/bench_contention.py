"""Tracking FPS and training-step time on a shared CPU, quiet and beside a bounded background load,
for three thread policies side by side in one run. Prints one JSON object.

The load is a separate torch process running a matmul loop on ``--load-threads`` threads; it exits by
itself after ``--load-seconds`` and is stopped after each measurement. Quiet and loaded are measured in
*the same run*, alternating: the load is paused (SIGSTOP) and resumed (SIGCONT) every few frames /
every training step, so slow drift in what else runs on the machine hits both sides alike. A frame
or step that straddles a switch is not counted.

Policies (each measured in a fresh process, so the OpenMP runtime reads its wait variables at load):

- ``default``: what every ``sbmvtrack`` command does (:func:`sbmvtrack.foundation.runtime.apply_policy`: passive
  wait, threads = the cores of the affinity mask, loader workers single-threaded, the main process
  leaving them a core each);
- ``old``: the behaviour before it, forced through the user's environment: ``OMP_WAIT_POLICY=ACTIVE``,
  torch's default thread count (all cores), the main process keeping them beside loader workers;
- ``threads_1``: the default policy with ``--threads 1``.

Tracking: what ``sbmvtrack track`` runs: ``build_backend(model, "eager")`` (which, under the default
policy, measures 1 thread against all cores when it is built and keeps the faster), then
``OnlineTracker.track`` with rate recording on, the tiny config at random init, seeded synthetic
480x360 frames.

Task ``threads`` (the thread-count default): each child runs with the load *either* running for its
whole life (its build-time measurement included) *or* paused for its whole life, for the policies
``default``, ``threads_1`` and ``threads_all`` (``--threads`` = the cores), in rounds that interleave
the policies and phases. It reports ``default / threads_1`` beside the load and ``default / the
faster of threads_1 and threads_all`` without it, with the thread count each default child chose.

Training: the real trainer
(:func:`sbmvtrack.training.trainer.train`, batch 16, the tiny config's DataLoader workers) on a
small synthetic training set; the first step (which starts the workers) is not timed.
``kept`` = loaded speed / quiet speed. The quiet phases share the machine with whatever else runs on
it: read the ratios and the load averages, not the absolute numbers.

    python benchmarks/bench_contention.py [--track-seconds 24] [--train-pairs 4] [--load-threads 2]
    python benchmarks/bench_contention.py --tasks threads --track-seconds 8 [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sbmvtrack.data.synthetic.writer import BenchmarkPlan

# Only the standard library at the top: a measuring child applies its thread policy before torch loads.
REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "sbmvtrack_tiny.yaml"
FRAME_SIZE = (480, 360)
BATCH = 16
POLICY_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME", "KMP_LIBRARY", "OMP_NUM_THREADS",
               "MKL_NUM_THREADS", "LOCAL_WORLD_SIZE")


def clean_env(extra: dict[str, str]) -> dict[str, str]:
    """This process's environment without any thread / wait setting, plus ``extra``."""
    return {**{k: v for k, v in os.environ.items() if k not in POLICY_VARS}, **extra}


def policies(cores: int, extra: bool = False) -> dict[str, dict]:
    """name -> child environment, ``--threads``, whether sbmvtrack's policy runs, and the main process's
    threads beside loader workers (None: as the policy decides)."""
    out = {
        "default": {"env": {}, "threads": None, "policy": True, "main_threads": None},
        "old": {"env": {"OMP_WAIT_POLICY": "ACTIVE"}, "threads": cores, "policy": False, "main_threads": cores},
        "threads_1": {"env": {}, "threads": 1, "policy": True, "main_threads": None},
        "threads_all": {"env": {}, "threads": cores, "policy": True, "main_threads": None},
    }
    if extra:  # passive wait, but the main process keeps every core beside its loader workers
        out["passive_main_all_cores"] = {"env": {}, "threads": None, "policy": True, "main_threads": cores}
    return out


# ---------------------------------------------------------------------------------------------
# Children (each a fresh interpreter)
# ---------------------------------------------------------------------------------------------


def child_setup(threads: int | None, policy: bool) -> dict:
    """The thread policy of the run: sbmvtrack's (as at the CLI entry), or the old one (no policy)."""
    if policy:
        from sbmvtrack.foundation.runtime import apply_policy

        return apply_policy(threads).to_dict()
    import torch

    from sbmvtrack.foundation.runtime import set_threads

    if threads:
        set_threads(threads)
    return {"threads": torch.get_num_threads(), "wait": {"OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY")},
            "threads_from": "old behaviour (no policy)"}


def child_track(seconds: float, progress: Path) -> dict:
    """Track for ``seconds``, appending each frame's (start, end) monotonic time to ``progress``."""
    import torch

    from sbmvtrack.foundation.config.loading import load_config
    from sbmvtrack.models import build_model
    from sbmvtrack.tracking.backends import build_backend
    from sbmvtrack.tracking.online import OnlineTracker
    from sbmvtrack.tracking.speed import synthetic_clip

    torch.manual_seed(0)
    cfg = load_config(CONFIG)
    model = build_model(cfg.model).eval()
    clip, box = synthetic_clip(size=FRAME_SIZE)
    backend = build_backend(model, "eager")  # as `sbmvtrack track` builds it: the threads are settled here
    tracker = OnlineTracker(backend, cfg.tracker, cfg.model, record_rates=True)
    tracker.init(clip[0], box)
    for i in range(3):  # warm-up
        tracker.track(clip[1 + i % (len(clip) - 1)])
    end, i = time.monotonic() + seconds, 0
    with open(progress, "w", encoding="utf-8") as log:
        while time.monotonic() < end:
            t0 = time.monotonic()
            tracker.track(clip[1 + i % (len(clip) - 1)])
            log.write(f"{t0} {time.monotonic()}\n")
            log.flush()
            i += 1
    return {"torch_threads": torch.get_num_threads(), "threads_choice": backend.threads_choice}


def child_train(data: Path, steps: int, run_dir: Path, main_threads: int | None, out: dict, out_path: Path) -> None:
    """The real trainer for ``steps`` steps (its log, one line per step, is the parent's progress file)."""
    import torch

    from sbmvtrack.foundation.config.loading import load_config
    from sbmvtrack.foundation.runtime import set_threads
    from sbmvtrack.training.components import build_components
    from sbmvtrack.training.trainer import train

    def components(*a):
        built = build_components(*a)
        if main_threads:  # the old behaviour: the main process kept its threads beside the workers
            set_threads(main_threads)
        out.update({"torch_threads_main": torch.get_num_threads(), "workers": built.loader.num_workers})
        out_path.write_text(json.dumps(out))  # now: the parent may stop this run before it ends
        return built

    cfg = load_config(CONFIG, [
        f"data.datasets=[{{name: got10k, root: '{data}', split: train}}]", f"data.pairs_per_epoch={BATCH * steps}",
        f"train.batch_size={BATCH}", "train.epochs=1", f"train.max_steps={steps}", "train.log_every=1",
        "train.ckpt_every_epochs=0", "train.ckpt_every_minutes=0"])
    train(cfg, run_dir, factory=components)


def child_load(threads: int, seconds: float) -> None:
    """The background job: a torch matmul loop on ``threads`` threads for ``seconds`` (then it exits)."""
    import torch

    from sbmvtrack.foundation.runtime import set_threads

    set_threads(threads)
    a = torch.randn(384, 384)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        a = torch.tanh(a @ a)


def run_child(args: argparse.Namespace) -> None:
    if args.child == "load":
        child_load(args.load_threads, args.load_seconds)
        return
    out = {"policy": child_setup(args.threads, not args.no_policy)}
    if args.child == "track":
        out.update(child_track(args.track_seconds, Path(args.progress)))
        Path(args.child_out).write_text(json.dumps(out))
    else:
        child_train(Path(args.data), 1 + 2 * args.train_pairs, Path(args.run_dir), args.main_threads, out,
                    Path(args.child_out))


# ---------------------------------------------------------------------------------------------
# Parent
# ---------------------------------------------------------------------------------------------


class Load:
    """The background process, paused (quiet) or running (loaded); remembers when it switched."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(argv, env=clean_env({}))
        time.sleep(2.0)  # torch imported, the loop running
        self.running = True
        self.switches: list[tuple[float, bool]] = []
        self.set(False)

    def set(self, running: bool) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGCONT if running else signal.SIGSTOP)
        self.running = running
        self.switches.append((time.monotonic(), running))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        self.proc.kill()  # SIGKILL also ends a stopped process
        self.proc.wait()

    def phase_of(self, start: float, end: float) -> bool | None:
        """Whether the load ran over all of [start, end]; None when it switched in between."""
        state = None
        for t, running in self.switches:
            if t <= start:
                state = running
            elif t < end:
                return None
        return state


def _lines(path: Path) -> list[str]:
    """The complete lines of a file another process is appending to (not a half-written last one)."""
    if not path.is_file():
        return []
    return path.read_text(encoding="utf-8").split("\n")[:-1]


def drive(child: subprocess.Popen, load: Load, progress: Path, every_units: int, every_s: float, skip: int,
          deadline_s: float) -> tuple[list[tuple[float, str]], bool]:
    """Switch the load every ``every_units`` new progress lines and ``every_s`` seconds (after ``skip``
    lines) until the child ends or ``deadline_s`` passes (then it is stopped). Returns the progress
    lines with the time each was seen, and whether the child was stopped."""
    seen: list[tuple[float, str]] = []
    last_switch, since_switch = time.monotonic(), 0
    deadline = time.monotonic() + deadline_s
    while child.poll() is None:
        if time.monotonic() > deadline:
            os.killpg(child.pid, signal.SIGKILL)  # its own process group: its loader workers too
            child.wait()
            return seen, True
        lines = _lines(progress)
        now = time.monotonic()
        for line in lines[len(seen):]:
            seen.append((now, line))
            since_switch += 1
        if (len(seen) > skip and since_switch >= every_units and now - last_switch >= every_s
                and load.alive()):
            load.set(not load.running)
            last_switch, since_switch = time.monotonic(), 0
        time.sleep(0.005)
    for line in _lines(progress)[len(seen):]:
        seen.append((time.monotonic(), line))
    return seen, False


def track_result(seen: list[tuple[float, str]], load: Load) -> dict:
    frames = {False: [], True: []}
    for _, line in seen:
        start, end = (float(v) for v in line.split())
        phase = load.phase_of(start, end)
        if phase is not None:
            frames[phase].append(end - start)
    fps = {k: len(v) / sum(v) if v else None for k, v in frames.items()}
    return {"quiet_fps": fps[False], "loaded_fps": fps[True], "quiet_frames": len(frames[False]),
            "loaded_frames": len(frames[True])}


def train_result(seen: list[tuple[float, str]], load: Load, stopped: bool) -> dict:
    """Step k (k >= 2) ran in the phase set right after step k-1's log line was seen."""
    steps = {False: [], True: []}
    for (t_prev, _), (t_seen, line) in zip(seen, seen[1:], strict=False):
        phase = load.phase_of(t_prev + 0.02, t_seen)  # the switch follows line k-1 within a poll
        if phase is not None:
            steps[phase].append(BATCH / json.loads(line)["pairs_per_s"])
    med = {k: statistics.median(v) if v else None for k, v in steps.items()}
    out = {"quiet_step_s": med[False], "loaded_step_s": med[True], "quiet_steps": len(steps[False]),
           "loaded_steps": len(steps[True])}
    if stopped and seen:  # the step running at the time bound: at least this long
        out["unfinished_step_s_at_least"] = round(time.monotonic() - seen[-1][0], 1)
        out["unfinished_step_loaded"] = load.running
    return out


def measure(task: str, spec: dict, args: argparse.Namespace, tmp: Path, tag: str, fixed: bool | None = None) -> dict:
    """One measuring child beside the background load, which is switched on and off as it runs
    (``fixed`` True / False: running / paused for the child's whole life instead)."""
    from sbmvtrack.training.logger import LOG_NAME

    me = [sys.executable, str(Path(__file__).resolve())]
    out, run_dir, progress, errors = (tmp / f"{tag}{ext}" for ext in (".json", "_run", ".progress", ".err"))
    cmd = [*me, "--child", task, "--child-out", str(out), "--track-seconds", str(args.track_seconds),
           "--train-pairs", str(args.train_pairs), "--data", str(tmp / "synthetic" / "train"),
           "--run-dir", str(run_dir), "--progress", str(progress)]
    cmd += ["--threads", str(spec["threads"])] if spec["threads"] else []
    cmd += ["--main-threads", str(spec["main_threads"])] if spec["main_threads"] else []
    cmd += [] if spec["policy"] else ["--no-policy"]
    load = Load([*me, "--child", "load", "--load-threads", str(args.load_threads),
                 "--load-seconds", str(args.load_seconds)])
    if fixed:
        load.set(True)
    loadavg = os.getloadavg()[0]
    child = None
    try:
        started = time.monotonic()
        with open(errors, "w", encoding="utf-8") as err_file:  # a file: a full pipe would block the child
            child = subprocess.Popen(cmd, env=clean_env(spec["env"]), stdout=subprocess.DEVNULL, stderr=err_file,
                                     start_new_session=True)
        if fixed is not None:
            seen, stopped = drive(child, load, progress, 10**9, 10**9, 0, args.track_seconds + 120)
        elif task == "track":
            seen, stopped = drive(child, load, progress, 3, 1.5, 0, args.track_seconds + 120)
        else:  # alternate every step after the first
            seen, stopped = drive(child, load, run_dir / LOG_NAME, 1, 0.0, 1, args.train_deadline)
        covered = load.alive()  # the load outlived the measurement
        result = {**(track_result(seen, load) if task == "track" else train_result(seen, load, stopped))}
        wall = time.monotonic() - started
    finally:
        load.stop()
        if child is not None and child.poll() is None:  # the parent failed: end the run it started
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    if not stopped and child.returncode != 0:
        raise RuntimeError(f"{tag} failed (exit {child.returncode}):\n{errors.read_text()[-3000:]}")
    info = json.loads(out.read_text()) if out.is_file() else {"policy": None}  # stopped before it began
    result.update(info)
    result.update({"wall_s": round(wall, 1), "stopped_at_time_bound": stopped, "load_outlived_run": covered,
                   "load_switches": len(load.switches) - 1, "loadavg_1min_at_start": round(loadavg, 2)})
    return result


def kept(task: str, r: dict) -> float | None:
    if task == "track":
        return r["loaded_fps"] / r["quiet_fps"] if r["loaded_fps"] and r["quiet_fps"] else None
    return r["quiet_step_s"] / r["loaded_step_s"] if r["loaded_step_s"] and r["quiet_step_s"] else None


def threads_task(args: argparse.Namespace, cores: int, tmp: Path) -> dict:
    """The thread-count default: fixed-phase children, policies and phases interleaved over rounds."""
    specs = {k: v for k, v in policies(cores).items() if k in ("default", "threads_1", "threads_all")}
    runs: dict[str, dict[str, list[dict]]] = {ph: {p: [] for p in specs} for ph in ("loaded", "quiet")}
    for r in range(args.rounds):
        for phase in ("loaded", "quiet"):
            order = list(specs.items()) if r % 2 == 0 else list(specs.items())[::-1]  # no policy always first
            for policy, spec in order:
                print(f"[bench_contention] threads round {r} {phase} {policy}", file=sys.stderr, flush=True)
                res = measure("track", spec, args, tmp, f"threads_{r}_{phase}_{policy}", fixed=phase == "loaded")
                key = "loaded_fps" if phase == "loaded" else "quiet_fps"
                runs[phase][policy].append({"fps": res[key], "frames": res[f"{phase}_frames"],
                                            "threads_choice": res.get("threads_choice"),
                                            "torch_threads": res.get("torch_threads"),
                                            "loadavg_1min_at_start": res["loadavg_1min_at_start"]})
    fps = {ph: {p: statistics.median(x["fps"] for x in v) for p, v in by.items()} for ph, by in runs.items()}

    def per_round(phase: str, others: tuple[str, ...]) -> list[float]:
        """default / the best of ``others`` within each round (the children of a round ran back to back)."""
        return [runs[phase]["default"][r]["fps"] / max(runs[phase][o][r]["fps"] for o in others)
                for r in range(args.rounds)]

    loaded_rounds, quiet_rounds = per_round("loaded", ("threads_1",)), per_round("quiet", ("threads_1", "threads_all"))
    return {
        "phases": "loaded: the load runs for the child's whole life (build included); quiet: paused throughout",
        "rounds": args.rounds, "track_seconds_per_child": args.track_seconds,
        "median_fps": fps,
        "loaded_default_over_threads_1": fps["loaded"]["default"] / fps["loaded"]["threads_1"],
        "quiet_default_over_faster": fps["quiet"]["default"] / max(fps["quiet"]["threads_1"],
                                                                   fps["quiet"]["threads_all"]),
        "per_round": {"loaded_default_over_threads_1": loaded_rounds, "quiet_default_over_faster": quiet_rounds},
        "median_of_rounds": {"loaded_default_over_threads_1": statistics.median(loaded_rounds),
                             "quiet_default_over_faster": statistics.median(quiet_rounds)},
        "default_chose": [x["threads_choice"]["threads"] if x["threads_choice"] else None
                          for ph in ("loaded", "quiet") for x in runs[ph]["default"]],
        "targets": {"loaded_default_over_threads_1": ">= 0.80", "quiet_default_over_faster": ">= 0.95"},
        "runs": runs,
    }


def run_parent(args: argparse.Namespace) -> dict:
    from sbmvtrack.data.synthetic import generate_synthetic
    from sbmvtrack.foundation.runtime import available_cores, openmp_runtime
    from sbmvtrack.foundation.timing import host_stamp

    cores = available_cores()
    result = {"benchmark": "contention", "cores": cores, "openmp": openmp_runtime(), "config": "sbmvtrack_tiny",
              "load": f"separate torch process: matmul loop, {args.load_threads} threads, at most "
                      f"{args.load_seconds:.0f} s; paused / resumed in alternation during each measurement",
              "frame_size": list(FRAME_SIZE), "train_batch": BATCH,
              "kept": "loaded speed / quiet speed (FPS, or 1 / median seconds per step)",
              "loadavg_at_start": [round(x, 2) for x in os.getloadavg()], "host": host_stamp(0)}
    with tempfile.TemporaryDirectory(prefix="bench_contention_") as name:
        tmp = Path(name)
        if "train" in args.tasks:
            plan = BenchmarkPlan(n_train=6, n_test=0, seed=0, train_frames=40)
            generate_synthetic(tmp / "synthetic", plan, workers=1)
        for task in args.tasks:
            if task == "threads":
                result[task] = threads_task(args, cores, tmp)
                continue
            result[task] = {}
            for policy, spec in policies(cores, args.extra_policy).items():
                if (args.policies and policy not in args.policies) or (not args.policies and policy == "threads_all"):
                    continue
                print(f"[bench_contention] {task} {policy}", file=sys.stderr, flush=True)
                r = measure(task, spec, args, tmp, f"{task}_{policy}")
                r["kept"] = kept(task, r)
                result[task][policy] = {k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}
    result["loadavg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    return result


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--track-seconds", type=float, default=24.0, help="tracking time per policy (both phases)")
    p.add_argument("--train-pairs", type=int, default=4, help="quiet + loaded training-step pairs per policy")
    p.add_argument("--train-deadline", type=float, default=150.0, help="a training run is stopped after this")
    p.add_argument("--load-threads", type=int, default=2, help="threads of the background matmul loop")
    p.add_argument("--load-seconds", type=float, default=300.0, help="lifetime bound of the background load")
    p.add_argument("--tasks", nargs="+", default=["track", "train"], choices=["track", "train", "threads"])
    p.add_argument("--rounds", type=int, default=2, help="task threads: rounds over (phase x policy)")
    p.add_argument("--policies", nargs="+", default=None, help="only these policies (default: all)")
    p.add_argument("--extra-policy", action="store_true",
                   help="also 'passive_main_all_cores': passive wait, the main process keeping every core "
                        "beside its loader workers")
    # internal: the measuring and loading children
    p.add_argument("--child", choices=["track", "train", "load"], default=None, help=argparse.SUPPRESS)
    p.add_argument("--child-out", default=None, help=argparse.SUPPRESS)
    p.add_argument("--progress", default=None, help=argparse.SUPPRESS)
    p.add_argument("--threads", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--main-threads", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--no-policy", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--data", default=None, help=argparse.SUPPRESS)
    p.add_argument("--run-dir", default=None, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main() -> None:
    args = parse_args()
    if args.child:
        run_child(args)
        return
    print(json.dumps(run_parent(args), indent=1))


if __name__ == "__main__":
    main()
