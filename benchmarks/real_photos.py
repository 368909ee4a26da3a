"""lightproto on real photos that ship inside packages: the targets of the real-photo issue.

    python benchmarks/real_photos.py [--model default] [--fov 60] [--set KEY=VALUE ...] [--out DIR]

The photos are evaluation images only (never used to train or calibrate anything):

* scikit-image's ``coffee`` (an espresso cup with a handle: a ``mug``) and ``camera`` (a video
  camera on a tripod: a ``camera``; grey, converted to RGB);
* photos without any of the six categories: scikit-image's ``astronaut``, ``chelsea`` and
  ``rocket``, scikit-learn's ``china.jpg`` and ``flower.jpg``, and OpenCV's samples ``stuff.jpg``
  and ``fruits.jpg`` (Debian's ``opencv-doc`` package, ``--opencv-samples``).

Needs ``pip install scikit-image`` and ``apt-get install opencv-doc``; a missing source is
reported and left out. Each photo gets the camera of a ``--fov`` degree horizontal field of
view, and the detector its default options unless ``--set`` overrides one. The targets:

* the mug found as ``mug``, with the 2D bounds of its projected 3D box overlapping the cup's
  hand-annotated 2D box by IoU >= 0.5;
* the camera found as ``camera`` on the camera: the projected box overlapping its annotated 2D
  box by IoU >= 0.25 (a ``camera`` label elsewhere in the photo is a miss; the camera is small,
  72 x 55 pixels, so a looser IoU than the mug's);
* at most one detection in all on the photos without the six categories.

Beyond those targets, two more positives (``--wallpapers``, Debian's ``lomiri-wallpapers``
in ``/usr/share/backgrounds``): ``Picture_0B_by_freespace.jpg``, a red bowl seen from
above, and ``Wine_by_Jakkub_Mede.jpg``, a wine bottle on a coffee table (small: 170 x 812 of
2560 x 3837 pixels). They are two of the wallpapers that SynthNOCS's photo pool leaves out
because they show a target-like object (``lightproto.data.synth.photos.DEFAULT_EXCLUDE``,
``docs/photo_sources.md``), so no model has seen them. Each counts as found when a detection
of its category overlaps its hand-annotated box by IoU >= 0.5.

``--out DIR`` writes one overlay per photo (``viz.draw_detections``); ``--gallery FILE`` writes
the README's gallery: the overlays of the coffee cup, the camera and two photos without any of
the six (``astronaut`` and ``stuff.jpg``, fixed in advance), 2 x 2, each captioned with what
it shows and what was found.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import cv2

from lightproto import Camera
from lightproto.commands import add_option_argument, detector_overrides
from lightproto.detector import Detector
from lightproto.detector.core import detection_boxes_2d
from lightproto.solvers import box_iou_2d

# Hand-annotated 2D boxes [x0, y0, x1, y1] in pixels of the photos as the packages ship them:
# the cup without its saucer (handle included), and the video camera without the tripod.
COFFEE_CUP_BOX = (172.0, 18.0, 412.0, 305.0)
CAMERA_BOX = (255.0, 137.0, 327.0, 192.0)
# The bowl's box is the bounding box of its red pixels (HSV hue < 15 or > 170, saturation > 120,
# value > 60; the largest connected component); the bottle's, cork to base, was read off a crop.
WALLPAPER_BOWL_BOX = (568.0, 216.0, 2553.0, 1730.0)
WALLPAPER_BOTTLE_BOX = (1180.0, 458.0, 1350.0, 1270.0)
OPENCV_SAMPLES = "/usr/share/doc/opencv-doc/examples/data"
WALLPAPERS = "/usr/share/backgrounds"
#: The photos of the gallery, in reading order.
GALLERY = ("skimage coffee", "skimage camera", "skimage astronaut", "opencv stuff.jpg")


@dataclass(frozen=True)
class Photo:
    """One evaluation photo: its name, the category it shows (None: none of ours) and a box."""

    name: str
    load: Callable[[], np.ndarray]
    category: str | None = None
    box: tuple[float, float, float, float] | None = None
    target: bool = True  # False: a positive beyond the targets (the wallpapers)


def _skimage(name: str) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        from skimage import data

        img = getattr(data, name)()
        return np.ascontiguousarray(np.dstack([img] * 3) if img.ndim == 2 else img[..., :3])

    return load


def _sklearn(name: str) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        from sklearn.datasets import load_sample_image

        return np.ascontiguousarray(load_sample_image(name))

    return load


def _file(path: Path) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        from lightproto.imageio import read_image

        return read_image(path)

    return load


def photos(opencv_samples: Path, wallpapers: Path = Path(WALLPAPERS)) -> list[Photo]:
    """The evaluation photos: the targets' positives, the negatives, then the extra positives."""
    return [
        Photo("skimage coffee", _skimage("coffee"), "mug", COFFEE_CUP_BOX),
        Photo("skimage camera", _skimage("camera"), "camera", CAMERA_BOX),
        Photo("skimage astronaut", _skimage("astronaut")),
        Photo("skimage chelsea", _skimage("chelsea")),
        Photo("skimage rocket", _skimage("rocket")),
        Photo("sklearn china.jpg", _sklearn("china.jpg")),
        Photo("sklearn flower.jpg", _sklearn("flower.jpg")),
        Photo("opencv stuff.jpg", _file(opencv_samples / "stuff.jpg")),
        Photo("opencv fruits.jpg", _file(opencv_samples / "fruits.jpg")),
        Photo("lomiri bowl", _file(wallpapers / "Picture_0B_by_freespace.jpg"), "bowl", WALLPAPER_BOWL_BOX, False),
        Photo("lomiri bottle", _file(wallpapers / "Wine_by_Jakkub_Mede.jpg"), "bottle", WALLPAPER_BOTTLE_BOX, False),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="default")
    parser.add_argument("--fov", type=float, default=60.0, help="horizontal field of view, degrees")
    add_option_argument(parser)  # --set KEY=VALUE, as for `lightproto detect`
    parser.add_argument("--opencv-samples", type=Path, default=Path(OPENCV_SAMPLES))
    parser.add_argument("--wallpapers", type=Path, default=Path(WALLPAPERS),
                        help="folder of lomiri-wallpapers' bowl and bottle photos (extra positives)")
    parser.add_argument("--out", type=Path, default=None, help="write overlays here")
    parser.add_argument("--gallery", type=Path, default=None, help="write the 2 x 2 gallery image here (.jpg)")
    args = parser.parse_args()

    overrides = detector_overrides(args.options)
    det = Detector.load(args.model, **overrides)
    print(f"lightproto on real photos: model {args.model} (backend {det.backend.name}), fov {args.fov:g} deg, "
          f"options {overrides or 'default'}")
    print(f"\n{'photo':<20} {'shows':<7} {'detections (category score [IoU with its box])':<60}")
    negatives, negative_photos, positives, extra = 0, 0, {}, []
    missing = []
    tiles: dict[str, np.ndarray] = {}
    for photo in photos(args.opencv_samples, args.wallpapers):
        try:
            image = photo.load()
        except (ImportError, OSError, ValueError) as e:
            missing.append(f"{photo.name} ({type(e).__name__}: {e})")
            continue
        h, w = image.shape[:2]
        cam = Camera.from_fov(w, h, args.fov)
        dets = det(image, cam)
        cells = []
        best_iou = 0.0
        ious = box_iou_2d(detection_boxes_2d(dets, cam), np.array([photo.box]))[:, 0] if photo.box is not None else None
        for i, d in enumerate(dets):
            text = f"{d.category} {d.score:.2f}"
            if ious is not None:
                iou = float(ious[i])
                text += f" [{iou:.2f}]"
                if d.category == photo.category:
                    best_iou = max(best_iou, iou)
            cells.append(text)
        print(f"{photo.name:<20} {photo.category or '-':<7} {', '.join(cells) or '(none)'}")
        if photo.category is None:
            negatives += len(dets)
            negative_photos += 1
        elif photo.target:
            positives[photo.category] = (any(d.category == photo.category for d in dets), best_iou)
        else:
            extra.append((photo.name, photo.category, any(d.category == photo.category for d in dets), best_iou))
        if args.out is not None or (args.gallery is not None and photo.name in GALLERY):
            from lightproto.imageio import write_image
            from lightproto.viz import draw_detections

            overlay = draw_detections(image, dets, cam)
            file_name = photo.name.split()[-1]  # "skimage coffee" -> "coffee"
            if args.out is not None:
                args.out.mkdir(parents=True, exist_ok=True)
                write_image(args.out / (file_name.split(".")[0] + "_overlay.png"), overlay)
            if photo.name in GALLERY:
                found = ", ".join(f"{d.category} {d.score:.2f}" for d in dets) or "nothing"
                tiles[photo.name] = _caption(overlay, f"{file_name} ({photo.category or 'none of the six'})",
                                             f"found: {found}")
    print("\ntargets")
    if "mug" in positives:
        found, iou = positives["mug"]
        ok = found and iou >= 0.5
        print(f"  mug found as mug, IoU >= 0.5:        {'yes' if ok else 'no'} (found {found}, best IoU {iou:.2f})")
    if "camera" in positives:
        found, iou = positives["camera"]
        ok = found and iou >= 0.25
        print(f"  camera found as camera, IoU >= 0.25: {'yes' if ok else 'no'} (found {found}, best IoU {iou:.2f})")
    print(f"  detections on {negative_photos} photos without the six categories: {negatives} "
          f"(target <= 1): {'yes' if negatives <= 1 else 'no'}")
    if extra:
        print("beyond the targets")
    for name, category, found, iou in extra:
        ok = found and iou >= 0.5
        label = f"{category} found as {category}, IoU >= 0.5:"
        print(f"  {label:<37}{'yes' if ok else 'no'} (found {found}, best IoU {iou:.2f}; {name})")
    for m in missing:
        print(f"  left out: {m}")
    if args.gallery is not None:
        from lightproto.imageio import write_image

        rows = [np.hstack([tiles[n] for n in GALLERY[i : i + 2] if n in tiles]) for i in (0, 2)]
        rows = [r for r in rows if r.size]
        if rows:
            width = max(r.shape[1] for r in rows)
            rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
            write_image(args.gallery, np.vstack(rows), jpeg_quality=85)
            print(f"  gallery: {args.gallery}")


def _caption(overlay: np.ndarray, title: str, found: str, height: int = 300) -> np.ndarray:
    """The overlay scaled to ``height`` px with two caption lines below it, on white."""
    h, w = overlay.shape[:2]
    tile = cv2.resize(overlay, (round(w * height / h), height), interpolation=cv2.INTER_AREA)
    band = np.full((46, tile.shape[1], 3), 255, np.uint8)
    for i, text in enumerate((title, found)):
        cv2.putText(band, text, (6, 18 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.pad(np.vstack([tile, band]), ((4, 4), (4, 4), (0, 0)), constant_values=255)


if __name__ == "__main__":
    main()
