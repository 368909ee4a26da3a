"""What the multi-instance extraction does inside the detector, model against model.

    python benchmarks/extraction_stats.py [--models conv default] [--instances 5 6 7 8] [--images 6]

Renders the seeded SynthNOCS scenes of ``benchmarks/detect.py`` (exactly k objects, the same
seed), runs each model on them with every candidate kept (``min_score=0``, no SSD boxes) and
records, for every per-category call of the 6D extraction, what
:func:`lightproto.solvers.instances.extract_instances_with_stats` reports: the points given,
the robust fits tried (proposals, local re-fits), the models accepted and the rejections by
reason, with the wall time of the call. It prints one line per model: where the 6D stage's
time goes, in counts rather than milliseconds alone.

The detector calls ``lightproto.solvers.extract_instances``; this script points that name at
a wrapper that calls ``extract_instances_with_stats`` (the same computation, plus counters) and
records its statistics. It does not change what is computed.
"""

from __future__ import annotations

import argparse
import collections
import time
from typing import Any

import numpy as np
import torch

import lightproto.solvers as solvers
from lightproto.data.synth import SynthConfig, render_scene
from lightproto.detector import Detector
from lightproto.solvers.instances import extract_instances_with_stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["conv", "default"])
    parser.add_argument("--instances", nargs="+", type=int, default=[5, 6, 7, 8], help="objects per scene")
    parser.add_argument("--images", type=int, default=6, help="scenes per instance count")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=2024, help="benchmarks/detect.py's seed (scene seed = seed + k)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    calls: list[tuple[int, Any, float]] = []

    def recording(points2d, points3d, K, solver=None, min_points=32, max_instances=10, options=None):
        t0 = time.perf_counter()
        out = extract_instances_with_stats(points2d, points3d, K, solver, min_points, max_instances, options)
        calls.append((out.stats.num_points, out.stats, time.perf_counter() - t0))
        return out.hypotheses

    solvers.extract_instances = recording  # the detector looks the name up at each call
    scenes = [render_scene(SynthConfig(objects=(k, k), distractors=(0, 0)), "test", index=i, seed=args.seed + k)
              for k in args.instances for i in range(args.images)]
    print(f"extraction statistics: {len(scenes)} SynthNOCS scenes with {args.instances} objects, "
          f"min_score 0, box_detector None, {args.threads} torch threads\n")
    print(f"{'model':<22} {'calls':>5} {'points':>7} {'proposals':>9} {'re-fits':>7} {'accepted':>8} "
          f"{'ms/img':>6} {'ms/proposal':>11}  rejected")
    for name in args.models:
        det = Detector.load(name, threads=args.threads, min_score=0.0, box_detector=None)
        det(scenes[0].image, scenes[0].camera)  # warm-up
        calls.clear()
        for sc in scenes:
            det.run(sc.image, sc.camera)
        points = sum(c[0] for c in calls)
        wall = sum(c[2] for c in calls)
        proposals = sum(c[1].proposals for c in calls)
        rejected: collections.Counter[str] = collections.Counter()
        for c in calls:
            rejected.update(c[1].rejected)
        print(f"{name:<22} {len(calls):>5} {points:>7} {proposals:>9} {sum(c[1].local_refits for c in calls):>7} "
              f"{sum(c[1].accepted for c in calls):>8} {1000 * wall / len(scenes):>6.0f} "
              f"{1000 * wall / max(proposals, 1):>11.2f}  {dict(sorted(rejected.items()))}")
    print("\npoints: matched cells given to the extraction, summed over calls; ms/img: 6D extraction time per "
          f"scene; median points per call {np.median([c[0] for c in calls]):.0f} for the last model")


if __name__ == "__main__":
    main()
