"""The SBMVTrack network: NI-LIF neuron, E-SpikeFormer backbone, RPM and the spiking centre head."""

from .registry import create_model, list_models
from .sbmvtrack import SBMVTrack, build_model
from .weights import LoadReport, WeightsError

__all__ = ["LoadReport", "SBMVTrack", "WeightsError", "build_model", "create_model", "list_models"]
