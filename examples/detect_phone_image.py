"""Detect objects in a phone photo: intrinsics from EXIF, an overlay picture and a JSON file.

    python examples/detect_phone_image.py photo.jpg --out results/

The camera comes from the photo's EXIF 35 mm-equivalent focal length when it has one
(most phone photos do); pass --fov to override, or --camera fx,fy,cx,cy. Metric sizes and
distances use each category's mean size (one RGB image does not observe absolute scale).
Run without arguments, it uses the example image shipped with lightproto.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lightproto import Camera, Detector
from lightproto.detector import resolve_camera
from lightproto.imageio import write_image
from lightproto.io import read_photo
from lightproto.viz import draw_detections

EXAMPLE = Path(__file__).resolve().parent / "data" / "synthnocs" / "demo" / "00000" / "0003_color.png"
EXAMPLE_CAMERA = Camera(591.0125, 590.16775, 322.525, 244.11084, 640, 480)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("image", nargs="?", default=None, help="a JPEG/PNG photo (default: the shipped example)")
    parser.add_argument("--fov", type=float, default=None, help="horizontal field of view in degrees")
    parser.add_argument("--camera", default=None, help="fx,fy,cx,cy in pixels")
    parser.add_argument("--out", default="detect_out", help="output folder")
    args = parser.parse_args()

    path = Path(args.image) if args.image else EXAMPLE
    photo = read_photo(path)  # one read: RGB uint8 with the EXIF orientation applied, and the EXIF tags
    rgb = photo.rgb
    h, w = rgb.shape[:2]
    if args.camera:
        fx, fy, cx, cy = (float(x) for x in args.camera.split(","))
        camera = Camera(fx, fy, cx, cy, w, h)
    elif args.fov:
        camera = Camera.from_fov(w, h, args.fov)
    elif args.image is None:
        camera = EXAMPLE_CAMERA
    else:
        camera = resolve_camera(None, w, h, exif=photo.exif)  # EXIF focal length, else a documented guess
    print(f"{path.name}: {w}x{h}, fx={camera.fx:.1f} px")

    detector = Detector.load("default")
    detections = detector(rgb, camera)
    for d in detections:
        x, y, z = d.translation
        sx, sy, sz = 100 * d.size
        print(f"  {d.category:<7} score {d.score:.2f}  at ({x:+.2f}, {y:+.2f}, {z:.2f}) m  "
              f"size {sx:.0f} x {sy:.0f} x {sz:.0f} cm")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_image(out / f"{path.stem}_overlay.png", draw_detections(rgb, detections, camera))
    (out / f"{path.stem}.json").write_text(json.dumps([d.to_dict() for d in detections], indent=2))
    print(f"wrote {out / (path.stem + '_overlay.png')} and {out / (path.stem + '.json')}")


if __name__ == "__main__":
    main()
