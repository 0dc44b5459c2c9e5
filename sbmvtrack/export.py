"""`sbmvtrack export CHECKPOINT --onnx model.onnx`: write the fused inference network as an ONNX graph.

The graph, its inputs and outputs are described in :mod:`sbmvtrack.tracking.onnx_graph`; this module is
the command: it loads the checkpoint, fuses the network, writes the file atomically and checks it
against PyTorch in ONNX Runtime (when installed).
"""

from __future__ import annotations

import argparse
import sys

from sbmvtrack.tracking.onnx_graph import check_onnx, export_onnx


def cmd_export(args: argparse.Namespace) -> int:
    from sbmvtrack.checkpoint import CheckpointError, load_inference_model
    from sbmvtrack.config.errors import ConfigError
    from sbmvtrack.config.loading import load_config
    from sbmvtrack.models.fuse import fuse_for_inference
    from sbmvtrack.preflight import check_output_file

    check_output_file(args.onnx, "--onnx")  # before the load and the export
    try:
        cfg = load_config(args.config) if args.config else None
        model, cfg = load_inference_model(args.checkpoint, cfg)
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    fused = fuse_for_inference(model, inplace=True)
    path = export_onnx(fused, args.onnx)
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        print(f"wrote {path} (onnxruntime not installed: not checked)", file=sys.stderr)
        return 0
    diffs = check_onnx(fused, path)
    print(f"wrote {path}; onnxruntime vs PyTorch, max abs difference: "
          + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()), file=sys.stderr)
    return 0
