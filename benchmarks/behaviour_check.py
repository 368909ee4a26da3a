"""Behaviour check for refactors: the same detections on the benchmark scenes before and after.

    python benchmarks/behaviour_check.py record  out/before.json   # on the old commit
    python benchmarks/behaviour_check.py compare out/before.json   # on the new one

It runs, in one process on one thread (so that the run is repeatable on one machine):

  detector   the default model on the scenes of ``benchmarks/detect.py`` (1-8 instances,
             ``--images`` per count, seed 2024 + count) and on the shipped example image
  solvers    ``extract_instances`` + ``refine_9d`` + ``suppress_duplicates`` on the seeded
             correspondence scenes of ``benchmarks/solvers.py`` (``make_scene``)

(the metrics are pinned exactly by the reference-case tests, so they are not repeated here)
and writes, per scene, every detection's category, inlier count, score, rotation,
translation and size. ``compare`` recomputes them and prints one table row per group: how
many scenes match exactly in their discrete outputs (number of detections, categories,
inlier counts) and the largest absolute difference in the continuous ones. It exits with 1
when a discrete output differs or a float differs by more than ``--atol`` (default 1e-6:
refactors may reorder floating-point operations, and a recorded file may come from another
CPU whose BLAS kernel rounds differently, so bit-equality is not the criterion).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

ROOT = Path(__file__).resolve().parents[1]


def _detection_record(d) -> dict:
    return {
        "category": str(d.category),
        "inliers": int(d.num_inliers),
        "score": float(d.score),
        "rotation": np.asarray(d.rotation, float).round(12).tolist(),
        "translation": np.asarray(d.translation, float).round(12).tolist(),
        "size": np.asarray(d.size, float).round(12).tolist(),
    }


def run_detector(images_per_count: int) -> dict:
    import cv2
    import torch

    from lightproto.data.synth import SynthConfig, render_scene
    from lightproto.detector import Detector

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    det = Detector.load("default", threads=1)
    out: dict[str, list] = {}
    for k in range(1, 9):
        cfg = SynthConfig(objects=(k, k), distractors=(0, 0))
        for i in range(images_per_count):
            sc = render_scene(cfg, "test", index=i, seed=2024 + k)
            out[f"synth_k{k}_i{i}"] = [_detection_record(d) for d in det.run(sc.image, sc.camera)]
    from lightproto.data import NOCSDataset

    for sample in NOCSDataset(ROOT / "examples" / "data" / "synthnocs", split="demo"):
        name = "example_" + Path(sample.path).name
        out[name] = [_detection_record(d) for d in det.run(sample.image, sample.camera)]
    return out


def run_solvers(images: int) -> dict:
    from lightproto.solvers import (
        RefineOptions,
        extract_instances,
        get_solver,
        refine_9d,
        suppress_duplicates,
    )
    from lightproto.testing import SceneOptions, make_scene

    out: dict[str, list] = {}
    solver = get_solver("usac", threshold=8.0, seed=0)
    for i in range(images):
        sc = make_scene(1000 + i, SceneOptions())
        hyps = extract_instances(sc.points2d, sc.points3d, sc.K, solver=solver, min_points=32)
        refs = [refine_9d(sc.points2d, sc.points3d, sc.K, h.rotation, h.translation, RefineOptions()) for h in hyps]
        keep = suppress_duplicates([r.translation for r in refs], [r.num_inliers for r in refs]) if refs else []
        out[f"corr_{i}"] = [
            {
                "inliers": int(refs[j].num_inliers),
                "rotation": np.asarray(refs[j].rotation).round(12).tolist(),
                "translation": np.asarray(refs[j].translation).round(12).tolist(),
                "size": np.asarray(refs[j].deformation).round(12).tolist(),
            }
            for j in keep
        ]
    return out


def collect(images_per_count: int, solver_images: int) -> dict:
    return {"detector": run_detector(images_per_count), "solvers": run_solvers(solver_images)}


def _max_float_diff(a, b) -> float:
    if isinstance(a, dict):
        return max((_max_float_diff(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, list):
        return max((_max_float_diff(x, y) for x, y in zip(a, b)), default=0.0)
    if isinstance(a, float):
        return abs(a - b)
    return 0.0


def _discrete(a):
    if isinstance(a, dict):
        return {k: _discrete(v) for k, v in a.items() if not isinstance(v, float) and k != "score"}
    if isinstance(a, list):
        return [_discrete(x) for x in a if not isinstance(x, float)]
    return a


def compare(before: dict, after: dict, atol: float) -> bool:
    ok = True
    print("| group | scenes | discrete outputs equal | largest float difference |")
    print("|---|---|---|---|")
    for group, scenes in before.items():
        if group not in after:
            print(f"| {group} | {len(scenes)} | not computed | - |")
            continue
        equal, worst = 0, 0.0
        for name, rec in scenes.items():
            new = after[group].get(name)
            if new is not None and _discrete(rec) == _discrete(new):
                equal += 1
                worst = max(worst, _max_float_diff(rec, new))
            else:
                ok = False
                print(f"  {group}/{name}: {len(rec)} detections before, {len(new or [])} after")
        ok = ok and worst <= atol
        print(f"| {group} | {len(scenes)} | {equal} | {worst:.2e} |")
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=("record", "compare"))
    parser.add_argument("file", type=Path)
    parser.add_argument("--images", type=int, default=2, help="detector images per instance count")
    parser.add_argument("--solver-images", type=int, default=20)
    parser.add_argument("--atol", type=float, default=1e-6)
    args = parser.parse_args(argv)
    result = collect(args.images, args.solver_images)
    if args.mode == "record":
        args.file.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.file.with_suffix(".tmp")
        tmp.write_text(json.dumps(result))
        os.replace(tmp, args.file)
        n = sum(len(v) for v in result.values())
        print(f"recorded {n} scenes in {args.file}")
        return 0
    before = json.loads(args.file.read_text())
    ok = compare(before, result, args.atol)
    print("behaviour unchanged" if ok else "BEHAVIOUR CHANGED")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
