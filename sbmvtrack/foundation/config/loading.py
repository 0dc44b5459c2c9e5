"""Loading a config: YAML files, ``base:`` inheritance, model presets, ``--set`` overrides and moved keys.

YAML files are read with ``yaml.safe_load`` and every key must exist in the schema: an unknown key fails
with its full dotted name and the file it came from. ``--set a.b.c=value`` overrides any key (the value
is parsed as YAML; list items by index, ``model.embed_dims.2=64``). Values are checked once the config
is built, and a bad value fails naming the key, the value and the file or the ``--set`` that gave it.
A key that moved (``MOVED_KEYS``) still loads from old files and stored configs, at its new home: every
config tree, from a file or stored in a checkpoint or ``run_info.json``, enters through
``config_from_tree`` or ``load_config``, and only they move keys. The resolved config is written next to
every run so that a run can be repeated from its own directory.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import typing
from pathlib import Path
from typing import Any

import yaml

from sbmvtrack.foundation.config.coerce import from_dict, to_dict
from sbmvtrack.foundation.config.schema import CROSS_SECTION_RULES, MODEL_PRESETS, Config, ModelConfig
from sbmvtrack.foundation.errors import ConfigError, bad_value
from sbmvtrack.foundation.fileio import write_text_atomic


def read_yaml(path: str | os.PathLike, error: type[Exception] = ValueError, missing: str | None = None) -> Any:
    """``yaml.safe_load`` of a file; a missing file or bad YAML raises ``error`` naming the file."""
    try:
        with open(path, encoding="utf-8") as f:
            return yaml.safe_load(f)
    except FileNotFoundError as err:
        raise error(missing or f"file not found: {path}") from err
    except yaml.YAMLError as err:
        raise error(f"{path}: invalid YAML: {err}") from err


# ----------------------------------------------------------------------------------------------
# Moved keys
# ----------------------------------------------------------------------------------------------

# Keys that moved: old dotted key -> its home now. A config tree that still holds an old key (a config
# file, or the config stored in a checkpoint or run_info.json of that time) loads with the value at its
# new home. The crop factors were kept twice, for training (data) and tracking (tracker): the copies a
# tree holds must agree, since one value now serves both.
MOVED_KEYS = {
    "data.template_factor": "model.template_factor",
    "tracker.template_factor": "model.template_factor",
    "data.search_factor": "model.search_factor",
    "tracker.search_factor": "model.search_factor",
}


def _move_keys(tree: dict, source: str = "<dict>") -> dict:
    """A copy of config tree ``tree`` with each key of ``MOVED_KEYS`` at its new home."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in tree.items()}
    stated: dict[str, list[tuple[str, Any]]] = {}
    for old, new in MOVED_KEYS.items():
        section, name = old.split(".")
        if isinstance(out.get(section), dict) and name in out[section]:
            stated.setdefault(new, []).append((old, out[section].pop(name)))
    for new, copies in stated.items():
        section, name = new.split(".")
        if out.get(section) is None:
            out[section] = {}
        if not isinstance(out[section], dict):
            continue  # from_dict names the bad section
        if name in out[section]:
            copies.append((new, out[section][name]))
        clash = [f"{k}={v!r}" for k, v in copies if v != copies[0][1]]
        if clash:
            body = (f"key '{new}' is given twice with different values ({copies[0][0]}={copies[0][1]!r}, "
                    f"{', '.join(clash)}); it is one value for training and tracking now")
            raise ConfigError(f"{source}: {body}", new, body)
        out[section][name] = copies[0][1]
    return out


def config_from_tree(tree: Any, source: str = "<dict>", validate: bool = True) -> Config:
    """The config of a plain tree from any source (a merged YAML file, a checkpoint's or run_info.json's
    stored config): its moved keys at their new homes, missing keys at their defaults, every key and,
    with ``validate``, every value checked (also against other sections: CROSS_SECTION_RULES)."""
    cfg = from_dict(Config, _move_keys(tree, source) if isinstance(tree, dict) else tree, source, validate=validate)
    if validate:
        for key, rule in CROSS_SECTION_RULES:
            why = rule(cfg)
            if why:
                section, name = key.split(".")
                raise bad_value(source, key, f"{why}, got {getattr(getattr(cfg, section), name)!r}")
    return cfg


# ----------------------------------------------------------------------------------------------
# Files and `base:`
# ----------------------------------------------------------------------------------------------

# A config file may start from another one: ``base: ../sbmvtrack.yaml`` (relative to the file that
# names it). The base is loaded first (it may have a base itself) and this file's keys are merged on
# top; mappings merge key by key, lists and scalars replace. ``base`` is a loading directive, not a
# config key: the resolved config holds no trace of it.
BASE_KEY = "base"

# The network of a registered tracker: ``model: {preset: sbmvtrack_tiny}`` is the model section of that
# tracker (schema.MODEL_PRESETS, which ``create_model`` builds too), complete, with the file's other model
# keys on top. Like ``base``, ``preset`` is a loading directive: the resolved config has every model key.
PRESET_KEY = "preset"


def _preset_tree(name: Any, source: str) -> dict:
    """The complete model section of tracker ``name`` as a fresh plain tree (its lists are copies)."""
    if not isinstance(name, str) or name not in MODEL_PRESETS:
        body = f"must name a registered tracker ({', '.join(MODEL_PRESETS)}), got {name!r}"
        raise ConfigError(f"{source}: key 'model.{PRESET_KEY}' {body}", f"model.{PRESET_KEY}", body)
    return merge_tree(to_dict(ModelConfig()), copy.deepcopy(MODEL_PRESETS[name]))


def model_preset(name: str) -> ModelConfig:
    """The model config of registered tracker ``name`` (schema.MODEL_PRESETS), checked."""
    return from_dict(ModelConfig, _preset_tree(name, "model preset"), f"model preset '{name}'", "model")


def _expand_preset(user: dict, source: str) -> dict:
    """``user`` with a ``model.preset`` directive replaced by that tracker's model section."""
    model = user.get("model")
    if not isinstance(model, dict) or PRESET_KEY not in model:
        return user
    rest = {k: v for k, v in model.items() if k != PRESET_KEY}
    return {**user, "model": merge_tree(_preset_tree(model[PRESET_KEY], source), rest)}


def _read_config_file(path: Path, chain: list[Path]) -> dict:
    """The YAML tree of ``path`` with its ``base`` chain resolved; every file is checked on its own."""
    where = f" (base of {chain[-1]})" if chain else ""
    user = read_yaml(path, ConfigError, f"config file not found: {path}{where}")
    if user is not None and not isinstance(user, dict):
        raise ConfigError(f"{path}: a config file must be a mapping of keys, got {type(user).__name__}")
    user = _move_keys(user or {}, str(path))
    base = user.pop(BASE_KEY, None)
    user = _expand_preset(user, str(path))
    # Validate the file on its own first so that an unknown key names the file, then merge.
    from_dict(Config, user, str(path), validate=False)  # values are checked once merged
    if base is None:
        return user
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(f"{path}: key '{BASE_KEY}' must be the path of another config file, got {base!r}")
    base_path = Path(base) if Path(base).is_absolute() else path.parent / base
    seen = [p.resolve() for p in (*chain, path)]
    if base_path.resolve() in seen:
        cycle = " -> ".join(str(p) for p in (*chain, path, base_path))
        raise ConfigError(f"{path}: '{BASE_KEY}' chain loops: {cycle}")
    return merge_tree(_read_config_file(base_path, [*chain, path]), user)


def merge_tree(base: dict, update: dict) -> dict:
    """``update`` merged onto ``base``: mappings merge key by key, lists and scalars replace."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tree(out[key], value)
        else:
            out[key] = value
    return out


# ----------------------------------------------------------------------------------------------
# `--set` overrides
# ----------------------------------------------------------------------------------------------


def _set_dotted(tree: dict, dotted: str, value: Any, source: str) -> None:
    """Set ``a.b.2.c`` in the plain tree; a path through a value, or past the end of a list, fails."""
    parts = dotted.split(".")
    if not all(p.strip() for p in parts):
        raise ConfigError(f"{source}: '{dotted}' is not a dotted key such as train.batch_size")
    node: Any = tree
    for depth, part in enumerate(parts):
        here = ".".join(parts[:depth])
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit():
                raise ConfigError(f"{source}: '{here}' is a list; '{part}' is not an index (0 to {len(node) - 1})")
            index = int(part)
            if index >= len(node):
                hint = f"; give the whole list instead: --set '{here}=[...]'" if not node else ""
                raise ConfigError(f"{source}: '{here}' has {len(node)} item(s), so there is no '{here}.{index}'{hint}")
            if last:
                node[index] = value
                return
            node = node[index]
        elif isinstance(node, dict):
            if last:
                node[part] = value
                return
            node = node.setdefault(part, {})  # an unknown key fails in from_dict, with the allowed ones
        else:
            raise ConfigError(f"{source}: '{here}' holds the value {node!r}, not a section or a list, so "
                              f"'{dotted}' does not exist")


def parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ConfigError(f"--set '{text}': expected key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as err:
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"--set {text}: the value is not valid YAML ({problem})") from None
    return key.strip(), value


def _dotted(key: str) -> str:
    return re.sub(r"\[(\d+)\]", r".\1", key)  # 'model.embed_dims[1]' -> 'model.embed_dims.1'


def _override_of(key: str | None, overrides: list[str]) -> str | None:
    """The last ``--set`` that wrote ``key``, a section above it or an item below it."""
    if key is None:
        return None
    key = _dotted(key)
    for text in reversed(overrides):
        set_key = text.split("=", 1)[0].strip()
        set_key = MOVED_KEYS.get(set_key, set_key)  # a moved key was set at its new home
        if key == set_key or key.startswith(set_key + ".") or set_key.startswith(key + "."):
            return text
    return None


def apply_overrides(tree: dict, overrides: list[str]) -> None:
    """Set each ``key=value`` override (YAML-parsed value) in a config tree, in place; a moved key
    sets its new home."""
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(tree, MOVED_KEYS.get(key, key), value, f"--set {text}")


def _built(tree: dict, source: str, overrides: list[str], prefix: str = "") -> Config:
    """The config of ``tree``; a bad value that an override set fails naming that ``--set``."""
    try:
        return config_from_tree(tree, source)
    except ConfigError as err:
        text = _override_of(err.key, overrides)
        if text is None or err.body is None:
            raise
        raise ConfigError(f"{prefix}--set {text}: {err.body}", err.key, err.body) from None


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> Config:
    """Load a YAML config (or the defaults when ``path`` is None) and apply ``key=value`` overrides."""
    tree: dict = to_dict(Config())
    source = "<defaults>"
    if path is not None:
        source = str(path)
        tree = merge_tree(tree, _read_config_file(Path(path), []))
    overrides = list(overrides or [])
    apply_overrides(tree, overrides)
    return _built(tree, f"{source} + --set" if overrides else source, overrides)


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    """Write the resolved config atomically."""
    write_text_atomic(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))


# ----------------------------------------------------------------------------------------------
# Checked variants of a config
# ----------------------------------------------------------------------------------------------

Section = typing.TypeVar("Section")


def _plain(value: Any) -> Any:
    """A value as a config tree holds it: sections (and lists of them) as dicts."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def derive(cfg: Section, changes: dict[str, Any], prefix: str = "", source: str = "derived config") -> Section:
    """A copy of ``cfg`` with each dotted key of ``changes`` set, checked by the rules a loaded config
    meets (``dataclasses.replace`` skips them); a bad value fails naming its key.

    ``cfg`` is a whole :class:`Config` (keys such as ``tracker.size_update_rate``) or one section, whose
    dotted name ``prefix`` gives (``derive(cfg.model, {"pretrained": None}, "model")``) for the messages.
    """
    tree = to_dict(cfg)
    for key, value in changes.items():
        _set_dotted(tree, key, _plain(value), f"{source} ({key})")
    return from_dict(type(cfg), tree, source, prefix)


def with_overrides(cfg: Config, overrides: list[str], source: str = "derived config") -> Config:
    """``cfg`` with ``key=value`` overrides (YAML values, as ``--set``) applied and checked; a bad value
    fails naming the override."""
    tree = to_dict(cfg)
    overrides = list(overrides)
    apply_overrides(tree, overrides)
    return _built(tree, f"{source} + --set", overrides, f"{source}: ")
