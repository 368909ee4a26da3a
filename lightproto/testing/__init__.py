"""Shared test and benchmark helpers: seeded synthetic scenes with known answers.

Nothing here is needed at run time; the package exists so that tests, benchmarks and
examples build their data one way, in one place:

* :mod:`.scenes`: multi-instance 2D-3D correspondence scenes for the solvers
  (:func:`make_scene`) and the matching of predicted poses to their truth;
* :mod:`.poses`: random rotations and 4 x 4 similarity transforms;
* :mod:`.photos`: synthetic photos (phone JPEGs with EXIF, smooth gradient pictures);
* :mod:`.nocs_files`: REAL275 / CAMERA25 images written as the field's files are, without
  lightproto (the fixtures of its readers);
* :mod:`.datasets`: tiny NOCS-format datasets of posed cuboids, written with
  :func:`lightproto.data.write_sample`;
* :mod:`.models`: tiny untrained model files.

The package itself re-exports the first three, which sit low in the import layers (numpy,
scipy and OpenCV; no torch), so solver tests stay light; import :mod:`.datasets` and
:mod:`.models`, which build on the dataset and training layers, by their module path.
"""

from __future__ import annotations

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
    "write_gradient_photos",
    "write_phone_photo",
]
