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
    "MAX_IMAGE_PIXELS",  # noqa: F822 - a property of _ImageioModule
    "check_pixel_limit",
    "decode_quietly",
]

class _ImageioModule(types.ModuleType):
    """This module, whose ``MAX_IMAGE_PIXELS`` is that of :mod:`lightproto.io.images` (one value, not a copy)."""

    @property
    def MAX_IMAGE_PIXELS(self) -> int | None:  # noqa: N802 - the module constant's name
        return _images.MAX_IMAGE_PIXELS

    @MAX_IMAGE_PIXELS.setter
    def MAX_IMAGE_PIXELS(self, value: int | None) -> None:  # noqa: N802
        _images.MAX_IMAGE_PIXELS = value


sys.modules[__name__].__class__ = _ImageioModule
