"""``sbmvtrack train CONFIG``: the config, device and run-folder checks, then the trainer."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.errors import Interrupted
from sbmvtrack.foundation.preflight import check_device, check_output_dir
from sbmvtrack.models.checkpoint import CHECKPOINT_DIR
from sbmvtrack.training.trainer import train as run_training


@dataclass(frozen=True)
class TrainOptions:
    config: Path
    output: Path | None = None  # default runs/<config name>
    resume: bool = False
    overrides: list[str] = field(default_factory=list)  # --set KEY=VALUE
    paths: Path | None = None  # YAML file mapping dataset names to roots
    threads: int | None = None  # set process-wide by the command line's thread policy


def train(opts: TrainOptions) -> int:
    """Everything the command line can check is checked before anything is built."""
    cfg = load_config(opts.config, opts.overrides)
    run_dir = opts.output or Path("runs") / cfg.name
    check_device(cfg.train.device, "train.device")
    check_output_dir(run_dir, "--output" if opts.output else "run folder")
    try:
        run_training(cfg, run_dir, resume=opts.resume, paths_file=opts.paths)
    except KeyboardInterrupt as err:
        raise Interrupted(f"interrupted; the newest checkpoint in {run_dir / CHECKPOINT_DIR} is whole") from err
    return 0
