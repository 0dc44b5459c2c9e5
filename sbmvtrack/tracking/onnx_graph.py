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

from sbmvtrack.foundation.fileio import atomic_open
from sbmvtrack.tracking.inference_net import MAP_KEYS, InferenceNet, example_inputs

INPUT_NAMES = ("z1", "z2", "x")
OUTPUT_NAMES = ("score_map", "size_map", "offset_map")
OPSET = 17


def export_onnx(model: nn.Module, path: str | Path, opset: int = OPSET, with_spikes: bool = False) -> Path:
    """Write the ONNX graph of a fused fp32 network (see :func:`fuse_for_inference`) to ``path``.

    ``with_spikes`` adds every neuron's integer activation as an output named ``spike:<module path>``
    (for parity checks; the tracker does not need them).
    """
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


def open_session(path: str | Path, threads: int | None = None):
    """An ONNX Runtime CPU session on ``threads`` intra-op threads (default: as many as torch uses)."""
    import onnxruntime as ort  # the caller checks that it is installed

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads or torch.get_num_threads()
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # ORT's pool spins between runs by default; like a spinning OpenMP team it then fights any other
    # busy process for the cores (sbmvtrack.foundation.runtime sets passive OpenMP wait for the same reason).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def run_session(session, z1: torch.Tensor, z2: torch.Tensor, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """The output maps of one session run (fp32 torch tensors, by output name)."""
    names = [o.name for o in session.get_outputs()]
    feeds = {i.name: t.detach().cpu().float().contiguous().numpy()
             for i, t in zip(session.get_inputs(), (z1, z2, x), strict=True)}
    return {n: torch.from_numpy(v) for n, v in zip(names, session.run(names, feeds), strict=True)}


def check_onnx(model: nn.Module, path: str | Path, threads: int | None = None) -> dict[str, float]:
    """Max |ONNX Runtime - PyTorch| of each output map on seeded inputs."""
    inputs = example_inputs(model.cfg, seed=1)
    with torch.inference_mode():
        ref = dict(zip(MAP_KEYS, InferenceNet(model).eval()(*inputs), strict=True))
    got = run_session(open_session(path, threads), *inputs)
    return {k: float((got[k] - ref[k]).abs().max()) for k in OUTPUT_NAMES}
