"""The `sbmvtrack` command line: the parser, the call of the command (:mod:`sbmvtrack.commands`, imported on
demand) and the one error boundary.

Every command runs inside one error boundary (:func:`run_command`):

- a known error (a bad config key, a missing file, a malformed annotation, ...) prints one line,
  ``error: ...``, naming the file, line, key or path, and exits with status 2;
- an OSError (disk full, read-only folder, permission, a folder where a file is needed) prints the
  path and the reason, and exits with status 2;
- anything else is a bug: one line with the exception and the path of a log file holding the
  traceback, exit status 1. ``--debug`` (or ``SBMVTRACK_DEBUG=1``) shows the traceback instead.

Ctrl-C exits with status 130. Warnings are printed as one ``warning: ...`` line each.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib
import math
import os
import re
import sys
import tempfile
import traceback
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from sbmvtrack.data.datasets import TESTABLE_NAMES
from sbmvtrack.foundation.errors import SbmvtrackError
from sbmvtrack.tracking.backend_options import add_backend_arguments

if TYPE_CHECKING:
    from sbmvtrack.foundation.runtime import ThreadPolicy

# command -> (module, function, options class); the function takes the options dataclass (built from the
# parsed values by field name) and returns the exit status.
COMMANDS = {
    "profile": ("sbmvtrack.commands.profile", "profile", "ProfileOptions"),
    "energy": ("sbmvtrack.commands.profile", "energy", "EnergyOptions"),
    "data verify": ("sbmvtrack.commands.data", "verify", "VerifyOptions"),
    "data synth": ("sbmvtrack.commands.data", "synth", "GenerateOptions"),
    "data photo": ("sbmvtrack.commands.data", "photo", "GenerateOptions"),
    "train": ("sbmvtrack.commands.train", "train", "TrainOptions"),
    "test": ("sbmvtrack.commands.evaluate", "test", "TestOptions"),
    "eval": ("sbmvtrack.commands.evaluate", "evaluate", "EvalOptions"),
    "track": ("sbmvtrack.commands.track", "track", "TrackOptions"),
    "demo": ("sbmvtrack.commands.demo", "demo", "DemoOptions"),
    "export": ("sbmvtrack.commands.export", "export", "ExportOptions"),
    "study": ("sbmvtrack.commands.study", "study", "StudyOptions"),
    "config show": ("sbmvtrack.commands.config", "show", "ShowOptions"),
}
# Parsed values that are the command line's own, not a command's option.
CLI_ONLY = ("command", "data_command", "config_command", "debug")
LOG_DIR_VAR = "SBMVTRACK_LOG_DIR"
DEBUG_VAR = "SBMVTRACK_DEBUG"
MAX_MESSAGE = 600  # characters of one error line; the log file (on --debug, the traceback) has the rest
# Commands that run torch: the CLI entry sets their intra-op threads (every command gets the wait policy).
TORCH_COMMANDS = ("profile", "train", "test", "track", "demo", "study")


def _number(kind: type, lo: float, inclusive: bool) -> Callable[[str], float]:
    """An argparse type: a ``kind`` number >= lo (inclusive) or > lo."""
    bound = f">= {lo:g}" if inclusive else f"> {lo:g}"

    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                             f"got '{text}'") from None
        if not math.isfinite(value) or not (value >= lo if inclusive else value > lo):
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text}")
        return value

    parse.__name__ = f"{kind.__name__} {bound}"
    return parse


positive_int = _number(int, 1, True)
count = _number(int, 0, True)
positive_float = _number(float, 0, False)


def _add_profile(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="parameters, MACs, firing rates, energy and latency of a config")
    p.add_argument("config", type=Path)
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--runs", type=count, default=10, help="timed forward passes (model-only latency)")
    p.add_argument("--tracking-frames", type=count, default=None,
                   help="time end-to-end tracking (crop + forward + decode) over this many frames "
                        "(default: as many as --runs; 0: off)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (default: measured when the first backend is built, 1 against the "
                        "cores it may use, the faster kept)")
    p.add_argument("--device", default="cpu")
    add_backend_arguments(p, several=True)


def _add_data(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="dataset tools")
    dsub = p.add_subparsers(dest="data_command", required=True)
    v = dsub.add_parser("verify", help="check a dataset's on-disk layout and annotations")
    v.add_argument("name")
    v.add_argument("--root", type=Path, required=True)
    v.add_argument("--split", default=None, help="training sets: which split (e.g. train, test, a names file)")
    v.add_argument("--json", action="store_true")
    v.add_argument("--quick", action="store_true",
                   help="check only the first and last frame of each video (default: every frame's file)")
    for name, what in (("synth", "the synthetic UAV benchmark"),
                       ("photo", "the photo benchmark (real photographs; needs the 'photos' extra)")):
        s = dsub.add_parser(name, help=f"generate {what}")
        s.add_argument("out", type=Path)
        s.add_argument("--train", type=count, default=None, help="training sequences (GOT-10k layout)")
        s.add_argument("--test", type=count, default=None, help="test sequences (UAV123 layout)")
        s.add_argument("--seed", type=count, default=0)
        s.add_argument("--frames", type=_number(int, 2, True), default=None, help="frames per test sequence")


def _add_config(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="config tools")
    csub = p.add_subparsers(dest="config_command", required=True)
    s = csub.add_parser("show", help="the resolved config of a YAML file, a checkpoint or a run folder")
    s.add_argument("source", type=Path, help="a YAML config, a checkpoint (.pt) or a run folder")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--changed", action="store_true", help="only the dotted keys that differ from the defaults")


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a config")
    p.add_argument("config", type=Path)
    p.add_argument("--output", type=Path, default=None, help="run directory (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --output")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--paths", type=Path, default=None, help="YAML file mapping dataset names to roots")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads per process (default: the cores it may use / local world size)")


def _add_test(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("test", help="run the online tracker over a benchmark")
    p.add_argument("config", type=Path)
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--dataset", required=True, choices=TESTABLE_NAMES)
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--output", type=Path, default=None)
    p.add_argument("--workers", type=positive_int, default=1)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--int-boxes", action="store_true", help="write int-truncated boxes (OSTrack family)")
    p.add_argument("--result-names", default="plain", choices=["plain", "pytracking"],
                   help="result file names: <seq>.txt, or pytracking's / OSTrack's (uav_<seq>.txt on UAV123)")
    p.add_argument("--sequences", nargs="*", default=None, help="only these sequences")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch threads (per worker with --workers > 1; default 1 per worker, else the cores)")
    p.add_argument("--device", default="auto", help="'auto' (cuda when available), 'cpu', 'cuda', 'cuda:N'")
    add_backend_arguments(p)


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="OPE evaluation of one or more result folders")
    p.add_argument("results", type=Path, nargs="+")
    p.add_argument("--dataset", required=True, choices=TESTABLE_NAMES)
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--json", action="store_true")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR")
    p.add_argument("--attributes", action="store_true")
    p.add_argument("--convention", default="ostrack", choices=["ostrack", "exclude-invalid", "pysot"])
    p.add_argument("--sequences", nargs="*", default=None, help="only these sequences")


def _add_energy(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("energy", help="energy report of a `sbmvtrack test` results folder")
    p.add_argument("results", type=Path, nargs="+")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR")
    p.add_argument("--dataset", default=None, choices=TESTABLE_NAMES, help="for the power-accuracy plot")
    p.add_argument("--root", type=Path, default=None)
    p.add_argument("--convention", default="ostrack", choices=["ostrack", "exclude-invalid", "pysot"],
                   help="invalid-GT convention of the success AUC (power-accuracy plot)")
    p.add_argument("--paper-points", action="store_true",
                   help="add the paper's reported (mJ, success) points to the power-accuracy plot")
    p.add_argument("--output", type=Path, default=None, metavar="FILE", help="also write the JSON report to FILE")


def _add_track(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="track one target in a video, a folder of frames, a camera or a stream")
    p.add_argument("source", help="video file, frame folder, camera index (0), device (/dev/video0), "
                                  "rtsp:// or http(s):// URL, or GStreamer pipeline")
    p.add_argument("--init", required=True, help="x,y,w,h of the target in the first frame")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="tracker checkpoint or run folder (default: the shipped sbmvtrack_release weights)")
    p.add_argument("--config", type=Path, default=None, help="config (default: the one stored in the checkpoint)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of that config, e.g. tracker.size_update_rate=0.5 (repeatable)")
    p.add_argument("--out", type=Path, default=None, help="annotated video (.mp4)")
    p.add_argument("--results", default=None,
                   help="one line per frame: x,y,w,h text, or JSON lines for a .jsonl name or '-' (stdout)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="stop after this many frames")
    p.add_argument("--frame-policy", default="auto", choices=["auto", "latest", "all"],
                   help="live sources: 'latest' (default) tracks the newest frame and drops the ones the "
                        "tracker had no time for; 'all' reads every frame in turn (files always do)")
    p.add_argument("--capture-backend", default="auto", choices=["auto", "v4l2", "ffmpeg", "gstreamer"],
                   help="OpenCV capture backend of a live source (default: OpenCV's choice for cameras, "
                        "FFMPEG for URLs, GSTREAMER for pipelines)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (default: the cores it may use)")
    p.add_argument("--fps", type=positive_float, default=None,
                   help="output video frame rate (default: the source's, or 30)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-energy", dest="energy", action="store_false",
                   help="do not record firing rates, so no energy estimate: recording them costs several ms "
                        "a frame at 1 thread (the latency of the Python API, which does not record them)")
    add_backend_arguments(p)


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write the fused inference network as ONNX (templates + search in, maps out)")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--onnx", type=Path, required=True, metavar="FILE", help="the .onnx file to write")
    p.add_argument("--config", type=Path, default=None, help="config (default: the one stored in the checkpoint)")


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="benchmarks -> the shipped tracker and the references -> eval -> report "
                                    "(--from-scratch: also train tiny here)")
    p.add_argument("--output", type=Path, default=Path("runs/demo"))
    p.add_argument("--smoke", action="store_true", help="a seconds-long run at a tiny setting (tests)")
    p.add_argument("--config", type=Path, default=None,
                   help="with --from-scratch: the config to train (default configs/demo.yaml)")
    p.add_argument("--from-scratch", action="store_true",
                   help="also train the tiny network here in its fixed steps and report it beside the shipped one")
    p.add_argument("--readme", type=Path, default=None,
                   help="maintainers: also publish the measured summary into this README's demo section")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (default: the cores it may use)")


def _add_study(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="train and test the ablation variants of a study plan (CONFIG_DIR/study.yaml)")
    p.add_argument("config_dir", type=Path, help="folder with study.yaml and the ablation configs it names")
    p.add_argument("--output", type=Path, default=Path("runs/study"))
    p.add_argument("--seeds", type=positive_int, default=2, help="training seeds per variant (0 .. N-1)")
    p.add_argument("--jobs", type=positive_int, default=1, help="(variant, seed) runs in parallel, 1 thread each")
    p.add_argument("--only", default=None, help="comma-separated variant keys (default: all)")
    p.add_argument("--data", type=Path, default=None,
                   help="an existing synthetic benchmark folder (default: generate one)")
    p.add_argument("--smoke", action="store_true", help="a seconds-long run at a tiny setting (tests)")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (training runs 1 per job regardless)")


class Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (subcommand parsers are made of the same class)."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _debug_flag(parser: argparse.ArgumentParser, default: object) -> None:
    parser.add_argument("--debug", action="store_true", default=default,
                        help="show the Python traceback of an error (also: SBMVTRACK_DEBUG=1)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="sbmvtrack", description=__doc__.split("\n\n")[0])
    _debug_flag(parser, False)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_profile, _add_data, _add_config, _add_train, _add_test, _add_eval, _add_energy, _add_track,
                _add_demo, _add_export, _add_study):
        add(sub)
    for choice in {id(p): p for p in sub.choices.values()}.values():
        # SUPPRESS: a subcommand's default must not hide `sbmvtrack --debug CMD`
        targets = [choice] + [p for a in choice._actions if isinstance(a, argparse._SubParsersAction)
                              for p in a.choices.values()]
        for target in targets:
            _debug_flag(target, argparse.SUPPRESS)
    return parser


# A value that starts with '-' (`--init -5,10,30,30`, `--fps -5`) is read by argparse as an unknown
# option, whose message ("expected one argument") hides the real problem; `--opt=-5` is what was meant.
_NEGATIVE = re.compile(r"^-[\d.]")


def _join_negative_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    for token in argv:
        if out and _NEGATIVE.match(token) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def apply_thread_policy(args: argparse.Namespace) -> ThreadPolicy | None:
    """Wait and thread policy of this process (sbmvtrack.foundation.runtime), before a command imports torch; the
    policy of a torch command, None for the others."""
    from sbmvtrack.foundation import runtime

    if args.command in TORCH_COMMANDS:
        return runtime.apply_policy(getattr(args, "threads", None))
    runtime.set_wait_policy()  # no torch work of its own; its worker processes inherit the wait variables
    return None


def _command(args: argparse.Namespace, policy: ThreadPolicy | None) -> tuple[Callable[[object], int], object]:
    """The command's function and its options, built from the parsed values by field name (and the
    thread policy in force, for a command whose options have a ``thread_policy``)."""
    sub_command = {"data": "data_command", "config": "config_command"}.get(args.command)
    key = f"{args.command} {getattr(args, sub_command)}" if sub_command else args.command
    module_name, func_name, options_name = COMMANDS[key]
    module = importlib.import_module(module_name)
    options_cls = getattr(module, options_name)
    values = {k: v for k, v in vars(args).items() if k not in CLI_ONLY}
    names = {f.name for f in dataclasses.fields(options_cls)}
    if "thread_policy" in names:
        values["thread_policy"] = policy
    if set(values) - names:  # a parser option the command would silently ignore: a bug here
        raise TypeError(f"{options_name} has no field for {', '.join(sorted(set(values) - names))}")
    return getattr(module, func_name), options_cls(**values)


def one_line(message: str) -> str:
    """The message of an error as one line; a DataLoader worker's re-raised error keeps only its own text."""
    if "Original Traceback" in message:  # torch.utils.data re-raises a worker's error with its traceback
        last = [line for line in message.splitlines() if line.strip()][-1]
        message = last.split(": ", 1)[1] if re.match(r"^[\w.]+: ", last) else last
    message = " ".join(message.split())
    return message if len(message) <= MAX_MESSAGE else message[: MAX_MESSAGE - 3] + "..."


def _log_dir() -> Path:
    return Path(os.environ.get(LOG_DIR_VAR) or Path(tempfile.gettempdir()) / "sbmvtrack-logs")


def write_crash_log(argv: list[str], err: BaseException) -> Path | None:
    """The traceback of an unexpected error in a new log file; None when no log can be written."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        folder = _log_dir()
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"crash-{stamp}-{os.getpid()}.log"
        with open(path, "w", encoding="utf-8") as f:
            f.write(f"sbmvtrack {' '.join(argv)}\npython {sys.version.split()[0]}, cwd {os.getcwd()}\n\n")
            f.write("".join(traceback.format_exception(type(err), err, err.__traceback__)))
    except OSError:
        return None
    return path


def _show_warning(message: Warning | str, category: type, filename: str, lineno: int, file=None,
                  line: str | None = None) -> None:
    print(f"warning: {one_line(str(message))}", file=sys.stderr if file is None else file)


def run_command(func: Callable[[argparse.Namespace], int], args: argparse.Namespace, argv: list[str]) -> int:
    """Run one command inside the error boundary (see the module docstring)."""
    from sbmvtrack.foundation.fileio import describe_os_error

    debug = getattr(args, "debug", False) or os.environ.get(DEBUG_VAR, "") not in ("", "0")
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            return int(func(args) or 0)
        except KeyboardInterrupt as err:
            if debug:
                raise
            print(one_line(str(err)) or "interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:  # `sbmvtrack ... | head`: the reader left, nothing to report
            sys.stdout = open(os.devnull, "w")  # keeps the interpreter's flush at exit quiet
            return 1
        except Exception as err:
            if debug:
                raise
            if isinstance(err, SbmvtrackError):
                print(f"error: {one_line(str(err))}", file=sys.stderr)
                return 2
            if isinstance(err, OSError):
                print(f"error: {one_line(describe_os_error(err))}", file=sys.stderr)
                return 2
            if isinstance(err, MemoryError) or type(err).__name__ == "OutOfMemoryError":
                print(f"error: out of memory ({one_line(str(err)) or type(err).__name__}); try a smaller "
                      "batch, fewer workers or a smaller config", file=sys.stderr)
                return 2
            log = write_crash_log(argv, err)
            where = f"the traceback is in {log}" if log else "no log file could be written"
            print(f"error: unexpected {type(err).__name__}: {one_line(str(err))} (a bug in sbmvtrack; {where}; "
                  "--debug prints it)", file=sys.stderr)
            return 1


def main(argv: list[str] | None = None) -> int:
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(argv)
    return run_command(_run, args, argv)


def _run(args: argparse.Namespace) -> int:
    """The thread policy, the command's import and the command itself: all inside the boundary."""
    func, options = _command(args, apply_thread_policy(args))
    return func(options)


if __name__ == "__main__":
    sys.exit(main())
