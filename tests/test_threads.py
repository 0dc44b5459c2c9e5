"""Thread and wait policy (sbmvtrack.foundation.runtime): the CLI sets a passive OpenMP wait policy when the user
has none and keeps the user's; loader and runner workers run one thread; no process runs more threads
than its affinity mask holds. The CLI checks run `sbmvtrack profile` in subprocesses with a controlled
environment, since the OpenMP runtime reads its variables once, when torch loads it."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import torch

from sbmvtrack.data.loader import LoaderSettings, build_train_loader
from sbmvtrack.evaluation.runner import TrackingPool
from sbmvtrack.foundation import runtime

REPO = Path(__file__).resolve().parents[1]
TINY = str(REPO / "configs" / "sbmvtrack_tiny.yaml")
PROFILE = ["-m", "sbmvtrack.cli", "profile", TINY, "--json", "--runs", "0", "--tracking-frames", "0"]
THREAD_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME", "KMP_LIBRARY", "OMP_NUM_THREADS",
               "MKL_NUM_THREADS", "LOCAL_WORLD_SIZE", "OMP_DISPLAY_ENV")


def env_with(**extra: str) -> dict[str, str]:
    """This environment without any thread / wait variable, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    return {**env, **extra}


def profile_command(*extra: str, cpu: int | None = None) -> list[str]:
    """`sbmvtrack profile --json` in a fresh interpreter (pinned to one CPU when ``cpu`` is given)."""
    if cpu is None:
        return [sys.executable, *PROFILE, *extra]
    # set the mask, then exec the CLI: it starts with a one-core affinity mask
    pin = (f"import os, sys; os.sched_setaffinity(0, {{{cpu}}}); "
           "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])")
    return [sys.executable, "-c", pin, *PROFILE, *extra]


@pytest.fixture(scope="module")
def profiles() -> dict[str, tuple[dict, str]]:
    """Every CLI run of this module, started together (each pays a torch import): name -> (report, stderr).

    The wait policy does not depend on the thread count or the mask (runtime.apply_policy), so the user's
    ACTIVE policy and the one-core mask with --threads 4 share one run."""
    cpu = min(os.sched_getaffinity(0))
    runs = {
        "unset": (profile_command(), env_with(OMP_DISPLAY_ENV="VERBOSE")),
        "user_active_one_core_threads_4": (profile_command("--threads", "4", cpu=cpu),
                                           env_with(OMP_WAIT_POLICY="ACTIVE", OMP_DISPLAY_ENV="VERBOSE")),
        "user_spin_and_threads": (profile_command(),
                                  env_with(GOMP_SPINCOUNT="1234", OMP_NUM_THREADS="1", OMP_DISPLAY_ENV="VERBOSE")),
    }
    procs = {name: subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, (cmd, env) in runs.items()}
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=240)
        assert proc.returncode == 0, (name, stderr[-3000:])
        out[name] = (json.loads(stdout), stderr)
    return out


def libgomp_spin_count(stderr: str) -> str:
    """GOMP_SPINCOUNT as libgomp itself reports it at load (OMP_DISPLAY_ENV=VERBOSE): '0' passive,
    '300000' its default, '30000000000' active; the one unambiguous view of the wait policy in force."""
    lines = [ln for ln in stderr.splitlines() if ln.strip().startswith("GOMP_SPINCOUNT =")]
    assert len(lines) == 1, stderr[-2000:]
    return lines[0].split("=", 1)[1].strip().strip("'")


needs_libgomp = pytest.mark.skipif(runtime.openmp_runtime() != "libgomp",
                                   reason="reads libgomp's OMP_DISPLAY_ENV report; torch here ships another runtime")


# -- the CLI entry: wait policy -------------------------------------------------------------------


@needs_libgomp
def test_cli_sets_passive_wait_when_unset(profiles):
    report, stderr = profiles["unset"]
    assert libgomp_spin_count(stderr) == "0"  # the runtime torch loaded got it: set before the import
    policy = report["hardware"]["thread_policy"]
    assert policy["wait"] == {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"}
    assert policy["wait_from"] == "sbmvtrack" and policy["wait_applies"] == "this process and its workers"


@needs_libgomp
def test_cli_keeps_the_users_wait_policy(profiles):
    report, stderr = profiles["user_active_one_core_threads_4"]
    assert libgomp_spin_count(stderr) == "30000000000"  # ACTIVE as asked, no GOMP_SPINCOUNT=0 added
    policy = report["hardware"]["thread_policy"]
    assert policy["wait"] == {"OMP_WAIT_POLICY": "ACTIVE"} and policy["wait_from"] == "user"


@needs_libgomp
def test_cli_keeps_the_users_spin_count_and_thread_count(profiles):
    report, stderr = profiles["user_spin_and_threads"]
    assert libgomp_spin_count(stderr) == "1234"
    assert report["hardware"]["threads"] == 1
    assert report["hardware"]["thread_policy"]["threads_from"] == "OMP_NUM_THREADS=1 (user)"
    assert report["hardware"]["thread_policy"]["threads_measured"] is False  # the user's count is kept


def test_wait_settings_never_override_the_user():
    assert runtime.wait_settings({}, "libgomp") == {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"}
    assert runtime.wait_settings({}, "libiomp5") == {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}
    assert runtime.wait_settings({}, "unknown") == {"OMP_WAIT_POLICY": "PASSIVE"}
    assert runtime.wait_settings({"OMP_WAIT_POLICY": "active"}, "libgomp") == {}
    assert runtime.wait_settings({"KMP_BLOCKTIME": "200"}, "libomp") == {"OMP_WAIT_POLICY": "PASSIVE"}
    env = {"GOMP_SPINCOUNT": "99"}
    assert runtime.set_wait_policy(env) == {"OMP_WAIT_POLICY": "PASSIVE"} and env["GOMP_SPINCOUNT"] == "99"


def test_detected_openmp_runtime_is_the_one_torch_loaded():
    maps = Path("/proc/self/maps")
    if not maps.is_file():
        pytest.skip("needs /proc/self/maps (Linux) to see which libraries are loaded")
    name = runtime.openmp_runtime()
    assert name != "unknown"
    loaded = {Path(line.split()[-1]).name for line in maps.read_text().splitlines() if "/" in line}
    assert any(lib.startswith(name + ".") or lib.startswith(name + "-") for lib in loaded), (name, sorted(loaded))


# -- threads: cores of the affinity mask, capped by --threads -------------------------------------


def test_threads_never_exceed_a_one_core_affinity_mask(profiles):
    hw = profiles["user_active_one_core_threads_4"][0]["hardware"]
    assert hw["threads"] == 1 and hw["thread_policy"]["cores"] == 1, hw
    assert hw["thread_policy"]["threads_measured"] is False


def test_cli_threads_default_to_the_cores_of_the_mask(profiles):
    hw = profiles["unset"][0]["hardware"]
    assert hw["threads"] == len(os.sched_getaffinity(0)) and hw["thread_policy"]["threads_from"] == "affinity mask"
    # No --threads and no user variable: a tracking backend measures 1 thread against these (test_backends).
    assert hw["thread_policy"]["threads_measured"] is (hw["threads"] > 1)


def test_intra_op_threads_rules():
    assert runtime.intra_op_threads(None, {}, 8) == (8, "affinity mask")
    assert runtime.intra_op_threads(3, {}, 8)[0] == 3
    assert runtime.intra_op_threads(16, {}, 8)[0] == 8  # --threads never beyond the mask
    assert runtime.intra_op_threads(None, {"OMP_NUM_THREADS": "3"}, 8)[0] is None  # torch reads the user's
    # torchrun: the cores split over the local ranks; its own OMP_NUM_THREADS=1 default is not the user's
    torchrun = {"LOCAL_WORLD_SIZE": "2", "OMP_NUM_THREADS": "1"}
    assert runtime.intra_op_threads(None, torchrun, 8)[0] == 4
    assert runtime.intra_op_threads(1, torchrun, 8)[0] == 1
    assert runtime.intra_op_threads(None, {"LOCAL_WORLD_SIZE": "2", "OMP_NUM_THREADS": "3"}, 8)[0] is None
    assert runtime.intra_op_threads(None, {"LOCAL_WORLD_SIZE": "4"}, 2)[0] == 1


# -- workers: one torch and one OpenCV thread each ------------------------------------------------


class _ThreadProbe(torch.utils.data.Dataset):
    """Items report the thread counts of the process that loads them."""

    def __len__(self) -> int:
        return 8

    def __getitem__(self, index: int) -> dict:
        torch_threads, cv2_threads = runtime.thread_counts()
        return {"torch": torch_threads, "cv2": cv2_threads, "pid": os.getpid()}


def test_dataloader_workers_run_one_thread_and_the_main_process_makes_room():
    cores = runtime.available_cores()
    torch.set_num_threads(cores)
    cv2.setNumThreads(cores)  # what a forked worker would inherit without its init hook
    try:
        loader = build_train_loader(_ThreadProbe(), LoaderSettings(batch_size=2, num_workers=2, seed=0))
        assert torch.get_num_threads() == max(1, cores - 2)  # workers + main <= cores
        assert cv2.getNumThreads() == 1  # what forked workers inherit (they must not reconfigure it)
        batches = list(loader)
    finally:
        cv2.setNumThreads(-1)
    assert {int(p) for b in batches for p in b["pid"]} - {os.getpid()}, "items were not loaded in workers"
    assert all(int(t) == 1 for b in batches for t in b["torch"])
    assert all(int(t) == 1 for b in batches for t in b["cv2"])


def test_runner_workers_run_one_thread():
    with TrackingPool(2) as pool:
        counts = [f.result(timeout=120) for f in [pool.submit(runtime.thread_counts) for _ in range(4)]]
    assert counts == [(1, 1)] * 4


def test_worker_threads_capped_by_the_mask():
    before = torch.get_num_threads()
    try:
        runtime.init_worker(64)
        assert runtime.thread_counts() == (runtime.available_cores(), 1)
    finally:
        torch.set_num_threads(before)
        cv2.setNumThreads(-1)


def test_cores_shared_with_workers_restores_the_main_threads():
    torch.set_num_threads(runtime.available_cores())
    with runtime.cores_shared_with(1) as inside:
        assert inside == max(1, runtime.available_cores() - 1) == torch.get_num_threads()
    assert torch.get_num_threads() == runtime.available_cores()


@pytest.mark.parametrize(("visible", "expected"), [(True, "cuda"), (False, "cpu")])
def test_auto_device_is_cuda_exactly_when_a_gpu_is_visible(monkeypatch, visible, expected):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: visible)
    assert runtime.resolve_auto_device("auto") == expected
    assert runtime.resolve_auto_device("cuda:1") == "cuda:1" and runtime.resolve_auto_device("cpu") == "cpu"


# -- one writer: only sbmvtrack/foundation/runtime.py sets a thread count ------------------------------------------

THREAD_WRITERS = {"set_num_threads", "set_num_interop_threads", "setNumThreads"}
WRITER_MODULE = REPO / "sbmvtrack" / "foundation" / "runtime.py"


def thread_writes(path: Path, root: Path = REPO) -> list[str]:
    """``path:line`` of every call of a thread-count setter (torch's or OpenCV's) in a source file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    return [f"{path.relative_to(root)}:{node.lineno}" for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in THREAD_WRITERS]


def test_the_thread_count_is_written_in_one_module():
    sources = sorted([*(REPO / "sbmvtrack").rglob("*.py"), *(REPO / "benchmarks").glob("*.py")])
    others = [w for p in sources if p != WRITER_MODULE for w in thread_writes(p)]
    assert others == [], f"thread counts are set only through sbmvtrack.foundation.runtime; found: {others}"
    assert len(thread_writes(WRITER_MODULE)) == 2  # torch's and OpenCV's, in its one writer


def test_the_scan_finds_a_second_writer(tmp_path):
    stray = tmp_path / "stray.py"
    stray.write_text("import cv2, torch\n\ndef f():\n    torch.set_num_threads(3)\n    cv2.setNumThreads(1)\n")
    assert thread_writes(stray, tmp_path) == ["stray.py:4", "stray.py:5"]


def test_profile_sets_threads_only_through_the_writer(tmp_path):
    """At run time too: `profile` with the count left open (it measures 1 thread against the cores), every
    torch.set_num_threads call comes from sbmvtrack/foundation/runtime.py."""
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import sys, traceback, torch\n"
        "callers = []\n"
        "real = torch.set_num_threads\n"
        "def spy(n):\n"
        "    callers.append(traceback.extract_stack(limit=2)[0].filename)\n"
        "    real(n)\n"
        "torch.set_num_threads = spy\n"
        "from sbmvtrack.cli import main\n"
        "code = main(sys.argv[1:])\n"
        "print('CALLERS', sorted(set(callers)), file=sys.stderr)\n"
        "sys.exit(code)\n")
    args = ["profile", TINY, "--json", "--runs", "2", "--tracking-frames", "2"]
    done = subprocess.run([sys.executable, str(probe), *args], capture_output=True, text=True, cwd=REPO,
                          env=env_with(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    line = next(ln for ln in done.stderr.splitlines() if ln.startswith("CALLERS"))
    callers = ast.literal_eval(line.split(" ", 1)[1])
    assert callers and all(Path(c).resolve() == WRITER_MODULE for c in callers), callers
