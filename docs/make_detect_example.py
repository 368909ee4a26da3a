"""Make ``docs/detect_example.png``: the default model on a shipped SynthNOCS image.

    python docs/make_detect_example.py [--model default] [--image examples/data/synthnocs/demo/00000/0003]

Four panels: the detections (3D boxes, axes, labels), the matched NOCS maps of the mean and
instance branches (cells that passed t1 and t2, coloured RGB = xyz + 0.5, as in the paper's
supplementary figure) and the ground truth boxes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from lightproto import Detection, Detector
from lightproto.data import read_sample
from lightproto.imageio import write_image
from lightproto.types import CATEGORIES
from lightproto.viz import draw_detections, draw_nocs_map, nocs_map_from_correspondences, side_by_side

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    """Render the figure."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="default")
    parser.add_argument("--image", default=str(ROOT / "examples/data/synthnocs/demo/00000/0003"), help="sample prefix")
    parser.add_argument("--out", default=str(ROOT / "docs/detect_example.png"))
    parser.add_argument("--min-score", type=float, default=None,
                        help="score threshold (default: the model's; 0 draws every candidate)")
    args = parser.parse_args()

    overrides = {} if args.min_score is None else {"min_score": args.min_score}
    det = Detector.load(args.model, threads=2, **overrides)
    sample = read_sample(args.image, camera=_camera_of(args.image))
    rgb, cam = sample.image, sample.camera
    matches, _, cell = det.match(rgb)
    dets = det.solve(matches, cam, cell, rgb)
    h, w = rgb.shape[:2]
    stride = max(1, int(round(cell)))
    mean = [m.correspondences() for m in matches]
    inst = [m.instance_correspondences() for m in matches]
    # Dataset ids index lightproto.CATEGORIES; a model may list other categories or another order.
    truth = [Detection(CATEGORIES[c], det.categories.index(CATEGORIES[c]), 1.0, R, t / s, size, float(s))
             for c, R, t, s, size in zip(sample.category_ids, sample.rotations, sample.translations, sample.scales,
                                         sample.sizes, strict=True)
             if CATEGORIES[c] in det.categories]
    panel = side_by_side(
        [draw_detections(rgb, dets, cam),
         draw_nocs_map(nocs_map_from_correspondences(mean, h, w, stride)),
         draw_nocs_map(nocs_map_from_correspondences(inst, h, w, stride)),
         draw_detections(rgb, truth, cam, axes=False)],
        ["detections", "matched NOCS, mean branch", "matched NOCS, instance branch", "ground truth"],
        height=h,
    )
    write_image(args.out, panel)
    print(f"wrote {args.out}: {len(dets)} detections: " + ", ".join(f"{d.category} {d.score:.2f}" for d in dets))


def _camera_of(prefix: str):
    """The dataset's ``camera.json`` (the split folder's or the root's); None = REAL275's camera."""
    from lightproto.data.nocs import read_camera_file

    scene = Path(prefix).parent
    return read_camera_file(scene.parent) or read_camera_file(scene.parent.parent)


if __name__ == "__main__":
    main()
