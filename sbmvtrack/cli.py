"""The `sbmvtrack` command line. Each command's work lives in its own module, imported on demand."""

from __future__ import annotations

import argparse
import importlib
import sys

from sbmvtrack.tracking.backend_options import add_backend_arguments

# command -> "module:function"; the function takes the parsed argparse.Namespace and returns an exit code.
COMMANDS = {
    "profile": "sbmvtrack.profile:cmd_profile",
    "data verify": "sbmvtrack.data.verify:cmd_verify",
    "data synth": "sbmvtrack.data.synthetic:cmd_synth",
    "train": "sbmvtrack.training.trainer:cmd_train",
    "test": "sbmvtrack.evaluation.runner:cmd_test",
    "eval": "sbmvtrack.evaluation.report:cmd_eval",
    "energy": "sbmvtrack.evaluation.energy_report:cmd_energy",
    "track": "sbmvtrack.tracking.video:cmd_track",
    "demo": "sbmvtrack.demo:cmd_demo",
    "export": "sbmvtrack.export:cmd_export",
}

# Commands that run torch: the CLI entry sets their intra-op threads (every command gets the wait policy).
TORCH_COMMANDS = ("profile", "train", "test", "track", "demo")

BENCHMARKS = ["uav123", "uav123_10fps", "uav20l", "uavdt", "visdrone2018", "visdrone2019", "uavtrack112",
              "uavtrack112_l", "synthetic", "lasot", "got10k"]


def _add_profile(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="parameters, MACs, firing rates, energy and latency of a config")
    p.add_argument("config")
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--runs", type=int, default=10, help="timed forward passes (model-only latency)")
    p.add_argument("--tracking-frames", type=int, default=None,
                   help="time end-to-end tracking (crop + forward + decode) over this many frames "
                        "(default: as many as --runs; 0: off)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the cores it may use)")
    p.add_argument("--device", default="cpu")
    add_backend_arguments(p, several=True)


def _add_data(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="dataset tools")
    dsub = p.add_subparsers(dest="data_command", required=True)
    v = dsub.add_parser("verify", help="check a dataset's on-disk layout and annotations")
    v.add_argument("name")
    v.add_argument("--root", required=True)
    v.add_argument("--split", default=None, help="training sets: which split (e.g. train, test, a names file)")
    v.add_argument("--json", action="store_true")
    s = dsub.add_parser("synth", help="generate the synthetic UAV benchmark")
    s.add_argument("out")
    s.add_argument("--train", type=int, default=None, help="training sequences (GOT-10k layout)")
    s.add_argument("--test", type=int, default=None, help="test sequences (UAV123 layout)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--frames", type=int, default=None, help="frames per test sequence")


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a config")
    p.add_argument("config")
    p.add_argument("--output", default=None, help="run directory (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --output")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--paths", default=None, help="YAML file mapping dataset names to roots")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads per process (default: the cores it may use / local world size)")


def _add_test(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("test", help="run the online tracker over a benchmark")
    p.add_argument("config")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--dataset", required=True, choices=BENCHMARKS)
    p.add_argument("--root", required=True)
    p.add_argument("--output", default=None)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--int-boxes", action="store_true", help="write int-truncated boxes (OSTrack family)")
    p.add_argument("--result-names", default="plain", choices=["plain", "pytracking"],
                   help="result file names: <seq>.txt, or pytracking's / OSTrack's (uav_<seq>.txt on UAV123)")
    p.add_argument("--sequences", nargs="*", default=None, help="only these sequences")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (per worker with --workers > 1; default 1 per worker, else the cores)")
    p.add_argument("--device", default="auto", help="'auto' (cuda when available), 'cpu', 'cuda', 'cuda:N'")
    add_backend_arguments(p)


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="OPE evaluation of one or more result folders")
    p.add_argument("results", nargs="+")
    p.add_argument("--dataset", required=True, choices=BENCHMARKS)
    p.add_argument("--root", required=True)
    p.add_argument("--json", action="store_true")
    p.add_argument("--plots", default=None, metavar="DIR")
    p.add_argument("--attributes", action="store_true")
    p.add_argument("--convention", default="ostrack", choices=["ostrack", "exclude-invalid", "pysot"])
    p.add_argument("--sequences", nargs="*", default=None, help="only these sequences")


def _add_energy(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("energy", help="energy report of a `sbmvtrack test` results folder")
    p.add_argument("results", nargs="+")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plots", default=None, metavar="DIR")
    p.add_argument("--dataset", default=None, choices=BENCHMARKS, help="for the power-accuracy plot")
    p.add_argument("--root", default=None)
    p.add_argument("--convention", default="ostrack", choices=["ostrack", "exclude-invalid", "pysot"],
                   help="invalid-GT convention of the success AUC (power-accuracy plot)")
    p.add_argument("--paper-points", action="store_true",
                   help="add the paper's reported (mJ, success) points to the power-accuracy plot")
    p.add_argument("--output", default=None, metavar="FILE", help="also write the JSON report to FILE")


def _add_track(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="track one target in a video file or a folder of frames")
    p.add_argument("source")
    p.add_argument("--init", required=True, help="x,y,w,h of the target in the first frame")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--config", default=None, help="config (default: the one stored in the checkpoint)")
    p.add_argument("--out", default=None, help="annotated video (.mp4)")
    p.add_argument("--results", default=None, help="boxes, one x,y,w,h line per frame")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the cores it may use)")
    p.add_argument("--fps", type=float, default=None, help="output video frame rate (default: the source's, or 30)")
    p.add_argument("--device", default="cpu")
    add_backend_arguments(p)


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write the fused inference network as ONNX (templates + search in, maps out)")
    p.add_argument("checkpoint")
    p.add_argument("--onnx", required=True, metavar="FILE", help="the .onnx file to write")
    p.add_argument("--config", default=None, help="config (default: the one stored in the checkpoint)")


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="synthetic data -> train tiny -> test -> eval -> report")
    p.add_argument("--output", default="runs/demo")
    p.add_argument("--smoke", action="store_true", help="a seconds-long run at a tiny setting (tests)")
    p.add_argument("--config", default=None, help="config to train (default configs/sbmvtrack_tiny.yaml)")
    p.add_argument("--readme", default=None,
                   help="maintainers: also publish the measured summary into this README's demo section")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the cores it may use)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sbmvtrack", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_profile, _add_data, _add_train, _add_test, _add_eval, _add_energy, _add_track, _add_demo,
                _add_export):
        add(sub)
    return parser


def apply_thread_policy(args: argparse.Namespace) -> None:
    """Wait and thread policy of this process (sbmvtrack.runtime), before a command imports torch."""
    from sbmvtrack import runtime

    if args.command in TORCH_COMMANDS:
        args.thread_policy = runtime.apply_policy(getattr(args, "threads", None))
    else:  # no torch work of its own; its worker processes inherit the wait variables
        runtime.set_wait_policy()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    apply_thread_policy(args)
    key = args.command if args.command != "data" else f"data {args.data_command}"
    module_name, func_name = COMMANDS[key].split(":")
    func = getattr(importlib.import_module(module_name), func_name)
    return int(func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
