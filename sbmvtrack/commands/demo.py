"""``sbmvtrack demo``: data, training, validation, test, evaluation and report on the embedded default
data (the pipeline is :mod:`sbmvtrack.apps.demo`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.apps.demo import default_config_path, run_demo
from sbmvtrack.apps.experiments import FULL, SMOKE


@dataclass(frozen=True)
class DemoOptions:
    output: Path = Path("runs/demo")
    smoke: bool = False  # a seconds-long run at a tiny setting (tests)
    config: Path | None = None  # default configs/demo.yaml
    readme: Path | None = None  # maintainers: also publish the summary into this README
    threads: int | None = None
    from_scratch: bool = False  # also train the tiny network here (its fixed steps) and report it


def demo(opts: DemoOptions) -> int:
    run_demo(opts.output, SMOKE if opts.smoke else FULL, opts.config or default_config_path(), opts.readme,
             from_scratch=opts.from_scratch)
    return 0
