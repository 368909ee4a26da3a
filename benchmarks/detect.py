"""Speed of the whole detector per 640x480 image, by stage, against the number of instances.

    python benchmarks/detect.py [--model default] [--images 6] [--threads 2] [--solver usac] [--set KEY=VALUE ...]

For each instance count 1..8 it renders SynthNOCS test scenes with exactly that many
objects (seeded, so every run times the same images), runs the detector once to warm up,
then times every image and prints the median and p90 of the total and of each stage
(features, matching, 6D, 9D) in milliseconds, plus the number of detections. The last line
fits total = fixed + slope x detections by least squares over all images: the slope is what
each detection found adds, the measure of how flat the time is in the number of instances.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from lightproto.commands import add_option_argument, detector_overrides
from lightproto.data.synth import SynthConfig, render_scene
from lightproto.detector import Detector

STAGES = ("features", "matching", "pose6d", "refine9d", "boxes2d")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="default")
    parser.add_argument("--solver", default="usac", choices=("usac", "colmap"))
    parser.add_argument("--images", type=int, default=6, help="images per instance count")
    parser.add_argument("--max-instances", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--min-score", type=float, default=None,
                        help="override the model's min_score (0 keeps every hypothesis, as the per-detection fit wants)")
    add_option_argument(parser)  # --set KEY=VALUE, as for `lightproto detect`
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    overrides = detector_overrides(args.options)
    if args.min_score is not None:
        overrides["min_score"] = args.min_score
    det = Detector.load(args.model, solver=args.solver, threads=args.threads, **overrides)
    print(f"lightproto detect benchmark: model {args.model}, backend {det.backend.name} "
          f"{det.backend.input_size[1]}x{det.backend.input_size[0]} stride {det.backend.stride}, solver {args.solver}, "
          f"{args.threads} torch threads, {platform.processor() or platform.machine()}, options {overrides or 'default'}")
    scenes = {}
    for k in range(1, args.max_instances + 1):
        cfg = SynthConfig(objects=(k, k), distractors=(0, 0))
        scenes[k] = [render_scene(cfg, "test", index=i, seed=args.seed + k) for i in range(args.images)]
    cam = scenes[1][0].camera
    det(scenes[1][0].image, cam)  # warm-up
    header = f"{'inst':>4} {'n':>3} {'median':>8} {'p90':>8} " + " ".join(f"{s:>9}" for s in STAGES) + f" {'dets':>5}"
    print("\nms per image (median over images; stages are medians too)")
    print(header)
    all_totals, all_dets, all_inst = [], [], []
    for k, imgs in scenes.items():
        totals, stages, ndet = [], {s: [] for s in STAGES}, []
        for sc in imgs:
            t: dict[str, float] = {}
            t0 = time.perf_counter()
            dets = det.run(sc.image, sc.camera, timings=t)
            totals.append(time.perf_counter() - t0)
            for s in STAGES:
                stages[s].append(t.get(s, 0.0))
            ndet.append(len(dets))
        all_totals += totals
        all_dets += ndet
        all_inst += [k] * len(imgs)
        ms = lambda x, q=50: 1000 * float(np.percentile(x, q))  # noqa: E731
        print(f"{k:>4} {len(imgs):>3} {ms(totals):>8.0f} {ms(totals, 90):>8.0f} "
              + " ".join(f"{ms(stages[s]):>9.0f}" for s in STAGES) + f" {np.mean(ndet):>5.1f}")
    print(f"\nall: median {1000 * np.median(all_totals):.0f} ms, p90 {1000 * np.percentile(all_totals, 90):.0f} ms "
          f"over {len(all_totals)} images")
    totals_ms = 1000 * np.asarray(all_totals)
    slope, fixed = np.polyfit(np.asarray(all_dets, float), totals_ms, 1)
    print(f"least-squares fit: {fixed:.0f} ms + {slope:.1f} ms per detection (min_score {det.options.min_score:g})")
    slope, fixed = np.polyfit(np.asarray(all_inst, float), totals_ms, 1)
    print(f"least-squares fit: {fixed:.0f} ms + {slope:.1f} ms per instance in the image")


if __name__ == "__main__":
    main()
