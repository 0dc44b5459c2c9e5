"""Strict, typed experiment configuration.

A config is a tree of dataclasses. YAML files are read with ``yaml.safe_load`` and every key must
exist in the dataclass tree: an unknown key fails with its full dotted name and the file it came
from. ``--set a.b.c=value`` overrides any key (the value is parsed as YAML). The resolved config is
written next to every run so that a run can be repeated from its own directory.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .fileio import write_text_atomic

__all__ = ["Config", "ConfigError", "load_config", "save_config", "write_text_atomic"]


class ConfigError(ValueError):
    """A config file or override is malformed; the message names the key and the file."""


# ----------------------------------------------------------------------------------------------
# Sections
# ----------------------------------------------------------------------------------------------


@dataclass
class ModelConfig:
    # E-SpikeFormer stage widths [e0, e1, e2, e3]; the stem outputs e0 // 2 channels.
    embed_dims: list[int] = field(default_factory=lambda: [48, 96, 192, 240])
    num_heads: int = 8
    mlp_ratio: int = 4
    depths: list[int] = field(default_factory=lambda: [6, 2])  # transformer blocks in stages 4 and 5
    neuron_levels: int = 4  # D: the largest integer activation of an NI-LIF neuron
    timesteps: int = 1  # T
    neuron_leak: float = 0.5  # beta; irrelevant at T=1
    template_size: int = 128
    search_size: int = 256
    head_channels: int = 256  # first width of the centre head; later layers halve it
    # RPM canvas layout: 'random' draws one per sample; any fixed name pins it (see models/rpm.py).
    train_layout: str = "random"
    eval_layout: str = "column_left"
    # Optional official E-SpikeFormer ImageNet checkpoint for backbone init (.pth, state dict in 'model').
    pretrained: str | None = None
    # From-scratch training only: calibrate every BatchNorm on one batch so that each NI-LIF neuron fires
    # at a mean spike value of ~0.15 at step 0 (models/firing_init.py); never applied over `pretrained`.
    firing_init: bool = True


@dataclass
class TrackingLossConfig:
    giou_weight: float = 2.0
    l1_weight: float = 5.0
    focal_alpha: float = 2.0
    focal_beta: float = 4.0
    heatmap_min_overlap: float = 0.7
    # Where GIoU and L1 read the predicted box: 'peak' = at the argmax of the predicted score map (OSTrack,
    # the paper); 'target' = at the ground-truth centre cell (CenterNet), so that early in training the
    # size branch is not pulled towards the large boxes that best overlap a target from a wrong cell.
    regress_at: str = "peak"

    def __post_init__(self) -> None:
        if self.regress_at not in ("peak", "target"):
            raise ConfigError(f"loss.tracking.regress_at must be 'peak' or 'target', got {self.regress_at!r}")


@dataclass
class EWSBConfig:
    # 'off' | 'unweighted' (omega = 1/L) | 'weighted' (energy weights, no saturation term) | 'full'
    mode: str = "full"
    weight: float = 1.0  # lambda_EWSB
    r_tar: float = 0.12
    lambda_budget: float = 1.0
    lambda_sat: float = 0.5
    tau_sat: float = 0.9
    alpha: float = 10.0


@dataclass
class MVTMConfig:
    # 'off' | 'rec' | 'con' | 'both'
    mode: str = "both"
    weight: float = 1.0  # lambda_MVTM
    lambda_con: float = 0.5
    mask_ratio: float = 0.3  # Lambda ~ Poisson(int(mask_ratio * cells))
    mask_block: int = 16  # px; one mask cell per backbone token
    search_mask: str = "cox"  # how X is masked: 'cox' (same process as templates) or 'none'
    tap_sigma: float = 0.25  # TAP Gaussian std as a fraction of the box w, h (not in the paper; see losses/mvtm.py)
    proj_hidden: int = 256
    proj_dim: int = 128


@dataclass
class LossConfig:
    tracking: TrackingLossConfig = field(default_factory=TrackingLossConfig)
    ewsb: EWSBConfig = field(default_factory=EWSBConfig)
    mvtm: MVTMConfig = field(default_factory=MVTMConfig)


@dataclass
class DatasetSpec:
    name: str = "synthetic_train"
    # Root folder of the dataset; null means: look it up in the user's paths file (see sbmvtrack/paths.py).
    root: str | None = None
    split: str | None = None
    ratio: float = 1.0
    # TrackingNet only: which TRAIN_k chunks to read.
    chunks: list[int] | None = None


@dataclass
class DataConfig:
    datasets: list[DatasetSpec] = field(default_factory=list)
    pairs_per_epoch: int = 60000
    max_gap: int = 200
    template_factor: float = 2.0
    search_factor: float = 4.0
    scale_jitter: float = 0.25
    center_jitter: float = 3.0  # offset = sqrt(w h) * center_jitter * (U(0,1) - 0.5)
    gray_prob: float = 0.05
    flip_prob: float = 0.5  # one horizontal flip drawn for all three views
    # then one more flip per view (OSTrack: 0.5), so templates and search are mirrored independently
    view_flip_prob: float = 0.5
    brightness: float = 0.2
    max_pad_fraction: float = 0.9
    num_workers: int = 2
    max_bad_image_rate: float = 0.05
    # Loader workers live for the whole run (their sequence caches too); items carry their epoch, so
    # results do not depend on this. false restarts them every epoch (the behaviour before issue 12).
    persistent_workers: bool = True
    prefetch_factor: int = 4  # batches each worker prepares ahead (with num_workers > 0)
    # Optional held-out pairs for a validation pass at the end of every epoch (losses to val_log.jsonl).
    val_datasets: list[DatasetSpec] = field(default_factory=list)
    val_pairs: int = 1000


@dataclass
class TrainConfig:
    # Pairs per process and micro-step (the OSTrack-family convention). The global batch of one optimizer
    # step is batch_size x processes x accum_steps; it is printed at the start and logged.
    batch_size: int = 16
    accum_steps: int = 1  # micro-batches whose gradients are summed before each optimizer step
    # LR rule: 'none' uses lr_head / lr_backbone as written, whatever the global batch (default);
    # 'linear' multiplies both by global batch / lr_base_batch (Goyal et al., 2017).
    lr_scaling: str = "none"
    lr_base_batch: int = 16  # the global batch the lr_* values were tuned for (the paper's 16)
    epochs: int = 300
    lr_head: float = 6e-4
    lr_backbone: float = 6e-5
    weight_decay: float = 1e-4
    warmup_epochs: float = 5.0
    lr_drop_epoch: int = 240
    lr_gamma: float = 0.1
    grad_clip: float = 0.1
    amp: str = "off"  # 'off' | 'bf16' | 'fp16'
    seed: int = 42
    device: str = "auto"  # 'auto' | 'cpu' | 'cuda' | 'cuda:N'
    ckpt_every_epochs: int = 1  # 0: no epoch-interval checkpoints
    ckpt_every_minutes: float = 30.0  # 0: no time-interval checkpoints
    keep_checkpoints: int = 3  # newest training checkpoints kept in <run>/checkpoints (0: all)
    # Steps between log lines. Statistics stay on the device in between: a log step is the only one that
    # waits for the device, and where NaN streaks (and, under DDP, stop signals and time limits) are checked.
    log_every: int = 10
    max_nan_steps: int = 20  # consecutive NaN/Inf-loss steps that stop the run (fp16 overflow steps never count)
    max_steps: int | None = None  # stop after this many optimizer steps (smoke runs, tests)
    max_minutes: float | None = None  # end the run (final checkpoint + model_final.pt) after this much training time
    tensorboard: bool = False
    ddp_find_unused_parameters: bool = False  # only needed if some parameter gets no gradient in a step
    sync_bn: bool = False  # under DDP: BatchNorm statistics over the global batch (no effect in one process)
    channels_last: bool = False  # NHWC weights and images (faster convolutions on recent GPUs)
    compile: bool = False  # torch.compile each backbone block and the head (regional compilation)
    compile_backend: str = "inductor"
    compile_mode: str | None = None  # torch.compile mode: null (default), 'reduce-overhead', 'max-autotune'
    # Deterministic kernels (torch.use_deterministic_algorithms, no cuDNN autotuning): repeatable GPU
    # runs, at some speed. false lets cuDNN pick the fastest kernels (benchmark mode).
    deterministic: bool = False


@dataclass
class TrackerConfig:
    template_factor: float = 2.0
    search_factor: float = 4.0
    update_interval: int = 25
    update_threshold: float = 0.7
    min_box_size: float = 2.0  # px; OSTrack's 10 px floor inflates tiny UAV targets (see tracking/online.py)
    hann_window: bool = True
    # Fraction of the predicted (log) size change applied per frame: 1.0 takes the predicted size as is
    # (OSTrack, the paper); below 1 damps scale changes (SiamFC-style), 0 keeps the initial size.
    size_update_rate: float = 1.0


@dataclass
class EnergyConfig:
    e_mac_pj: float = 4.6
    e_ac_pj: float = 0.9


@dataclass
class Config:
    name: str = "sbmvtrack"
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


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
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
                return _coerce(value, arg, key, source)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{source}: key '{key}' has a bad value {value!r}")
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source, key)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{source}: key '{key}' must be a list, got {value!r}")
        (item_tp,) = typing.get_args(tp)
        return [_coerce(v, item_tp, f"{key}[{i}]", source) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: key '{key}' must be a mapping, got {value!r}")
        _, val_tp = typing.get_args(tp)
        return {str(k): _coerce(v, val_tp, f"{key}.{k}", source) for k, v in value.items()}
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: key '{key}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: key '{key}' must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: key '{key}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if isinstance(value, bool):  # YAML 1.1 reads a bare off/on as a bool: mode: off means "off"
            return "on" if value else "off"
        if not isinstance(value, str):
            raise ConfigError(f"{source}: key '{key}' must be a string, got {value!r}")
        return value
    raise ConfigError(f"{source}: key '{key}' has unsupported type {_type_name(tp)}")


def from_dict(cls: type, data: Any, source: str = "<dict>", prefix: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, failing on any unknown key (named in full)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: key '{prefix or '<root>'}' must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            full = f"{prefix}.{key}" if prefix else str(key)
            raise ConfigError(f"{source}: unknown key '{full}' (allowed here: {', '.join(sorted(names))})")
    kwargs = {}
    for name, value in data.items():
        full = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(value, hints[name], full, source)
    return cls(**kwargs)


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def _set_dotted(tree: dict, dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        if part.isdigit() and isinstance(node, list):
            node = node[int(part)]
            continue
        if not isinstance(node, dict):
            raise ConfigError(f"{source}: cannot set '{dotted}': '{part}' is not a section")
        node = node.setdefault(part, {})
    last = parts[-1]
    if isinstance(node, list) and last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value


def parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ConfigError(f"--set '{text}': expected key=value")
    key, raw = text.split("=", 1)
    return key.strip(), yaml.safe_load(raw) if raw.strip() else None


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None) -> Config:
    """Load a YAML config (or the defaults when ``path`` is None) and apply ``key=value`` overrides."""
    tree: dict = to_dict(Config())
    source = "<defaults>"
    if path is not None:
        source = str(path)
        tree = _merge(tree, _read_config_file(Path(path), []))
    for text in overrides or []:
        key, value = parse_override(text)
        _set_dotted(tree, key, value, f"--set {text}")
    return from_dict(Config, tree, source if not overrides else f"{source} + --set")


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
    user = dict(user or {})
    base = user.pop(BASE_KEY, None)
    # Validate the file on its own first so that an unknown key names the file, then merge.
    from_dict(Config, user, str(path))
    if base is None:
        return user
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(f"{path}: key '{BASE_KEY}' must be the path of another config file, got {base!r}")
    base_path = Path(base) if Path(base).is_absolute() else path.parent / base
    seen = [p.resolve() for p in (*chain, path)]
    if base_path.resolve() in seen:
        cycle = " -> ".join(str(p) for p in (*chain, path, base_path))
        raise ConfigError(f"{path}: '{BASE_KEY}' chain loops: {cycle}")
    return _merge(_read_config_file(base_path, [*chain, path]), user)


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    """Write the resolved config atomically."""
    write_text_atomic(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
