"""Strict conversion between plain trees (YAML, JSON, stored dicts) and dataclasses.

Every key must be a field of its dataclass (an unknown key fails with its full dotted name), a field
without a default must be given, and every value must have its field's type. Types are strict: an
integer key refuses 2.5, a string key refuses a number. YAML 1.1 reads a bare ``off``, ``on``, ``no`` or
``yes`` as a boolean: a boolean key takes it as the boolean, a choice key as its own name of that
spelling (``mode: off`` is the choice 'off'), and any other string key refuses it (quote it).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

from sbmvtrack.foundation.config.rules import check_rules, choices_of
from sbmvtrack.foundation.errors import ConfigError, bad_value

# The words PyYAML's YAML 1.1 resolver reads as booleans, in lower case (it takes them in any case).
_BOOLEAN_WORDS = {True: ("true", "yes", "on"), False: ("false", "no", "off")}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _string_of_boolean(value: bool, choices: tuple[str, ...], key: str, source: str) -> str:
    """The choice that YAML read as boolean ``value``; a key without such a choice refuses it."""
    named = [c for c in choices if c.lower() in _BOOLEAN_WORDS[value]]
    if len(named) == 1:
        return named[0]
    if choices and not named:
        raise bad_value(source, key, f"must be one of {', '.join(choices)}, got {value!r}")
    raise bad_value(source, key, f"must be a string, got {value!r}; quote a word YAML reads as a boolean, "
                                 "e.g. \"off\" or --set 'key=\"off\"'")


def _union(value: Any, tp: Any, key: str, source: str, validate: bool, choices: tuple[str, ...]) -> Any:
    args = typing.get_args(tp)
    if value is None and type(None) in args:
        return None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return coerce(value, arg, key, source, validate, choices)
        except ConfigError as err:
            errors.append(err)
    raise errors[0] if errors else bad_value(source, key, f"has a bad value {value!r}")


def _scalar(value: Any, tp: Any, key: str, source: str, choices: tuple[str, ...]) -> Any:
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad_value(source, key, f"must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad_value(source, key, f"must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise bad_value(source, key, f"must be true or false, got {value!r}")
        return value
    if tp is str:
        if isinstance(value, bool):
            return _string_of_boolean(value, choices, key, source)
        if not isinstance(value, str):
            raise bad_value(source, key, f"must be a string, got {value!r}")
        return value
    raise bad_value(source, key, f"has unsupported type {_type_name(tp)}")


def coerce(value: Any, tp: Any, key: str, source: str, validate: bool = True, choices: tuple[str, ...] = ()) -> Any:
    """``value`` as type ``tp`` (dataclasses built by ``from_dict``); ``choices``: the names of a choice
    key, which it takes back from a boolean YAML read."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        return _union(value, tp, key, source, validate, choices)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source, key, validate)
    if origin is list:
        if not isinstance(value, list):
            raise bad_value(source, key, f"must be a list, got {value!r}")
        (item_tp,) = typing.get_args(tp)
        return [coerce(v, item_tp, f"{key}[{i}]", source, validate) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise bad_value(source, key, f"must be a mapping, got {value!r}")
        _, val_tp = typing.get_args(tp)
        return {str(k): coerce(v, val_tp, f"{key}.{k}", source, validate) for k, v in value.items()}
    return _scalar(value, tp, key, source, choices)


def _check_keys(cls: type, data: dict, prefix: str, source: str) -> None:
    """Every key of ``data`` is a field of ``cls``, and every field without a default is given."""
    fields = dataclasses.fields(cls)
    names = {f.name for f in fields}
    for key in data:
        if key not in names:
            full = f"{prefix}.{key}" if prefix else str(key)
            body = f"unknown key '{full}' (allowed here: {', '.join(sorted(names))})"
            raise ConfigError(f"{source}: {body}", full, body)
    for f in fields:
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and f.name not in data:
            full = f"{prefix}.{f.name}" if prefix else f.name
            raise ConfigError(f"{source}: missing key '{full}'", full, f"missing key '{full}'")


def from_dict(cls: type, data: Any, source: str = "<dict>", prefix: str = "", validate: bool = True) -> Any:
    """Build dataclass ``cls`` from ``data``, failing on any unknown or missing key (named in full)
    and, with ``validate``, on any value its field's rule refuses."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise bad_value(source, prefix or "<root>", f"must be a mapping, got {data!r}")
    _check_keys(cls, data, prefix, source)
    hints = typing.get_type_hints(cls)
    rules = {f.name: f.metadata.get("rule") for f in dataclasses.fields(cls)}
    kwargs = {}
    for name, value in data.items():
        full = f"{prefix}.{name}" if prefix else name
        kwargs[name] = coerce(value, hints[name], full, source, validate, choices_of(rules[name]))
    obj = cls(**kwargs)
    if validate:
        check_rules(obj, source, prefix)
    return obj


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> value of a config tree (lists, such as data.generators, stay whole values)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out
