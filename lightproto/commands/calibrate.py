"""``lightproto calibrate``: choose the similarity threshold t2 of a model on a validation split."""

from __future__ import annotations

import argparse
import json
import logging
import sys

HELP = "calibrate a model's similarity threshold t2 on a validation split and write the calibrated model"

log = logging.getLogger(__name__)

DEFAULT_THRESHOLDS = "0.2,0.25,0.3,0.35,0.4,0.5,0.6,0.7"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``lightproto calibrate``."""
    p.add_argument("--model", default="default", help="'default' or a model file")
    p.add_argument("--data", required=True, metavar="DIR", help="NOCS-format dataset holding the validation split")
    p.add_argument("--split", required=True, help="subset folder of --data holding validation images (e.g. val); "
                   "never the test split")
    p.add_argument("--images", type=int, default=40, help="validation images used (default 40)")
    p.add_argument("--thresholds", default=DEFAULT_THRESHOLDS, metavar="T,T,...",
                   help=f"candidate t2 values (default {DEFAULT_THRESHOLDS})")
    p.add_argument("--metric", default="10deg0.5d", choices=("NIoU25", "NIoU50", "5deg0.2d", "10deg0.5d"),
                   help="metric to maximise (UniDP, scale-agnostic 6-class mean; default 10deg0.5d)")
    p.add_argument("--out", required=True, metavar="FILE", help="the calibrated model file to write")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _parse_thresholds(text: str) -> tuple[float, ...]:
    from ..errors import InputError

    try:
        ts = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        ts = ()
    if not ts or not all(-1.0 <= t <= 1.0 for t in ts):
        raise InputError(f"--thresholds must be comma-separated numbers in [-1, 1], got {text!r}")
    return ts


def run(args: argparse.Namespace) -> int:
    """Calibrate, print the table, write the model with the chosen t2 (both branches)."""
    from ..data import NOCSDataset
    from ..detector import DEFAULT_MODEL, Detector
    from ..errors import InputError
    from ..evaluation import calibrate_similarity
    from ..modelfile import load_model_file, save_model_file

    thresholds = _parse_thresholds(args.thresholds)
    if args.images < 1:
        raise InputError(f"--images must be at least 1, got {args.images}")
    from pathlib import Path

    if any("test" in part.lower() for part in (*Path(args.data).parts, args.split)):
        log.warning("calibrating on %s::%s: a threshold chosen on test images inflates their test numbers",
                    args.data, args.split)
    overrides = {} if args.threads is None else {"threads": args.threads}
    detector = Detector.load(args.model, **overrides)
    dataset = NOCSDataset(args.data, split=args.split)
    best, table = calibrate_similarity(detector, dataset, thresholds, metric=args.metric, limit=args.images,
                                       progress=not args.no_progress)
    names = list(next(iter(table.values())))
    print(f"{'t2':>6}" + "".join(f"{n:>11}" for n in names))
    for t, row in table.items():
        mark = "  <- chosen" if t == best else ""
        print(f"{t:>6.2f}" + "".join(f"{row[n]:>11.1f}" for n in names) + mark)
    mf = load_model_file(DEFAULT_MODEL if str(args.model) == "default" else args.model)
    mf.inference["similarity_threshold"] = best
    mf.inference["instance_similarity_threshold"] = best
    mf.meta["calibration"] = {
        "data": str(args.data), "split": args.split, "images": min(args.images, len(dataset)),
        "metric": args.metric, "table": {str(t): row for t, row in table.items()}, "chosen": best,
    }
    save_model_file(args.out, mf)
    print(json.dumps({"similarity_threshold": best, "model": str(args.out)}), file=sys.stderr)
    return 0
