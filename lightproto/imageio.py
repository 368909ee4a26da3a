"""Image files and the camera their EXIF implies: the old import path, kept for callers.

The code lives in :mod:`lightproto.io.images` (decoding, orientation, reduced JPEG
decodes, pixel limits), :mod:`lightproto.io.exif` (the EXIF parser) and
:mod:`lightproto.camera` (:func:`camera_from_exif`, :func:`guess_camera`). Everything
this module offered is re-exported here. :data:`MAX_IMAGE_PIXELS` is the setting of
:mod:`lightproto.io.images`: reading or assigning ``lightproto.imageio.MAX_IMAGE_PIXELS``
reads or changes that one.
"""

from __future__ import annotations

import sys
import types
from typing import Any

from .camera import DEFAULT_FOV_DEG, camera_from_exif, guess_camera
from .io import images as _images
from .io.exif import FULL_FRAME_DIAGONAL_MM, read_exif
from .io.images import (
    Photo,
    check_pixel_limit,
    decode_quietly,
    read_image,
    read_image_reduced,
    read_photo,
    reduction_factor,
    write_image,
)

__all__ = [
    "read_image",
    "read_image_reduced",
    "read_photo",
    "Photo",
    "reduction_factor",
    "write_image",
    "read_exif",
    "camera_from_exif",
    "guess_camera",
    "DEFAULT_FOV_DEG",
    "FULL_FRAME_DIAGONAL_MM",
    "MAX_IMAGE_PIXELS",  # noqa: F822 - forwarded to lightproto.io.images by _ImageioModule
    "check_pixel_limit",
    "decode_quietly",
]

_FORWARDED = frozenset({"MAX_IMAGE_PIXELS"})


class _ImageioModule(types.ModuleType):
    """This module, with the settings of :mod:`lightproto.io.images` forwarded (one value, not a copy)."""

    def __getattr__(self, name: str) -> Any:
        if name in _FORWARDED:
            return getattr(_images, name)
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _FORWARDED:
            setattr(_images, name, value)
        else:
            super().__setattr__(name, value)


sys.modules[__name__].__class__ = _ImageioModule
