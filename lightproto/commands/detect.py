"""``lightproto detect``: detect objects in images, write JSON records and overlay pictures."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import add_option_argument, detector_overrides

HELP = "detect objects and their 9D poses in images (JSON + overlay PNGs)"

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``lightproto detect``."""
    p.add_argument("inputs", nargs="+", metavar="IMAGE_OR_DIR", help="image files or folders of images")
    cam = p.add_mutually_exclusive_group()
    cam.add_argument("--camera", metavar="FX,FY,CX,CY", help="pinhole intrinsics in pixels of the given images")
    cam.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view in degrees")
    p.add_argument("--model", default="default", help="'default' or a model file path")
    p.add_argument("--solver", choices=("usac", "colmap"), default=None, help="pose solver (default: the model's)")
    p.add_argument("--out", default=None, metavar="DIR", help="write <name>.json and <name>_overlay.png per image here")
    p.add_argument("--json", default=None, metavar="FILE", help="write all records to one JSON file (a list)")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    add_option_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _collect(inputs: list[str]) -> list[Path]:
    from ..errors import InputError

    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in _IMAGE_SUFFIXES and q.is_file())
            if not found:
                raise InputError(f"folder {item!r} holds no images ({', '.join(sorted(_IMAGE_SUFFIXES))})")
            out.extend(found)
        else:
            out.append(p)
    return out


def _parse_camera(text: str):
    from ..errors import InputError
    from ..types import Camera

    try:
        fx, fy, cx, cy = (float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--camera must be fx,fy,cx,cy (four numbers), got {text!r}") from None
    return Camera(fx, fy, cx, cy)


def run(args: argparse.Namespace) -> int:
    """Detect in every image; exit 0 when all succeeded, 2 when any failed (others still run)."""
    from tqdm import tqdm

    from .._io import atomic_write_text
    from ..detector import Detector, resolve_camera
    from ..errors import LightprotoError
    from ..imageio import read_image, write_image
    from ..types import Camera
    from ..viz import draw_detections

    paths = _collect(args.inputs)
    overrides = detector_overrides(args.options, args.threads, args.solver)
    detector = Detector.load(args.model, **overrides)
    fixed = _parse_camera(args.camera) if args.camera else None
    out_dir = Path(args.out) if args.out else None
    records, failed = [], []
    for path in tqdm(paths, disable=args.no_progress or len(paths) < 2, desc="detect", unit="img"):
        try:
            rgb = read_image(path)
            h, w = rgb.shape[:2]
            if fixed is not None:
                camera = resolve_camera(fixed, w, h)
            elif args.fov is not None:
                camera = Camera.from_fov(w, h, args.fov)
            else:
                camera = resolve_camera(None, w, h, path=path)
            dets = detector(rgb, camera)
            record = {
                "image": str(path),
                "width": w,
                "height": h,
                "camera": camera.to_dict(),
                "detections": [d.to_dict() for d in dets],
            }
            records.append(record)
            if out_dir is not None:
                atomic_write_text(out_dir / f"{path.stem}.json", json.dumps(record, indent=2))
                write_image(out_dir / f"{path.stem}_overlay.png", draw_detections(rgb, dets, camera))
        except LightprotoError as exc:
            failed.append(str(path))
            print(f"error: {path}: {exc}", file=sys.stderr)
    if args.json:
        atomic_write_text(args.json, json.dumps(records, indent=2))
    if not args.json and out_dir is None:
        json.dump(records, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for r in records:
            names = ", ".join(f"{d['category']} {d['score']:.2f}" for d in r["detections"]) or "nothing"
            print(f"{r['image']}: {len(r['detections'])} detections: {names}")
    if failed:
        print(f"error: {len(failed)} of {len(paths)} images failed: {', '.join(failed)}", file=sys.stderr)
        return 2
    return 0
