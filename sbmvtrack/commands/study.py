"""``sbmvtrack study CONFIG_DIR``: train and test the ablation variants of a study plan (the study is
:mod:`sbmvtrack.apps.study`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.apps.study.run import StudySettings, run_study


@dataclass(frozen=True)
class StudyOptions:
    config_dir: Path  # holds study.yaml and the ablation configs it names
    output: Path = Path("runs/study")
    seeds: int = 2  # training seeds per variant (0 .. N-1)
    jobs: int = 1  # (variant, seed) runs in parallel, 1 thread each
    only: str | None = None  # comma-separated variant keys (default: all)
    data: Path | None = None  # an existing synthetic benchmark folder (default: generate one)
    smoke: bool = False  # a seconds-long run at a tiny setting (tests)
    threads: int | None = None


def study(opts: StudyOptions) -> int:
    only = tuple(k for k in opts.only.split(",") if k) if opts.only else None
    run_study(opts.config_dir, opts.output, StudySettings(opts.seeds, opts.jobs, only, opts.data, opts.smoke))
    return 0
