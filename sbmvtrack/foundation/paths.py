"""The user's dataset-root file: dataset name -> root folder, kept outside the source tree.

A YAML mapping, for example::

    lasot: /data/LaSOT/LaSOTBenchmark
    got10k: /data/GOT-10k          # holds train/ val/ test/
    coco: /data/coco2017
    trackingnet: /data/TrackingNet
    synthetic_train: runs/demo/synth

It is found through ``--paths FILE`` or else the environment variable ``SBMVTRACK_PATHS``. A
dataset in a config with ``root: null`` takes its root from this file. Relative roots are taken
relative to the file's folder. The caller passes the dataset names it knows (the registry of
:mod:`sbmvtrack.data.datasets`), so that this module stays below the data package.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path

from sbmvtrack.foundation.config.loading import read_yaml
from sbmvtrack.foundation.errors import SbmvtrackError

ENV_VAR = "SBMVTRACK_PATHS"


class PathsError(SbmvtrackError, ValueError):
    """The paths file is missing or malformed, or it lacks a needed dataset; the message says which."""


def paths_file_location(paths_file: str | os.PathLike | None = None) -> Path | None:
    """The file given explicitly, else the one named by $SBMVTRACK_PATHS, else None."""
    if paths_file is not None:
        return Path(paths_file)
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else None


def load_paths(paths_file: str | os.PathLike | None = None, *, known: Collection[str]) -> dict[str, str]:
    """Read the paths file (see the module docstring); {} when there is none. A name outside
    ``known`` fails (a misspelt dataset would otherwise be silently unused)."""
    path = paths_file_location(paths_file)
    if path is None:
        return {}
    data = read_yaml(path, PathsError, f"paths file not found: {path}")
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise PathsError(f"{path}: expected a mapping 'dataset_name: /root/folder', got {type(data).__name__}")
    roots = {}
    for key, value in data.items():
        if key not in known:
            raise PathsError(f"{path}: unknown dataset '{key}' (known: {', '.join(known)})")
        if not isinstance(value, str) or not value:
            raise PathsError(f"{path}: the root of '{key}' must be a folder path, got {value!r}")
        root = Path(os.path.expanduser(value))
        roots[key] = str(root if root.is_absolute() else path.parent / root)
    return roots


def resolve_root(
    name: str, root: str | None, paths_file: str | os.PathLike | None = None, *, known: Collection[str]
) -> str:
    """``root`` if given, else the dataset's entry in the paths file (which may name only ``known`` datasets)."""
    if root:
        return root
    roots = load_paths(paths_file, known=known)
    if name in roots:
        return roots[name]
    where = paths_file_location(paths_file)
    hint = f"add '{name}: /path/to/root' to {where}" if where else f"pass --paths FILE or set ${ENV_VAR}"
    raise PathsError(f"dataset '{name}' has no root: set its 'root' in the config, or {hint}")
