"""Run a benchmark's measurement on the code of another git revision, side by side with this tree.

``baseline_tree(ref)`` extracts ``sbmvtrack/`` of ``ref`` (``git archive``) into a temp folder; a
child process with that folder first on ``PYTHONPATH`` then imports the old package, in the same run
and on the same machine as the current one. Children print one JSON object on their last line.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

try:  # a --baseline child runs older code, which may predate the thread policy
    from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy
except ImportError:
    apply_policy = set_wait_policy = None
if set_wait_policy is not None:
    set_wait_policy()  # torch's OpenMP runtime reads the wait policy once, when torch loads it

REPO = Path(__file__).resolve().parents[1]


def baseline_tree(ref: str, dest: Path, repo: Path = REPO) -> Path:
    """``sbmvtrack/`` as it is at ``ref`` under ``dest``; returns ``dest``."""
    data = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", ref, "sbmvtrack"],
                          check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")
    return dest


def revision(ref: str = "HEAD", repo: Path = REPO) -> str:
    return subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", ref], check=True, capture_output=True,
                          text=True).stdout.strip()


def run_child(script: Path, args: list[str], code_root: Path) -> dict:
    """``python script args`` importing ``sbmvtrack`` from ``code_root``; its last stdout line as JSON."""
    env = {**os.environ, "PYTHONPATH": str(code_root)}
    done = subprocess.run([sys.executable, str(script), *args], env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{script.name} {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])
