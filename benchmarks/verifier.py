"""Does the real-photo SSD's say about a detection's box make its calibrated score better?

    python benchmarks/verifier.py [--model mobilenet-finetuned] [--score-data ROOT::SPLIT ...]
                                  [--images 200] [--opencv-samples DIR]

MediaPipe's SSD-MobileNetV2 (:mod:`lightproto.features.ssd`) was trained on Open Images photos;
:func:`lightproto.verification.box_evidence` reads, for each 3D detection, what it says about the
detection's 2D box: ``own`` (the detection's category), ``other`` (our other categories) and
``foreign`` (classes that are none of ours). This script measures whether those three numbers
help the score calibration, the way ``lightproto calibrate --score-data`` would fit it:

1. it runs the detector with raw scores on the validation images (default: SynthNOCS ``valphoto``
   and the object-free ``negval``, as the shipped calibrations), and the SSD on each image;
2. it prints the mean evidence per category for right detections, wrong ones on images with
   objects, and detections on object-free images;
3. it fits the shipped calibration's inputs (``logit(score)``, ``log(inliers)``, category) with
   and without the evidence (``own`` per category, ``other`` and ``foreign`` shared), by
   out-of-fold logistic regression (even / odd images), and prints log-loss, ECE and what
   ``min_score`` 0.5 keeps;
4. on the real evaluation photos (``benchmarks/real_photos.py``'s; nothing is fitted to them),
   it prints every detection at ``min_score`` 0 with its evidence, to show what the SSD says
   where it matters.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from lightproto import Camera
from lightproto.calibration import calibration_features, expected_calibration_error
from lightproto.data import NOCSDataset
from lightproto.detector import Detector
from lightproto.detector.core import detection_boxes_2d
from lightproto.evaluation import collect_score_evidence
from lightproto.features.ssd import shipped_detector
from lightproto.training.data import parse_dataset_spec
from lightproto.verification import EVIDENCE_NAMES, box_evidence

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_photos import OPENCV_SAMPLES, photos  # noqa: E402


def _design(features: np.ndarray, categories: list[str], names: tuple[str, ...], evidence: np.ndarray | None):
    onehot = np.array([[c == n for n in names] for c in categories], dtype=np.float64)
    parts = [features, onehot]
    if evidence is not None:
        parts += [evidence[:, :1] * onehot, evidence[:, 1:]]
    return np.hstack(parts)


def _out_of_fold(x: np.ndarray, y: np.ndarray, image_ids: np.ndarray) -> np.ndarray:
    from sklearn.linear_model import LogisticRegression

    p = np.full(len(y), np.nan)
    for fold in (0, 1):
        test = image_ids % 2 == fold
        if len(np.unique(y[~test])) < 2:
            continue
        model = LogisticRegression(C=1.0, max_iter=2000).fit(x[~test], y[~test])
        p[test] = model.predict_proba(x[test])[:, 1]
    return p


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="mobilenet-finetuned")
    parser.add_argument("--score-data", nargs="+", default=["/work/data/synth::valphoto", "/work/data/synth::negval"])
    parser.add_argument("--images", type=int, default=200, help="images per dataset")
    parser.add_argument("--fov", type=float, default=60.0)
    parser.add_argument("--opencv-samples", type=Path, default=Path(OPENCV_SAMPLES))
    args = parser.parse_args()

    det = Detector.load(args.model)
    ssd = shipped_detector()
    datasets = [NOCSDataset(*parse_dataset_spec(spec)) for spec in args.score_data]
    ev = collect_score_evidence(det, datasets, limit=args.images, verifier=ssd)
    assert ev.evidence is not None
    cats = list(ev.categories)
    free = ev.object_free[ev.image_ids]
    print(f"model {args.model}: {ev.num_images} images ({ev.num_object_free} object-free), {len(cats)} detections, "
          f"{int(ev.right.sum())} right")
    print(f"\nmean evidence ({', '.join(EVIDENCE_NAMES)}) per category")
    print(f"{'category':<9} {'n':>5}  {'right':>20}  {'wrong, with objects':>20}  {'object-free images':>20}")
    for c in det.categories:
        sel = np.array([x == c for x in cats])
        cells = []
        for m in (sel & ev.right, sel & ~ev.right & ~free, sel & free):
            cells.append(" ".join(f"{v:.2f}" for v in ev.evidence[m].mean(axis=0)) + f" ({int(m.sum())})"
                         if m.any() else "-")
        print(f"{c:<9} {int(sel.sum()):>5}  {cells[0]:>20}  {cells[1]:>20}  {cells[2]:>20}")

    x = calibration_features(ev.raw_scores, ev.num_inliers)
    y = ev.right
    print("\nout-of-fold calibration (even / odd images)")
    print(f"{'inputs':<28} {'log-loss':>9} {'ECE':>6} {'kept right':>11} {'kept wrong':>11} {'on object-free':>15}")
    for label, evidence in (("score, inliers, category", None), ("+ SSD evidence", ev.evidence)):
        p = _out_of_fold(_design(x, cats, det.categories, evidence), y, ev.image_ids)
        ok = np.isfinite(p)
        q = np.clip(p[ok], 1e-6, 1 - 1e-6)
        loss = float(-np.mean(y[ok] * np.log(q) + (~y[ok]) * np.log1p(-q)))
        keep = ok & (np.nan_to_num(p) >= 0.5)
        print(f"{label:<28} {loss:>9.4f} {expected_calibration_error(p[ok], y[ok]):>6.3f} "
              f"{int((keep & y).sum()):>11} {int((keep & ~y).sum()):>11} {int((keep & free).sum()):>15}")

    print("\nreal evaluation photos, min_score 0 (nothing fitted here): category raw-score -> evidence "
          + "/".join(EVIDENCE_NAMES))
    raw = det.with_options(calibrated_scores=False, min_score=0.0)
    for photo in photos(args.opencv_samples):
        try:
            image = photo.load()
        except (ImportError, OSError, ValueError) as e:
            print(f"{photo.name:<20} left out ({type(e).__name__})")
            continue
        cam = Camera.from_fov(image.shape[1], image.shape[0], args.fov)
        dets = raw(image, cam)
        seen = ssd(image)
        e = box_evidence(detection_boxes_2d(dets, cam), seen.boxes, seen.probabilities, [d.category for d in dets])
        text = ", ".join(f"{d.category} {d.score:.2f} -> {'/'.join(f'{v:.2f}' for v in row)}"
                         for d, row in zip(dets, e, strict=True))
        print(f"{photo.name:<20} {photo.category or '-':<7} {text or '(none)'}")


if __name__ == "__main__":
    main()
