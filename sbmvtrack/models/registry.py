"""The model registry: each network by name, built from its registered factory (timm style).

``create_model("sbmvtrack_s", pretrained="run/model_final.pt")`` builds a registered tracker and loads
its weights strictly: a missing, unexpected or wrongly shaped key fails naming it, and a partial load
needs ``strict=False`` (the return then carries the :class:`~sbmvtrack.models.weights.LoadReport` as
``model.load_report``). Two kinds of entries:

- *trackers* (``sbmvtrack``, ``sbmvtrack_s``, ``sbmvtrack_tiny``, ``sbmvtrack_release``): a :class:`ModelConfig`
  factory, the model preset of that name (``config.schema.MODEL_PRESETS``, which ``configs/<name>.yaml`` names
  with ``model: {preset: <name>}``), built by :func:`build_model`; ``pretrained`` is a tracker checkpoint
  (training or inference format, the network's state under ``model``, read by models/checkpoint_file.py);
- *backbones* (``espikeformer_10m``, ``espikeformer_5m``): the E-SpikeFormer feature extractor;
  ``pretrained`` is an official ImageNet checkpoint, loaded by its own key names (the classifier dropped).

A tracker from a run folder, built with the config stored beside its weights: ``checkpoint.load_inference_model``.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from sbmvtrack.foundation.config.loading import derive, model_preset
from sbmvtrack.foundation.config.schema import MODEL_PRESETS, ModelConfig

from .checkpoint_file import read_checkpoint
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
    return read_checkpoint(path, WeightsError)["model"]


register_model(espikeformer_10m)
register_model(espikeformer_5m)

# The trackers: one per model preset (config/schema.py: MODEL_PRESETS states each network once; configs/<name>.yaml
# names its preset). A tracker whose backbone is an official E-SpikeFormer's takes that one's ImageNet checkpoint.
_OFFICIAL_BACKBONES = {"sbmvtrack": "espikeformer_10m", "sbmvtrack_s": "espikeformer_5m"}
for _name in MODEL_PRESETS:
    register_config(_name, _OFFICIAL_BACKBONES.get(_name))(functools.partial(model_preset, _name))
