"""Multi-instance PnP benchmark on seeded synthetic correspondence scenes (SOLVER_NOTES §2).

For each method it prints instance recall (rotation < 10 deg and translation < 10 % of
the distance, greedy one-to-one), false positives per image, median rotation /
translation errors of the recovered instances before and after the 9D refinement, the
extraction time per image and the 9D time per instance. The methods, all in this one
process on one thread (``cv2.setNumThreads(1)``, one BLAS thread), on the same scenes:

  usac + spatial          extract_instances(solver=get_solver("usac")), the default
  colmap + spatial        extract_instances(solver=get_solver("colmap"))
  plain sequential usac   the baseline: get_solver("usac").estimate on the remaining points,
                          remove its inliers, repeat (2 failures or 10 models end it)

Every method's 6D models then go through refine_9d (each on its own points and the
unclaimed ones) and suppress_duplicates, as in examples/solve_my_correspondences.py.

Settings (SOLVER_NOTES §2.1; lightproto.testing.make_scene):
  multi   1-6 instances, shape deviation 0.1, 1/4 resolution (cell centres 4j + 1.5), 1-3 px
          noise, flip patches, 5-15 % wrong vertices, 30-70 % outliers
  single  one rigid instance, otherwise the same

Timings depend on the machine's load (printed): they are wall-clock times of this process.

Usage:
  python benchmarks/solvers.py                          # 100 multi + 30 single images (2-3 minutes)
  python benchmarks/solvers.py --images 400 --seed 1000 # more images, other scenes
  python benchmarks/solvers.py --methods usac --no-single
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from lightproto.solvers import (  # noqa: E402
    ExtractOptions,
    RefineOptions,
    extract_instances_with_stats,
    get_solver,
    refine_9d,
    reprojection_errors,
    suppress_duplicates,
)
from lightproto.testing import SceneOptions, make_scene, match_poses  # noqa: E402
from lightproto.types import PoseHypothesis  # noqa: E402

METHODS = ("usac", "colmap", "plain")
NAMES = {"usac": "usac + spatial", "colmap": "colmap + spatial", "plain": "plain sequential usac"}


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
        inl = rows[reprojection_errors(p2[rows], p3[rows], K, hyp.rotation, hyp.translation) < solver.threshold]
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
    rejected: dict = field(default_factory=dict)

    def row(self, name):
        def med(x):
            return float(np.median(x)) if len(x) else float("nan")

        p90 = float(np.percentile(self.ms, 90)) if self.ms else float("nan")
        n, g = max(self.images, 1), max(self.targets, 1)
        return (
            f"| {name} | {self.found6 / g:.3f} | {self.fp6 / n:.2f} | {med(self.rot6):.2f} | {100 * med(self.tr6):.2f} "
            f"| {self.found9 / g:.3f} | {self.fp9 / n:.2f} | {med(self.rot9):.2f} | {100 * med(self.tr9):.2f} "
            f"| {med(self.ms):.0f} ({p90:.0f}) | {med(self.ms9):.1f} |"
        )


def refine_all(p2, p3, K, hyps, refine_options, tally):
    """refine_9d on each model's points and the unclaimed ones, then suppress_duplicates."""
    refs = []
    claimed = np.zeros(len(p2), int)
    for h in hyps:
        claimed += h.inliers
    for h in hyps:
        own = ~((claimed - h.inliers) > 0)
        t0 = time.perf_counter()
        refs.append(refine_9d(p2[own], p3[own], K, h.rotation, h.translation, refine_options))
        tally.ms9.append(1000 * (time.perf_counter() - t0))
    keep = suppress_duplicates([r.translation for r in refs], [r.num_inliers for r in refs])
    return [refs[i] for i in keep]


def run_method(scenes, method, threshold, extract_options, refine_options):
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
        refs = refine_all(p2, p3, K, hyps, refine_options, tally)
        m6 = match_poses([h.rotation for h in hyps], [h.translation for h in hyps], scene)
        m9 = match_poses([r.rotation for r in refs], [r.translation for r in refs], scene)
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


def _load():
    try:
        return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "load average unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=100, help="multi-instance images (default 100)")
    ap.add_argument("--single-images", type=int, default=30, help="single-instance images (default 30)")
    ap.add_argument("--no-single", action="store_true", help="skip the single-instance setting")
    ap.add_argument("--seed", type=int, default=0, help="first scene seed (multi: seed.., single: seed+10000..)")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma list of usac, colmap, plain")
    ap.add_argument("--threshold", type=float, default=8.0, help="6D inlier threshold, full-image px (default 8)")
    ap.add_argument("--shape-deviation", type=float, default=0.1, help="sigma of the per-axis log scale (default 0.1)")
    ap.add_argument("--stride", type=int, default=4, help="grid stride in px (default 4 = 1/4 resolution)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in METHODS:
            ap.error(f"--methods must be among {', '.join(METHODS)}, got {m!r}")
    eo, ro = ExtractOptions(), RefineOptions()
    settings = [
        (
            f"multi: 1-6 instances, shape deviation {args.shape_deviation}, stride {args.stride}, "
            f"6D threshold {args.threshold} px",
            SceneOptions(shape_deviation=args.shape_deviation, stride=args.stride),
            [args.seed + i for i in range(args.images)],
        )
    ]
    if not args.no_single and args.single_images > 0:
        settings.append(
            (
                f"single: 1 rigid instance, stride {args.stride}, 6D threshold {args.threshold} px",
                SceneOptions(num_instances=(1, 1), shape_deviation=0.0, stride=args.stride),
                [args.seed + 10000 + i for i in range(args.single_images)],
            )
        )
    print(f"# lightproto solver benchmark: opencv {cv2.__version__}, cv2 threads {cv2.getNumThreads()}, {_load()}")
    for title, so, seeds in settings:
        scenes = [make_scene(s, so) for s in seeds]
        npts = [len(s) for s in scenes]
        ntg = sum(len(s.targets()) for s in scenes)
        ratio = np.median([s.outlier_ratio for s in scenes])
        print(f"\n## {title}")
        print(
            f"{len(scenes)} images (seeds {seeds[0]}-{seeds[-1]}), {ntg} targets, points per image median "
            f"{np.median(npts):.0f} (min {min(npts)}, max {max(npts)}), outlier ratio median {ratio:.2f}\n"
        )
        print(HEADER)
        notes = []
        for m in methods:
            tally = run_method(scenes, m, args.threshold, eo, ro)
            print(tally.row(NAMES[m]), flush=True)
            if tally.rejected:
                notes.append(f"{NAMES[m]}: rejected proposals {dict(sorted(tally.rejected.items()))}")
        print("\n" + "\n".join(notes) if notes else "")
    print(f"# done, {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
