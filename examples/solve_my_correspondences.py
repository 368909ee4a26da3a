"""Recover every instance's 9D pose from 2D/3D correspondences, without torch.

Run it as written: it generates a seeded synthetic scene (three instances of a box
category, 1/4-resolution correspondences with shape deviation, symmetric flips and
about 50 % outliers), recovers the instances and prints them next to the ground truth:

    python examples/solve_my_correspondences.py

With your own correspondences, put them in an .npz file and pass it with --input:

    np.savez("mine.npz", points2d=uv, points3d=xyz, K=K)
    python examples/solve_my_correspondences.py --input mine.npz

The .npz keys:
    points2d  (N, 2) float   full-image pixels (u, v); OpenCV convention: u is the column and
                             integer values are pixel centres
    points3d  (N, 3) float   matched points of the category's prototype, normalised object frame
                             (centred, unit box diagonal); any consistent unit works, and the
                             translation comes back in that unit
    K         (3, 3) float   full-image pinhole intrinsics

``--write-demo demo.npz`` writes the generated scene in that format.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from lightproto.solvers import extract_instances, get_solver, refine_9d, suppress_duplicates
from lightproto.testing import SceneOptions, make_scene, match_poses


def solve(points2d, points3d, K, solver_name="usac"):
    """extract_instances, then refine_9d on each instance, then suppress_duplicates."""
    solver = get_solver(solver_name)
    hyps = extract_instances(points2d, points3d, K, solver=solver)
    claimed = np.zeros(len(points2d), int)
    for h in hyps:
        claimed += h.inliers
    results = []
    for h in hyps:
        own = ~((claimed - h.inliers) > 0)  # this instance's points and the unclaimed ones
        results.append((h, refine_9d(points2d[own], points3d[own], K, h.rotation, h.translation)))
    # two 6D models of one instance can converge to the same 9D pose: keep the better one
    keep = suppress_duplicates([r.translation for _, r in results], [r.num_inliers for _, r in results])
    return [results[i] for i in keep]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--input", help=".npz with points2d, points3d, K (default: a generated scene)")
    ap.add_argument("--solver", choices=("usac", "colmap"), default="usac")
    ap.add_argument("--seed", type=int, default=3, help="seed of the generated scene (default 3)")
    ap.add_argument("--write-demo", metavar="PATH", help="also write the generated scene as an .npz")
    args = ap.parse_args(argv)

    scene = None
    if args.input:
        with np.load(args.input, allow_pickle=False) as z:
            points2d, points3d, K = (np.asarray(z[k], dtype=np.float64) for k in ("points2d", "points3d", "K"))
        print(f"{args.input}: {len(points2d)} correspondences")
    else:
        scene = make_scene(args.seed, SceneOptions(num_instances=(3, 3), outlier_ratio=(0.5, 0.5)))
        points2d, points3d, K = scene.points2d, scene.points3d, scene.K
        print(
            f"generated scene (seed {args.seed}): {len(points2d)} correspondences, "
            f"{len(scene.instances)} instances, {100 * scene.outlier_ratio:.0f} % wrong matches"
        )
        if args.write_demo:
            np.savez(args.write_demo, points2d=points2d, points3d=points3d, K=K)
            print(f"wrote {args.write_demo}")

    t0 = time.perf_counter()
    results = solve(points2d, points3d, K, args.solver)
    ms = 1000 * (time.perf_counter() - t0)
    print(f"\n{len(results)} instance(s) recovered in {ms:.0f} ms ({args.solver}):")
    for i, (h, r) in enumerate(results):
        t = np.array2string(r.translation, precision=3, suppress_small=True)
        d = np.array2string(r.deformation, precision=3)
        print(f"  [{i}] inliers {h.num_inliers:5d}  t {t}  deformation {d}  refined {r.refined}")

    if scene is not None:
        print("\nground truth:")
        for j, g in enumerate(scene.instances):
            t = np.array2string(g.translation, precision=3, suppress_small=True)
            d = np.array2string(g.deformation, precision=3)
            print(f"  gt{j}: correct matches {g.num_correct:5d}  t {t}  deformation {d}")
        m = match_poses([r.rotation for _, r in results], [r.translation for _, r in results], scene)
        for (p, g), re, te in zip(m.pairs, m.rotation_errors, m.translation_errors, strict=True):
            print(f"  [{p}] = gt{g}: rotation error {re:.2f} deg, translation error {100 * te:.2f} % of distance")
        print(f"recall {m.recall:.2f}, false positives {m.num_false_positives}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
