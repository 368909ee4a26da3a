"""Annotation sets per second of the analytic prototype rasterizer.

One set = one image's full annotation (every output of ``rasterize``, vertex visibility
included) for a 120 x 160 map (stride 4 of a 480 x 640 CAMERA25-intrinsics image) with 6
objects of the default bank at random poses, 0.5-1.2 m away, several overlapping.

Run: ``python benchmarks/rasterize.py [--sets 400] [--repeats 5] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from lightproto.prototypes import PrototypeBank
from lightproto.rasterize import OCCLUSION_RULES, rasterize
from lightproto.testing.poses import random_rotation

K_CAMERA25 = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])


def random_scene(bank: PrototypeBank, rng: np.random.Generator, n_objects: int = 6) -> dict:
    cats = rng.integers(0, bank.num_categories, n_objects)
    z = rng.uniform(0.5, 1.2, n_objects)
    u = rng.uniform(80, 560, n_objects)
    v = rng.uniform(80, 400, n_objects)
    t = np.stack([(u - 319.5) / 577.5 * z, (v - 239.5) / 577.5 * z, z], axis=1)
    return {
        "category_ids": cats,
        "rotations": np.stack([random_rotation(rng) for _ in range(n_objects)]),
        "translations": t,
        "scales": bank.mean_scales[cats] * rng.uniform(0.8, 1.2, n_objects),
        "deformations": rng.uniform(0.8, 1.2, (n_objects, 3)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=400, help="annotation sets per timing run")
    ap.add_argument("--repeats", type=int, default=5, help="timing runs; the best is reported")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    bank = PrototypeBank.default()
    rng = np.random.default_rng(args.seed)
    scenes = [random_scene(bank, rng) for _ in range(args.sets)]
    print(f"rasterize: {args.sets} sets of 6 objects, 120x160 map, stride 4, best of {args.repeats} runs")
    print(f"{'occlusion':<10} {'sets/s':>8} {'ms/set':>8} {'fg px/set':>10} {'owned px/set':>13} {'visible v/set':>14}")
    kw = dict(K=K_CAMERA25, height=120, width=160, stride=4)
    for rule in OCCLUSION_RULES:
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            for sc in scenes:
                rasterize(bank, occlusion=rule, **kw, **sc)
            best = min(best, time.perf_counter() - t0)
        results = [rasterize(bank, occlusion=rule, **kw, **sc) for sc in scenes]
        fg = np.mean([r.foreground.sum() for r in results])
        owned = np.mean([(r.object_index >= 0).sum() for r in results])
        vis = np.mean([r.vertex_visible.sum() for r in results])
        print(f"{rule:<10} {args.sets / best:8.1f} {1e3 * best / args.sets:8.2f} {fg:10.0f} {owned:13.0f} {vis:14.0f}")


if __name__ == "__main__":
    main()
