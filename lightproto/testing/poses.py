"""Seeded random rotations and 4 x 4 similarity transforms for tests and benchmarks."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._typing import F64
from ..validation import check_range

__all__ = ["random_rotation", "random_axis_angle_rotation", "similarity_matrix"]


def random_rotation(rng: np.random.Generator) -> F64:
    """A rotation drawn uniformly on SO(3) (normalised Gaussian quaternion).

    Draws exactly four normals from ``rng``, so a sequence of calls is reproducible.

    Args:
        rng: the generator to draw from.

    Returns:
        (3, 3) float64 proper rotation matrix.

    Example:
        >>> R = random_rotation(np.random.default_rng(0))
        >>> bool(np.allclose(R @ R.T, np.eye(3))), round(float(np.linalg.det(R)), 6)
        (True, 1.0)
    """
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_axis_angle_rotation(rng: np.random.Generator, max_deg: float = 180.0) -> F64:
    """A rotation about a uniform random axis by an angle uniform in [0, ``max_deg``] degrees.

    Unlike :func:`random_rotation` the angle, not the rotation, is uniform, so small
    perturbations (``max_deg`` of a few degrees) of a pose are easy to draw.

    Args:
        rng: the generator to draw from (three normals, then one uniform).
        max_deg: largest rotation angle, degrees, in [0, 180].

    Returns:
        (3, 3) float64 proper rotation matrix whose angle is at most ``max_deg``.

    Example:
        >>> from lightproto.geometry import rotation_angle_deg
        >>> R = random_axis_angle_rotation(np.random.default_rng(0), max_deg=5.0)
        >>> rotation_angle_deg(R, np.eye(3)) <= 5.0
        True
    """
    check_range("max_deg", max_deg, 0.0, 180.0)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = math.radians(rng.uniform(0.0, max_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * (k @ k)


def similarity_matrix(rotation: ArrayLike, scale: float, translation: ArrayLike) -> F64:
    """The 4 x 4 similarity ``[[s R, t], [0, 1]]`` of the NOCS evaluation records (``RTs``).

    Args:
        rotation: (3, 3) object -> camera rotation.
        scale: the object's scale (NOCS: its bounding-box diagonal), metres.
        translation: (3,) camera frame, metres.

    Returns:
        (4, 4) float64.

    Example:
        >>> similarity_matrix(np.eye(3), 0.5, [0, 0, 1]).diagonal().tolist()
        [0.5, 0.5, 0.5, 1.0]
    """
    out = np.eye(4)
    out[:3, :3] = scale * np.asarray(rotation, dtype=np.float64)
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out
