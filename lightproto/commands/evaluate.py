"""``lightproto evaluate``: evaluate per-image results and print the paper's tables.

The command has two steps: *produce records* (read the field's ``results_*.pkl`` with
``--results``, or run a model over a NOCS-format dataset with ``--data``: the model, its
oracle upper bound, RoI-restricted, or on corrupted images), then *evaluate and print*
(:func:`lightproto.metrics.evaluate`, tables or JSON on stdout, optional plots).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from . import add_model_argument, add_option_argument, detector_overrides

HELP = "evaluate results (results_*.pkl) or a model over a NOCS-format dataset and print the paper's tables"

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
    which.add_argument(
        "--data", metavar="DIR", help="run a model over this NOCS-format dataset (REAL275, CAMERA25, SynthNOCS)"
    )
    model = parser.add_argument_group("running a model over --data")
    model.add_argument("--split", default=None, help="subset folder of --data (real_test, val, test, ...)")
    add_model_argument(model)
    model.add_argument("--solver", choices=("usac", "colmap"), default=None, help="pose solver (default: the model's)")
    model.add_argument("--oracle", action="store_true",
                       help="ground-truth prototype correspondences instead of the model's (the upper bound)")
    model.add_argument("--roi", default=None, metavar="gt-mask|gt-prototype|BOXES.pkl",
                       help="restrict correspondences to RoIs, at most one instance each (the paper's Table 5)")
    model.add_argument("--corruption", default=None, metavar="NAME|all",
                       help="apply an image corruption (needs the robustness extra); 'all' runs the clean set and "
                       "the eight corruptions and prints the relative drop (the paper's Table 4)")
    model.add_argument("--severity", type=int, default=3, help="corruption severity 1-5 (default 3)")
    model.add_argument("--limit", type=int, default=None, help="evaluate at most this many images")
    model.add_argument("--write-results", metavar="DIR", default=None,
                       help="also write one results_*.pkl per image into DIR (the field's layout)")
    model.add_argument("--threads", type=int, default=None, help="torch threads")
    add_option_argument(model)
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


def produce_records(args: argparse.Namespace, corruption: str | None = None) -> list[dict[str, Any]]:
    """Step 1: the per-image records to evaluate, from the source the arguments name."""
    if args.results:
        from lightproto.data.results import read_results

        return read_results(args.results)
    return _run_model(args, corruption)


def _boxes(path: str) -> dict[str, Any]:
    from lightproto.data.safe_pickle import safe_load_pickle
    from lightproto.errors import InputError

    boxes = safe_load_pickle(path)
    if not isinstance(boxes, dict):
        raise InputError(
            f"--roi {path!r} must hold a dict {{image_path: {{'rois', 'class_ids'}}}}, got {type(boxes).__name__}"
        )
    return boxes


def _run_model(args: argparse.Namespace, corruption: str | None) -> list[dict[str, Any]]:
    from pathlib import Path

    from lightproto.data import NOCSDataset
    from lightproto.data.results import result_filename, write_result
    from lightproto.detector import Detector
    from lightproto.evaluation import predict_records

    overrides = detector_overrides(args.options, args.threads, args.solver)
    detector = Detector.load(args.model, **overrides)
    dataset = NOCSDataset(args.data, split=args.split)
    roi, boxes = args.roi, None
    if roi is not None and roi not in ("gt-mask", "gt-prototype"):
        roi, boxes = "boxes", _boxes(args.roi)
    transform = None
    if corruption is not None:
        from lightproto.data.corrupt import corrupt

        def transform(image, k, _name=corruption):  # noqa: ANN001, ANN202
            return corrupt(image, _name, severity=args.severity, seed=k)

    records = predict_records(
        detector, dataset, source="oracle" if args.oracle else "model", roi=roi, boxes=boxes,
        transform=transform, limit=args.limit,
    )
    if args.write_results:
        out = Path(args.write_results) / (corruption or "")
        for rec in records:
            write_result(out / result_filename(rec["image_path"]), rec)
    return records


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


def _check_args(args: argparse.Namespace) -> None:
    from lightproto.errors import InputError

    model_only = ("oracle", "roi", "corruption", "limit", "write_results", "split", "solver", "options")
    used = [k for k in model_only if getattr(args, k) not in (None, False, [])]
    if args.results and used:
        flag = "set" if used[0] == "options" else used[0].replace("_", "-")
        raise InputError(f"--{flag} needs --data (a model run), not --results")
    for flag, folder in (("--write-results", args.write_results), ("--plots", args.plots)):
        if folder is not None and os.path.exists(folder) and not os.path.isdir(folder):
            raise InputError(f"{flag} must be a folder, got {folder!r} (an existing file)")  # before the run, not after


def _robustness_table(args: argparse.Namespace) -> int:
    """Clean run plus the eight corruptions, with the relative drop per metric (Table 4)."""
    from lightproto.data.corrupt import CORRUPTIONS, require_imagecorruptions
    from lightproto.metrics import evaluate

    require_imagecorruptions()
    names = ("NIoU25", "NIoU50", "5deg0.2d", "10deg0.5d")
    clean = evaluate(produce_records(args), protocol=args.protocol).to_dict()["scale_agnostic"]["mean"]
    rows = [("clean", clean)]
    for c in CORRUPTIONS:
        rows.append((c, evaluate(produce_records(args, c), protocol=args.protocol).to_dict()["scale_agnostic"]["mean"]))
    corrupted = rows[1:]
    rows.append(("mean corrupted", {n: sum(m[n] for _, m in corrupted) / len(corrupted) for n in names}))
    print(f"{'corruption':<20}" + "".join(f"{n:>12}" for n in names) + f"{'rel. drop %':>14}")
    for name, m in rows:
        drops = [100.0 * (1.0 - m[n] / clean[n]) if clean[n] else float("nan") for n in names]
        print(f"{name:<20}" + "".join(f"{m[n]:>12.1f}" for n in names) + f"{sum(drops) / len(drops):>14.1f}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``lightproto evaluate``; returns the exit code."""
    _check_args(args)
    if args.data and args.corruption == "all":
        return _robustness_table(args)
    return evaluate_and_print(produce_records(args, args.corruption if args.data else None), args)
