"""Evaluate a model on REAL275 (or CAMERA25, or a SynthNOCS folder) with the paper's protocol.

    python examples/evaluate_real275.py /data/REAL275 --split real_test
    python examples/evaluate_real275.py /data/REAL275 --split real_test --oracle   # upper bound

Point it at the dataset folder as the field distributes and preprocesses it (``real_test/``,
``obj_models/``, the ``*_label.pkl`` files). It runs the detector over every image, writes the
field's per-image result pickles (readable by other tools) and prints the UniDP table.
Run without arguments, it evaluates the small SynthNOCS sample shipped with the examples.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from lightproto import Detector
from lightproto.data import NOCSDataset
from lightproto.data.results import result_filename, write_result
from lightproto.evaluation import predict_records
from lightproto.metrics import evaluate, format_report

EXAMPLES = Path(__file__).resolve().parent / "data" / "synthnocs"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", nargs="?", default=str(EXAMPLES), help="dataset folder")
    parser.add_argument("--split", default=None, help="real_test, val, ... (default: the whole folder)")
    parser.add_argument("--model", default="default")
    parser.add_argument("--oracle", action="store_true", help="ground-truth correspondences (upper bound)")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--results", default="results_out", help="where to write results_*.pkl")
    args = parser.parse_args()

    # REAL275/CAMERA25 folders pick their camera by subset; SynthNOCS folders carry a camera.json.
    dataset = NOCSDataset(args.root, split=args.split)
    detector = Detector.load(args.model)
    records = predict_records(detector, dataset, source="oracle" if args.oracle else "model", limit=args.limit)
    out = Path(args.results)
    for rec in records:
        write_result(out / result_filename(rec["image_path"]), rec)
    print(format_report(evaluate(records, protocol="unidp"), "table"))
    print(f"{len(records)} images; result pickles in {out}/")


if __name__ == "__main__":
    main()
