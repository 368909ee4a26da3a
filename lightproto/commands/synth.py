"""``lightproto synth``: render a SynthNOCS dataset in the NOCS layout, or a contact sheet of it.

Examples::

    lightproto synth OUT --split train --images 10000 --seed 0 --workers 2
    lightproto synth OUT --split test --images 500 --seed 0 --size 320x240
    lightproto synth OUT --preview contact.png            # first 8 images of the split
    lightproto synth OUT --split train --photos /usr/share/wallpapers /usr/share/backgrounds
    lightproto synth OUT --split neg --images 2000 --negatives /usr/share/wallpapers /usr/share/backgrounds

``--photos`` adds domain randomisation with real photos (backdrops, room surfaces, object
and distractor textures; the ``--photo-*`` probabilities); ``--negatives`` writes object-free
samples (photo crops, all background, no labels) to mix into training, e.g.
``lightproto train --data OUT::train OUT::neg --weights 0.8 0.2``. Photo sources and their
licences: ``docs/photo_sources.md``.

Interrupted runs resume: complete images (their ``_label.pkl`` exists) are skipped, and a
half-written image never looks complete. Resuming with another seed or other options is
refused.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..errors import InputError

HELP = "render SynthNOCS scenes (NOCS layout, exact 9D ground truth), or a contact sheet"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None


def _range(text: str) -> tuple[int, int]:
    try:
        parts = text.split("-")
        lo, hi = (int(parts[0]), int(parts[-1])) if len(parts) <= 2 else (None, None)
        if lo is None or hi is None:
            raise ValueError
        return lo, hi
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX such as 1-8, got {text!r}") from None


def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        p = float("nan")
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return p


def _camera(text: str) -> tuple[float, float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy in pixels, got {text!r}")
    return vals  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``synth`` options to ``parser``."""
    parser.add_argument("out", nargs="?", help="dataset root to write (OUT/<split>/00000/0000_color.png, ...)")
    parser.add_argument(
        "--split", default="train", help="split (stream and folder) name: train, val, test, ... (default train)"
    )
    parser.add_argument("--images", type=int, default=None, help="number of images (default 1000; 8 with --preview)")
    parser.add_argument("--start", type=int, default=0, help="index of the first image (default 0)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--size", type=_size, default=(640, 480), help="image size WIDTHxHEIGHT (default 640x480)")
    parser.add_argument(
        "--camera",
        type=_camera,
        default=None,
        help="intrinsics fx,fy,cx,cy for --size (default: REAL275's, resized to --size)",
    )
    parser.add_argument("--objects", type=_range, default=(1, 8), help="targets per image, MIN-MAX (default 1-8)")
    parser.add_argument(
        "--distractors", type=_range, default=(0, 3), help="distractors per image, MIN-MAX (default 0-3)"
    )
    parser.add_argument("--categories", default=None, help="comma-separated categories to draw from (default: all six)")
    parser.add_argument("--no-sensor-effects", action="store_true", help="no noise, blur, exposure or vignetting")
    parser.add_argument("--no-shadows", action="store_true", help="no shadows on the table")
    parser.add_argument(
        "--mug-frame",
        choices=("box", "axis"),
        default="box",
        help="mug origin: the tight box centre (default) or the body axis with a symmetric box (REAL275's labels)",
    )
    parser.add_argument(
        "--preview",
        metavar="PNG",
        default=None,
        help="write a contact sheet (image + boxes | mask | NOCS) of the first --images images "
        "of the split instead of writing the dataset; OUT is not needed",
    )
    parser.add_argument(
        "--photos",
        nargs="+",
        metavar="DIR",
        default=None,
        help="folders of real photos for domain randomisation (backdrops and textures; docs/photo_sources.md)",
    )
    parser.add_argument(
        "--photo-background",
        type=_probability,
        default=0.3,
        metavar="P",
        help="with --photos: probability of a photo as the whole background (default 0.3)",
    )
    parser.add_argument(
        "--photo-surfaces",
        type=_probability,
        default=0.5,
        metavar="P",
        help="with --photos: probability of a photo texture per room surface (default 0.5)",
    )
    parser.add_argument(
        "--photo-objects",
        type=_probability,
        default=0.25,
        metavar="P",
        help="with --photos: probability of a photo texture per part of a target object (default 0.25)",
    )
    parser.add_argument(
        "--photo-distractors",
        type=_probability,
        default=0.5,
        metavar="P",
        help="with --photos: probability of a photo texture per part of a distractor (default 0.5)",
    )
    parser.add_argument(
        "--negatives",
        nargs="+",
        metavar="DIR",
        default=None,
        help="write object-free samples instead of scenes: crops of the photos in these folders "
        "(which must show none of the six categories), all background, no labels",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _config(args: argparse.Namespace) -> Any:
    from ..data.synth import SynthConfig
    from ..types import CATEGORIES, Camera

    w, h = args.size
    camera = None
    if args.camera is not None:
        fx, fy, cx, cy = args.camera
        camera = Camera(fx, fy, cx, cy, w, h)
    weights = tuple(1.0 for _ in CATEGORIES)
    if args.categories:
        names = [c.strip() for c in args.categories.split(",") if c.strip()]
        bad = [c for c in names if c not in CATEGORIES]
        if bad or not names:
            raise InputError(f"categories must be names from {list(CATEGORIES)}, got {args.categories!r}")
        weights = tuple(1.0 if c in names else 0.0 for c in CATEGORIES)
    return SynthConfig(
        width=w,
        height=h,
        camera=camera,
        objects=args.objects,
        distractors=args.distractors,
        category_weights=weights,
        sensor_effects=not args.no_sensor_effects,
        shadows=not args.no_shadows,
        mug_frame=args.mug_frame,
        photo_dirs=tuple(args.negatives or args.photos or ()),
        photo_background_prob=args.photo_background,
        photo_surface_prob=args.photo_surfaces,
        photo_object_prob=args.photo_objects,
        photo_distractor_prob=args.photo_distractors,
        negatives=bool(args.negatives),
    )


def run(args: argparse.Namespace) -> int:
    """Write the dataset (or the contact sheet); returns 0."""
    from ..data.synth import generate, preview

    if args.photos and args.negatives:
        raise InputError("--photos and --negatives must not be combined: --negatives writes object-free photo samples")
    cfg = _config(args)
    if args.preview:
        n = 8 if args.images is None else args.images
        path = preview(args.preview, cfg, args.split, args.seed, count=n, start=args.start)
        print(f"wrote {path} ({n} images of split {args.split!r}, seed {args.seed})")
        return 0
    if not args.out:
        raise InputError("out must be given: the dataset folder to write (or use --preview PNG)")
    n = 1000 if args.images is None else args.images
    from tqdm import tqdm

    with tqdm(total=n, unit="img", desc=f"synth {args.split}", disable=args.no_progress, file=sys.stderr) as bar:
        report = generate(
            args.out, args.split, n, args.seed, workers=args.workers, config=cfg, start=args.start, progress=bar.update
        )
    print(
        f"{args.split}: wrote {report.written} images, skipped {report.skipped} complete ones "
        f"in {report.seconds:.1f} s; list: {report.list_file}"
    )
    return 0
