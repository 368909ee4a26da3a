"""Shared test and benchmark helpers: seeded synthetic scenes with known answers.

Nothing here is needed at run time; the package exists so that tests, benchmarks and
examples build their data one way, in one place:

* :mod:`.scenes`: multi-instance 2D-3D correspondence scenes for the solvers
  (:func:`make_scene`) and the matching of predicted poses to their truth;
* :mod:`.poses`: random rotations and 4 x 4 similarity transforms;
* :mod:`.datasets`: tiny NOCS-format datasets of posed cuboids written to a folder;
* :mod:`.nocs_files`: REAL275 / CAMERA25 images written as the field's files are, without
  lightproto (the fixtures of its readers);
* :mod:`.photos`: synthetic photos (phone JPEGs with EXIF, smooth gradient pictures);
* :mod:`.models`: tiny untrained model files.

Importing it loads numpy, scipy, OpenCV and lightproto's own modules, never torch
(:func:`write_tiny_model` imports it when called).
"""

from __future__ import annotations

from .datasets import CuboidTruth, write_cuboid_dataset, write_cuboid_sample
from .models import write_tiny_model
from .photos import gradient_photo, phone_exif, write_gradient_photos, write_phone_photo
from .poses import random_axis_angle_rotation, random_rotation, similarity_matrix
from .scenes import (
    CorrespondenceScene,
    MatchResult,
    SceneInstance,
    SceneOptions,
    box_prototype,
    make_scene,
    match_poses,
    residuals_at_truth,
)

__all__ = [
    "CorrespondenceScene",
    "CuboidTruth",
    "MatchResult",
    "SceneInstance",
    "SceneOptions",
    "box_prototype",
    "gradient_photo",
    "make_scene",
    "match_poses",
    "phone_exif",
    "random_axis_angle_rotation",
    "random_rotation",
    "residuals_at_truth",
    "similarity_matrix",
    "write_cuboid_dataset",
    "write_cuboid_sample",
    "write_gradient_photos",
    "write_phone_photo",
    "write_tiny_model",
]
