"""The two-stage mode with perfect boxes: one-stage against ``detect_in_boxes`` on ground-truth 2D boxes.

    python benchmarks/boxes2d.py --data /data/synth --split val --model mobilenet-finetuned [--limit 100]

Rows, all on the same images (UniDP protocol, scale-agnostic mean over the six categories):

* ``one-stage``: the detector as it is (every detection kept, as average precision needs);
* ``boxes, matched within the category``: :meth:`Detector.detect_in_boxes` on each annotated
  object's ground-truth 2D box (the bounds of its mask) with its category, the detector's own
  scores: the two-stage mode with a perfect 2D detector;
* ``masks, one-stage matches kept``: ``lightproto evaluate --roi gt-mask``, the paper's Table 5
  RoI mode (the one-stage matches of the object's category inside its mask, one instance).

It measures what boxes from a 2D detector can give at best, on renders, where the shipped SSD
rarely fires (README, "the two-stage mode").
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from lightproto.data import NOCSDataset
from lightproto.data.results import record_from_sample
from lightproto.detector import Detector
from lightproto.evaluation import detections_to_record, predict_records
from lightproto.metrics import evaluate
from lightproto.types import CATEGORIES

COLUMNS = ("NIoU25", "NIoU50", "5deg0.2d", "10deg0.5d", "0.5d")


def box_records(det: Detector, dataset: NOCSDataset, limit: int | None) -> list[dict]:
    """Result records of ``detect_in_boxes`` on every annotated object's mask bounds."""
    records = []
    total = len(dataset) if limit is None else min(limit, len(dataset))
    for k, sample in enumerate(tqdm(dataset, total=total, desc="boxes", unit="img")):
        if k >= total:
            break
        boxes, cats = [], []
        for i, c in enumerate(sample.category_ids):
            v, u = np.nonzero(sample.masks[i])
            if len(u) and CATEGORIES[int(c)] in det.categories:
                boxes.append([u.min(), v.min(), u.max(), v.max()])
                cats.append(CATEGORIES[int(c)])
        found = det.detect_in_boxes(sample.image, sample.camera, np.asarray(boxes, float).reshape(-1, 4), cats)
        rec = record_from_sample(sample, image_id=k)
        rec.update(detections_to_record(sorted((d for d in found if d is not None), key=lambda d: -d.score),
                                        CATEGORIES))
        records.append(rec)
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--model", default="mobilenet-finetuned")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    det = Detector.load(args.model, threads=args.threads, min_score=0.0)
    ds = NOCSDataset(args.data, split=args.split)
    rows = {
        "one-stage": predict_records(det, ds, limit=args.limit),
        "boxes, matched within the category": box_records(det, ds, args.limit),
        "masks, one-stage matches kept": predict_records(det, ds, roi="gt-mask", limit=args.limit),
    }
    n = len(rows["one-stage"])
    print(f"\nmodel {args.model}, {args.data} split {args.split}, {n} images (UniDP protocol, scale-agnostic mean)\n")
    print(f"| rows | {' | '.join(COLUMNS)} |")
    print(f"|---|{'---:|' * len(COLUMNS)}")
    for name, records in rows.items():
        mean = evaluate(records).to_dict()["scale_agnostic"]["mean"]
        print(f"| {name} | " + " | ".join(f"{mean[c]:.1f}" for c in COLUMNS) + " |")


if __name__ == "__main__":
    main()
