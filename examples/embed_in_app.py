"""Embed lightproto in an application: one Detector reused over a folder or a stream of frames.

    python examples/embed_in_app.py FOLDER_OF_IMAGES --fov 69
    python examples/embed_in_app.py                 # the shipped example images

Load the detector once (it is thread-safe on separate images), then call it per frame.
Per-frame timing is printed by stage, as an app's profiler would see it. Then the same
frames go through ``detector.detect_many``, which reads and runs the backend on the next
frame while the solvers work on the current one, and the images per second of the plain
loop and of ``detect_many`` are printed side by side (same frames, same results).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

# Before torch loads (it reads this once): OpenMP threads that sleep when idle instead of
# spinning. An app that runs the backend in one thread and the solvers in another, as
# detect_many does, needs the second core free while the first waits between layers.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

from lightproto import Camera, Detector  # noqa: E402
from lightproto.imageio import read_image

EXAMPLES = Path(__file__).resolve().parent / "data" / "synthnocs" / "demo" / "00000"
EXAMPLE_CAMERA = Camera(591.0125, 590.16775, 322.525, 244.11084, 640, 480)


def frames(folder: Path, pattern: str):
    """Yield (name, RGB frame); a camera driver would yield frames the same way."""
    for path in sorted(folder.glob(pattern)):
        if path.suffix.lower() in {".png", ".jpg", ".jpeg"}:
            yield path.name, read_image(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", nargs="?", default=None, help="a folder of images (default: the shipped examples)")
    parser.add_argument("--glob", default=None, help="file pattern (default: * for your folder, *_color.png for ours)")
    parser.add_argument("--fov", type=float, default=None,
                        help="horizontal field of view (default: the example camera)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=3, help="passes over the frames for the throughput timing")
    args = parser.parse_args()

    detector = Detector.load("default", threads=args.threads)  # load once
    totals = []
    folder = Path(args.folder) if args.folder else EXAMPLES
    pattern = args.glob or ("*" if args.folder else "*_color.png")
    for name, frame in frames(folder, pattern):
        h, w = frame.shape[:2]
        camera = Camera.from_fov(w, h, args.fov) if args.fov else EXAMPLE_CAMERA.resized(w, h)
        stages: dict[str, float] = {}
        t0 = time.perf_counter()
        detections = detector.run(frame, camera, timings=stages)
        totals.append(time.perf_counter() - t0)
        found = ", ".join(f"{d.category} {d.score:.2f}" for d in detections) or "nothing"
        timing = " ".join(f"{k} {1000 * v:.0f}" for k, v in stages.items())
        print(f"{name}: {found}  [{1000 * totals[-1]:.0f} ms: {timing}]")
    if totals:
        print(f"{len(totals)} frames, median {1000 * float(np.median(totals)):.0f} ms per frame")
        throughput(detector, folder, pattern, args)


def throughput(detector: Detector, folder: Path, pattern: str, args: argparse.Namespace) -> None:
    """Images per second of a plain loop and of detect_many (prefetching the next frame), same frames."""
    batch = [frame for _, frame in frames(folder, pattern)] * max(1, args.repeat)
    cams = [Camera.from_fov(f.shape[1], f.shape[0], args.fov) if args.fov else EXAMPLE_CAMERA.resized(f.shape[1],
            f.shape[0]) for f in batch]
    t_plain = t_many = float("inf")
    for _ in range(2):  # alternate the two, best of two each: a busy machine slows both alike
        t0 = time.perf_counter()
        plain = [detector(f, c) for f, c in zip(batch, cams, strict=True)]
        t_plain = min(t_plain, time.perf_counter() - t0)
        t0 = time.perf_counter()
        many = list(detector.detect_many(batch, cams, prefetch=1))
        t_many = min(t_many, time.perf_counter() - t0)
    same = all(len(a) == len(b) and all(x.category == y.category and np.allclose(x.translation, y.translation)
                                        for x, y in zip(a, b, strict=True)) for a, b in zip(plain, many, strict=True))
    print(f"throughput over {len(batch)} frames: plain loop {len(batch) / t_plain:.1f} img/s, "
          f"detect_many {len(batch) / t_many:.1f} img/s ({t_plain / t_many:.2f}x), same results: {same}")


if __name__ == "__main__":
    main()
