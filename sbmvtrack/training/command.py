"""``sbmvtrack train``: the command line's side of training (config, device and run-folder checks)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sbmvtrack.checkpoint import CHECKPOINT_DIR
from sbmvtrack.config.errors import ConfigError
from sbmvtrack.config.loading import load_config
from sbmvtrack.training.trainer import train


def cmd_train(args: argparse.Namespace) -> int:
    """``sbmvtrack train CONFIG [--output DIR] [--resume] [--set k=v ...] [--paths FILE]``.

    The config, the device and the run folder are checked before anything is built; other errors
    (a bad dataset root, a broken checkpoint, a full disk) reach the command line's error boundary.
    """
    from sbmvtrack.preflight import check_device, check_output_dir

    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    run_dir = Path(args.output) if args.output else Path("runs") / cfg.name
    check_device(cfg.train.device, "train.device")
    check_output_dir(run_dir, "--output" if args.output else "run folder")
    try:
        train(cfg, run_dir, resume=args.resume, paths_file=args.paths)
    except KeyboardInterrupt:
        print(f"interrupted; the newest checkpoint in {run_dir / CHECKPOINT_DIR} is whole", file=sys.stderr)
        return 130
    return 0
