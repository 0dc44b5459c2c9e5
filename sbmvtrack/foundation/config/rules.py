"""The rule language of config fields.

A rule is ``rule(value, section) -> why the value is bad, or None``; ``section`` is the dataclass that
holds the field, for rules that depend on a sibling (``model.search_size`` on ``model.template_size``).
A field carries its rule in its metadata (``checked``), so the range of every key sits next to its
default, and ``check_rules`` applies them when a config is loaded.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import MISSING, field
from typing import Any

from sbmvtrack.foundation.errors import bad_value

Rule = Callable[[Any, Any], "str | None"]


def checked(default: Any = MISSING, rule: Rule | None = None, *, factory: Callable[[], Any] | None = None) -> Any:
    """A dataclass field whose value ``rule`` checks when a config is loaded (no default: a required key)."""
    kwargs: dict[str, Any] = {"default_factory": factory} if factory is not None else {"default": default}
    return field(metadata={"rule": rule}, **kwargs)


def _number_rule(ok: Callable[[float], bool], text: str) -> Rule:
    def rule(value: Any, _section: Any) -> str | None:
        return None if math.isfinite(value) and ok(value) else f"must be {text}"

    return rule


def at_least(lo: float) -> Rule:
    return _number_rule(lambda v: v >= lo, f">= {lo}")


def above(lo: float) -> Rule:
    return _number_rule(lambda v: v > lo, f"> {lo}")


def between(lo: float, hi: float) -> Rule:
    return _number_rule(lambda v: lo <= v <= hi, f"between {lo} and {hi}")


def multiple_of(n: int, lo: int) -> Rule:
    return lambda value, _s: None if value >= lo and value % n == 0 else f"must be a multiple of {n}, at least {lo}"


def non_empty(value: str, _section: Any) -> str | None:
    return None if value.strip() else "must not be empty"


class OneOf:
    """The rule 'one of these names'. The names are readable from the rule (``choices_of``), so that
    a choice key can take back a name that YAML read as another type (``off`` as false)."""

    def __init__(self, *choices: str) -> None:
        self.choices = choices

    def __call__(self, value: Any, _section: Any) -> str | None:
        return None if value in self.choices else f"must be one of {', '.join(self.choices)}"


def one_of(*choices: str) -> Rule:
    return OneOf(*choices)


def one_of_numbers(*choices: int) -> Rule:
    """The rule 'one of these integers' (a bool, which YAML may read, is not one)."""
    text = ", ".join(map(str, choices))
    return lambda value, _s: None if type(value) is int and value in choices else f"must be one of {text}"


class OrNone:
    """``rule``, or None."""

    def __init__(self, rule: Rule) -> None:
        self.rule = rule
        self.choices = choices_of(rule)

    def __call__(self, value: Any, section: Any) -> str | None:
        return None if value is None else self.rule(value, section)


def optional(rule: Rule) -> Rule:
    return OrNone(rule)


def choices_of(rule: Rule | None) -> tuple[str, ...]:
    """The names a choice rule accepts; () for any other rule."""
    return getattr(rule, "choices", ())


def list_of(count: int | None, item: Rule, what: str) -> Rule:
    def rule(value: Any, section: Any) -> str | None:
        if count is not None and len(value) != count:
            return f"must hold {count} {what}"
        bad = [i for i, v in enumerate(value) if item(v, section)]
        return f"must hold {what}; item {bad[0]} is not" if bad else None

    return rule


def check_rules(obj: Any, source: str = "<dict>", prefix: str = "") -> None:
    """Apply the rule of every field of section ``obj`` (nested sections check themselves)."""
    for f in dataclasses.fields(obj):
        rule = f.metadata.get("rule")
        value = getattr(obj, f.name)
        why = rule(value, obj) if rule is not None else None
        if why:
            raise bad_value(source, f"{prefix}.{f.name}" if prefix else f.name, f"{why}, got {value!r}")
