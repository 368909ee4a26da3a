"""The pinhole camera: :class:`Camera`, turning what callers pass into one, and resizing.

The one home of the camera (shared/DESIGN.md conventions): OpenCV pinhole without
distortion, integer pixel coordinates are pixel centres, so resizing an image maps
``u' = (u + 0.5) * s - 0.5`` (:meth:`Camera.resized`). :func:`as_camera` accepts a
:class:`Camera` or a (3, 3) ``K`` wherever a camera is taken; :func:`camera_from_exif`
is the camera a photo's EXIF implies and :func:`guess_camera` the fallback without one.

This module imports numpy and :mod:`lightproto.io.exif` (pure Python) only, so that
:mod:`lightproto.solvers` works without torch or OpenCV's image I/O.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._typing import F64
from .errors import InputError
from .io.exif import ExifInfo, focal_length_px, read_exif_info
from .validation import as_K, check_range

__all__ = ["Camera", "as_camera", "camera_from_exif", "guess_camera", "DEFAULT_FOV_DEG"]

#: Field of view across the *longer* image side, in degrees, assumed when no camera is
#: given. It is that of a 26 mm (35 mm equivalent) lens on a 4:3 image, the main camera
#: of recent phones (Apple lists 26 mm for the iPhone XS to 14 wide cameras; EXIF of such
#: photos carries ``FocalLengthIn35mmFilm = 26``): the long side of a 4:3 image is 0.8 of
#: the diagonal, so ``2 * atan(0.8 * 43.27 / 2 / 26)`` = 67.3 degrees. Phones crop 16:9
#: photos from the 4:3 sensor, which keeps the long-side field of view, hence the long
#: side rather than the horizontal one (a portrait photo is 67.3 degrees tall).
DEFAULT_FOV_DEG: float = 67.3


@dataclass(frozen=True)
class Camera:
    """An OpenCV pinhole camera without distortion.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels; integer pixel coordinates are pixel centres,
            so a centred principal point of a 640x480 image is (319.5, 239.5).
        width, height: image size in pixels, or None where unknown.

    Example:
        >>> cam = Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0)
        >>> cam.K[0]
        array([500.,   0., 320.])
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            check_range(name, getattr(self, name), 0.0, None, low_open=True)
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"{name} must be finite, got {getattr(self, name)}")
        for name in ("cx", "cy"):
            check_range(name, getattr(self, name))
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"{name} must be finite, got {getattr(self, name)}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if v is not None:
                check_range(name, v, 1, None, integer=True)
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("width", "height"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def K(self) -> F64:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K: ArrayLike, width: int | None = None, height: int | None = None) -> Camera:
        """Build a camera from a (3, 3) intrinsic matrix (zero skew)."""
        k = as_K(K)
        return cls(k[0, 0], k[1, 1], k[0, 2], k[1, 2], width, height)

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> Camera:
        """A camera with square pixels, a centred principal point and a horizontal field of view.

        Args:
            width: image width in pixels.
            height: image height in pixels.
            fov_deg: horizontal field of view in degrees, in (0, 180).

        Example:
            >>> round(Camera.from_fov(640, 480, 90.0).fx, 6)
            320.0
        """
        check_range("width", width, 1, None, integer=True)
        check_range("height", height, 1, None, integer=True)
        check_range("fov_deg", fov_deg, 0.0, 180.0, low_open=True, high_open=True)
        f = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))

    @classmethod
    def from_exif(cls, path: str | os.PathLike[str], image_size: tuple[int, int] | None = None) -> Camera:
        """The camera of a photo from its EXIF focal length (35 mm equivalent, as phones record it).

        ``f_px = f35 * diagonal_px / 43.27`` (the 35 mm-equivalent focal length refers to the
        diagonal of a 36 x 24 mm frame), with a centred principal point and the image size
        after EXIF orientation; see :func:`camera_from_exif`.

        Args:
            path: a JPEG or PNG file.
            image_size: (width, height) if the image was resized after it was taken.

        Raises:
            InputError: if the file is unreadable or records no usable focal length
                (then use :meth:`from_fov`).
        """
        cam = camera_from_exif(path, image_size)
        if cam is None:
            raise InputError(
                f"path {str(path)!r} has no usable EXIF focal length; use Camera.from_fov(width, height, fov_deg)"
            )
        return cam

    def resized(self, width: int, height: int) -> Camera:
        """The same camera for the image resized to ``width`` x ``height`` pixels.

        Pixel centres map exactly: ``u' = (u + 0.5) * sx - 0.5`` with ``sx = width / self.width``.

        Raises:
            InputError: if this camera has no image size, or ``width`` / ``height`` are not
                positive integers.
        """
        if self.width is None or self.height is None:
            raise InputError("camera must have width and height to be resized, got None")
        check_range("width", width, 1, None, integer=True)
        check_range("height", height, 1, None, integer=True)
        sx, sy = width / self.width, height / self.height
        return Camera(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, int(width), int(height)
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the fields."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}


def as_camera(camera: Any, width: int, height: int, name: str = "camera") -> Camera:
    """A :class:`Camera` for a ``width`` x ``height`` image, from a Camera or a (3, 3) K.

    A camera without an image size gets this one; a camera for another size is refused
    (a resized image needs ``camera.resized(width, height)``, which the caller must choose).

    Args:
        camera: a :class:`Camera` or a (3, 3) intrinsic matrix with zero skew.
        width: the image width in pixels.
        height: the image height in pixels.
        name: the argument's name, used in error messages.

    Raises:
        InputError: if ``camera`` is None, not a valid K, skewed, or for another image size.

    Example:
        >>> as_camera([[500, 0, 320], [0, 500, 240], [0, 0, 1]], 640, 480).width
        640
    """
    if isinstance(camera, Camera):
        if camera.width is None or camera.height is None:
            return dataclasses.replace(camera, width=int(width), height=int(height))
        if (camera.width, camera.height) != (width, height):
            raise InputError(
                f"{name} is for a {camera.width}x{camera.height} image, got a {width}x{height} image; "
                "use camera.resized(width, height) if the image was resized"
            )
        return camera
    if camera is None:
        raise InputError(f"{name} must be a Camera or a 3x3 K, got None")
    K = as_K(camera, name)
    return Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(width), int(height))


def _centred(f: float, width: int, height: int) -> Camera:
    return Camera(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def camera_from_exif(
    source: str | os.PathLike[str] | ExifInfo, image_size: tuple[int, int] | None = None
) -> Camera | None:
    """The pinhole camera of a photo from its EXIF focal length, or None where EXIF cannot tell.

    The focal length follows :func:`lightproto.io.exif.focal_length_px` (the 35 mm
    equivalent, else the focal-plane resolution; None for a crop or digital zoom); the
    camera has square pixels, no skew and the principal point at the centre
    ``((W - 1) / 2, (H - 1) / 2)``.

    Args:
        source: a JPEG or PNG file, or the :class:`~lightproto.io.exif.ExifInfo` of one
            already read (``read_photo(path).exif``: then the file is not read again).
        image_size: (width, height) in pixels of the image the camera is for, upright
            (after EXIF orientation), e.g. ``read_image(path).shape[1::-1]``; the default
            is the stored size from the file header with the orientation applied.

    Returns:
        A :class:`Camera` with ``width``/``height`` set, or None.

    Raises:
        InputError: if the file is missing or unreadable, or ``image_size`` is malformed.
    """
    info = source if isinstance(source, ExifInfo) else read_exif_info(source)
    found = focal_length_px(info, image_size, source="EXIF" if isinstance(source, ExifInfo) else source)
    if found is None:
        return None
    f, (width, height) = found
    return _centred(f, width, height)


def guess_camera(width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG) -> Camera:
    """A camera for an image of unknown intrinsics: ``fov_deg`` across the longer side.

    Square pixels, centred principal point. With the default :data:`DEFAULT_FOV_DEG`
    (67.3 degrees) this is a typical phone main camera (26 mm equivalent); for landscape
    images it equals ``Camera.from_fov(width, height, fov_deg)``.

    Args:
        width: image width in pixels.
        height: image height in pixels.
        fov_deg: field of view across ``max(width, height)``, degrees in (0, 180).

    Returns:
        :class:`Camera` with ``width``/``height`` set.

    Example:
        >>> cam = guess_camera(4032, 3024)
        >>> round(cam.fx, 1), cam.cx, cam.cy
        (3028.6, 2015.5, 1511.5)
        >>> guess_camera(3024, 4032).fx == cam.fx
        True
    """
    check_range("width", width, 1, None, integer=True)
    check_range("height", height, 1, None, integer=True)
    check_range("fov_deg", fov_deg, 0.0, 180.0, low_open=True, high_open=True)
    f = 0.5 * max(width, height) / math.tan(math.radians(fov_deg) / 2.0)
    return _centred(f, int(width), int(height))
