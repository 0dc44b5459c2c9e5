"""`sbmvtrack energy`: firing rates and energy per frame of one or more `sbmvtrack test` result folders.

The command only: reading a folder and the estimates are in :mod:`sbmvtrack.evaluation.energy_analysis`
(which says what is reported and how the templates are counted), the JSON and text forms in
:mod:`sbmvtrack.evaluation.energy_text`, the plots in :mod:`sbmvtrack.evaluation.plots`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sbmvtrack.evaluation.energy_analysis import EnergyReportError, add_accuracy, analyze_run
from sbmvtrack.evaluation.energy_text import format_report, report_json
from sbmvtrack.evaluation.results import ResultFileError, folder_labels, write_json


def cmd_energy(args: argparse.Namespace) -> int:
    from sbmvtrack.data.datasets.base import AnnotationError, DatasetLayoutError

    if (args.dataset is None) != (args.root is None):
        print("error: --dataset and --root go together", file=sys.stderr)
        return 2
    from sbmvtrack.preflight import check_output_dir, check_output_file

    if args.plots:
        check_output_dir(args.plots, "--plots")
    if getattr(args, "output", None):
        check_output_file(args.output, "--output")
    dirs = [Path(p).resolve() for p in args.results]
    try:
        runs = [analyze_run(d, n) for d, n in zip(dirs, folder_labels(dirs), strict=True)]
        for run in runs:
            add_accuracy(run, args.dataset, args.root, getattr(args, "convention", "ostrack"))
    except (EnergyReportError, ResultFileError, DatasetLayoutError, AnnotationError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.plots:
        from sbmvtrack.evaluation.plots import write_energy_plots  # matplotlib: only when plots are asked for

        written = write_energy_plots(runs, args.plots, getattr(args, "paper_points", False))
        if not any(p.name.startswith("power_accuracy") for p in written):
            print("note: no power-accuracy plot (no run has an accuracy: pass --dataset and --root)",
                  file=sys.stderr)
        print(f"wrote {len(written)} plots to {args.plots}", file=sys.stderr)
    if getattr(args, "output", None):
        write_json(args.output, report_json(runs))
    if args.json:
        print(json.dumps(report_json(runs)))
    else:
        print(format_report(runs))
    return 0
