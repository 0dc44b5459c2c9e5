"""The host stamp (sbmvtrack.foundation.timing.host_stamp) that every report and benchmark records: the CPU model from
/proc/cpuinfo, the dispatch-relevant ISA flags, torch's vectorization level and the dispatch variables in
force, the library versions and the seed; and a metrics.json block of the demo carries it."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import cv2
import numpy as np
import torch

from sbmvtrack.apps.demo import STATIC, evaluate
from sbmvtrack.apps.experiments import json_text
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.evaluation.baselines import write_static_baseline
from sbmvtrack.foundation.timing import DISPATCH_VARS, ISA_FLAGS, cpu_flags, hardware_stamp, host_stamp
from tests.evaluation.test_runner import write_uav123_layout

HOST_KEYS = {"cpu", "machine", "isa_flags", "cpu_capability", "dispatch_env", "torch", "opencv", "numpy", "python",
             "seed"}


def _proc_model_name() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            return next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), None)
    except OSError:
        return None


def test_host_stamp_fields():
    stamp = host_stamp(seed=7)
    assert set(stamp) == HOST_KEYS
    model = _proc_model_name()
    assert stamp["cpu"] == (model or platform.processor() or platform.machine()) and stamp["cpu"]
    flags = cpu_flags()
    assert stamp["isa_flags"] == [f for f in ISA_FLAGS if f in flags]  # in table order, only those present
    if platform.machine() == "x86_64" and sys.platform.startswith("linux"):
        assert "sse4_2" in stamp["isa_flags"]  # every x86-64 host this project runs on has it
    assert stamp["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert stamp["dispatch_env"] == {k: os.environ[k] for k in DISPATCH_VARS if k in os.environ}
    assert (stamp["torch"], stamp["opencv"], stamp["numpy"]) == (torch.__version__, cv2.__version__, np.__version__)
    assert stamp["seed"] == 7 and host_stamp()["seed"] is None
    assert json.loads(json.dumps(stamp, allow_nan=False)) == stamp


def test_hardware_stamp_is_the_host_stamp_and_the_thread_policy():
    stamp = hardware_stamp(torch.device("cpu"), seed=3)
    assert {k: stamp[k] for k in HOST_KEYS} == host_stamp(seed=3)
    assert stamp["threads"] == torch.get_num_threads() and stamp["device"] == "cpu" and "thread_policy" in stamp


def test_the_stamp_records_a_lowered_dispatch_level():
    """Under ATEN_CPU_CAPABILITY=default and a capped oneDNN the stamp says so: a result computed there is
    told apart from a native one."""
    env = {**os.environ, "ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "AVX2"}
    out = subprocess.run([sys.executable, "-c", "import json; from sbmvtrack.foundation.timing import host_stamp; "
                          "print(json.dumps(host_stamp(1)))"], env=env, capture_output=True, text=True, check=True)
    stamp = json.loads(out.stdout)
    assert stamp["cpu_capability"] == "DEFAULT"
    assert stamp["dispatch_env"]["ATEN_CPU_CAPABILITY"] == "default"
    assert stamp["dispatch_env"]["ONEDNN_MAX_CPU_ISA"] == "AVX2"


def test_a_metrics_block_records_the_host(tmp_path):
    root = write_uav123_layout(tmp_path / "test", {"seq_a": 5, "seq_b": 4})
    write_static_baseline(list(build_dataset("synthetic", root)), tmp_path / "results" / STATIC)
    host = host_stamp(seed=42)
    block = evaluate({STATIC: tmp_path / "results" / STATIC}, root, tmp_path / "report", "synthetic_test", host)
    stored = json.loads(json_text({"synthetic_test": block}))["synthetic_test"]  # as metrics.json stores it
    assert stored["host"] == host and set(stored["host"]) == HOST_KEYS and stored["host"]["seed"] == 42
    assert STATIC in stored["trackers"]
