"""The user's dataset-root file (--paths FILE or $SBMVTRACK_PATHS)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sbmvtrack.data.datasets import DATASET_NAMES
from sbmvtrack.foundation.paths import ENV_VAR, PathsError, load_paths, resolve_root

KNOWN = DATASET_NAMES


def test_roots_from_file_and_environment(tmp_path, monkeypatch):
    f = tmp_path / "paths.yaml"
    f.write_text("lasot: /data/LaSOT\ngot10k: rel/got\n")
    roots = load_paths(f, known=KNOWN)
    assert roots["lasot"] == "/data/LaSOT" and roots["got10k"] == str(tmp_path / "rel" / "got")
    monkeypatch.setenv(ENV_VAR, str(f))
    assert resolve_root("lasot", None, known=KNOWN) == "/data/LaSOT"
    assert resolve_root("lasot", "/explicit", known=KNOWN) == "/explicit"  # an explicit root wins
    monkeypatch.delenv(ENV_VAR)
    assert load_paths(known=KNOWN) == {}


def test_paths_file_errors_name_the_file_and_key(tmp_path):
    f = tmp_path / "paths.yaml"
    f.write_text("lasott: /data/LaSOT\n")
    with pytest.raises(PathsError, match=r"paths.yaml: unknown dataset 'lasott'"):
        load_paths(f, known=KNOWN)
    f.write_text("lasot: 3\n")
    with pytest.raises(PathsError, match="root of 'lasot' must be a folder path"):
        load_paths(f, known=KNOWN)
    f.write_text("- a\n- b\n")
    with pytest.raises(PathsError, match="expected a mapping"):
        load_paths(f, known=KNOWN)
    with pytest.raises(PathsError, match="not found"):
        load_paths(tmp_path / "none.yaml", known=KNOWN)
    f.write_text("coco: /data/coco\n")
    with pytest.raises(PathsError, match=r"dataset 'lasot' has no root.*add 'lasot: /path/to/root' to"):
        resolve_root("lasot", None, f, known=KNOWN)


def test_the_caller_names_the_known_datasets(tmp_path):
    f = tmp_path / "paths.yaml"
    f.write_text("mine: /data/mine\n")
    assert load_paths(f, known=["mine"]) == {"mine": "/data/mine"}
    with pytest.raises(PathsError, match=r"unknown dataset 'mine' \(known: lasot\)"):
        load_paths(f, known=["lasot"])


def test_reading_a_paths_file_does_not_import_the_data_package(tmp_path):
    f = tmp_path / "paths.yaml"
    f.write_text("lasot: /data/LaSOT\n")
    code = (f"import sys; from sbmvtrack.foundation.paths import load_paths; load_paths({str(f)!r}, known=['lasot']); "
            "print(sorted(m for m in sys.modules if m.startswith('sbmvtrack.data')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
