"""Tiny NOCS-format datasets of posed cuboids, written with lightproto's own writer.

Each image holds a few prototype boxes of distinct categories, upright on a plane about
1 m in front of a REAL275 camera, tilted towards it by 23-52 degrees, with random yaw;
the box sizes deviate from the category's mean aspect by a log-normal factor
(sigma 0.08). The colour image is uniform noise (the detections of an untrained model
are meaningless anyway); what the files pin is the ground truth, the NOCS map and the
layout: every file reads back through :class:`~lightproto.data.NOCSDataset`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .._typing import F64
from ..camera import Camera
from ..data.nocs import REAL275_CAMERA, write_camera_file, write_sample
from ..errors import InputError
from ..geometry import rotation_about_y
from ..prototypes import PrototypeBank
from ..rasterize import rasterize
from ..validation import check_range

__all__ = ["CuboidTruth", "write_cuboid_sample", "write_cuboid_dataset"]


class CuboidTruth(NamedTuple):
    """Ground truth of one written cuboid image (N objects).

    Attributes:
        category_ids: (N,) int64, 0-based indices into the bank's categories, distinct.
        rotations: (N, 3, 3) float64, object -> camera.
        translations: (N, 3) float64, camera frame, metres.
        scales: (N,) float64, NOCS scale (the box diagonal), metres.
        sizes: (N, 3) float64, box extents normalised to a unit diagonal.
    """

    category_ids: NDArray[np.int64]
    rotations: F64
    translations: F64
    scales: F64
    sizes: F64


def _rotation_about_x(angle_rad: float) -> F64:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def write_cuboid_sample(
    prefix: str | os.PathLike[str],
    bank: PrototypeBank,
    rng: np.random.Generator,
    n_objects: int = 3,
    camera: Camera = REAL275_CAMERA,
) -> CuboidTruth:
    """Write one NOCS-format sample of ``n_objects`` posed cuboids (module docstring).

    Args:
        prefix: the image prefix, e.g. ``root/0000`` (folders are created).
        bank: the prototypes; objects get distinct categories of it.
        rng: the generator to draw from (successive calls with one generator give a
            reproducible sequence of different images).
        n_objects: objects in the image, at most ``bank.num_categories``.
        camera: the camera; its width and height are the image size (the layout is metric,
            so a smaller camera sees the same scene at a lower resolution).

    Returns:
        The ground truth that was written.

    Raises:
        InputError: if the camera has no size or ``n_objects`` is out of range.

    Example:
        >>> import tempfile
        >>> from lightproto.data import NOCSDataset
        >>> root = Path(tempfile.mkdtemp())
        >>> bank = PrototypeBank.default(feature_dim=8, n_vertices=300)
        >>> cam = REAL275_CAMERA.resized(160, 120)
        >>> truth = write_cuboid_sample(root / "0000", bank, np.random.default_rng(0), n_objects=2, camera=cam)
        >>> NOCSDataset(root, camera=cam)[0].category_ids.tolist() == truth.category_ids.tolist()
        True
    """
    if camera.width is None or camera.height is None:
        raise InputError(f"camera must have a width and a height, got {camera}")
    check_range("n_objects", n_objects, 1, bank.num_categories, integer=True)
    H, W = int(camera.height), int(camera.width)
    cats = rng.choice(bank.num_categories, size=n_objects, replace=False)
    xs = np.linspace(-0.22, 0.22, n_objects) + rng.uniform(-0.02, 0.02, n_objects)
    R = np.stack([_rotation_about_x(rng.uniform(0.4, 0.9)) @ rotation_about_y(rng.uniform(0, 2 * np.pi)) for _ in cats])
    t = np.stack([[x, rng.uniform(-0.05, 0.08), rng.uniform(0.9, 1.1)] for x in xs])
    scales = bank.mean_scales[cats] * rng.uniform(0.9, 1.1, n_objects)
    sizes = bank.extents[cats] * np.exp(rng.normal(0, 0.08, (n_objects, 3)))
    sizes /= np.linalg.norm(sizes, axis=1, keepdims=True)
    deform = sizes / bank.extents[cats]
    r = rasterize(bank, cats, R, t, camera.K, H, W, 1, scales=scales, deformations=deform, occlusion="zbuffer")
    fg = r.object_index >= 0
    instance_map = np.full((H, W), 255, np.uint8)
    instance_map[fg] = r.object_index[fg] + 1
    image = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    nocs = np.full((H, W, 3), np.nan)
    nocs[fg] = r.points_obj[fg] * deform[r.object_index[fg]]
    write_sample(
        prefix,
        image=image,
        instance_map=instance_map,
        category_ids=cats,
        instance_ids=np.arange(1, n_objects + 1),
        model_names=[f"m{i}" for i in range(n_objects)],
        rotations=R,
        translations=t,
        scales=scales,
        sizes=sizes,
        nocs=nocs,
    )
    return CuboidTruth(cats.astype(np.int64), R, t, scales, sizes)


def write_cuboid_dataset(
    root: str | os.PathLike[str],
    bank: PrototypeBank,
    num_images: int,
    seed: int,
    n_objects: int = 3,
    camera: Camera = REAL275_CAMERA,
    write_camera: bool = True,
) -> list[CuboidTruth]:
    """Write ``root/0000``, ``root/0001``, ... : ``num_images`` cuboid samples from one seeded generator.

    Args:
        root: the dataset folder (created).
        bank: the prototypes.
        num_images: images to write, >= 1.
        seed: seed of the generator all images are drawn from, in order.
        n_objects: objects per image.
        camera: the camera (and image size) of every image.
        write_camera: also write ``root/camera.json`` so that readers use ``camera``.

    Returns:
        The ground truth of each image, in order.

    Example:
        >>> import tempfile
        >>> from lightproto.data import NOCSDataset
        >>> root = Path(tempfile.mkdtemp())
        >>> bank = PrototypeBank.default(feature_dim=8, n_vertices=300)
        >>> truth = write_cuboid_dataset(root, bank, 2, seed=0, camera=REAL275_CAMERA.resized(160, 120))
        >>> len(NOCSDataset(root)), len(truth)
        (2, 2)
    """
    check_range("num_images", num_images, 1, None, integer=True)
    check_range("seed", seed, 0, None, integer=True)
    folder = Path(root)
    rng = np.random.default_rng(int(seed))
    truth = [write_cuboid_sample(folder / f"{i:04d}", bank, rng, n_objects, camera) for i in range(num_images)]
    if write_camera:
        write_camera_file(folder, camera)
    return truth
