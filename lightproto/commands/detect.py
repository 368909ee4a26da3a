"""``lightproto detect``: detect objects in images, write JSON records and overlay pictures."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import add_option_argument, detector_overrides

HELP = "detect objects and their 9D poses in images (JSON + overlay pictures)"

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}
_JPEG_SUFFIXES = {".jpg", ".jpeg", ".jpe"}
_OVERLAY_SIZE = 1920  # px, the longest side of an overlay by default: a full-HD screen, 1/4 of a 12 MP photo's pixels


def _overlay_size(text: str) -> int | None:
    """``--overlay-size``: a positive number of pixels, or ``full`` (None: the photo's own size)."""
    if text.strip().lower() == "full":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive number of pixels or 'full', got {text!r}")
    return value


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
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary lines (errors still go to stderr)")
    p.add_argument(
        "--overlay-size", type=_overlay_size, default=_OVERLAY_SIZE, metavar="N|full",
        help=f"longest side of the overlay pictures in pixels (default {_OVERLAY_SIZE}; 'full' for the photo's size); "
             "JPEG inputs get JPEG overlays",
    )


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


@dataclass(frozen=True, eq=False)
class _Prepared:
    """One image after the first pipeline stage: decoded (reduced), its cameras, its matches."""

    rgb: Any  # (h, w, 3) uint8, the photo decoded at 1 / factor of its size
    factor: int
    camera: Any  # Camera of the full photo
    reduced_camera: Any  # the same camera for rgb
    matched: tuple[Any, ...]  # Detector.match output


def _prepare(path: Path, detector: Any, args: argparse.Namespace, fixed: Any) -> _Prepared:
    """Read ``path`` at the smallest JPEG reduction the backend and the overlay allow; its camera; matches."""
    from ..detector import resolve_camera
    from ..imageio import read_image_reduced
    from ..types import Camera

    H, W = detector.backend.input_size
    need = 1 if args.out is None else (args.overlay_size or 1 << 30)  # an overlay needs this long side
    rgb, factor = read_image_reduced(path, (W, H), min_long_side=need)
    h, w = rgb.shape[0] * factor, rgb.shape[1] * factor
    if fixed is not None:
        camera = resolve_camera(fixed, w, h)
    elif args.fov is not None:
        camera = Camera.from_fov(w, h, args.fov)
    else:
        camera = resolve_camera(None, w, h, path=path)
    reduced = camera if factor == 1 else camera.resized(rgb.shape[1], rgb.shape[0])
    return _Prepared(rgb, factor, camera, reduced, detector.match(rgb, reduced))


def _overlay(prep: _Prepared, dets: list[Any], size: int | None) -> Any:
    """The overlay picture at most ``size`` px on its long side, boxes drawn with the photo's camera resized to it."""
    import cv2

    from ..viz import draw_detections

    w, h = prep.camera.width, prep.camera.height
    scale = 1.0 if size is None else min(1.0, size / max(w, h))
    ow, oh = max(1, round(w * scale)), max(1, round(h * scale))
    rgb = prep.rgb
    if rgb.shape[:2] != (oh, ow):
        rgb = cv2.resize(rgb, (ow, oh), interpolation=cv2.INTER_AREA if ow < rgb.shape[1] else cv2.INTER_LINEAR)
    camera = prep.camera if (ow, oh) == (w, h) else prep.camera.resized(ow, oh)
    return draw_detections(rgb, dets, camera)


def run(args: argparse.Namespace) -> int:
    """Detect in every image; exit 0 when all succeeded, 2 when any failed (others still run).

    The next image is read, run through the backend and matched in a background thread
    while the solvers work on the current one (:func:`lightproto._pipeline.prefetch`).
    """
    from tqdm import tqdm

    from .._io import atomic_write_text
    from .._pipeline import prefetch
    from ..detector import Detector
    from ..errors import LightprotoError
    from ..imageio import write_image

    paths = _collect(args.inputs)
    overrides = detector_overrides(args.options, args.threads, args.solver)
    detector = Detector.load(args.model, **overrides)
    fixed = _parse_camera(args.camera) if args.camera else None
    out_dir = Path(args.out) if args.out else None
    records, failed = [], []
    quiet = args.quiet or args.no_progress
    stages = prefetch(paths, lambda path: _prepare(path, detector, args, fixed), depth=1)
    for outcome in tqdm(stages, total=len(paths), disable=quiet or len(paths) < 2, desc="detect", unit="img"):
        path = outcome.item
        try:
            prep = outcome.get()
            matches, _, cell = prep.matched
            dets = detector.solve(matches, prep.reduced_camera, cell, prep.rgb)
            record = {
                "image": str(path),
                "width": prep.camera.width,
                "height": prep.camera.height,
                "camera": prep.camera.to_dict(),
                "detections": [d.to_dict() for d in dets],
            }
            records.append(record)
            if out_dir is not None:
                atomic_write_text(out_dir / f"{path.stem}.json", json.dumps(record, indent=2))
                ext = ".jpg" if path.suffix.lower() in _JPEG_SUFFIXES else ".png"
                write_image(out_dir / f"{path.stem}_overlay{ext}", _overlay(prep, dets, args.overlay_size))
        except LightprotoError as exc:
            failed.append(str(path))
            print(f"error: {path}: {exc}", file=sys.stderr)
    if args.json:
        atomic_write_text(args.json, json.dumps(records, indent=2))
    if not args.json and out_dir is None:
        json.dump(records, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif not args.quiet:
        for r in records:
            names = ", ".join(f"{d['category']} {d['score']:.2f}" for d in r["detections"]) or "nothing"
            print(f"{r['image']}: {len(r['detections'])} detections: {names}")
    if failed:
        print(f"error: {len(failed)} of {len(paths)} images failed: {', '.join(failed)}", file=sys.stderr)
        return 2
    return 0
