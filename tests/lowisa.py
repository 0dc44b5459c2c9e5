"""``python -m tests.lowisa [pytest args]``: pytest under the lower dispatch level of tests/dispatch.py.

The variables are read when torch, oneDNN, numpy and OpenCV load, so they must be in the environment
before the interpreter starts: this replaces itself with a fresh ``python -m pytest`` that has them
(xdist workers and the subprocesses tests start inherit them). ``make test-lowisa`` runs it.
"""

from __future__ import annotations

import os
import sys

from tests.dispatch import lower_dispatch_environ

# Set for the run; tests/conftest.py then also turns off OpenCV's optimized (dispatched) code paths.
LOWISA_FLAG = "SBMVTRACK_LOWISA"


def main() -> None:
    env = {**lower_dispatch_environ(), LOWISA_FLAG: "1"}
    os.execve(sys.executable, [sys.executable, "-m", "pytest", *sys.argv[1:]], env)


if __name__ == "__main__":
    main()
