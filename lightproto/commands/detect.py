"""``lightproto detect``: detect objects in images, write JSON records and overlay pictures."""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import add_model_argument, add_option_argument, detector_overrides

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
    add_model_argument(p)
    p.add_argument("--solver", choices=("usac", "colmap"), default=None, help="pose solver (default: the model's)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write <name>.json and <name>_overlay.png per image here (<name>: the file stem, made "
                   "unique when two inputs share one, e.g. a.png and a.jpg -> a_png, a_jpg)")
    p.add_argument("--json", default=None, metavar="FILE",
                   help="write all records to one JSON file (a list); - writes them to stdout")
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
            # hidden files are skipped: temporary files of interrupted writes (.x.1a2b3c4d.tmp.png), ._x.jpg
            found = sorted(
                q for q in p.iterdir()
                if q.suffix.lower() in _IMAGE_SUFFIXES and q.is_file() and not q.name.startswith(".")
            )
            if not found:
                raise InputError(f"folder {item!r} holds no images ({', '.join(sorted(_IMAGE_SUFFIXES))})")
            out.extend(found)
        else:
            out.append(p)
    return out


def output_names(paths: list[Path]) -> list[str]:
    """Distinct output names for the inputs: the stem, made unique where stems collide.

    Colliding stems get their extension (``a.png``, ``a.jpg`` -> ``a_png``, ``a_jpg``), then
    their parent folders (``day1/IMG_1.png``, ``day2/IMG_1.png`` -> ``day1_IMG_1_png``,
    ``day2_IMG_1_png``), then a counter; the comparison ignores case, for case-insensitive file
    systems. The same file given twice gets one name per occurrence.

    Example:
        >>> output_names([Path("d1/a.png"), Path("d2/a.png"), Path("a.jpg"), Path("b.png")])
        ['d1_a_png', 'd2_a_png', 'a_jpg', 'b']
    """

    def candidates(p: Path) -> list[str]:
        parts = [q for q in p.parent.parts if q not in ("/", "\\")]
        names = [p.stem, f"{p.stem}_{p.suffix.lstrip('.')}" if p.suffix else p.stem]
        names += ["_".join([*parts[len(parts) - k :], names[1]]) for k in range(1, len(parts) + 1)]
        return names

    files = list(dict.fromkeys(p.resolve() for p in paths))  # distinct files, in order
    options = [candidates(p) for p in files]
    level = [0] * len(files)
    while True:
        chosen = [opts[min(lv, len(opts) - 1)] for opts, lv in zip(options, level, strict=True)]
        counts: dict[str, int] = {}
        for c in chosen:
            counts[c.lower()] = counts.get(c.lower(), 0) + 1
        clashing = [i for i, c in enumerate(chosen) if counts[c.lower()] > 1 and level[i] < len(options[i]) - 1]
        if not clashing:
            break
        for i in clashing:
            level[i] += 1
    name_of = dict(zip(files, chosen, strict=True))
    taken = {c.lower() for c in chosen}
    seen: set[Path] = set()
    out = []
    for p in paths:
        name = name_of[p.resolve()]
        if p.resolve() in seen:  # the same file again, or a clash no folder name resolves: count up
            k = 2
            while f"{name}_{k}".lower() in taken:
                k += 1
            name = f"{name}_{k}"
            taken.add(name.lower())
        seen.add(p.resolve())
        out.append(name)
    return out


def _check_outputs(json_path: str | None, out_dir: Path | None) -> None:
    """Refuse unusable output paths before the batch runs, so no finished result is lost."""
    from ..errors import InputError

    if json_path is not None and json_path != "-":
        p = Path(json_path)
        if p.is_dir():
            raise InputError(f"--json must be a file path, got {json_path!r} (a folder)")
        parent = p.resolve().parent
        if parent.exists() and not parent.is_dir():
            raise InputError(f"--json must be a writable path, got {json_path!r} ({str(parent)!r} is a file)")
        if parent.exists() and not os.access(parent, os.W_OK | os.X_OK) and not p.is_char_device():
            raise InputError(f"--json must be a writable path, got {json_path!r} (folder {str(parent)!r} is read-only)")
        if p.exists() and not os.access(p, os.W_OK):
            raise InputError(f"--json must be a writable path, got {json_path!r} (permission denied)")
    if out_dir is not None:
        if out_dir.exists() and not out_dir.is_dir():
            raise InputError(f"--out must be a folder, got {str(out_dir)!r} (an existing file)")
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f"--out must be a folder that can be created, got {str(out_dir)!r} ({exc.strerror})"
            raise InputError(msg) from None
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise InputError(f"--out must be a writable folder, got {str(out_dir)!r} (permission denied)")


def _parse_camera(text: str):
    from ..camera import Camera
    from ..errors import InputError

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
    from ..camera import Camera
    from ..detector import resolve_camera
    from ..io.images import read_photo

    H, W = detector.backend.input_size
    need = 1 if args.out is None else (args.overlay_size or 1 << 30)  # an overlay needs this long side
    photo = read_photo(path, (W, H), min_long_side=need)  # one read: the pixels and the EXIF
    rgb, factor = photo.rgb, photo.factor
    w, h = photo.full_size
    if fixed is not None:
        camera = resolve_camera(fixed, w, h)
    elif args.fov is not None:
        camera = Camera.from_fov(w, h, args.fov)
    else:
        camera = resolve_camera(None, w, h, exif=photo.exif)
    reduced = camera if factor == 1 else camera.resized(rgb.shape[1], rgb.shape[0])
    return _Prepared(rgb, factor, camera, reduced, detector.match(rgb))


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

    from .._io import atomic_write_text, remove_stale_temporaries, write_text_output
    from .._pipeline import prefetch
    from ..detector import Detector
    from ..errors import LightprotoError
    from ..io.images import write_image

    paths = _collect(args.inputs)
    out_dir = Path(args.out) if args.out else None
    _check_outputs(args.json, out_dir)
    if out_dir is not None:
        remove_stale_temporaries(out_dir)
    names = output_names(paths)
    overrides = detector_overrides(args.options, args.threads, args.solver)
    detector = Detector.load(args.model, **overrides)
    fixed = _parse_camera(args.camera) if args.camera else None
    records, failed = [], []
    quiet = args.quiet or args.no_progress
    stages = prefetch(paths, lambda path: _prepare(path, detector, args, fixed), depth=1)
    progress = tqdm(stages, total=len(paths), disable=quiet or len(paths) < 2, desc="detect", unit="img")
    for outcome, name in zip(progress, names, strict=True):
        path = outcome.item
        try:
            prep = outcome.get()
            matches, feature_maps, cell = prep.matched
            # the feature maps too: a model's box_detector (the default's SSD) runs on them
            dets = detector.solve(matches, prep.reduced_camera, cell, prep.rgb, feature_maps=feature_maps)
            record = {
                "image": str(path),
                "width": prep.camera.width,
                "height": prep.camera.height,
                "camera": prep.camera.to_dict(),
                "detections": [d.to_dict() for d in dets],
            }
            records.append(record)
            if out_dir is not None:
                atomic_write_text(out_dir / f"{name}.json", json.dumps(record, indent=2))
                ext = ".jpg" if path.suffix.lower() in _JPEG_SUFFIXES else ".png"
                write_image(out_dir / f"{name}_overlay{ext}", _overlay(prep, dets, args.overlay_size))
        except (LightprotoError, OSError) as exc:
            failed.append(str(path))
            reason = exc if isinstance(exc, LightprotoError) else f"cannot write the result ({exc.strerror or exc})"
            print(f"error: {path}: {reason}", file=sys.stderr)
    if args.json:
        try:
            write_text_output(args.json, json.dumps(records, indent=2) + "\n")
        except OSError as exc:  # the checks above passed but the write failed: keep the results on stdout
            json.dump(records, sys.stdout, indent=2)
            sys.stdout.write("\n")
            print(f"error: --json {args.json}: {exc.strerror or exc}; the records were written to stdout instead",
                  file=sys.stderr)  # fmt: skip
            return 2
        if args.json == "-":
            return 2 if _report_failures(failed, paths) else 0
    if not args.json and out_dir is None:
        json.dump(records, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif not args.quiet:
        for r in records:
            names = ", ".join(f"{d['category']} {d['score']:.2f}" for d in r["detections"]) or "nothing"
            print(f"{r['image']}: {len(r['detections'])} detections: {names}")
    return 2 if _report_failures(failed, paths) else 0


def _report_failures(failed: list[str], paths: list[Path]) -> bool:
    if failed:
        print(f"error: {len(failed)} of {len(paths)} images failed: {', '.join(failed)}", file=sys.stderr)
    return bool(failed)
