"""Files in and out: images (:mod:`.images`), EXIF (:mod:`.exif`), atomic writes (:mod:`.atomic`).

This package sits low in the import graph: it knows bytes, pixels and EXIF tags, and
nothing of cameras or models (:func:`lightproto.camera.camera_from_exif` turns the EXIF
of a :class:`Photo` into a camera). OpenCV's BGR order exists only inside
:func:`read_image` and :func:`write_image`.
"""

from __future__ import annotations

from typing import Any

from .atomic import atomic_path, atomic_save, atomic_write, atomic_write_bytes, atomic_write_text
from .exif import FULL_FRAME_DIAGONAL_MM, ExifInfo, exif_info, focal_length_px, read_exif, read_exif_info

# The image functions need OpenCV; they load on first use, so that importing lightproto
# (whose camera reads EXIF through this package) does not import cv2.
_IMAGES = frozenset(
    {"Photo", "read_photo", "read_image", "read_image_reduced", "reduction_factor", "write_image",
     "check_pixel_limit", "decode_quietly"}
)  # fmt: skip

__all__ = [
    "Photo",
    "read_photo",
    "read_image",
    "read_image_reduced",
    "reduction_factor",
    "write_image",
    "check_pixel_limit",
    "decode_quietly",
    "ExifInfo",
    "exif_info",
    "read_exif",
    "read_exif_info",
    "focal_length_px",
    "FULL_FRAME_DIAGONAL_MM",
    "atomic_path",
    "atomic_save",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
]


def __getattr__(name: str) -> Any:
    if name in _IMAGES:
        from . import images

        return getattr(images, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
