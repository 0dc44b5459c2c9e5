"""The model registry: each network by name, built from its registered factory (timm style).

``create_model("sbmvtrack_s", pretrained="run/model_final.pt")`` builds a registered tracker and loads
its weights strictly: a missing, unexpected or wrongly shaped key fails naming it, and a partial load
needs ``strict=False`` (the return then carries the :class:`~sbmvtrack.models.weights.LoadReport` as
``model.load_report``). Two kinds of entries:

- *trackers* (``sbmvtrack``, ``sbmvtrack_s``, ``sbmvtrack_tiny``): a :class:`ModelConfig` factory, equal to
  the ``model:`` section of ``configs/<name>.yaml`` (tests/models/test_registry.py keeps the two from drifting),
  built by :func:`build_model`; ``pretrained`` is a tracker checkpoint (training or inference format, the
  network's state under ``model``, see sbmvtrack/checkpoint.py);
- *backbones* (``espikeformer_10m``, ``espikeformer_5m``): the E-SpikeFormer feature extractor;
  ``pretrained`` is an official ImageNet checkpoint, loaded by its own key names (the classifier dropped).

A tracker from a run folder, built with the config stored beside its weights: ``checkpoint.load_inference_model``.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sbmvtrack.config.loading import derive
from sbmvtrack.config.schema import ModelConfig

from .espikeformer import ESpikeFormer, espikeformer_5m, espikeformer_10m, load_official_checkpoint
from .pretrained import pretrained_path
from .sbmvtrack import build_model
from .weights import WeightsError, load_weights

_CONFIGS: dict[str, Callable[[], ModelConfig]] = {}
_BACKBONES: dict[str, Callable[..., ESpikeFormer]] = {}
BACKBONE_OF: dict[str, str] = {}  # tracker -> the backbone whose ImageNet checkpoint its backbone takes


def register_config(name: str, backbone: str | None = None) -> Callable:
    """Decorator: register a ``() -> ModelConfig`` factory as tracker ``name``."""
    def register(factory: Callable[[], ModelConfig]) -> Callable[[], ModelConfig]:
        _register_name(name)
        _CONFIGS[name] = factory
        if backbone is not None:
            BACKBONE_OF[name] = backbone
        return factory
    return register


def register_model(factory: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
    """Decorator: register a backbone factory under its function name."""
    _register_name(factory.__name__)
    _BACKBONES[factory.__name__] = factory
    return factory


def _register_name(name: str) -> None:
    if name in _CONFIGS or name in _BACKBONES:
        raise ValueError(f"model '{name}' is registered twice")


def list_models() -> list[str]:
    """The registered names, trackers and backbones, sorted."""
    return sorted([*_CONFIGS, *_BACKBONES])


def _unknown(name: str) -> ValueError:
    return ValueError(f"unknown model '{name}' (known: {', '.join(list_models())})")


def model_config(name: str) -> ModelConfig:
    """The registered config of tracker ``name`` (a fresh copy)."""
    if name not in _CONFIGS:
        raise _unknown(name) if name not in _BACKBONES else ValueError(f"'{name}' is a backbone, not a tracker")
    return _CONFIGS[name]()


def create_model(name: str, pretrained: str | os.PathLike | bool | None = None, strict: bool = True,
                 **model_overrides: Any) -> nn.Module:
    """Build registered model ``name``; with ``pretrained``, load that checkpoint strictly (module docstring).

    ``pretrained=True`` loads the weights this package ships for ``name`` (sbmvtrack/models/pretrained.py),
    after checking their pinned sha256.

    ``model_overrides``: for a tracker, ``ModelConfig`` fields (checked as a loaded config is, e.g.
    ``timesteps=2``); for a backbone, its factory's arguments (``neuron=NeuronSpec(...)``). A tracker's
    ``pretrained`` is its own checkpoint; an ImageNet start for its backbone is ``model.pretrained`` of a
    config given to :func:`build_model`.
    """
    if name in _BACKBONES:
        backbone = _BACKBONES[name](**model_overrides)
        if pretrained is not None:
            backbone.load_report = load_official_checkpoint(backbone, pretrained, strict)
        return backbone
    if pretrained is True:
        pretrained = pretrained_path(name)
    elif pretrained is False:
        pretrained = None
    cfg = model_config(name)
    if model_overrides:
        cfg = derive(cfg, model_overrides, "model", f"create_model('{name}')")
    model = build_model(cfg, strict=strict)
    if pretrained is not None:
        model.load_report = load_weights(model, read_tracker_state(pretrained), strict, str(pretrained))
    return model


def read_tracker_state(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The network state of a tracker checkpoint file (weights only: a file holding code is refused)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:  # torch's message advises turning the check off: not repeated
        raise WeightsError(f"{path}: refused: the file holds pickled code or objects other than weights") from err
    if not isinstance(blob, dict) or not isinstance(blob.get("model"), dict):
        raise WeightsError(f"{path}: not an sbmvtrack checkpoint (no 'model' entry)")
    return blob["model"]


register_model(espikeformer_10m)
register_model(espikeformer_5m)

# The trackers. Each equals the model section of configs/<name>.yaml (tests/models/test_registry.py checks it).


@register_config("sbmvtrack", backbone="espikeformer_10m")
def sbmvtrack() -> ModelConfig:
    """SBMVTrack (paper): E-SpikeFormer-10M backbone, 12.6M parameters."""
    return ModelConfig(embed_dims=[48, 96, 192, 240], num_heads=8, mlp_ratio=4, depths=[6, 2], neuron_levels=4,
                       timesteps=1, neuron_leak=0.5, template_size=128, search_size=256, template_factor=2.0,
                       search_factor=4.0, head_channels=256, train_layout="random", eval_layout="column_left",
                       pretrained=None, firing_init=True)


@register_config("sbmvtrack_s", backbone="espikeformer_5m")
def sbmvtrack_s() -> ModelConfig:
    """SBMVTrack-S (paper): E-SpikeFormer-5.1M backbone, 7.4M parameters; otherwise SBMVTrack's."""
    return derive(sbmvtrack(), {"embed_dims": [32, 64, 128, 192]}, "model")


@register_config("sbmvtrack_tiny")
def sbmvtrack_tiny() -> ModelConfig:
    """A small CPU network for the tests and the demo (not a paper model): 0.7M parameters."""
    return ModelConfig(embed_dims=[8, 16, 64, 96], num_heads=8, mlp_ratio=4, depths=[2, 1], neuron_levels=4,
                       timesteps=1, neuron_leak=0.5, template_size=64, search_size=128, template_factor=2.0,
                       search_factor=4.0, head_channels=64, train_layout="random", eval_layout="column_left",
                       pretrained=None, firing_init=True)



@register_config("sbmvtrack_release")
def sbmvtrack_release() -> ModelConfig:
    """The CPU tracker this project trains and ships (configs/sbmvtrack_release.yaml, docs/model_card.md):
    the tiny geometry with the early stages of the smallest official E-SpikeFormer, [24, 48]."""
    return derive(sbmvtrack_tiny(), {"embed_dims": [24, 48, 96, 128]}, "model")
