"""``lightproto evaluate``: evaluate per-image results and print the paper's tables.

The command has two steps: *produce records* (today: read the field's ``results_*.pkl`` with
``--results``), then *evaluate and print* (:func:`lightproto.metrics.evaluate`, tables or JSON on stdout,
optional plots). Other record sources (running a model over a dataset) plug into the first step as
further members of the ``source`` argument group, leaving the second unchanged.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

HELP = "evaluate per-image results (results_*.pkl) with the UniDP or LaPose protocol and print the tables"

FORMATS = ("table", "markdown", "json")
PROTOCOL_CHOICES = ("unidp", "lapose")  # lightproto.metrics.PROTOCOLS, without importing it for --help


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    source = parser.add_argument_group("records (one source)")
    which = source.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--results",
        metavar="PATH",
        help="a folder of per-image results_*.pkl (read in sorted file-name order), one such pickle, "
        "or one pickle holding a list of records",
    )
    parser.add_argument(
        "--protocol",
        choices=PROTOCOL_CHOICES,
        default="unidp",
        help="unidp: the UniDP paper's official evaluator (input order, Hungarian; default); "
        "lapose: LaPose's evaluator (score-ranked, greedy)",
    )
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default="table",
        help="table: aligned text; markdown; json: exactly report.to_dict() (default: table)",
    )
    parser.add_argument(
        "--plots",
        metavar="DIR",
        help="also write AP-vs-threshold curves per category (IoU, rotation, translation; dense sweeps) "
        "as PNGs into DIR; needs matplotlib",
    )


def produce_records(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Step 1: the per-image records to evaluate, from the source the arguments name."""
    from lightproto.data.results import read_results

    return read_results(args.results)


def render(report: Any, fmt: str) -> str:
    """The report as the text the command prints: tables, markdown tables, or ``report.to_dict()`` JSON."""
    from lightproto.metrics import format_report

    if fmt == "json":
        return json.dumps(report.to_dict(), indent=2) + "\n"
    return format_report(report, fmt)


def evaluate_and_print(records: list[dict[str, Any]], args: argparse.Namespace) -> int:
    """Step 2: evaluate the records, print the report, write the plots."""
    from lightproto.metrics import dense_thresholds, evaluate

    if args.plots:  # fail before printing anything when matplotlib is missing
        from lightproto.metrics.plots import require_matplotlib

        require_matplotlib()
    report = evaluate(records, protocol=args.protocol)
    sys.stdout.write(render(report, args.format))
    if args.plots:
        from lightproto.metrics.plots import plot_curves

        dense = evaluate(
            records,
            protocol=args.protocol,
            absolute=dense_thresholds("absolute"),
            scale_agnostic=dense_thresholds("scale_agnostic"),
        )
        for path in plot_curves(dense, args.plots):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``lightproto evaluate``; returns the exit code."""
    return evaluate_and_print(produce_records(args), args)
