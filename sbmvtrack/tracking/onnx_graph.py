"""The fused inference network as an ONNX graph (written by `sbmvtrack export`, run by the onnxruntime backend).

The graph is the network of :func:`sbmvtrack.models.fuse.fuse_for_inference` (BN folded, fused
NI-LIF, copy-free attention) in fp32, batch 1:

- inputs ``z1``, ``z2`` (1, 3, t, t) and ``x`` (1, 3, s, s): ImageNet-normalized crops, as the tracker
  makes them (t = ``model.template_size``, s = ``model.search_size``);
- outputs ``score_map`` (1, 1, s/16, s/16), ``size_map`` and ``offset_map`` (1, 2, s/16, s/16).

Each NI-LIF quantizer becomes ONNX ``Round`` then ``Clip(0, D)``. ONNX Round rounds half to even, like
``torch.round`` (ONNX operator spec, "Round"), so the spikes are the ones PyTorch computes. The box is
decoded outside the graph (argmax of the Hann-windowed score map, by the tracker). The file is written
atomically, then loaded back into ONNX Runtime (when installed) and checked against PyTorch.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import torch
from torch import nn

from sbmvtrack.fileio import atomic_open

INPUT_NAMES = ("z1", "z2", "x")
OUTPUT_NAMES = ("score_map", "size_map", "offset_map")
OPSET = 17


def export_onnx(model: nn.Module, path: str | Path, opset: int = OPSET, with_spikes: bool = False) -> Path:
    """Write the ONNX graph of a fused fp32 network (see :func:`fuse_for_inference`) to ``path``.

    ``with_spikes`` adds every neuron's integer activation as an output named ``spike:<module path>``
    (for parity checks; the tracker does not need them).
    """
    from .backends import InferenceNet, example_inputs  # backends imports this module for its onnx backend

    if not getattr(model, "fused_for_inference", False):
        raise ValueError("export_onnx: pass the fused network (sbmvtrack.models.fuse.fuse_for_inference)")
    if getattr(model, "precision", "fp32") != "fp32":
        raise ValueError("export_onnx: only the fp32 network is exported")
    net = InferenceNet(model, with_spikes).eval()
    outputs = list(OUTPUT_NAMES) + [f"spike:{n}" for n in net.neuron_names]
    buffer = io.BytesIO()
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        # The TorchScript-based exporter is deprecated in favour of the torch.export one, which needs
        # onnxscript; this one needs only torch and maps round/clamp to Round/Clip directly.
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)  # the layout check is static
        torch.onnx.export(net, example_inputs(model.cfg), buffer, dynamo=False, opset_version=opset,
                          input_names=list(INPUT_NAMES), output_names=outputs, do_constant_folding=True)
    path = Path(path)
    with atomic_open(path, "wb") as f:
        f.write(buffer.getvalue())
    return path


def check_onnx(model: nn.Module, path: str | Path, threads: int | None = None) -> dict[str, float]:
    """Max |ONNX Runtime - PyTorch| of each output map on seeded inputs."""
    from .backends import EagerBackend, OnnxRuntimeBackend, example_inputs

    inputs = example_inputs(model.cfg, seed=1)
    with torch.inference_mode():
        ref = EagerBackend(model)(*inputs)
    got = OnnxRuntimeBackend(model, path, threads)(*inputs)
    return {k: float((got[k] - ref[k]).abs().max()) for k in OUTPUT_NAMES}
