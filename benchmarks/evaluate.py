"""Speed of ``lightproto.metrics.evaluate`` on a REAL275-sized synthetic result set.

REAL275's test split has 2,754 images with about 5 annotated objects each. This script generates a seeded
record set of that size (about 5 gts per image, a noisy prediction for most of them, plus false positives:
duplicates, wrong classes, random boxes) and times each protocol, both metric families, end to end
(validation included). Target (issue 3): under 20 s per evaluation on the 2-core development machine.

    python benchmarks/evaluate.py [--images 2754] [--seed 0] [--repeat 1] [--dense]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from lightproto.metrics import PROTOCOLS, dense_thresholds, evaluate
from lightproto.testing.poses import random_axis_angle_rotation, similarity_matrix
from lightproto.types import CATEGORIES

# canonical extents with unit norm, roughly the NOCS categories' proportions
_SIZES = {
    "bottle": (0.32, 0.90, 0.30),
    "bowl": (0.70, 0.32, 0.64),
    "camera": (0.62, 0.48, 0.62),
    "can": (0.45, 0.77, 0.45),
    "laptop": (0.70, 0.45, 0.56),
    "mug": (0.62, 0.50, 0.60),
}
_SCALES = {"bottle": 0.25, "bowl": 0.20, "camera": 0.20, "can": 0.15, "laptop": 0.40, "mug": 0.15}


def synthetic_records(num_images: int, seed: int) -> list[dict[str, np.ndarray]]:
    """Seeded REAL275-like records: ~5 gts per image, ~5 noisy predictions (some missed, some FPs).

    Predictions have up to 15 degrees of rotation noise, 2 cm of translation noise and 10 % (log-normal)
    scale noise; 70 % of them scale their translation with their scale, as a monocular method would.
    """
    rng = np.random.default_rng(seed)
    records = []
    for _ in range(num_images):
        n = int(np.clip(rng.poisson(5.0), 1, 9))
        g_cls = rng.integers(1, len(CATEGORIES) + 1, size=n)
        g_rt, g_size, hv = [], [], []
        p_cls, p_rt, p_size, p_score = [], [], [], []
        for c in g_cls:
            name = CATEGORIES[c - 1]
            R = random_axis_angle_rotation(rng, 180.0)
            s = _SCALES[name] * rng.uniform(0.8, 1.2)
            t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 1.4)])
            size = np.array(_SIZES[name])
            g_rt.append(similarity_matrix(R, s, t))
            g_size.append(size)
            hv.append(int(name != "mug" or rng.random() > 0.4))
            if rng.random() < 0.9:  # detected, with pose noise
                Rp = random_axis_angle_rotation(rng, 15.0) @ R
                sp = s * math.exp(rng.normal(0.0, 0.1))
                # monocular ambiguity: most methods get t and s wrong by the same factor
                tp = (t * (sp / s) if rng.random() < 0.7 else t) + rng.normal(0.0, 0.02, size=3)
                p_cls.append(c)
                p_rt.append(similarity_matrix(Rp, sp, tp))
                p_size.append(size * np.exp(rng.normal(0.0, 0.05, size=3)))
                p_score.append(rng.uniform(0.3, 1.0))
        for _ in range(rng.poisson(0.6)):  # false positives: a duplicate, a wrong class or a random box
            c = int(rng.integers(1, len(CATEGORIES) + 1))
            if p_rt and rng.random() < 0.5:
                k = int(rng.integers(len(p_rt)))
                rt = p_rt[k].copy()
                rt[:3, 3] += rng.normal(0.0, 0.03, size=3)
                c = p_cls[k] if rng.random() < 0.5 else c
            else:
                rt = similarity_matrix(
                    random_axis_angle_rotation(rng, 180.0),
                    0.2,
                    np.array([rng.uniform(-0.4, 0.4), 0.0, rng.uniform(0.6, 1.5)]),
                )
            p_cls.append(c)
            p_rt.append(rt)
            p_size.append(np.array(_SIZES[CATEGORIES[c - 1]]))
            p_score.append(rng.uniform(0.0, 0.7))
        m = len(p_cls)
        records.append(
            {
                "gt_class_ids": g_cls.astype(np.int64),
                "gt_RTs": np.array(g_rt),
                "gt_scales": np.array(g_size),
                "gt_handle_visibility": np.array(hv, dtype=np.int64),
                "pred_class_ids": np.array(p_cls, dtype=np.int64),
                "pred_RTs": np.array(p_rt).reshape(m, 4, 4),
                "pred_scales": np.array(p_size).reshape(m, 3),
                "pred_scores": np.array(p_score),
            }
        )
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--images", type=int, default=2754)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=1, help="runs per protocol; the best time is printed")
    parser.add_argument("--dense", action="store_true", help="also time the dense sweeps used for --plots")
    args = parser.parse_args()

    t0 = time.perf_counter()
    records = synthetic_records(args.images, args.seed)
    gen = time.perf_counter() - t0
    n_gt = sum(len(r["gt_class_ids"]) for r in records)
    n_pred = sum(len(r["pred_class_ids"]) for r in records)
    print(f"records: {len(records)} images, {n_gt} gts, {n_pred} predictions (generated in {gen:.1f} s)")
    print()
    print("| protocol | thresholds | wall time (s) | NIoU50 | 10deg0.2d | IoU50 | 10deg5cm |")
    print("|---|---|---:|---:|---:|---:|---:|")
    variants = [("default", {})]
    if args.dense:
        variants.append(
            ("dense", {"absolute": dense_thresholds("absolute"), "scale_agnostic": dense_thresholds("scale_agnostic")})
        )
    for protocol in PROTOCOLS:
        for label, kwargs in variants:
            best = math.inf
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                report = evaluate(records, protocol, **kwargs)
                best = min(best, time.perf_counter() - t0)
            sa, ab = report.scale_agnostic.mean_percent, report.absolute.mean_percent
            print(
                f"| {protocol} | {label} | {best:.2f} | {sa['NIoU50']:.1f} | {sa['10deg0.2d']:.1f} | "
                f"{ab['IoU50']:.1f} | {ab['10deg5cm']:.1f} |"
            )


if __name__ == "__main__":
    main()
