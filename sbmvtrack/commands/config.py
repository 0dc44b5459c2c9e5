"""``sbmvtrack config show SOURCE``: the resolved config of a YAML file (its ``base:`` chain, a model preset
and ``--set`` overrides applied) or the one stored in a checkpoint or run folder, as the trainer saves it.
``--changed`` lists only the dotted keys whose values differ from the defaults: what makes the config
this config."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sbmvtrack.foundation.config.coerce import flatten, to_dict
from sbmvtrack.foundation.config.loading import load_config, with_overrides
from sbmvtrack.foundation.config.schema import Config

CHECKPOINT_SUFFIXES = (".pt", ".pth")


@dataclass(frozen=True)
class ShowOptions:
    source: Path  # a YAML config, a checkpoint or a run folder
    overrides: list[str] = field(default_factory=list)  # --set KEY=VALUE
    changed: bool = False


def resolved_config(source: Path, overrides: list[str]) -> Config:
    """The config a YAML file resolves to, or the one a checkpoint (or run folder) was trained with."""
    if source.is_dir() or source.suffix in CHECKPOINT_SUFFIXES:
        from sbmvtrack.models.checkpoint import checkpoint_config  # imports torch: only for checkpoints

        return with_overrides(checkpoint_config(source), overrides, f"{source} + --set")
    return load_config(source, overrides)


def changed_keys(cfg: Config) -> dict[str, Any]:
    """The dotted keys of ``cfg`` whose values differ from those of ``Config()``."""
    defaults = flatten(to_dict(Config()))
    return {k: v for k, v in flatten(to_dict(cfg)).items() if defaults.get(k, object()) != v}


def show(opts: ShowOptions) -> int:
    cfg = resolved_config(opts.source, opts.overrides)
    tree = changed_keys(cfg) if opts.changed else to_dict(cfg)
    print(yaml.safe_dump(tree, sort_keys=False), end="")
    return 0
