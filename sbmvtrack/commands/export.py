"""``sbmvtrack export CHECKPOINT --onnx model.onnx``: the fused inference network as an ONNX graph.

The graph, its inputs and outputs are described in :mod:`sbmvtrack.tracking.onnx_graph`. The checkpoint
is loaded and fused, the file written atomically and, when onnxruntime is installed, checked against
PyTorch.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.preflight import check_output_file
from sbmvtrack.models.checkpoint import load_inference_model
from sbmvtrack.models.fuse import fuse_for_inference
from sbmvtrack.tracking.onnx_graph import check_onnx, export_onnx


@dataclass(frozen=True)
class ExportOptions:
    checkpoint: Path
    onnx: Path  # the .onnx file to write
    config: Path | None = None  # default: the one stored in the checkpoint


def export(opts: ExportOptions) -> int:
    check_output_file(opts.onnx, "--onnx")  # before the load and the export
    cfg = load_config(opts.config) if opts.config else None
    model, cfg = load_inference_model(opts.checkpoint, cfg)
    fused = fuse_for_inference(model, inplace=True)
    path = export_onnx(fused, opts.onnx)
    try:
        import onnxruntime  # noqa: F401  (only whether it is installed)
    except ImportError:
        print(f"wrote {path} (onnxruntime not installed: not checked)", file=sys.stderr)
        return 0
    diffs = check_onnx(fused, path)
    print(f"wrote {path}; onnxruntime vs PyTorch, max abs difference: "
          + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()), file=sys.stderr)
    return 0
