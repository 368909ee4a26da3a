"""The score of a detection: how much of the object's image the inlier matches cover, and how well.

Score of a detection: ``coverage * similarity``, where ``coverage`` is the number of
inlier cells divided by the number of feature cells that the detected 3D box covers in
the image (clipped to [0, 1]; occlusion lowers it), and ``similarity`` is the mean cosine
similarity of the inlier matches (clipped to [0, 1]). A whole, well-matched object
scores near 1; a fragment or a weak match low.

This raw score ranks the detections of one image; its value is not a probability (on real
photos without any target object a confident match on a non-object can outscore a real
cup). A model calibrated by ``lightproto calibrate --score-data`` maps it, with the inlier
count and the category, to the probability that the detection is right
(:class:`lightproto.calibration.ScoreCalibration`), and the detector reports that instead.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..geometry import box_corners, project_points
from ..types import F64, Camera

__all__ = ["detection_score"]


def detection_score(
    inlier_pixels: F64, inlier_scores: F64, R: F64, t: F64, size: F64, K: F64, camera: Camera, cell_size: float
) -> float:
    """Detection score in [0, 1], ``coverage * similarity`` (see the module docstring).

    Args:
        inlier_pixels: (N, 2) float64 pixels of the inlier matches, caller's image.
        inlier_scores: (N,) float64 their cosine similarities.
        R: (3, 3) float64 rotation, object -> camera.
        t: (3,) float64 translation, in units of the box diagonal.
        size: (3,) float64 box size, same units.
        K: (3, 3) float64 intrinsics of the caller's image.
        camera: the caller's camera (its width and height bound the visible box).
        cell_size: one feature cell in the caller's pixels.

    Returns:
        The score; 0 without inliers or for a box that does not project to finite pixels.
    """
    if len(inlier_pixels) == 0:
        return 0.0
    corners = project_points(box_corners(size), R, t, K)
    if not np.isfinite(corners).all():
        return 0.0
    hull = cv2.convexHull(corners.astype(np.float32))
    w, h = float(camera.width or 0), float(camera.height or 0)
    frame = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32)
    area, _ = cv2.intersectConvexConvex(hull.reshape(-1, 2), frame)
    cells = max(float(area) / (cell_size * cell_size), 1.0)
    coverage = min(1.0, len(inlier_pixels) / cells)
    similarity = float(np.clip(np.mean(inlier_scores), 0.0, 1.0))
    return float(coverage * similarity)
