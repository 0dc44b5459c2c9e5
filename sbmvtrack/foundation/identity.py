"""What produced a cached output, and whether the output may be reused.

An *identity* is a JSON-able dict naming everything an output depends on: the resolved config
(seeds included), the data manifest's hash, the package version and, for tracking results, the
checkpoint's hash. It is stored beside the output; a later run reuses the output only when the
identity it would write is equal, else it rebuilds and names the fields that differ. The benchmark
runner's ``run_info.json`` (:mod:`sbmvtrack.evaluation.runner`) and the experiment caches
(:mod:`sbmvtrack.apps.experiments`) both compare identities with :func:`identity_changes`.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

from sbmvtrack.foundation.fileio import write_text_atomic

PACKAGE = "sbmvtrack"


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def json_sha256(value: Any) -> str:
    """Hash of a JSON-able value, independent of its dicts' key order."""
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


def package_version() -> str:
    try:
        return metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown"


def as_stored(value: Any) -> Any:
    """``value`` in the form it has once written as JSON and read back (tuples as lists, ...)."""
    return json.loads(json.dumps(value))


def diff_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts (a key missing on one side differs)."""
    keys = []
    for k in sorted(set(a) | set(b)):
        full = f"{prefix}{k}"
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            keys.extend(diff_keys(va, vb, f"{full}."))
        elif va != vb:
            keys.append(full)
    return keys


def identity_changes(stored: dict, current: dict, keys: Iterable[str] | None = None,
                     defaults: dict | None = None) -> list[str]:
    """The fields of ``current`` (every one, or only ``keys``) whose ``stored`` value differs, as dotted
    keys down to the leaf (``config.train.seed``); ``defaults`` gives the stored value of a field that
    older files lack."""
    defaults = defaults or {}
    changed = []
    for key in (current if keys is None else keys):
        old, new = stored.get(key, defaults.get(key)), current.get(key)
        if isinstance(old, dict) and isinstance(new, dict):
            changed += [f"{key}.{k}" for k in diff_keys(old, new)]
        elif old != new:
            changed.append(key)
    if keys is None:
        changed += sorted(k for k in stored if k not in current)
    return changed


def read_identity(path: str | os.PathLike) -> dict | None:
    """The identity stored at ``path``; None when there is none (or it is unreadable: then it matches nothing)."""
    try:
        value = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def write_identity(path: str | os.PathLike, identity: dict) -> None:
    write_text_atomic(path, json.dumps(identity, indent=1, sort_keys=True) + "\n")
