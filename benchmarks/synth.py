"""SynthNOCS speed: images per second at 640x480 with 5 target objects, one process, one thread.

    python benchmarks/synth.py [--images 40] [--size 640x480] [--objects 5]

Prints a table: rendering alone, and rendering plus writing the six NOCS files, as wall
time and as this process's CPU time (on a shared machine the CPU time is the better
estimate of the per-core rate; the 1-minute load average is printed alongside). The
issue's target is >= 4 images/s per core at 640x480 with 5 objects.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import tempfile  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from lightproto.data.synth import SynthConfig, render_scene, scene_prefix, write_scene  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    w, h = (int(v) for v in args.size.split("x"))
    cfg = SynthConfig(width=w, height=h, objects=(args.objects, args.objects))
    render_scene(cfg, "train", 10_000, args.seed)  # warm-up (imports, caches of numpy/cv2)

    rows = []
    wall = cpu = 0.0
    npix, ninst = [], []
    for i in range(args.images):
        t0, c0 = time.perf_counter(), time.process_time()
        s = render_scene(cfg, "train", i, args.seed)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        npix.append(int((s.instance_map != 255).sum()))
        ninst.append(len(s.targets))
    rows.append(("render", args.images, wall, cpu))

    with tempfile.TemporaryDirectory() as tmp:
        wall = cpu = 0.0
        for i in range(args.images):
            t0, c0 = time.perf_counter(), time.process_time()
            s = render_scene(cfg, "train", i, args.seed)
            write_scene(scene_prefix(tmp, "train", i), s)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
        rows.append(("render + write", args.images, wall, cpu))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"SynthNOCS {w}x{h}, {args.objects} target objects (+0-3 distractors, 0-3 clutter), "
        f"1 process, 1 thread; load average {load:.2f} on {os.cpu_count()} cores"
    )
    print(f"mean labelled instances {np.mean(ninst):.2f}, mean object pixels {np.mean(npix):.0f}")
    head = ("stage", "images", "ms/img (wall)", "img/s (wall)", "ms/img (cpu)", "img/s (cpu)")
    widths = (15, 6, 13, 12, 12, 11)
    print(
        "| "
        + " | ".join(f"{h:<{w}}" if k == 0 else f"{h:>{w}}" for k, (h, w) in enumerate(zip(head, widths, strict=True)))
        + " |"
    )
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for name, n, wall, cpu in rows:
        vals = (
            f"{name:<15}",
            f"{n:>6}",
            f"{1000 * wall / n:>13.1f}",
            f"{n / wall:>12.2f}",
            f"{1000 * cpu / n:>12.1f}",
            f"{n / cpu:>11.2f}",
        )
        print("| " + " | ".join(vals) + " |")


if __name__ == "__main__":
    main()
