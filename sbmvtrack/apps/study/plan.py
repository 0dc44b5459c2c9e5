"""The study plan (``study.yaml``) and the ablation files it names, read as the config loader reads a
config, and the config of one (variant, seed)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sbmvtrack.foundation.config.coerce import from_dict, to_dict
from sbmvtrack.foundation.config.loading import (
    apply_overrides,
    config_from_tree,
    derive,
    load_config,
    merge_tree,
    read_yaml,
)
from sbmvtrack.foundation.config.rules import above, at_least, checked, list_of, one_of
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.errors import ConfigError, SbmvtrackError

PLAN_FILE = "study.yaml"
CALIBRATION_VARIANT = "ewsb"  # the variant the scaled lambda is calibrated on


@dataclass(frozen=True)
class Variant:
    key: str
    config: Path
    ewsb_lambda: str  # 'paper' | 'scaled'
    overrides: tuple[str, ...]
    min_seeds: int = 0  # this variant runs max(--seeds, min_seeds) seeds
    loss: dict = dataclasses.field(default_factory=dict)  # the ablation file's own loss keys
    name: str | None = None  # the ablation file's run name


@dataclass(frozen=True)
class Table:
    name: str
    title: str
    rows: tuple[tuple[str, str], ...]  # (label, variant key)


@dataclass(frozen=True)
class Plan:
    folder: Path
    recipe: Path
    full_model: Path
    overrides: tuple[str, ...]
    tracker_overrides: tuple[str, ...]
    ewsb_grad_fraction: float
    variants: dict[str, Variant]
    tables: tuple[Table, ...]


class StudyError(SbmvtrackError, ValueError):
    """A study plan that cannot be run; the message names the file and key."""


# ----------------------------------------------------------------------------------------------
# The plan file and the ablation files it names, as the config loader reads them: the same builder
# and rules as a config, so an unknown, missing or ill-typed key fails naming the file and the key.
# ----------------------------------------------------------------------------------------------

_OVERRIDES = list_of(None, lambda text, _s: None if "=" in text else "no '='", "'key=value' strings")
_ROWS = list_of(None, lambda row, _s: None if len(row) == 2 else "not a pair", "[label, variant] pairs")


@dataclass
class VariantEntry:
    """A variant of the plan: its ablation file (relative to the plan's folder) and how it trains."""

    config: str
    ewsb_lambda: str = checked("paper", one_of("paper", "scaled"))
    set: list[str] = checked(factory=list, rule=_OVERRIDES)
    seeds: int = checked(0, at_least(0))  # this variant runs max(--seeds, seeds) seeds


@dataclass
class TableEntry:
    name: str
    title: str
    rows: list[list[str]] = checked(rule=_ROWS)  # [label, variant key]


@dataclass
class PlanFile:
    """``study.yaml``; file names are relative to its folder."""

    recipe: str  # the config every variant trains
    full_model: str  # the config each ablation file is a loss change of (its `base`)
    ewsb_grad_fraction: float = checked(rule=above(0))
    variants: dict[str, VariantEntry]
    tables: list[TableEntry]
    set: list[str] = checked(factory=list, rule=_OVERRIDES)
    tracker_set: list[str] = checked(factory=list, rule=_OVERRIDES)


@dataclass
class AblationFile:
    """The keys of an ablation file the study reads: ``loss`` is merged on the recipe; ``base`` must be
    the plan's full_model (the file is a loss change of that model, which the study moves onto the
    recipe); ``name`` names the variant's runs. Any other key would change what the file trains alone
    but not in the study, so it is refused."""

    loss: dict[str, Any] | None = None
    base: str | None = None
    name: str | None = None


def _read(cls: type, path: Path, missing: str | None = None, hint: str = "") -> Any:
    """Section ``cls`` read from YAML file ``path``; ``hint`` follows the message of an unknown key."""
    tree = read_yaml(path, StudyError, missing)
    try:
        return from_dict(cls, tree, str(path))
    except ConfigError as err:
        unknown = hint and (err.body or "").startswith("unknown key")
        raise StudyError(f"{err}; {hint}" if unknown else str(err)) from err


def _variant(folder: Path, path: Path, key: str, entry: VariantEntry) -> Variant:
    config = folder / entry.config
    if not config.is_file():
        raise StudyError(f"{path}: variants.{key}.config: file not found: {config}")
    return Variant(key, config, entry.ewsb_lambda, tuple(entry.set), entry.seeds)


def _table(path: Path, i: int, entry: TableEntry, variants: dict[str, Variant]) -> Table:
    for j, (_, key) in enumerate(entry.rows):
        if key not in variants:
            raise StudyError(f"{path}: tables.{i}.rows.{j}: unknown variant '{key}' (have: {', '.join(variants)})")
    return Table(entry.name, entry.title, tuple((label, key) for label, key in entry.rows))


def _config_file(folder: Path, path: Path, key: str, name: str) -> Path:
    """The config file the plan names under ``key``: it exists and loads."""
    config = folder / name
    if not config.is_file():
        raise StudyError(f"{path}: {key}: file not found: {config}")
    try:
        load_config(config)
    except ConfigError as err:
        raise StudyError(f"{path}: {key}: {err}") from err
    return config


def read_ablation(variant: Variant, full_model: Path) -> Variant:
    """``variant`` with its ablation file's ``loss`` and ``name``; any other key, or a ``base`` other than
    the plan's full model, is refused naming the file and the key."""
    own = _read(AblationFile, variant.config, hint="the study reads only an ablation file's loss, base and "
                                                    "name: put other changes in the variant's `set`")
    same_model = own.base is not None and (variant.config.parent / own.base).resolve() == full_model.resolve()
    if own.base is not None and not same_model:
        raise StudyError(f"{variant.config}: key 'base' is {own.base!r}, not the plan's full_model {full_model}: "
                         "the study moves the file's loss section onto the recipe, which holds only for a loss change "
                         "of it")
    return dataclasses.replace(variant, loss=own.loss or {}, name=own.name)


def read_plan(folder: str | Path) -> Plan:
    """The study plan ``folder/study.yaml``: every key checked, every file it names checked to exist (and
    the configs to load)."""
    folder = Path(folder)
    path = folder / PLAN_FILE
    spec = _read(PlanFile, path, f"{path}: no study plan (see configs/ablations/{PLAN_FILE})")
    variants = {key: _variant(folder, path, key, entry) for key, entry in spec.variants.items()}
    tables = tuple(_table(path, i, entry, variants) for i, entry in enumerate(spec.tables))
    if CALIBRATION_VARIANT not in variants and any(v.ewsb_lambda == "scaled" for v in variants.values()):
        raise StudyError(f"{path}: scaled lambda needs the calibration variant '{CALIBRATION_VARIANT}'")
    recipe, full = (_config_file(folder, path, key, getattr(spec, key)) for key in ("recipe", "full_model"))
    variants = {key: read_ablation(v, full) for key, v in variants.items()}
    return Plan(folder, recipe, full, tuple(spec.set), tuple(spec.tracker_set), spec.ewsb_grad_fraction, variants,
                tables)


# ----------------------------------------------------------------------------------------------
# Configs
# ----------------------------------------------------------------------------------------------


def variant_config(plan: Plan, variant: Variant, data_root: Path, seed: int, extra: tuple[str, ...] = (),
                   ewsb_weight: float | None = None) -> Config:
    """The recipe with the variant's own ``loss`` keys merged on top, then the plan's and the variant's
    overrides; named after the ablation file's ``name`` and the variant."""
    overrides = [f"data.datasets.0.root={data_root}", "train.max_minutes=null", f"train.seed={seed}",
                 *plan.overrides, *plan.tracker_overrides, *variant.overrides, *extra]
    name = f"{variant.name}-{variant.key}" if variant.name else f"study_{variant.key}"
    tree = merge_tree(to_dict(load_config(plan.recipe)), {"loss": variant.loss, "name": name})
    try:
        apply_overrides(tree, overrides)  # after the ablation's loss keys: a row's `set` wins over its file
        cfg = config_from_tree(tree, f"{plan.recipe} + loss of {variant.config} + overrides")
    except ConfigError as err:
        raise StudyError(str(err)) from err
    if variant.ewsb_lambda == "scaled" and cfg.loss.ewsb.mode != "off":
        if ewsb_weight is None:
            raise StudyError(f"variant '{variant.key}' needs the calibrated lambda_EWSB")
        cfg = derive(cfg, {"loss.ewsb.weight": ewsb_weight}, source=f"study variant '{variant.key}'")
    return cfg
