"""Error classes and the input guards used at every public boundary.

Every public function checks its arguments here, and a failed check raises
:class:`InputError` with a message of the form
``<argument> must be <expected>, got <actual>``. Geometry that cannot be solved is
not an error: solvers return ``None`` or ``[]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "LightprotoError",
    "InputError",
    "ModelError",
    "DataError",
    "as_points",
    "as_image",
    "as_K",
    "as_rotation",
    "check_range",
    "check_width_height",
    "describe",
    "C_INT_MAX",
]

#: Largest value of a C ``int``: the type OpenCV, pycolmap and scipy take for counts,
#: iterations and seeds. Integer options are bounded by it, so a value such as
#: ``max_iters=1e12`` is refused up front instead of failing in every call.
C_INT_MAX = 2**31 - 1


class LightprotoError(Exception):
    """Base class of every error lightproto raises on purpose."""


class InputError(LightprotoError, ValueError):
    """An argument given to a public function is not what it must be."""


class ModelError(LightprotoError):
    """A model file is missing, corrupt, of another kind or from a newer version."""


class DataError(LightprotoError):
    """A dataset file is missing, malformed or refused (e.g. an unsafe pickle)."""


def describe(x: Any) -> str:
    """Describe a value for an error message: dtype and shape for arrays, else the type.

    Example:
        >>> describe(np.zeros((480, 640), np.float32))
        'float32 array of shape (480, 640)'
    """
    if isinstance(x, np.ndarray):
        return f"{x.dtype} array of shape {x.shape}"
    if isinstance(x, (list, tuple)):
        return f"{type(x).__name__} of length {len(x)}"
    return type(x).__name__


def as_points(x: ArrayLike, name: str, dim: int, min_count: int = 0) -> NDArray[np.float64]:
    """Return ``x`` as a C-contiguous (N, dim) float64 array of finite values.

    Args:
        x: array-like of shape (N, dim).
        name: the argument's name, used in the error message.
        dim: the required number of columns.
        min_count: the least number of rows accepted.

    Returns:
        (N, dim) float64, C-contiguous.

    Raises:
        InputError: if ``x`` has another shape, is not numeric, has too few rows or
            holds NaN or inf.

    Example:
        >>> as_points([[1, 2]], "points2d", 2)
        array([[1., 2.]])
    """
    try:
        a = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an (N, {dim}) numeric array, got {describe(x)}") from None
    if a.ndim == 2 and a.shape[0] == 0 and dim > 0:
        a = a.reshape(0, dim) if a.size == 0 else a
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, dim)
    if a.ndim != 2 or a.shape[1] != dim:
        raise InputError(f"{name} must be (N, {dim}) float, got shape {a.shape}")
    if a.shape[0] < min_count:
        raise InputError(f"{name} must have at least {min_count} rows, got {a.shape[0]}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} must be finite, got {int((~np.isfinite(a)).any(axis=1).sum())} rows with NaN or inf")
    return a


def as_image(image: Any, name: str = "image", min_size: int = 8) -> NDArray[np.uint8]:
    """Check that ``image`` is an H x W x 3 uint8 RGB array and return it.

    Nothing is converted: grayscale, RGBA and float images are refused with a
    message that says what to do, because guessing the channel order or the value
    range silently changes the meaning of the data.

    Args:
        image: (H, W, 3) uint8 numpy array, RGB.
        name: the argument's name, used in the error message.
        min_size: the smallest accepted height and width in pixels.

    Returns:
        The same array (not copied).

    Raises:
        InputError: on any other type, dtype, shape or a too small image.
    """
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name} must be an HxWx3 uint8 RGB numpy array, got {describe(image)}")
    if image.ndim == 2:
        raise InputError(
            f"{name} must be HxWx3 uint8 RGB, got grayscale {describe(image)}; "
            "stack it to 3 channels, e.g. np.repeat(img[..., None], 3, axis=2)"
        )
    if image.ndim != 3 or image.shape[2] not in (3,):
        hint = "; drop the alpha channel with img[..., :3]" if image.ndim == 3 and image.shape[2] == 4 else ""
        raise InputError(f"{name} must be HxWx3 uint8 RGB, got {describe(image)}{hint}")
    if image.dtype != np.uint8:
        raise InputError(
            f"{name} must be HxWx3 uint8 RGB, got {describe(image)}; "
            "convert floats in [0, 1] with (img * 255).round().astype(np.uint8)"
        )
    if image.shape[0] < min_size or image.shape[1] < min_size:
        raise InputError(f"{name} must be at least {min_size}x{min_size} pixels, got {image.shape[1]}x{image.shape[0]}")
    return image


def as_K(K: Any, name: str = "K", allow_skew: bool = False) -> NDArray[np.float64]:
    """Return a pinhole intrinsic matrix as a (3, 3) float64 array.

    Accepts a :class:`lightproto.camera.Camera` or anything array-like of shape (3, 3),
    upper triangular, with finite positive focal lengths and last row (0, 0, 1). The
    skew ``K[0, 1]`` must be 0 unless ``allow_skew``: the camera of lightproto (OpenCV's
    and pycolmap's pinhole) has none, and a skewed K given to code that ignores
    ``K[0, 1]`` would silently be another camera. Only code that models the skew (the
    projection helpers of :mod:`lightproto.geometry` and the rasterizers) passes
    ``allow_skew=True``.

    Args:
        K: a Camera or a (3, 3) array-like.
        name: the argument's name, used in the error message.
        allow_skew: accept a nonzero ``K[0, 1]``.

    Raises:
        InputError: if ``K`` is not such a matrix, or is skewed and ``allow_skew`` is False.

    Example:
        >>> as_K([[500, 0, 320], [0, 500, 240], [0, 0, 1]])[0]
        array([500.,   0., 320.])
        >>> float(as_K([[500, 2, 320], [0, 500, 240], [0, 0, 1]], allow_skew=True)[0, 1])
        2.0
    """
    if hasattr(K, "K") and not isinstance(K, np.ndarray):
        return np.array(K.K, dtype=np.float64)  # a Camera: validated, and without skew by construction
    try:
        a = np.array(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a 3x3 intrinsic matrix or a Camera, got {describe(K)}") from None
    if a.shape != (3, 3):
        raise InputError(f"{name} must be (3, 3), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} must be finite, got {a.tolist()}")
    if not (a[0, 0] > 0 and a[1, 1] > 0):
        raise InputError(f"{name} must have positive focal lengths, got fx={a[0, 0]}, fy={a[1, 1]}")
    if a[1, 0] != 0 or a[2, 0] != 0 or a[2, 1] != 0 or a[2, 2] != 1:
        raise InputError(f"{name} must be upper triangular with K[2] = (0, 0, 1), got {a.tolist()}")
    if not allow_skew and a[0, 1] != 0:
        raise InputError(f"{name} must have zero skew (K[0, 1] = 0), got K[0, 1] = {a[0, 1]}")
    return a


def as_rotation(R: ArrayLike, name: str = "rotation", atol: float = 1e-4) -> NDArray[np.float64]:
    """Return ``R`` as a (3, 3) float64 rotation matrix (orthonormal, det +1).

    Raises:
        InputError: if ``R`` is not (3, 3), not orthonormal within ``atol`` or a reflection.
    """
    a = np.array(R, dtype=np.float64)
    if a.shape != (3, 3):
        raise InputError(f"{name} must be (3, 3), got shape {a.shape}")
    if not np.isfinite(a).all() or not np.allclose(a @ a.T, np.eye(3), atol=atol):
        raise InputError(f"{name} must be an orthonormal 3x3 matrix, got {a.tolist()}")
    if np.linalg.det(a) < 0:
        raise InputError(f"{name} must be a rotation (det +1), got a reflection (det -1)")
    return a


def check_range(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> None:
    """Check that a scalar option lies in an interval; raise InputError naming it otherwise.

    Example:
        >>> check_range("confidence", 1.5, 0.0, 1.0, low_open=True, high_open=True)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: confidence must be in (0.0, 1.0), got 1.5
    """
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    interval = f"{lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be a number in {interval}, got {describe(value)}")
    if integer and not float(value).is_integer():
        raise InputError(f"{name} must be an integer in {interval}, got {value}")
    v = float(value)
    if math.isnan(v):
        raise InputError(f"{name} must be in {interval}, got nan")
    bad_low = low is not None and (v <= low if low_open else v < low)
    bad_high = high is not None and (v >= high if high_open else v > high)
    if bad_low or bad_high:
        raise InputError(f"{name} must be in {interval}, got {value}")


def check_width_height(value: Any, name: str) -> tuple[int, int]:
    """A ``(width, height)`` pair of positive integer pixel counts, as ints; InputError naming it otherwise.

    Example:
        >>> check_width_height((640, 480.0), "size")
        (640, 480)
        >>> check_width_height(640, "size")
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: size must be (width, height) in pixels, got int
    """
    try:
        w, h = value
    except (TypeError, ValueError):
        raise InputError(f"{name} must be (width, height) in pixels, got {describe(value)}") from None
    check_range(f"{name}[0] (width)", w, 1, None, integer=True)
    check_range(f"{name}[1] (height)", h, 1, None, integer=True)
    return int(w), int(h)
