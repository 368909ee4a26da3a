"""Pose solvers: single-model PnP, multi-instance extraction, 9D refinement and suppression.

Usable on their own with any 2D/3D correspondences; this package imports numpy,
scipy and OpenCV only (pycolmap on first use of the "colmap" solver), never torch.

Example:
    >>> from lightproto.solvers import get_solver, extract_instances, refine_9d
    >>> from lightproto.testing import SceneOptions, make_scene
    >>> scene = make_scene(1, SceneOptions(num_instances=(2, 2), shape_deviation=0.0))
    >>> solver = get_solver("usac", threshold=8.0, confidence=0.999, max_iters=1000, seed=0)
    >>> hyps = extract_instances(scene.points2d, scene.points3d, scene.K, solver=solver, min_points=32)
    >>> ref = refine_9d(scene.points2d, scene.points3d, scene.K, hyps[0].rotation, hyps[0].translation)
    >>> len(hyps), ref.deformation.shape
    (2, (3,))
"""

from __future__ import annotations

from .instances import (
    ExtractionResult,
    ExtractionStats,
    ExtractOptions,
    dbscan_labels,
    extract_instances,
    extract_instances_with_stats,
    suppress_duplicates,
    tanimoto,
    truncated_preferences,
)
from .pose import (
    SOLVERS,
    ColmapOptions,
    ColmapSolver,
    PoseSolver,
    UsacOptions,
    UsacSolver,
    get_solver,
    has_3d_spread,
    has_image_spread,
    polish_pose,
    reprojection_errors,
)
from .refine import Refined9D, RefineOptions, refine_9d, refine_9d_many
from .suppress import box_iou_2d, suppress_duplicate_translations, suppress_overlapping_boxes_2d

__all__ = [
    "PoseSolver",
    "UsacOptions",
    "ColmapOptions",
    "UsacSolver",
    "ColmapSolver",
    "SOLVERS",
    "get_solver",
    "reprojection_errors",
    "polish_pose",
    "has_3d_spread",
    "has_image_spread",
    "ExtractOptions",
    "ExtractionStats",
    "ExtractionResult",
    "extract_instances",
    "extract_instances_with_stats",
    "dbscan_labels",
    "tanimoto",
    "truncated_preferences",
    "suppress_duplicates",
    "suppress_duplicate_translations",
    "suppress_overlapping_boxes_2d",
    "box_iou_2d",
    "RefineOptions",
    "Refined9D",
    "refine_9d",
    "refine_9d_many",
]
