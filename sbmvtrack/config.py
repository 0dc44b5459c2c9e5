"""Strict, typed experiment configuration.

A config is a tree of dataclasses. YAML files are read with ``yaml.safe_load`` and every key must
exist in the dataclass tree: an unknown key fails with its full dotted name and the file it came
from. ``--set a.b.c=value`` overrides any key (the value is parsed as YAML; list items by index,
``model.embed_dims.2=64``). The resolved config is written next to every run so that a run can be
repeated from its own directory.

Values are checked when a config is loaded, not when they are first used: every field may carry a
rule (``checked(default, rule)``, written beside the field) giving its range or choices, and a bad
value fails naming the key, the value and the file or the ``--set`` that gave it. Types are strict
too: YAML 1.1 reads a bare ``off``, ``on``, ``no`` or ``yes`` as a boolean, which a string key refuses
(quote it: ``mode: "off"``); a boolean key takes it as the boolean. A key that moved (``MOVED_KEYS``)
still loads from old files and stored configs, at its new home.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sbmvtrack.errors import SbmvtrackError

from .fileio import write_text_atomic

__all__ = ["Config", "ConfigError", "derive", "load_config", "save_config", "with_overrides", "write_text_atomic"]


class ConfigError(SbmvtrackError, ValueError):
    """A config file or override is malformed; the message names the key and the file."""

    def __init__(self, message: str, key: str | None = None, body: str | None = None) -> None:
        super().__init__(message)
        self.key = key  # dotted key of the bad value ('model.embed_dims[1]'), when there is one
        self.body = body  # the message without its source: "key 'train.epochs' must be >= 1, got -1"


# ----------------------------------------------------------------------------------------------
# Value rules: rule(value, section) -> why the value is bad, or None. Sections hold the rule of a
# field in its metadata (see ``checked``), so the range of every key sits next to its default.
# ----------------------------------------------------------------------------------------------

Rule = Callable[[Any, Any], "str | None"]


def checked(default: Any = MISSING, rule: Rule | None = None, *, factory: Callable[[], Any] | None = None) -> Any:
    """A dataclass field whose value ``rule`` checks when a config is loaded."""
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


def optional(rule: Rule) -> Rule:
    return lambda value, section: None if value is None else rule(value, section)


def one_of(*choices: str) -> Rule:
    return lambda value, _section: None if value in choices else f"must be one of {', '.join(choices)}"


# Choice lists of the config's named values, defined here, where the fields they check are; the code
# that branches on them imports them from here (the RPM geometry and the dataset registry are keyed
# by these names, and their tests check the keys match).
RPM_LAYOUTS = ("column_left", "column_left_swap", "column_right", "column_right_swap", "row_top", "row_top_swap",
               "row_bottom", "row_bottom_swap")  # column layouts first, then row layouts (rpm.py relies on it)
EWSB_MODES = ("off", "unweighted", "weighted", "full")
MVTM_MODES = ("off", "rec", "con", "both")
MVTM_SEARCH_MASKS = ("cox", "none")
MVTM_STOP_GRAD_MODES = ("none", "clean", "anchor", "both")
DATASET_NAMES = ("lasot", "got10k", "trackingnet", "coco", "uav123", "uav123_10fps", "uav20l", "uavdt",
                 "visdrone2018", "visdrone2019", "uavtrack112", "uavtrack112_l", "synthetic", "synthetic_train")


def list_of(count: int | None, item: Rule, what: str) -> Rule:
    def rule(value: Any, section: Any) -> str | None:
        if count is not None and len(value) != count:
            return f"must hold {count} {what}"
        bad = [i for i, v in enumerate(value) if item(v, section)]
        return f"must hold {what}; item {bad[0]} is not" if bad else None

    return rule


def _multiple_of(n: int, lo: int) -> Rule:
    return lambda value, _s: None if value >= lo and value % n == 0 else f"must be a multiple of {n}, at least {lo}"


def _heads_divide_widths(value: int, model: Any) -> str | None:
    if value < 1:
        return "must be >= 1"
    dims = model.embed_dims
    if len(dims) == 4 and (dims[2] % value or dims[3] % value):  # the attention stages split e2 and e3
        return f"must divide the attention widths model.embed_dims[2:] = {dims[2:]}"
    return None


def _twice_the_template(value: int, model: Any) -> str | None:
    if value != 2 * model.template_size:  # the RPM canvas is gapless only for s = 2t
        return f"must be 2 x model.template_size = {2 * model.template_size}"
    return None


_DEVICE = re.compile(r"^(auto|cpu|mps|cuda(:\d+)?)$")


def _device_name(value: str, _section: Any) -> str | None:
    return None if _DEVICE.match(value) else "must be auto, cpu, cuda or cuda:N"


def _folder_name(value: str, _section: Any) -> str | None:
    bad = not value.strip() or value in (".", "..") or "/" in value or "\\" in value
    return "must be a non-empty name without '/' (it names the run's folders)" if bad else None


def _non_empty(value: str, _section: Any) -> str | None:
    return None if value.strip() else "must not be empty"


def _trackingnet_chunks(value: list[int], spec: Any) -> str | None:
    if spec.name != "trackingnet":  # the other readers take no chunks
        return f"is for dataset trackingnet only, not {spec.name}"
    return list_of(None, at_least(0), "chunk numbers >= 0")(value, spec)


# torch.compile's modes (https://pytorch.org/docs/stable/generated/torch.compile.html)
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")


# ----------------------------------------------------------------------------------------------
# Sections
# ----------------------------------------------------------------------------------------------


@dataclass
class ModelConfig:
    # E-SpikeFormer stage widths [e0, e1, e2, e3]; the stem outputs e0 // 2 channels.
    embed_dims: list[int] = checked(factory=lambda: [48, 96, 192, 240],
                                    rule=list_of(4, at_least(2), "4 widths >= 2"))
    num_heads: int = checked(8, _heads_divide_widths)
    mlp_ratio: int = checked(4, at_least(1))
    # transformer blocks in stages 4 and 5
    depths: list[int] = checked(factory=lambda: [6, 2], rule=list_of(2, at_least(0), "2 block counts >= 0"))
    neuron_levels: int = checked(4, at_least(1))  # D: the largest integer activation of an NI-LIF neuron
    timesteps: int = checked(1, at_least(1))  # T
    neuron_leak: float = checked(0.5, between(0, 1))  # beta; irrelevant at T=1
    template_size: int = checked(128, _multiple_of(16, 16))  # the backbone's stride is 16
    search_size: int = checked(256, _twice_the_template)
    # Crop factors (OSTrack's template / search area factors): a crop's side is factor x sqrt(w h) of the
    # target box, resized to template_size / search_size. Training pairs and the online tracker both cut
    # their crops with these, so the network sees the same geometry in both.
    template_factor: float = checked(2.0, above(0))
    search_factor: float = checked(4.0, above(0))
    head_channels: int = checked(256, _multiple_of(8, 8))  # first width of the centre head; later layers halve it
    # RPM canvas layout: 'random' draws one per sample; any fixed name pins it (see models/rpm.py).
    train_layout: str = checked("random", one_of("random", *RPM_LAYOUTS))
    eval_layout: str = checked("column_left", one_of(*RPM_LAYOUTS))
    # Optional official E-SpikeFormer ImageNet checkpoint for backbone init (.pth, state dict in 'model').
    pretrained: str | None = checked(None, optional(_non_empty))
    # From-scratch training only: calibrate every BatchNorm on one batch so that each NI-LIF neuron fires
    # at a mean spike value of ~0.15 at step 0 (models/firing_init.py); never applied over `pretrained`.
    firing_init: bool = True


@dataclass
class TrackingLossConfig:
    giou_weight: float = checked(2.0, at_least(0))
    l1_weight: float = checked(5.0, at_least(0))
    focal_alpha: float = checked(2.0, at_least(0))
    focal_beta: float = checked(4.0, at_least(0))
    heatmap_min_overlap: float = checked(0.7, between(0.01, 0.99))
    # Where GIoU and L1 read the predicted box: 'peak' = at the argmax of the predicted score map (OSTrack,
    # the paper); 'target' = at the ground-truth centre cell (CenterNet), so that early in training the
    # size branch is not pulled towards the large boxes that best overlap a target from a wrong cell.
    regress_at: str = checked("peak", one_of("peak", "target"))


@dataclass
class EWSBConfig:
    # 'off' | 'unweighted' (omega = 1/L) | 'weighted' (energy weights, no saturation term) | 'full'
    mode: str = checked("full", one_of(*EWSB_MODES))
    weight: float = checked(1.0, at_least(0))  # lambda_EWSB
    r_tar: float = checked(0.12, between(0, 1))
    lambda_budget: float = checked(1.0, at_least(0))
    lambda_sat: float = checked(0.5, at_least(0))
    tau_sat: float = checked(0.9, between(0, 1))
    alpha: float = checked(10.0, above(0))


@dataclass
class MVTMConfig:
    # 'off' | 'rec' | 'con' | 'both'
    mode: str = checked("both", one_of(*MVTM_MODES))
    weight: float = checked(1.0, at_least(0))  # lambda_MVTM
    lambda_con: float = checked(0.5, at_least(0))
    mask_ratio: float = checked(0.3, between(0, 1))  # Lambda ~ Poisson(int(mask_ratio * cells))
    mask_block: int = checked(16, at_least(1))  # px; one mask cell per backbone token
    # how X is masked: 'cox' (same process as templates) or 'none'
    search_mask: str = checked("cox", one_of(*MVTM_SEARCH_MASKS))
    # TAP Gaussian std as a fraction of the box w, h (not in the paper; see losses/mvtm.py)
    tap_sigma: float = checked(0.25, above(0))
    proj_hidden: int = checked(256, at_least(1))
    proj_dim: int = checked(128, at_least(1))
    # stop-gradient (not in the paper, whose equations let gradients flow through both sides): 'none',
    # 'clean' (L_rec's clean targets q_i), 'anchor' (L_con's Z1 anchor q_1) or 'both'
    stop_grad: str = checked("none", one_of(*MVTM_STOP_GRAD_MODES))


@dataclass
class LossConfig:
    tracking: TrackingLossConfig = field(default_factory=TrackingLossConfig)
    ewsb: EWSBConfig = field(default_factory=EWSBConfig)
    mvtm: MVTMConfig = field(default_factory=MVTMConfig)


@dataclass
class DatasetSpec:
    name: str = checked("synthetic_train", one_of(*DATASET_NAMES))
    # Root folder of the dataset; null means: look it up in the user's paths file (see sbmvtrack/paths.py).
    root: str | None = checked(None, optional(_non_empty))
    split: str | None = None
    ratio: float = checked(1.0, above(0))
    # TrackingNet only: which TRAIN_k chunks to read.
    chunks: list[int] | None = checked(None, optional(_trackingnet_chunks))


@dataclass
class DataConfig:
    datasets: list[DatasetSpec] = field(default_factory=list)
    pairs_per_epoch: int = checked(60000, at_least(1))
    max_gap: int = checked(200, at_least(1))  # frames between templates and search (data/sampler.py)
    # Training-pair jitter and augmentation (data/processing.py; the crop geometry is model.*_size / *_factor).
    scale_jitter: float = checked(0.25, at_least(0))  # search box w, h *= exp(N(0, 1) * scale_jitter), per axis
    center_jitter: float = checked(3.0, at_least(0))  # offset = sqrt(w' h') * center_jitter * (U(0,1) - 0.5)
    gray_prob: float = checked(0.05, between(0, 1))  # shared by the three views
    flip_prob: float = checked(0.5, between(0, 1))  # one horizontal flip drawn for all three views
    # then one more flip per view (OSTrack: 0.5), so templates and search are mirrored independently
    view_flip_prob: float = checked(0.5, between(0, 1))
    brightness: float = checked(0.2, between(0, 1))  # per crop, pixels *= U(1 - b, 1 + b)
    max_pad_fraction: float = checked(0.9, between(0, 1))  # a view with more padding rejects the sample
    num_workers: int = checked(2, at_least(0))
    max_bad_image_rate: float = checked(0.05, between(0, 1))
    # Loader workers live for the whole run (their sequence caches too); items carry their epoch, so
    # results do not depend on this. false restarts them every epoch (the behaviour before issue 12).
    persistent_workers: bool = True
    prefetch_factor: int = checked(4, at_least(1))  # batches each worker prepares ahead (with num_workers > 0)
    # Optional held-out pairs for a validation pass at the end of every epoch (losses to val_log.jsonl).
    val_datasets: list[DatasetSpec] = field(default_factory=list)
    val_pairs: int = checked(1000, at_least(1))


@dataclass
class TrainConfig:
    # Pairs per process and micro-step (the OSTrack-family convention). The global batch of one optimizer
    # step is batch_size x processes x accum_steps; it is printed at the start and logged.
    batch_size: int = checked(16, at_least(1))
    accum_steps: int = checked(1, at_least(1))  # micro-batches whose gradients are summed before each step
    # LR rule: 'none' uses lr_head / lr_backbone as written, whatever the global batch (default);
    # 'linear' multiplies both by global batch / lr_base_batch (Goyal et al., 2017).
    lr_scaling: str = checked("none", one_of("none", "linear"))
    lr_base_batch: int = checked(16, at_least(1))  # the global batch the lr_* values were tuned for (the paper's 16)
    epochs: int = checked(300, at_least(1))
    lr_head: float = checked(6e-4, at_least(0))
    lr_backbone: float = checked(6e-5, at_least(0))
    weight_decay: float = checked(1e-4, at_least(0))
    warmup_epochs: float = checked(5.0, at_least(0))
    lr_drop_epoch: int = checked(240, at_least(0))
    lr_gamma: float = checked(0.1, above(0))
    grad_clip: float = checked(0.1, at_least(0))  # 0: no clipping
    amp: str = checked("off", one_of("off", "bf16", "fp16"))  # 'off' | 'bf16' | 'fp16'
    seed: int = checked(42, at_least(0))
    device: str = checked("auto", _device_name)  # 'auto' | 'cpu' | 'cuda' | 'cuda:N'
    ckpt_every_epochs: int = checked(1, at_least(0))  # 0: no epoch-interval checkpoints
    ckpt_every_minutes: float = checked(30.0, at_least(0))  # 0: no time-interval checkpoints
    keep_checkpoints: int = checked(3, at_least(0))  # newest training checkpoints kept in <run>/checkpoints (0: all)
    # Steps between log lines. Statistics stay on the device in between: a log step is the only one that
    # waits for the device, and where NaN streaks (and, under DDP, stop signals and time limits) are checked.
    log_every: int = checked(10, at_least(1))
    # consecutive NaN/Inf-loss steps that stop the run (fp16 overflow steps never count)
    max_nan_steps: int = checked(20, at_least(1))
    # stop after this many optimizer steps (smoke runs, tests)
    max_steps: int | None = checked(None, optional(at_least(1)))
    # end the run (final checkpoint + model_final.pt) after this much training time
    max_minutes: float | None = checked(None, optional(above(0)))
    tensorboard: bool = False
    ddp_find_unused_parameters: bool = False  # only needed if some parameter gets no gradient in a step
    sync_bn: bool = False  # under DDP: BatchNorm statistics over the global batch (no effect in one process)
    channels_last: bool = False  # NHWC weights and images (faster convolutions on recent GPUs)
    compile: bool = False  # torch.compile each backbone block and the head (regional compilation)
    compile_backend: str = checked("inductor", _non_empty)
    # torch.compile mode: null (its default), or one of COMPILE_MODES
    compile_mode: str | None = checked(None, optional(one_of(*COMPILE_MODES)))
    # Deterministic kernels (torch.use_deterministic_algorithms, no cuDNN autotuning): repeatable GPU
    # runs, at some speed. false lets cuDNN pick the fastest kernels (benchmark mode).
    deterministic: bool = False


@dataclass
class TrackerConfig:
    # The crop factors are model.template_factor / model.search_factor (one geometry for training and tracking).
    update_interval: int = checked(25, at_least(1))
    update_threshold: float = checked(0.7, at_least(0))  # > 1: never
    # px; OSTrack's 10 px floor inflates tiny UAV targets (see tracking/online.py)
    min_box_size: float = checked(2.0, above(0))
    hann_window: bool = True
    # Fraction of the predicted (log) size change applied per frame: 1.0 takes the predicted size as is
    # (OSTrack, the paper); below 1 damps scale changes (SiamFC-style), 0 keeps the initial size.
    size_update_rate: float = checked(1.0, between(0, 1))


@dataclass
class EnergyConfig:
    e_mac_pj: float = checked(4.6, at_least(0))
    e_ac_pj: float = checked(0.9, at_least(0))


@dataclass
class Config:
    name: str = checked("sbmvtrack", _folder_name)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    energy: EnergyConfig = field(default_factory=EnergyConfig)


# ----------------------------------------------------------------------------------------------
# Strict conversion between plain data and dataclasses
# ----------------------------------------------------------------------------------------------


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _bad(source: str, key: str, reason: str) -> ConfigError:
    return ConfigError(f"{source}: key '{key}' {reason}", key, f"key '{key}' {reason}")


def _coerce(value: Any, tp: Any, key: str, source: str, validate: bool = True) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, source, validate)
            except ConfigError as err:
                errors.append(err)
        raise errors[0] if errors else _bad(source, key, f"has a bad value {value!r}")
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source, key, validate)
    if origin is list:
        if not isinstance(value, list):
            raise _bad(source, key, f"must be a list, got {value!r}")
        (item_tp,) = typing.get_args(tp)
        return [_coerce(v, item_tp, f"{key}[{i}]", source, validate) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise _bad(source, key, f"must be a mapping, got {value!r}")
        _, val_tp = typing.get_args(tp)
        return {str(k): _coerce(v, val_tp, f"{key}.{k}", source, validate) for k, v in value.items()}
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _bad(source, key, f"must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _bad(source, key, f"must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _bad(source, key, f"must be true or false, got {value!r}")
        return value
    if tp is str:
        if isinstance(value, bool):  # YAML 1.1 reads a bare off, on, no or yes as a bool
            raise _bad(source, key, f"must be a string, got {value!r}; quote a word YAML reads as a boolean, "
                                    "e.g. \"off\" or --set 'key=\"off\"'")
        if not isinstance(value, str):
            raise _bad(source, key, f"must be a string, got {value!r}")
        return value
    raise _bad(source, key, f"has unsupported type {_type_name(tp)}")


def check_rules(obj: Any, source: str = "<dict>", prefix: str = "") -> None:
    """Apply the rule of every field of section ``obj`` (nested sections check themselves)."""
    for f in dataclasses.fields(obj):
        rule = f.metadata.get("rule")
        value = getattr(obj, f.name)
        why = rule(value, obj) if rule is not None else None
        if why:
            raise _bad(source, f"{prefix}.{f.name}" if prefix else f.name, f"{why}, got {value!r}")


def from_dict(cls: type, data: Any, source: str = "<dict>", prefix: str = "", validate: bool = True) -> Any:
    """Build dataclass ``cls`` from ``data``, failing on any unknown key (named in full) and, with
    ``validate``, on any value its field's rule refuses. A whole ``Config`` may hold moved keys."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise _bad(source, prefix or "<root>", f"must be a mapping, got {data!r}")
    if cls is Config:
        data = migrate_moved_keys(data, source)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            full = f"{prefix}.{key}" if prefix else str(key)
            body = f"unknown key '{full}' (allowed here: {', '.join(sorted(names))})"
            raise ConfigError(f"{source}: {body}", full, body)
    kwargs = {}
    for name, value in data.items():
        full = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(value, hints[name], full, source, validate)
    obj = cls(**kwargs)
    if validate:
        check_rules(obj, source, prefix)
    return obj


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


# Keys that moved: old dotted key -> its home now. A config tree that still holds an old key (a config
# file, or the config stored in a checkpoint or run_info.json before issue 15) loads with the value at
# its new home. The crop factors were kept twice, for training (data) and tracking (tracker): the copies
# a tree holds must agree, since one value now serves both.
MOVED_KEYS = {
    "data.template_factor": "model.template_factor",
    "tracker.template_factor": "model.template_factor",
    "data.search_factor": "model.search_factor",
    "tracker.search_factor": "model.search_factor",
}


def migrate_moved_keys(tree: dict, source: str = "<dict>") -> dict:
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


def upgrade_config_dict(tree: dict, source: str = "<dict>") -> dict:
    """A stored config dict in today's layout (moved keys at their new homes, missing keys at their
    defaults), for comparing a stored config with the current one."""
    return to_dict(from_dict(Config, tree, source, validate=False))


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
        set_key = MOVED_KEYS.get(set_key, set_key)
        if key == set_key or key.startswith(set_key + ".") or set_key.startswith(key + "."):
            return text
    return None


def apply_overrides(tree: dict, overrides: list[str]) -> None:
    """Set each ``key=value`` override (YAML-parsed value) in a config tree, in place; a moved key
    sets its new home."""
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(tree, MOVED_KEYS.get(key, key), value, f"--set {text}")


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> Config:
    """Load a YAML config (or the defaults when ``path`` is None) and apply ``key=value`` overrides."""
    tree: dict = to_dict(Config())
    source = "<defaults>"
    if path is not None:
        source = str(path)
        tree = merge_tree(tree, _read_config_file(Path(path), []))
    overrides = list(overrides or [])
    apply_overrides(tree, overrides)
    try:
        return from_dict(Config, tree, source if not overrides else f"{source} + --set")
    except ConfigError as err:
        text = _override_of(err.key, overrides)
        if text is None or err.body is None:
            raise
        raise ConfigError(f"--set {text}: {err.body}", err.key, err.body) from None


# A config file may start from another one: ``base: ../sbmvtrack.yaml`` (relative to the file that
# names it). The base is loaded first (it may have a base itself) and this file's keys are merged on
# top; mappings merge key by key, lists and scalars replace. ``base`` is a loading directive, not a
# config key: the resolved config holds no trace of it.
BASE_KEY = "base"


def read_yaml(path: str | os.PathLike, error: type[Exception] = ValueError, missing: str | None = None) -> Any:
    """``yaml.safe_load`` of a file; a missing file or bad YAML raises ``error`` naming the file."""
    try:
        with open(path, encoding="utf-8") as f:
            return yaml.safe_load(f)
    except FileNotFoundError as err:
        raise error(missing or f"file not found: {path}") from err
    except yaml.YAMLError as err:
        raise error(f"{path}: invalid YAML: {err}") from err


def _read_config_file(path: Path, chain: list[Path]) -> dict:
    """The YAML tree of ``path`` with its ``base`` chain resolved; every file is checked on its own."""
    where = f" (base of {chain[-1]})" if chain else ""
    user = read_yaml(path, ConfigError, f"config file not found: {path}{where}")
    if user is not None and not isinstance(user, dict):
        raise ConfigError(f"{path}: a config file must be a mapping of keys, got {type(user).__name__}")
    user = migrate_moved_keys(user or {}, str(path))
    base = user.pop(BASE_KEY, None)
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
    apply_overrides(tree, overrides)
    try:
        return from_dict(Config, tree, f"{source} + --set")
    except ConfigError as err:
        text = _override_of(err.key, overrides)
        if text is None or err.body is None:
            raise
        raise ConfigError(f"{source}: --set {text}: {err.body}", err.key, err.body) from None


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    """Write the resolved config atomically."""
    write_text_atomic(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
