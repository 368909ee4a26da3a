"""Input validation: the one home of the checks every public boundary runs.

Like scikit-learn's ``utils.validation``, this module holds the generic checks (numbers
in a range, one of a set of choices, booleans, point arrays, images, intrinsics,
rotations, boxes, sizes, paths) so that every module refuses bad input the same way.
Checks that only make sense in one place (a model file's schema, a dataset record) stay
in their module and call these.

Two kinds of function, named by what they return:

* ``check_<what>(name, value, ...) -> None`` validates and returns nothing;
* ``as_<what>(value, name, ...) -> converted`` validates and returns the value in the
  form the caller works with (a float64 array, a ``Path``, a pair of ints).

Every failure raises :class:`~lightproto.errors.InputError` with a message of the form
``<name> must be <expected>, got <actual>``, where ``<actual>`` is the offending value
when it is short and :func:`~lightproto.errors.describe` of it otherwise.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._typing import F64
from .errors import InputError, describe

__all__ = [
    "C_INT_MAX",
    "check_range",
    "check_count",
    "check_bool",
    "check_choice",
    "check_height_width",
    "as_width_height",
    "as_points",
    "as_image",
    "as_K",
    "as_rotation",
    "as_rotations",
    "as_finite_array",
    "as_size",
    "as_int_array",
    "as_flags",
    "as_boxes",
    "as_options",
    "as_path",
]

#: Largest value of a C ``int``: the type OpenCV, pycolmap and scipy take for counts,
#: iterations and seeds. Integer options are bounded by it, so a value such as
#: ``max_iters=1e12`` is refused up front instead of failing in every call.
C_INT_MAX = 2**31 - 1

_T = TypeVar("_T")


# ----------------------------------------------------------------------------- scalars and options


def check_range(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> None:
    """Check that a scalar option is a number in an interval.

    Args:
        name: the argument's name, used in the error message.
        value: a Python or numpy int or float (``bool`` is refused: ``True`` is not a count).
        low: the lower bound, or None for none.
        high: the upper bound, or None for none.
        low_open: exclude ``low`` itself.
        high_open: exclude ``high`` itself.
        integer: require an integral value (``3.0`` passes, ``3.5`` does not).

    Raises:
        InputError: if ``value`` is not a number, is NaN, is not integral when
            ``integer`` is set, or lies outside the interval.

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


def check_count(name: str, value: Any, low: int = 1, optional: bool = False) -> None:
    """Check that ``value`` is an integer count ``>= low`` (or None, meaning no limit, if ``optional``).

    Args:
        name: the argument's name, used in the error message.
        value: an integral number (``4`` or ``4.0``), or None when ``optional``.
        low: the least accepted count.
        optional: accept None.

    Raises:
        InputError: as :func:`check_range` with ``integer=True`` and no upper bound.

    Example:
        >>> check_count("max_images", None, optional=True)
        >>> check_count("max_images", 0)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: max_images must be in [1, inf], got 0
    """
    if value is None and optional:
        return
    check_range(name, value, low, None, integer=True)


def check_bool(name: str, value: Any) -> None:
    """Check that ``value`` is a Python ``bool`` (not 0/1, not a numpy bool, not a string).

    Raises:
        InputError: for any other type.

    Example:
        >>> check_bool("augment", 1)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: augment must be a bool, got int
    """
    if not isinstance(value, bool):
        raise InputError(f"{name} must be a bool, got {describe(value)}")


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> None:
    """Check that ``value`` is one of ``choices`` (by equality; a bool matches only a bool choice).

    Args:
        name: the argument's name, used in the error message.
        value: the value to check; anything, including unhashable values and arrays.
        choices: the accepted values (a tuple, a list, the keys of a mapping).

    Raises:
        InputError: if ``value`` is none of them. The message lists the choices as reprs.

    Example:
        >>> check_choice("protocol", "coco", ("nocs", "lapose"))
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: protocol must be one of 'nocs', 'lapose', got 'coco'
    """
    options = list(choices)
    ok = False
    if not isinstance(value, bool) or any(isinstance(c, bool) for c in options):
        try:
            ok = any(bool(value == c) for c in options)
        except (TypeError, ValueError):  # an array compared to a string, or similar
            ok = False
    if not ok:
        shown = repr(value) if isinstance(value, (str, int, float)) else describe(value)
        raise InputError(f"{name} must be one of {', '.join(repr(c) for c in options)}, got {shown}")


def as_options(value: Any, cls: type[_T], name: str = "options") -> _T:
    """An options dataclass from ``value``: ``cls()`` for None, the instance itself if it is one.

    Raises:
        InputError: for anything else (a mapping, another options class).

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass(frozen=True)
        ... class SolveOptions:
        ...     tries: int = 3
        >>> as_options(None, SolveOptions)
        SolveOptions(tries=3)
        >>> as_options({"tries": 4}, SolveOptions)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: options must be a SolveOptions, got dict
    """
    if value is None:
        return cls()
    if not isinstance(value, cls):
        article = "an" if cls.__name__[:1] in "AEIO" else "a"
        raise InputError(f"{name} must be {article} {cls.__name__}, got {describe(value)}")
    return value


# ----------------------------------------------------------------------------- sizes and paths


def check_height_width(name: str, value: Any) -> None:
    """Check that ``value`` is an ``(H, W)`` tuple or list of two positive ints (numpy ints too).

    Stricter than :func:`as_width_height`: integral floats are refused, because this is
    for option fields that are stored as given.

    Raises:
        InputError: for any other value.

    Example:
        >>> check_height_width("input_size", (224, 224.0))
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: input_size must be (H, W), two positive integers, got (224, 224.0)
    """
    ok = isinstance(value, (tuple, list)) and len(value) == 2
    ok = ok and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in value)
    if not ok:
        raise InputError(f"{name} must be (H, W), two positive integers, got {value!r}")


def as_width_height(value: Any, name: str) -> tuple[int, int]:
    """A ``(width, height)`` pair of positive integral pixel counts, as two ints.

    Args:
        value: any pair (tuple, list, array) of integral numbers ``>= 1``; ``480.0`` passes.
        name: the argument's name, used in the error message.

    Returns:
        ``(width, height)`` as Python ints.

    Raises:
        InputError: if ``value`` is not a pair, or either side is not an integer ``>= 1``.

    Example:
        >>> as_width_height((640, 480.0), "size")
        (640, 480)
        >>> as_width_height(640, "size")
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


def as_path(path: Any, name: str = "path") -> Path:
    """``path`` as a :class:`~pathlib.Path`.

    Raises:
        InputError: unless ``path`` is a ``str`` or an ``os.PathLike``.

    Example:
        >>> as_path(3)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: path must be a file path (str or os.PathLike), got int
    """
    if isinstance(path, (str, os.PathLike)):
        return Path(path)
    raise InputError(f"{name} must be a file path (str or os.PathLike), got {describe(path)}")


# ----------------------------------------------------------------------------- arrays


def as_points(x: ArrayLike, name: str, dim: int, min_count: int = 0) -> F64:
    """Return ``x`` as a C-contiguous (N, dim) float64 array of finite values.

    Args:
        x: array-like of shape (N, dim); an empty array of any shape is (0, dim).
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


def as_finite_array(x: ArrayLike, name: str, shape: tuple[int, ...], positive: bool = False) -> F64:
    """Return ``x`` as a float64 array of exactly ``shape``, finite (and ``> 0`` if ``positive``).

    Args:
        x: array-like; an empty one (``[]``) is accepted for a shape with a zero in it.
        name: the argument's name, used in the error message.
        shape: the required shape.
        positive: require every value to be strictly positive.

    Raises:
        InputError: if ``x`` is not numeric, has another shape, holds NaN or inf, or
            (with ``positive``) a value ``<= 0``.

    Example:
        >>> as_finite_array([1, 2], "scales", (2,), positive=True)
        array([1., 2.])
        >>> as_finite_array([1, 0], "scales", (2,), positive=True)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: scales must be > 0, got minimum 0
    """
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a float array of shape {shape}, got {describe(x)}") from None
    if a.size == 0 and 0 in shape:
        a = a.reshape(shape)
    if a.shape != shape:
        raise InputError(f"{name} must be a float array of shape {shape}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} must be finite, got NaN or inf")
    if positive and a.size and a.min() <= 0:
        raise InputError(f"{name} must be > 0, got minimum {a.min():.6g}")
    return a


def as_size(size: ArrayLike, name: str) -> F64:
    """An object's size: three positive finite numbers ``(x, y, z)`` as a (3,) float64 array.

    Args:
        size: array-like holding exactly three numbers (any shape, e.g. (3,) or (1, 3)).
        name: the argument's name, used in the error message.

    Raises:
        InputError: if ``size`` is not three positive finite numbers.

    Example:
        >>> as_size([0.1, 0.2, 0.1], "size")
        array([0.1, 0.2, 0.1])
    """
    try:
        s = np.asarray(size, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 3 positive numbers (x, y, z), got {describe(size)}") from None
    if s.shape != (3,) or not np.isfinite(s).all() or not (s > 0).all():
        raise InputError(f"{name} must be 3 positive finite numbers (x, y, z), got {np.asarray(size).tolist()}")
    return s


def as_int_array(
    x: ArrayLike,
    name: str,
    low: int | None = None,
    high: int | None = None,
    n: int | None = None,
    allow_scalar: bool = False,
) -> NDArray[np.int64]:
    """Return ``x`` as a 1-D int64 array, optionally of length ``n`` and with values in ``[low, high]``.

    Args:
        x: a 1-D array-like of integers (any int or uint dtype); an empty one of any
            shape or dtype is the empty array.
        name: the argument's name, used in the error message.
        low: the least accepted value, or None.
        high: the largest accepted value, or None.
        n: the required length, or None for any.
        allow_scalar: accept a single integer as an array of one.

    Raises:
        InputError: if ``x`` is not 1-D (or a scalar, when allowed), not of an integer
            dtype, not of length ``n``, or holds a value outside ``[low, high]``.

    Example:
        >>> as_int_array([0, 2], "ids", 0, 2)
        array([0, 2])
        >>> as_int_array([0.5], "ids")
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: ids must be a 1-D integer array, got float64 array of shape (1,)
        >>> as_int_array([0, 7], "ids", 0, 5)
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: ids must be integers in [0, 5], got values [0, 7]
    """
    a = np.asarray(x)
    if a.size == 0:
        a = a.reshape(0)
    if a.ndim == 0 and allow_scalar:
        a = a.reshape(1)
    if a.ndim != 1 or (a.size and a.dtype.kind not in "iu"):
        raise InputError(f"{name} must be a 1-D integer array, got {describe(a)}")
    if n is not None and a.shape[0] != n:
        raise InputError(f"{name} must have {n} entries, got {a.shape[0]}")
    a = a.astype(np.int64)
    if a.size and ((low is not None and a.min() < low) or (high is not None and a.max() > high)):
        interval = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
        raise InputError(f"{name} must be integers in {interval}, got values {sorted(set(a.tolist()))}")
    return a


def as_flags(x: ArrayLike | bool, name: str, n: int) -> NDArray[np.bool_]:
    """One bool per item: a single bool broadcast to (n,), or an (n,) bool array.

    Raises:
        InputError: if ``x`` is not of bool dtype or not of shape () or (n,).

    Example:
        >>> as_flags(True, "handle_visible", 2)
        array([ True,  True])
    """
    a = np.asarray(x)
    if a.dtype != np.bool_:
        raise InputError(f"{name} must be a bool or an (N,) bool array, got {describe(x)}")
    if a.ndim == 0:
        return np.full(n, bool(a))
    if a.shape != (n,):
        raise InputError(f"{name} must be a bool or an ({n},) bool array, got shape {a.shape}")
    return a


def as_boxes(boxes: ArrayLike, name: str) -> F64:
    """(N, 4) float64 ``[x0, y0, x1, y1]`` pixel boxes, finite and not inverted.

    Raises:
        InputError: if ``boxes`` is not (N, 4), holds NaN or inf, or has a box with
            ``x1 < x0`` or ``y1 < y0``.

    Example:
        >>> as_boxes([[0, 0, 2, 1]], "boxes")
        array([[0., 0., 2., 1.]])
    """
    try:
        b = np.asarray(boxes, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be (N, 4) boxes [x0, y0, x1, y1], got {describe(boxes)}") from None
    if b.ndim != 2 or b.shape[1] != 4:
        raise InputError(f"{name} must be (N, 4) boxes [x0, y0, x1, y1], got shape {b.shape}")
    bad = ~np.isfinite(b).all(axis=1) | (b[:, 2:] < b[:, :2]).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{name} must be finite with x0 <= x1 and y0 <= y1, got {name}[{i}] = {b[i].tolist()}")
    return b


# ----------------------------------------------------------------------------- images and cameras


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


def as_K(K: Any, name: str = "K", allow_skew: bool = False) -> F64:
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


# ----------------------------------------------------------------------------- rotations


def as_rotation(R: ArrayLike, name: str = "rotation", atol: float = 1e-4) -> F64:
    """Return ``R`` as a (3, 3) float64 rotation matrix (orthonormal, det +1).

    Args:
        R: array-like of shape (3, 3).
        name: the argument's name, used in the error message.
        atol: the largest accepted entry of ``|R R^T - I|``.

    Raises:
        InputError: if ``R`` is not (3, 3), not finite, not orthonormal within ``atol``
            or a reflection.

    Example:
        >>> as_rotation(np.diag([1, -1, -1]))[1, 1]
        np.float64(-1.0)
    """
    try:
        a = np.array(R, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a (3, 3) rotation matrix, got {describe(R)}") from None
    if a.shape != (3, 3):
        raise InputError(f"{name} must be (3, 3), got shape {a.shape}")
    if not np.isfinite(a).all() or not np.allclose(a @ a.T, np.eye(3), atol=atol):
        raise InputError(f"{name} must be an orthonormal 3x3 matrix, got {a.tolist()}")
    if np.linalg.det(a) < 0:
        raise InputError(f"{name} must be a rotation (det +1), got a reflection (det -1)")
    return a


def as_rotations(x: ArrayLike, name: str, m: int | None = None, atol: float = 1e-4) -> F64:
    """Return ``x`` as an (M, 3, 3) float64 stack of rotation matrices (orthonormal, det +1).

    Args:
        x: array-like of shape (M, 3, 3) (a list of (3, 3) matrices too).
        name: the argument's name, used in the error message.
        m: the required number of matrices, or None for any.
        atol: the largest accepted entry of ``|R R^T - I|`` per matrix.

    Raises:
        InputError: if ``x`` is not (M, 3, 3), not finite, or holds a matrix that is not
            orthonormal within ``atol`` or is a reflection (the message names its index).

    Example:
        >>> as_rotations([np.eye(3)], "rotations", m=1).shape
        (1, 3, 3)
    """
    want = f"({'M' if m is None else m}, 3, 3)"
    try:
        r = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a float array of shape {want}, got {describe(x)}") from None
    if r.ndim == 1 and r.size == 0 and m in (None, 0):
        r = r.reshape(0, 3, 3)
    if r.ndim != 3 or r.shape[1:] != (3, 3) or (m is not None and r.shape[0] != m):
        raise InputError(f"{name} must be a float array of shape {want}, got shape {r.shape}")
    if not np.isfinite(r).all():
        raise InputError(f"{name} must be finite, got NaN or inf")
    if not len(r):
        return r
    err = np.abs(r @ np.swapaxes(r, 1, 2) - np.eye(3)).max(axis=(1, 2))
    if (err > atol).any():
        bad = int(np.argmax(err > atol))
        raise InputError(f"{name} must be orthonormal, got {name}[{bad}] off by {err[bad]:.3g}")
    det = np.linalg.det(r)
    if (det < 0).any():
        bad = int(np.argmax(det < 0))
        raise InputError(f"{name} must have det +1, got a reflection (det -1) at {name}[{bad}]")
    return r
