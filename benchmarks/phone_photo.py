"""A 12-megapixel phone photo against a 640x480 image: time and peak memory of one detection.

    python benchmarks/phone_photo.py [--runs 5] [--threads 2]

The photo is synthetic and made here (no sample photos): the shipped 640x480 example
upscaled to 3024 x 4032 and written as a 4032 x 3024 JPEG with EXIF orientation 6 (a
portrait photo as a phone stores it) and a 26 mm equivalent focal length
(:func:`lightproto.testing.photos.write_phone_photo`). Every mode detects from the file
path, decode and orientation included:

* ``640x480``: the shipped example image (PNG);
* ``phone, reduced``: ``detector(path)``, which decodes the JPEG at 1/4 (the smallest
  JPEG reduction still at least the backend input) and maps the EXIF camera to it;
* ``phone, full decode``: ``read_photo`` (one read: pixels and EXIF) then ``detector(rgb, camera)``.

It prints the median and minimum time per detection of each mode (one warm detector,
runs interleaved), the ratio of the phone photo to the 640x480 image (issue 14's target:
at most 2x), and, each mode in a fresh process after a warm-up on the 640x480 image, the
growth of the resident memory during one detection (sampled every 0.5 ms; Linux), against the 36.6 MB that the
decoded photo itself takes (target: at most 1.5x).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "synthnocs" / "demo" / "00000" / "0001_color.png"

_PEAK = """
import os, sys, threading, time
from lightproto.detector import Detector
from lightproto.camera import camera_from_exif
from lightproto.io import read_photo
from lightproto.types import Camera
page = os.sysconf("SC_PAGE_SIZE")
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * page
det = Detector.load("default", threads=THREADS)
det(sys.argv[1], Camera.from_fov(640, 480, 60.0))
before, peak, done = rss(), [0], threading.Event()
def sample():  # the resident set every 0.5 ms: ru_maxrss would still hold the model load's peak
    while not done.is_set():
        peak[0] = max(peak[0], rss())
        time.sleep(0.0005)
t = threading.Thread(target=sample)
t.start()
if sys.argv[3] == "reduced":
    det(sys.argv[2])
else:
    photo = read_photo(sys.argv[2])  # one read for the pixels and the EXIF
    det(photo.rgb, camera_from_exif(photo.exif))
done.set()
t.join()
print((max(peak[0], rss()) - before) / 2**20)
"""


def make_photo(path: Path) -> None:
    """The 640x480 example upscaled to a 3024 x 4032 portrait, stored as a phone stores it."""
    from lightproto.imageio import read_image
    from lightproto.testing.photos import write_phone_photo

    upright = cv2.resize(read_image(EXAMPLE), (3024, 4032), interpolation=cv2.INTER_LINEAR)
    write_phone_photo(path, upright, orientation=6, focal_35mm=26, quality=90)


def _full_decode(det, path: Path):
    """The full-size path: one read of the file for the pixels and the EXIF, then detect."""
    from lightproto.camera import camera_from_exif
    from lightproto.io import read_photo

    photo = read_photo(path)
    return det(photo.rgb, camera_from_exif(photo.exif))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    from lightproto.detector import Detector
    from lightproto.types import Camera

    with tempfile.TemporaryDirectory() as tmp:
        photo = Path(tmp) / "phone.jpg"
        make_photo(photo)
        det = Detector.load("default", threads=args.threads)
        small_cam = Camera.from_fov(640, 480, 60.0)
        modes = {
            "640x480": lambda: det(str(EXAMPLE), small_cam),
            "phone, reduced": lambda: det(photo),
            "phone, full decode": lambda: _full_decode(det, photo),
        }
        for fn in modes.values():
            fn()  # warm-up
        times: dict[str, list[float]] = {k: [] for k in modes}
        for _ in range(args.runs):
            for name, fn in modes.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        code = _PEAK.replace("THREADS", str(args.threads))
        peaks = {}
        for mode in ("reduced", "full"):
            out = subprocess.run([sys.executable, "-c", code, str(EXAMPLE), str(photo), mode], env=env, check=True,
                                 capture_output=True, text=True)
            peaks[mode] = float(out.stdout.strip().splitlines()[-1])
        size = photo.stat().st_size
    try:
        load = "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        load = "load average unknown"
    print(f"phone photo benchmark: 4032x3024 JPEG ({size / 1e6:.1f} MB), EXIF orientation 6, backend "
          f"{det.backend.input_size[1]}x{det.backend.input_size[0]}, {args.threads} torch threads, {args.runs} runs, "
          f"{load}\n")
    print(f"{'mode':<20} {'median ms':>10} {'min ms':>8}")
    for name, xs in times.items():
        print(f"{name:<20} {1000 * np.median(xs):>10.0f} {1000 * min(xs):>8.0f}")
    base = np.median(times["640x480"])
    print(f"\nphone, reduced / 640x480: {np.median(times['phone, reduced']) / base:.2f}x median (target <= 2x); "
          f"full decode / 640x480: {np.median(times['phone, full decode']) / base:.2f}x")
    decoded = 4032 * 3024 * 3 / 2**20
    print(f"peak memory growth of one detection: reduced {peaks['reduced']:.0f} MiB, full decode "
          f"{peaks['full']:.0f} MiB; the decoded photo is {decoded:.1f} MiB (target <= 1.5x: "
          f"{1.5 * decoded:.0f} MiB)")


if __name__ == "__main__":
    main()
