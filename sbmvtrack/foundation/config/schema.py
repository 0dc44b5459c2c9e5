"""The config's schema: a tree of dataclasses, every field with its default and, beside it, its rule.

Each named-value field takes its names from a choice list defined here, above its section; the code
that branches on those names imports the list from here (the RPM geometry and the dataset registry
are keyed by these names, and their tests check that the keys match).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sbmvtrack.foundation.config.rules import (
    above,
    at_least,
    between,
    checked,
    list_of,
    multiple_of,
    non_empty,
    one_of,
    one_of_numbers,
    optional,
)

# ----------------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------------

RPM_LAYOUTS = ("column_left", "column_left_swap", "column_right", "column_right_swap", "row_top", "row_top_swap",
               "row_bottom", "row_bottom_swap")  # column layouts first, then row layouts (rpm.py relies on it)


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
    template_size: int = checked(128, multiple_of(16, 16))  # the backbone's stride is 16
    search_size: int = checked(256, _twice_the_template)
    # Crop factors (OSTrack's template / search area factors): a crop's side is factor x sqrt(w h) of the
    # target box, resized to template_size / search_size. Training pairs and the online tracker both cut
    # their crops with these, so the network sees the same geometry in both.
    template_factor: float = checked(2.0, above(0))
    search_factor: float = checked(4.0, above(0))
    head_channels: int = checked(256, multiple_of(8, 8))  # first width of the centre head; later layers halve it
    # Stride of the score map: 16 (the paper: the head reads the stride-16 search tokens) or 8 (not in the
    # paper: the head also reads the backbone's stride-8 search features, models/head.FineSearchInput, for
    # twice the cells per side at the same input size; a CPU-geometry lever of issue 33).
    head_stride: int = checked(16, one_of_numbers(16, 8))
    # RPM canvas layout: 'random' draws one per sample; any fixed name pins it (see models/rpm.py).
    train_layout: str = checked("random", one_of("random", *RPM_LAYOUTS))
    eval_layout: str = checked("column_left", one_of(*RPM_LAYOUTS))
    # s.d. of the RPM position and type embeddings at init (OSTrack: 0.02). The tokens they are added to
    # are BatchNorm outputs of unit scale, so at 0.02 the canvas regions look alike until the optimizer
    # has grown the embeddings (AdamW moves a weight by about lr per step).
    embedding_init_std: float = checked(0.02, above(0))
    # Optional official E-SpikeFormer ImageNet checkpoint for backbone init (.pth, state dict in 'model').
    pretrained: str | None = checked(None, optional(non_empty))
    # From-scratch training only: calibrate every BatchNorm on one batch so that each NI-LIF neuron fires
    # at a mean spike value of ~0.15 at step 0 (models/firing_init.py); never applied over `pretrained`.
    firing_init: bool = True


# The registered trackers' networks, each stated here only: ``create_model("<name>")`` (models/registry.py) and
# a config file's ``model: {preset: <name>}`` (configs/<name>.yaml, see loading.py) both expand an entry. An
# entry is its changes to the ModelConfig defaults above, which are the paper's SBMVTrack.
MODEL_PRESETS: dict[str, dict[str, Any]] = {
    "sbmvtrack": {},  # SBMVTrack (paper): E-SpikeFormer-10M backbone, 12.6M parameters
    # SBMVTrack-S (paper): E-SpikeFormer-5.1M backbone, 7.4M parameters; otherwise SBMVTrack's
    "sbmvtrack_s": {"embed_dims": [32, 64, 128, 192]},
    # a small CPU network for the tests and the demo (not a paper model): 0.7M parameters
    "sbmvtrack_tiny": {"embed_dims": [8, 16, 64, 96], "depths": [2, 1], "template_size": 64, "search_size": 128,
                       "head_channels": 64},
}
# The CPU tracker this project trains and ships (docs/model_card.md): the tiny geometry with the early stages
# of the smallest official E-SpikeFormer, [24, 48], and a stride-8 score map (16x16 from the 128 px search).
MODEL_PRESETS["sbmvtrack_release"] = {**MODEL_PRESETS["sbmvtrack_tiny"], "embed_dims": [24, 48, 96, 128],
                                      "head_stride": 8}


# ----------------------------------------------------------------------------------------------
# Losses
# ----------------------------------------------------------------------------------------------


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


EWSB_MODES = ("off", "unweighted", "weighted", "full")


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


MVTM_MODES = ("off", "rec", "con", "both")
MVTM_SEARCH_MASKS = ("cox", "none")
MVTM_STOP_GRAD_MODES = ("none", "clean", "anchor", "both")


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


# ----------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------

DATASET_NAMES = ("lasot", "got10k", "trackingnet", "coco", "uav123", "uav123_10fps", "uav20l", "uavdt",
                 "visdrone2018", "visdrone2019", "uavtrack112", "uavtrack112_l", "synthetic", "synthetic_train")
# Procedural pair sources drawn on the fly (sbmvtrack/data/procedural): dead-leaves scenes, and collages
# of the photo benchmark's training photographs (photo_collage), or of those and the colour photographs of
# Debian's wallpaper and documentation packages (photo_collage_debian; needs those packages installed).
GENERATOR_NAMES = ("dead_leaves", "photo_collage", "photo_collage_debian")


def _trackingnet_chunks(value: list[int], spec: Any) -> str | None:
    if spec.name != "trackingnet":  # the other readers take no chunks
        return f"is for dataset trackingnet only, not {spec.name}"
    return list_of(None, at_least(0), "chunk numbers >= 0")(value, spec)


@dataclass
class DatasetSpec:
    name: str = checked("synthetic_train", one_of(*DATASET_NAMES))
    # Root folder of the dataset; null means: look it up in the user's paths file (see sbmvtrack/foundation/paths.py).
    root: str | None = checked(None, optional(non_empty))
    split: str | None = None
    ratio: float = checked(1.0, above(0))
    # TrackingNet only: which TRAIN_k chunks to read.
    chunks: list[int] | None = checked(None, optional(_trackingnet_chunks))


@dataclass
class GeneratorSpec:
    name: str = checked("dead_leaves", one_of(*GENERATOR_NAMES))
    ratio: float = checked(1.0, above(0))  # drawn against the datasets' ratios, all normalized together


@dataclass
class DataConfig:
    datasets: list[DatasetSpec] = field(default_factory=list)
    # procedural sources beside (or instead of) the datasets; their pairs need no files
    generators: list[GeneratorSpec] = field(default_factory=list)
    pairs_per_epoch: int = checked(60000, at_least(1))
    max_gap: int = checked(200, at_least(1))  # frames between templates and search (data/sampler.py)
    # Training-pair jitter and augmentation (data/processing.py; the crop geometry is model.*_size / *_factor).
    scale_jitter: float = checked(0.25, at_least(0))  # search box w, h *= exp(N(0, 1) * scale_jitter), per axis
    center_jitter: float = checked(3.0, at_least(0))  # offset = sqrt(w' h') * center_jitter * (U(0,1) - 0.5)
    # A share of search crops drawn nearer the target, with near_center_jitter in place of center_jitter:
    # the small offsets of two tracked frames (about 0.1 target sizes) beside the wide ones that teach the
    # head to find a target far off centre. 0: never drawn, so a recipe without it keeps its pairs.
    near_crop_prob: float = checked(0.0, between(0, 1))
    near_center_jitter: float = checked(1.0, at_least(0))
    gray_prob: float = checked(0.05, between(0, 1))  # shared by the three views
    # a random order of the colour channels, shared by the three views (0: never drawn); the target's
    # colours then say nothing about which object it is, only its match with the template does
    channel_shuffle_prob: float = checked(0.0, between(0, 1))
    # Negative pairs (DaSiamRPN): the templates come from another sequence, the search crop is this one's,
    # and the score map must stay low everywhere (no box loss). A crop's most salient object then scores
    # only when it matches the template. 0: never drawn, and batches carry no `negative` key. Needs
    # loss.mvtm.mode off (its cross-view terms would tie the templates to an unrelated target).
    negative_prob: float = checked(0.0, between(0, 1))
    flip_prob: float = checked(0.5, between(0, 1))  # one horizontal flip drawn for all three views
    # then one more flip per view (OSTrack: 0.5), so templates and search are mirrored independently
    view_flip_prob: float = checked(0.5, between(0, 1))
    brightness: float = checked(0.2, between(0, 1))  # per crop, pixels *= U(1 - b, 1 + b)
    max_pad_fraction: float = checked(0.9, between(0, 1))  # a view with more padding rejects the sample
    num_workers: int = checked(2, at_least(0))
    max_bad_image_rate: float = checked(0.05, between(0, 1))
    # Loader workers live for the whole run (their sequence caches too); items carry their epoch, so
    # results do not depend on this. false restarts them every epoch (the earlier behaviour).
    persistent_workers: bool = True
    prefetch_factor: int = checked(4, at_least(1))  # batches each worker prepares ahead (with num_workers > 0)
    # Optional held-out pairs for a validation pass at the end of every epoch (losses to val_log.jsonl).
    val_datasets: list[DatasetSpec] = field(default_factory=list)
    val_pairs: int = checked(1000, at_least(1))


# ----------------------------------------------------------------------------------------------
# Training, tracking, energy, and the whole config
# ----------------------------------------------------------------------------------------------

_DEVICE = re.compile(r"^(auto|cpu|mps|cuda(:\d+)?)$")


def _device_name(value: str, _section: Any) -> str | None:
    return None if _DEVICE.match(value) else "must be auto, cpu, cuda or cuda:N"


# torch.compile's modes (https://pytorch.org/docs/stable/generated/torch.compile.html)
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")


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
    # A second training stage: every network weight starts from this project checkpoint (a training or
    # inference file, or a run folder's final model), which must hold this config's network; the optimizer,
    # schedule and step start afresh, and the firing-band init is skipped. A relative path is taken from the
    # working directory. The file's sha256 is logged at the start (training/init_weights.py).
    init_from: str | None = checked(None, optional(non_empty))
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
    compile_backend: str = checked("inductor", non_empty)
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
    # The Hann window raised to this power before it multiplies the score map: 1.0 is OSTrack's and the
    # paper's window; above 1 penalizes a peak away from the previous position more (fewer jumps to a
    # distractor), below 1 less.
    window_power: float = checked(1.0, above(0))
    # Fraction of the predicted (log) size change applied per frame: 1.0 takes the predicted size as is
    # (OSTrack, the paper); below 1 damps scale changes (SiamFC-style), 0 keeps the initial size.
    size_update_rate: float = checked(1.0, between(0, 1))


@dataclass
class EnergyConfig:
    e_mac_pj: float = checked(4.6, at_least(0))
    e_ac_pj: float = checked(0.9, at_least(0))


def _folder_name(value: str, _section: Any) -> str | None:
    bad = not value.strip() or value in (".", "..") or "/" in value or "\\" in value
    return "must be a non-empty name without '/' (it names the run's folders)" if bad else None


@dataclass
class Config:
    name: str = checked("sbmvtrack", _folder_name)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    energy: EnergyConfig = field(default_factory=EnergyConfig)


def _negatives_without_mvtm(cfg: Config) -> str | None:
    if cfg.data.negative_prob > 0 and cfg.loss.mvtm.mode != "off":
        return (f"needs loss.mvtm.mode off, not '{cfg.loss.mvtm.mode}' (MVTM's cross-view terms would tie a "
                f"negative pair's templates to an unrelated target)")
    return None


# Rules that read more than one section: (the key an error names, rule(config) -> why it is bad, or None).
CROSS_SECTION_RULES: tuple[tuple[str, Callable[[Config], str | None]], ...] = (
    ("data.negative_prob", _negatives_without_mvtm),
)
