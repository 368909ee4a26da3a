"""Small value types shared by every layer: correspondences, hypotheses, detections, feature maps.

:class:`~lightproto.camera.Camera` lives in :mod:`lightproto.camera` and is re-exported
here (``from lightproto.types import Camera`` keeps working), as is the array alias ``F64``.

Conventions (shared/DESIGN.md): OpenCV pinhole camera, ``X_cam = R @ X_obj + t``,
``u`` is the column; NOCS object frame with y up; metres for metric values and
units of the object's scale (its box diagonal) for "normalised" ones.

This module imports numpy and the pure-Python modules below it only, so that
:mod:`lightproto.solvers` works without torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ._typing import F64
from .camera import Camera
from .errors import InputError, describe
from .geometry import box_corners as _box_corners
from .geometry import transform_points
from .validation import as_points, check_range

if TYPE_CHECKING:  # pragma: no cover
    import torch

__all__ = [
    "F64",
    "CATEGORIES",
    "SYMMETRIC_CATEGORIES",
    "Camera",
    "Correspondences",
    "PoseHypothesis",
    "Detection",
    "FeatureMaps",
    "TrunkMap",
]

#: The six NOCS categories in the order of their 1-based NOCS ids (bottle = 1).
CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")

#: Categories whose shape is rotationally symmetric about the object y axis
#: (NOCS / REAL275 convention). A mug whose handle is hidden is treated the same way
#: by the metrics, per image.
SYMMETRIC_CATEGORIES: frozenset[str] = frozenset({"bottle", "bowl", "can"})


@dataclass(frozen=True, eq=False)
class Correspondences:
    """2D/3D matches of one category: image pixels and prototype points.

    Attributes:
        points2d: (N, 2) float64, full-image pixels (u, v).
        points3d: (N, 3) float64, prototype points in the normalised object frame
            (unit box diagonal, centred).
        scores: (N,) float64, match similarity in [-1, 1] (1 = identical features).
        vertex_ids: (N,) int64, the matched prototype vertex of the category.
        category_id: 0-based category index.
    """

    points2d: F64
    points3d: F64
    scores: F64
    vertex_ids: NDArray[np.int64]
    category_id: int

    def __post_init__(self) -> None:
        p2 = as_points(self.points2d, "points2d", 2)
        p3 = as_points(self.points3d, "points3d", 3)
        n = p2.shape[0]
        if p3.shape[0] != n:
            raise InputError(f"points3d must have as many rows as points2d ({n}), got {p3.shape[0]}")
        scores = np.ascontiguousarray(self.scores, dtype=np.float64).reshape(-1)
        ids = np.ascontiguousarray(self.vertex_ids, dtype=np.int64).reshape(-1)
        if scores.shape[0] != n or ids.shape[0] != n:
            raise InputError(f"scores and vertex_ids must have {n} entries, got {scores.shape[0]} and {ids.shape[0]}")
        object.__setattr__(self, "points2d", p2)
        object.__setattr__(self, "points3d", p3)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "vertex_ids", ids)
        object.__setattr__(self, "category_id", int(self.category_id))

    def __len__(self) -> int:
        return int(self.points2d.shape[0])

    def subset(self, mask: NDArray[np.bool_] | NDArray[np.int64]) -> Correspondences:
        """The correspondences selected by a boolean mask or an index array."""
        return Correspondences(
            self.points2d[mask], self.points3d[mask], self.scores[mask], self.vertex_ids[mask], self.category_id
        )


@dataclass(frozen=True, eq=False)
class PoseHypothesis:
    """One rigid pose found by a solver.

    Attributes:
        rotation: (3, 3) float64, object -> camera.
        translation: (3,) float64, camera frame, in the units of the object points
            (normalised units for prototype points).
        inliers: (N,) bool mask over the points given to the solver.
        score: solver support; for lightproto's solvers the number of inliers.
        num_trials: RANSAC iterations reported by the backend (0 where unknown).
    """

    rotation: F64
    translation: F64
    inliers: NDArray[np.bool_]
    score: float
    num_trials: int = 0

    @property
    def num_inliers(self) -> int:
        """Number of inlier points."""
        return int(np.count_nonzero(self.inliers))

    @property
    def pose(self) -> F64:
        """(4, 4) float64 ``cam_from_obj`` = [R | t]."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected object instance with its category and 9D pose.

    The normalised values are what one RGB image observes; metric values multiply them
    by ``scale`` (the category's mean scale unless a scale estimator was given).

    Attributes:
        category: category name.
        category_id: 0-based index into the model's category list.
        score: detection confidence in [0, 1] (see :class:`lightproto.Detector`).
        rotation: (3, 3) float64, object -> camera.
        translation_normalized: (3,) float64, camera frame, in units of ``scale``.
        size_normalized: (3,) float64, box extents along object x, y, z in units of
            ``scale`` (its norm is 1 when the box diagonal equals the scale).
        scale: float, metres; the metric box diagonal used for the metric values.
        inlier_pixels: (M, 2) float64, full-image pixels (u, v) that support the pose.
        refined: whether the 9D refinement ran (False keeps the category's mean aspect).
    """

    category: str
    category_id: int
    score: float
    rotation: F64
    translation_normalized: F64
    size_normalized: F64
    scale: float
    inlier_pixels: F64 = field(default_factory=lambda: np.zeros((0, 2)))
    refined: bool = False

    @property
    def translation(self) -> F64:
        """(3,) float64 metres, camera frame."""
        return self.scale * np.asarray(self.translation_normalized, dtype=np.float64)

    @property
    def size(self) -> F64:
        """(3,) float64 metres, box extents along object x, y, z."""
        return self.scale * np.asarray(self.size_normalized, dtype=np.float64)

    @property
    def num_inliers(self) -> int:
        """Number of supporting pixels."""
        return int(len(self.inlier_pixels))

    @property
    def pose(self) -> F64:
        """(4, 4) float64 ``cam_from_obj`` with the metric translation."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T

    def box_corners(self) -> F64:
        """(8, 3) float64 corners of the metric 3D box in the camera frame, metres.

        The corner order is that of :func:`lightproto.geometry.box_corners`.
        """
        return transform_points(_box_corners(self.size), self.rotation, self.translation)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (schema in :mod:`lightproto.detector`)."""
        return {
            "category": self.category,
            "category_id": int(self.category_id),
            "score": float(self.score),
            "rotation": np.asarray(self.rotation).tolist(),
            "translation": self.translation.tolist(),
            "translation_normalized": np.asarray(self.translation_normalized, dtype=float).tolist(),
            "size": self.size.tolist(),
            "size_normalized": np.asarray(self.size_normalized, dtype=float).tolist(),
            "scale": float(self.scale),
            "num_inliers": self.num_inliers,
            "refined": bool(self.refined),
            "box_corners": self.box_corners().tolist(),
        }


@dataclass(frozen=True, eq=False)
class TrunkMap:
    """An activation of a pretrained trunk that another network on the same trunk continues from.

    The ``mobilenet`` backend runs MediaPipe's Open Images MobileNetV2 trunk, whose leading
    entries it keeps frozen; the shipped 2D box detector (:mod:`lightproto.features.ssd`) runs
    the same trunk. The backend hands over its activation after those entries, and the
    detector goes on from there instead of running them again on the image.

    Attributes:
        weights: the pretrained weights that computed it (``"oidv4"``: MediaPipe's trunk).
        entries: how many leading trunk entries (``features[:entries]``) produced it, every
            one with those weights unchanged.
        tensor: (B, C, h, w) float tensor, the activation after them.
        input_size: (H, W) pixels of the trunk's input (the backend's ``input_size``).
    """

    weights: str
    entries: int
    tensor: Any
    input_size: tuple[int, int]


@dataclass(eq=False)
class FeatureMaps:
    """What a feature backend returns for a batch of images (torch tensors).

    Attributes:
        mean: (B, D, h, w) float tensor, unit-normalised per pixel; matched against the
            mean prototype (detection and 6D pose).
        instance: (B, D, h, w) float tensor, unit-normalised per pixel; matched against
            the instance-deformed prototype (9D refinement).
        fg_mean: (B, h, w) tensor in [0, 1], or None for backends without a foreground head.
        fg_instance: (B, h, w) tensor in [0, 1], or None.
        stride: pixels of the backend's input image per feature cell; cell (i, j) is
            centred on input pixel (stride * j + (stride - 1) / 2, stride * i + (stride - 1) / 2).
        trunk: None, or a :class:`TrunkMap` of a pretrained trunk that the 2D box detector
            can continue from (the ``mobilenet`` backend sets it when asked,
            :meth:`~lightproto.features.mobilenet.MobilenetBackend.keep_trunk_map`).
    """

    mean: torch.Tensor
    instance: torch.Tensor
    fg_mean: torch.Tensor | None
    fg_instance: torch.Tensor | None
    stride: int
    trunk: TrunkMap | None = None

    def __post_init__(self) -> None:
        if getattr(self.mean, "ndim", None) != 4:
            raise InputError(f"mean must be a (B, D, h, w) tensor, got {describe(self.mean)}")
        if tuple(self.instance.shape) != tuple(self.mean.shape):
            raise InputError(
                f"instance must have the shape of mean {tuple(self.mean.shape)}, got {tuple(self.instance.shape)}"
            )
        check_range("stride", self.stride, 1, None, integer=True)
