"""Give the 2D boxes of your own detector (a YOLO, a Mask R-CNN) a 9D pose each.

Run it as written: it takes a shipped SynthNOCS image and its ground-truth 2D boxes (the
bounds of each object's mask, standing in for a 2D detector's output) and prints, per box,
the pose that lightproto finds inside it beside the ground truth:

    python examples/pose_my_boxes.py

With your own image and boxes, put the boxes in a JSON file and pass both:

    [{"box": [u0, v0, u1, v1], "category": "mug", "score": 0.83}, ...]
    python examples/pose_my_boxes.py --image photo.jpg --boxes boxes.json [--fov 60] [--model mobilenet-finetuned]

Boxes are in the image's pixels (u the column, integer values at pixel centres); categories
are among the model's (bottle, bowl, camera, can, laptop, mug); a score is optional and
becomes the detection's score. The camera comes from --fov (or the photo's EXIF when --fov is
not given), as for ``lightproto detect``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lightproto import Camera
from lightproto.detector import Detector
from lightproto.geometry import rotation_angle_deg, symmetric_rotation_angle_deg

SHIPPED = Path(__file__).resolve().parent / "data" / "synthnocs"


def demo_boxes() -> tuple[np.ndarray, Camera, list[dict], list[dict]]:
    """A shipped image, its ground-truth boxes as a 2D detector would give them, and its ground truth."""
    from lightproto.data import NOCSDataset
    from lightproto.types import CATEGORIES

    sample = next(s for s in NOCSDataset(SHIPPED, split="demo") if s.path.endswith("0003"))
    boxes, truth = [], []
    for i, c in enumerate(sample.category_ids):
        v, u = np.nonzero(sample.masks[i])
        if len(u) == 0:
            continue
        boxes.append({"box": [float(u.min()), float(v.min()), float(u.max()), float(v.max())],
                      "category": CATEGORIES[int(c)]})
        truth.append({"rotation": sample.rotations[i], "translation": sample.translations[i] / sample.scales[i]})
    return sample.image, sample.camera, boxes, truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--image", type=Path, default=None, help="an image (default: a shipped SynthNOCS image)")
    parser.add_argument("--boxes", type=Path, default=None, help="JSON list of {box, category[, score]}")
    parser.add_argument("--fov", type=float, default=None, help="horizontal field of view, degrees")
    parser.add_argument("--model", default="mobilenet-finetuned")
    args = parser.parse_args()
    if (args.image is None) != (args.boxes is None):
        parser.error("--image and --boxes go together")

    if args.image is None:
        image, camera, boxes, truth = demo_boxes()
    else:
        from lightproto.imageio import read_image

        boxes, truth = json.loads(args.boxes.read_text()), []
        image = str(args.image)
        if args.fov is not None:
            h, w = read_image(args.image).shape[:2]
            camera = Camera.from_fov(w, h, args.fov)
        else:
            camera = None  # the photo's EXIF, else a guess (with a warning)
    det = Detector.load(args.model)
    scores = [b["score"] for b in boxes] if boxes and all("score" in b for b in boxes) else None
    found = det.detect_in_boxes(image, camera, [b["box"] for b in boxes], [b["category"] for b in boxes], scores)
    for k, (b, d) in enumerate(zip(boxes, found, strict=True)):
        where = "[" + ", ".join(f"{x:.0f}" for x in b["box"]) + "]"
        if d is None:
            print(f"{b['category']:<7} box {where}: no pose found")
            continue
        line = (f"{d.category:<7} box {where}: score {d.score:.2f}, {d.num_inliers} inliers, "
                f"translation {np.round(d.translation_normalized, 2).tolist()} (units of its scale)")
        if truth:
            sym = d.category in ("bottle", "bowl", "can")
            err = (symmetric_rotation_angle_deg if sym else rotation_angle_deg)(d.rotation, truth[k]["rotation"])
            shift = np.linalg.norm(d.translation_normalized - truth[k]["translation"])
            line += f"; against the ground truth: rotation {err:.1f} deg, translation {shift:.2f}"
        print(line)


if __name__ == "__main__":
    main()
