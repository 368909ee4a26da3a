"""Multi-instance PnP benchmark on seeded synthetic correspondence scenes (SOLVER_NOTES §2).

For each method (the spatial extraction over the "usac" and "colmap" solvers, and a
plain sequential USAC baseline: fit, remove the inliers, repeat) and each setting it
prints instance recall (rotation < 10 deg and translation < 10 % of the distance,
greedy one-to-one), false positives per image, median rotation / translation errors
of the recovered instances before and after the 9D refinement, the extraction time
per image and the 9D time per instance. Everything runs in this one process on one
thread (``cv2.setNumThreads(1)``), so the methods share the same conditions.

Settings:
  multi   1-6 instances, shape deviation 0.1, 1/4 resolution, 30-70 % outliers (SOLVER_NOTES §2.1)
  single  one rigid instance, otherwise the same

Usage:
  python benchmarks/solvers.py                    # 40 multi + 30 single images (a few minutes)
  python benchmarks/solvers.py --images 200 --single-images 100 --seed 7
  python benchmarks/solvers.py --methods usac --no-single
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from lightproto.solvers import (  # noqa: E402
    ExtractOptions,
    RefineOptions,
    extract_instances_with_stats,
    get_solver,
    refine_9d,
)
from lightproto.solvers.pose import _errors  # noqa: E402
from lightproto.testing import SceneOptions, make_scene, match_poses  # noqa: E402
from lightproto.types import PoseHypothesis  # noqa: E402

METHODS = ("usac", "colmap", "plain")


def plain_sequential(p2, p3, K, solver, min_points=32, max_models=10, max_failures=2):
    """Baseline: robust fit on the remaining points, remove its inliers, repeat."""
    remaining = np.ones(len(p2), bool)
    hyps, failures, k = [], 0, 0
    while len(hyps) < max_models and failures < max_failures:
        rows = np.flatnonzero(remaining)
        if len(rows) < min_points:
            break
        hyp = solver.with_seed(k).estimate(p2[rows], p3[rows], K)
        k += 1
        if hyp is None:
            failures += 1
            continue
        inl = rows[_errors(p2[rows], p3[rows], K, hyp.rotation, hyp.translation) < solver.threshold]
        if len(inl) < min_points:
            failures += 1
            continue
        failures = 0
        mask = np.zeros(len(p2), bool)
        mask[inl] = True
        remaining[inl] = False
        hyps.append(PoseHypothesis(hyp.rotation, hyp.translation, mask, float(len(inl))))
    return hyps


@dataclass
class Tally:
    targets: int = 0
    images: int = 0
    found6: int = 0
    found9: int = 0
    fp6: int = 0
    fp9: int = 0
    rot6: list = field(default_factory=list)
    tr6: list = field(default_factory=list)
    rot9: list = field(default_factory=list)
    tr9: list = field(default_factory=list)
    ms: list = field(default_factory=list)
    ms9: list = field(default_factory=list)
    points: list = field(default_factory=list)
    rejected: dict = field(default_factory=dict)

    def row(self, name):
        med = lambda x: float(np.median(x)) if len(x) else float("nan")  # noqa: E731
        return (
            f"| {name} | {self.found6 / max(self.targets, 1):.3f} | {self.fp6 / max(self.images, 1):.2f} "
            f"| {med(self.rot6):.2f} | {100 * med(self.tr6):.2f} "
            f"| {self.found9 / max(self.targets, 1):.3f} | {self.fp9 / max(self.images, 1):.2f} "
            f"| {med(self.rot9):.2f} | {100 * med(self.tr9):.2f} "
            f"| {med(self.ms):.0f} ({np.percentile(self.ms, 90) if self.ms else float('nan'):.0f}) "
            f"| {med(self.ms9):.1f} |"
        )


def run_setting(scenes, method, threshold, extract_options, refine_options):
    solver = get_solver("colmap" if method == "colmap" else "usac", threshold=threshold)
    tally = Tally()
    for scene in scenes:
        p2, p3, K = scene.points2d, scene.points3d, scene.K
        t0 = time.perf_counter()
        if method == "plain":
            hyps = plain_sequential(p2, p3, K, solver)
        else:
            out = extract_instances_with_stats(p2, p3, K, solver=solver, options=extract_options)
            hyps = out.hypotheses
            for r, c in out.stats.rejected.items():
                tally.rejected[r] = tally.rejected.get(r, 0) + c
        tally.ms.append(1000 * (time.perf_counter() - t0))
        tally.points.append(len(p2))
        m6 = match_poses([h.rotation for h in hyps], [h.translation for h in hyps], scene)
        R9, t9 = [], []
        union = np.zeros(len(p2), int)
        for h in hyps:
            union += h.inliers
        for h in hyps:
            own = ~((union - h.inliers) > 0)  # points not claimed by another model
            t1 = time.perf_counter()
            ref = refine_9d(p2[own], p3[own], K, h.rotation, h.translation, refine_options)
            tally.ms9.append(1000 * (time.perf_counter() - t1))
            R9.append(ref.rotation)
            t9.append(ref.translation)
        m9 = match_poses(R9, t9, scene)
        tally.images += 1
        tally.targets += m6.num_targets
        tally.found6 += len(m6.pairs)
        tally.found9 += len(m9.pairs)
        tally.fp6 += m6.num_false_positives
        tally.fp9 += m9.num_false_positives
        tally.rot6 += m6.rotation_errors
        tally.tr6 += m6.translation_errors
        tally.rot9 += m9.rotation_errors
        tally.tr9 += m9.translation_errors
    return tally


HEADER = (
    "| method | recall 6D | FP/img 6D | med rot 6D (deg) | med t 6D (% dist) | recall 9D | FP/img 9D "
    "| med rot 9D (deg) | med t 9D (% dist) | extraction ms/img median (p90) | 9D ms/instance median |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=40, help="multi-instance images (default 40)")
    ap.add_argument("--single-images", type=int, default=30, help="single-instance images (default 30)")
    ap.add_argument("--no-single", action="store_true", help="skip the single-instance setting")
    ap.add_argument("--seed", type=int, default=0, help="first scene seed (multi uses seed.., single seed+10000..)")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma list of usac, colmap, plain")
    ap.add_argument("--threshold", type=float, default=8.0, help="6D inlier threshold, full-image px (default 8)")
    ap.add_argument("--shape-deviation", type=float, default=0.1, help="sigma of the per-axis log scale (default 0.1)")
    ap.add_argument("--stride", type=int, default=4, help="grid stride in px (4 = 1/4 resolution)")
    ap.add_argument("--proposal-cap", type=int, default=3000, help="points per proposal fit, 0 = all (default 3000)")
    ap.add_argument("--max-tanimoto", type=float, default=ExtractOptions.max_tanimoto)
    ap.add_argument("--max-iters", type=int, default=None, help="(unused by the default table) RANSAC iterations")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in METHODS:
            ap.error(f"--methods must be among {', '.join(METHODS)}, got {m!r}")
    eo = ExtractOptions(proposal_cap=args.proposal_cap or None, max_tanimoto=args.max_tanimoto)
    ro = RefineOptions(threshold=args.threshold)
    settings = [
        (
            f"multi: 1-6 instances, shape deviation {args.shape_deviation}, stride {args.stride}, "
            f"thr {args.threshold} px",
            SceneOptions(shape_deviation=args.shape_deviation, stride=args.stride),
            [args.seed + i for i in range(args.images)],
        )
    ]
    if not args.no_single:
        settings.append(
            (
                f"single: 1 rigid instance, stride {args.stride}, thr {args.threshold} px",
                SceneOptions(num_instances=(1, 1), shape_deviation=0.0, stride=args.stride),
                [args.seed + 10000 + i for i in range(args.single_images)],
            )
        )
    print(f"# lightproto solver benchmark; opencv {cv2.__version__}, cv2 threads {cv2.getNumThreads()}")
    print(f"# extract options: {eo}")
    for title, so, seeds in settings:
        scenes = [make_scene(s, so) for s in seeds]
        npts = [len(s) for s in scenes]
        ntg = sum(len(s.targets()) for s in scenes)
        print(f"\n## {title}")
        print(
            f"{len(scenes)} images, {ntg} targets, points/img median {np.median(npts):.0f} "
            f"(min {min(npts)}, max {max(npts)}), "
            f"outlier ratio median {np.median([s.outlier_ratio for s in scenes]):.2f}\n"
        )
        print(HEADER)
        notes = []
        for m in methods:
            tally = run_setting(scenes, m, args.threshold, eo, ro)
            name = {"usac": "usac + spatial", "colmap": "colmap + spatial", "plain": "plain sequential usac"}[m]
            print(tally.row(name), flush=True)
            if tally.rejected:
                notes.append(f"{name}: rejections {dict(sorted(tally.rejected.items()))}")
        for n in notes:
            print(f"\n{n}", end="")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
