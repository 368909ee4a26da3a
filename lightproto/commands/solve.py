"""``lightproto solve FILE.npz``: multi-instance 9D poses from your own 2D/3D correspondences.

The file holds three arrays (``np.savez(path, points2d=..., points3d=..., K=...)``):

* ``points2d``: (N, 2) float, full-image pixels (u, v), OpenCV convention (integer values
  at pixel centres, u is the column);
* ``points3d``: (N, 3) float, the matched points of one object category's prototype in
  its normalised object frame (centred, unit box diagonal);
* ``K``: (3, 3) float, the full-image pinhole intrinsics.

It prints one line per instance found (best first) and, with ``--json OUT``, writes
them as a JSON list: ``rotation`` (3x3, object -> camera), ``translation`` (normalised
units of the object's scale), ``deformation`` (per-axis factors of the prototype,
geometric mean 1), ``num_inliers``, ``score`` and ``refined``. No torch is imported.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

HELP = "multi-instance 9D poses from your own 2D/3D correspondences (an .npz with points2d, points3d, K)"

#: The arrays a solve file must hold.
NPZ_KEYS = ("points2d", "points3d", "K")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``lightproto solve``."""
    parser.add_argument("file", type=Path, help=".npz file with points2d (N,2), points3d (N,3) and K (3,3)")
    parser.add_argument("--solver", choices=("usac", "colmap"), default="usac", help="PnP backend (default usac)")
    parser.add_argument("--threshold", type=float, default=None, help="inlier threshold, full-image px")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--min-points", type=int, default=32, help="least inliers of an instance (default 32)")
    parser.add_argument("--max-instances", type=int, default=10, help="most instances (default 10)")
    parser.add_argument("--no-refine", action="store_true", help="skip the 9D refinement")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT",
                        help="write the instances as JSON here (- for stdout)")


def load_correspondences(path: Path) -> dict[str, Any]:
    """Read ``points2d``, ``points3d`` and ``K`` from an .npz file (no pickles).

    Raises:
        DataError: if the file is missing, not an .npz archive or lacks a key.
    """
    import numpy as np

    from ..errors import DataError

    if not path.is_file():
        raise DataError(f"file must be an existing .npz file, got {str(path)!r} (not found)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in NPZ_KEYS if k not in z.files]
            if missing:
                raise DataError(
                    f"{path.name} must contain {', '.join(NPZ_KEYS)}, got keys {sorted(z.files)} (missing {missing})"
                )
            return {k: np.asarray(z[k]) for k in NPZ_KEYS}
    except (OSError, ValueError) as exc:
        raise DataError(f"file must be an .npz archive of arrays, got {str(path)!r}: {exc}") from None


def solve(data: dict[str, Any], args: argparse.Namespace) -> list[dict[str, Any]]:
    """Extract the instances, refine each to 9D, and return JSON-ready records (best first)."""
    import numpy as np

    from ..solvers import extract_instances, get_solver, refine_9d, suppress_duplicates

    options: dict[str, Any] = {"seed": args.seed}
    if args.threshold is not None:
        options["threshold"] = args.threshold
    solver = get_solver(args.solver, **options)
    p2 = np.asarray(data["points2d"], dtype=np.float64)
    p3 = np.asarray(data["points3d"], dtype=np.float64)
    hyps = extract_instances(
        p2, p3, data["K"], solver=solver, min_points=args.min_points, max_instances=args.max_instances
    )
    claimed = np.zeros(len(p2), int)
    for h in hyps:
        claimed += h.inliers
    out = []
    for h in hyps:
        R, t, d, refined, n = h.rotation, h.translation, np.ones(3), False, h.num_inliers
        if not args.no_refine:
            own = ~((claimed - h.inliers) > 0)  # this instance's points and unclaimed ones
            r = refine_9d(p2[own], p3[own], data["K"], h.rotation, h.translation)
            R, t, d, refined, n = r.rotation, r.translation, r.deformation, r.refined, r.num_inliers
        out.append(
            {
                "rotation": np.asarray(R).tolist(),
                "translation": np.asarray(t).tolist(),
                "deformation": np.asarray(d).tolist(),
                "num_inliers": int(n),
                "score": float(h.score),
                "refined": bool(refined),
            }
        )
    # two 6D models of one instance can converge to one 9D pose: keep the better one
    keep = suppress_duplicates([r["translation"] for r in out], [r["num_inliers"] for r in out])
    return [out[i] for i in keep]


def run(args: argparse.Namespace) -> int:
    """Run ``lightproto solve``; prints one line per instance."""
    from .._io import write_text_output

    data = load_correspondences(args.file)
    records = solve(data, args)
    to_stdout = args.json is not None and str(args.json) == "-"
    summary = sys.stderr if to_stdout else sys.stdout  # stdout carries only the JSON then
    n = len(data["points2d"])
    print(f"{len(records)} instance(s) in {args.file.name} ({n} correspondences, {args.solver})", file=summary)
    for i, r in enumerate(records):
        t = ", ".join(f"{v:.3f}" for v in r["translation"])
        d = ", ".join(f"{v:.3f}" for v in r["deformation"])
        print(f"  {i}: inliers {r['num_inliers']:5d}  t = ({t})  deformation = ({d})  refined={r['refined']}",
              file=summary)  # fmt: skip
    if args.json is not None:
        write_text_output(args.json, json.dumps(records, indent=2) + "\n")
        if not to_stdout:
            print(f"wrote {args.json}")
    return 0
