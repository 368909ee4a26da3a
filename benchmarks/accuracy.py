"""Accuracy of models on a NOCS-format test split, with the paper's table (UniDP protocol).

    python benchmarks/accuracy.py --data /data/synth --split test --models default runs/frozen/model.pt --oracle

Each row runs one model over the split (or, for ``oracle``, ground-truth prototype
correspondences through the same solvers, at the default model's cell grid: the upper bound
of the paper's Table 5) and prints the scale-agnostic metrics in the paper's column order,
beside the paper's own REAL275 numbers (Table 1). ``--json`` also writes every report.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from lightproto.data import NOCSDataset
from lightproto.detector import Detector
from lightproto.evaluation import predict_records
from lightproto.metrics import evaluate

COLUMNS = (
    "NIoU25", "NIoU50", "NIoU75", "5deg0.2d", "5deg0.5d", "10deg0.2d", "10deg0.5d", "0.2d", "0.5d", "5deg", "10deg"
)
#: The paper's REAL275 numbers (UniDP, Table 1) for the columns it reports.
PAPER_REAL275 = {"NIoU25": 75.2, "NIoU50": 53.7, "NIoU75": 19.2, "5deg0.2d": 25.1, "10deg0.5d": 66.1, "0.5d": 83.7,
                 "10deg": 68.8}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--models", nargs="+", default=["default"])
    parser.add_argument("--oracle", action="store_true", help="add the ground-truth-correspondence upper bound")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", default=None, help="write all reports to this JSON file")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    ds = NOCSDataset(args.data, split=args.split)
    n = len(ds) if args.limit is None else min(len(ds), args.limit)
    rows, reports = [], {}
    runs = [(m, m, "model") for m in args.models]
    if args.oracle:
        runs.append(("oracle (GT correspondences)", args.models[0], "oracle"))
    for name, model, source in runs:
        det = Detector.load(model, threads=args.threads)
        t0 = time.perf_counter()
        records = predict_records(det, ds, source=source, limit=args.limit, progress=False)
        wall = time.perf_counter() - t0
        rep = evaluate(records, protocol="unidp").to_dict()
        reports[name] = rep
        rows.append((name, rep["scale_agnostic"]["mean"], wall / n))
    print(f"{args.data}::{args.split}, {n} images, UniDP protocol, scale-agnostic metrics (AP %), 6-class mean")
    head = f"| {'method':<32} | " + " | ".join(f"{c:>9}" for c in COLUMNS) + " | s/img |"
    print(head)
    print("|" + "-" * (len(head) - 2) + "|")
    for name, m, spi in rows:
        print(f"| {name:<32} | " + " | ".join(f"{m[c]:>9.1f}" for c in COLUMNS) + f" | {spi:5.2f} |")
    print(f"| {'paper, REAL275 (Table 1)':<32} | "
          + " | ".join(f"{PAPER_REAL275[c]:>9.1f}" if c in PAPER_REAL275 else f"{'-':>9}" for c in COLUMNS)
          + " |   -   |")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(reports, f, indent=1)


if __name__ == "__main__":
    main()
