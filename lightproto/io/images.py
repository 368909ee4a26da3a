"""Image files in and out: decoding, orientation, reduced JPEG decodes, pixel limits.

This is the I/O boundary of DESIGN.md: OpenCV's BGR order exists only inside
:func:`read_image` and :func:`write_image`; everything they return or take is an
``H x W x 3`` ``uint8`` RGB array.

What :func:`read_image` does with files that are not 8-bit RGB (documented once here):

- EXIF orientation is honoured: OpenCV (verified on 5.1, JPEG and PNG ``eXIf``) rotates
  and flips the pixels so that the array is upright as a viewer shows it. Width and
  height are those of the upright image, and so is every pixel coordinate downstream.
- 16-bit files are scaled to 8 bits linearly, ``round(v * 255 / 65535)`` (``v / 257``):
  the same range, no gamma change.
- Grayscale files are replicated to three equal channels.
- An alpha channel is dropped and the stored colour kept, as ``cv2.IMREAD_COLOR`` and
  Pillow's ``convert("RGB")`` do; transparency is not composited over a background.
- Floating-point files (HDR, PFM, float TIFF) are refused: mapping linear radiance to
  8 bits needs a tone curve, and choosing one would change the data's meaning.

Decompression bombs: a PNG or JPEG whose header declares more than
:data:`MAX_IMAGE_PIXELS` pixels is refused before anything is decoded, as Pillow's
``MAX_IMAGE_PIXELS`` does (other formats are bounded by OpenCV's own
``OPENCV_IO_MAX_IMAGE_PIXELS``, 2**30 by default). OpenCV's decoder log lines
(``libpng error``, ``[ WARN:0@...] grfmt_png``) are silenced while decoding; the
:class:`~lightproto.errors.InputError` says what is wrong instead.

:func:`read_photo` reads a file once for its pixels and its EXIF
(:class:`~lightproto.io.exif.ExifInfo`), from which
:func:`lightproto.camera.camera_from_exif` makes the photo's camera without reading it again.

HEIC/HEIF files are out of scope: OpenCV cannot decode them here and :func:`read_image`
says so.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .._scoped import SharedSetting
from ..errors import InputError
from ..validation import as_image, as_path, as_width_height, check_range
from ._files import read_bytes
from .atomic import atomic_write_bytes
from .exif import ExifInfo, exif_info, stored_size

__all__ = [
    "Photo",
    "read_photo",
    "read_image",
    "read_image_reduced",
    "reduction_factor",
    "write_image",
    "MAX_IMAGE_PIXELS",
    "check_pixel_limit",
    "decode_quietly",
]

log = logging.getLogger(__name__)

#: Most pixels (width x height, from the PNG IHDR or JPEG SOF header) an image file may
#: declare; larger ones are refused before decoding. Pillow's decompression-bomb error
#: threshold (2 x its ``MAX_IMAGE_PIXELS`` of 89,478,485): about 537 MB as 8-bit RGB.
#: Read at every call; set it to None to disable the check (trusted files only).
MAX_IMAGE_PIXELS: int | None = 178_956_970

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- reading


def _sniff_format(data: bytes) -> str | None:
    """The container format named by the file's first bytes, or None."""
    if data[:3] == b"\xff\xd8\xff":
        return "JPEG"
    if data[:8] == _PNG_SIGNATURE:
        return "PNG"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WebP"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return "TIFF"
    if data[:6] in (b"GIF87a", b"GIF89a"):
        return "GIF"
    if data[:2] == b"BM":
        return "BMP"
    if data[4:8] == b"ftyp":
        brand = data[8:12]
        if brand in (b"heic", b"heix", b"hevc", b"hevx", b"mif1", b"msf1", b"heim", b"heis"):
            return "HEIC"
        if brand in (b"avif", b"avis"):
            return "AVIF"
    return None


def check_pixel_limit(data: bytes, source: str) -> None:
    """Refuse an encoded PNG or JPEG whose header declares more than :data:`MAX_IMAGE_PIXELS` pixels.

    Args:
        data: the file's bytes (only the header is read).
        source: what to call the file in the message.

    Raises:
        InputError: naming ``source``, the declared size and the limit.
    """
    limit = MAX_IMAGE_PIXELS
    size = stored_size(data)
    if limit is not None and size is not None and size[0] * size[1] > limit:
        raise InputError(
            f"path must be an image of at most {limit} pixels (lightproto.imageio.MAX_IMAGE_PIXELS), got "
            f"{str(source)!r} declaring {size[0]}x{size[1]} = {size[0] * size[1]} pixels (a decompression bomb?)"
        )


def _silence_opencv_log() -> Any:
    old = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    return lambda: cv2.utils.logging.setLogLevel(old)


# OpenCV's log level is process-wide: silenced while any decode runs, then restored exactly.
_QUIET_OPENCV = SharedSetting(_silence_opencv_log)


def decode_quietly(data: bytes, flags: int) -> NDArray[Any] | None:
    """``cv2.imdecode`` without OpenCV's own log lines; None where it cannot decode (also if it raises)."""
    with _QUIET_OPENCV:
        try:
            return cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        except cv2.error as exc:  # OpenCV raises for some malformed headers instead of returning None
            log.debug("cv2.imdecode raised: %s", exc)
            return None


def _to_rgb8(img: NDArray[Any], p: Path) -> NDArray[np.uint8]:
    """Convert a decoded OpenCV array (BGR or gray, 8 or 16 bit) to H x W x 3 uint8 RGB."""
    if img.dtype == np.uint16:
        img = ((img.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif img.dtype != np.uint8:
        kind = "floating-point (HDR)" if np.issubdtype(img.dtype, np.floating) else f"{img.dtype}"
        raise InputError(
            f"path must be an 8- or 16-bit image, got a {kind} image in {str(p)!r}; "
            "tone-map it to 8 bits first (lightproto does not guess a tone curve)"
        )
    if img.ndim == 2:
        code = cv2.COLOR_GRAY2RGB
    elif img.shape[2] == 4:
        code = cv2.COLOR_BGRA2RGB
    elif img.shape[2] == 3:
        code = cv2.COLOR_BGR2RGB
    else:
        raise InputError(f"path must be a gray, RGB or RGBA image, got {img.shape[2]} channels in {str(p)!r}")
    return np.ascontiguousarray(cv2.cvtColor(img, code), dtype=np.uint8)


def read_image(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Read an image file as an upright H x W x 3 uint8 RGB array.

    Any format OpenCV decodes (PNG, JPEG, WebP, TIFF, BMP, AVIF, ...). EXIF orientation is
    honoured, 16-bit is scaled to 8-bit, gray is replicated and alpha dropped; see the
    module docstring for the exact rules.

    Args:
        path: image file path.

    Returns:
        (H, W, 3) uint8 RGB, C-contiguous, in the upright (EXIF-oriented) frame.

    Raises:
        InputError: naming the path, if it is missing, a directory, unreadable, empty,
            truncated, corrupt, not an image, HEIC, a floating-point image, or a PNG/JPEG
            declaring more than :data:`MAX_IMAGE_PIXELS` pixels.
    """
    p, data = read_bytes(path)
    return _decode(data, p)


def _decode(data: bytes, p: Path) -> NDArray[np.uint8]:
    """:func:`read_image` of a file's bytes (``p`` names it in messages)."""
    if not data:
        raise InputError(f"path must be an image file, got {str(p)!r} (an empty file)")
    fmt = _sniff_format(data)
    if fmt == "HEIC":
        raise InputError(
            f"path must be an image OpenCV can decode, got HEIC/HEIF {str(p)!r}; convert it to JPEG or PNG"
        )
    check_pixel_limit(data, str(p))
    img = decode_quietly(data, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    if img is None or img.size == 0:
        what = f"a truncated or corrupt {fmt} file" if fmt else "not a known image format"
        raise InputError(
            f"path must be a readable image file, got {str(p)!r} ({what}; {len(data)} bytes could not be decoded)"
        )
    return _to_rgb8(img, p)


#: JPEG reduction factor -> the OpenCV flag decoding at 1/factor of each side (libjpeg DCT scaling).
_REDUCED_JPEG = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def reduction_factor(stored_size: tuple[int, int], min_size: tuple[int, int], min_long_side: int = 1) -> int:
    """The largest JPEG reduction 1, 2, 4 or 8 that divides the size and keeps it at least ``min_size``.

    Only factors that divide both sides are used: then the reduced image is an exact
    resize by ``1 / factor`` (each reduced pixel is a ``factor x factor`` block), and
    :meth:`~lightproto.camera.Camera.resized` maps the camera exactly.

    Args:
        stored_size: (width, height) of the full image, pixels.
        min_size: (width, height) the reduced image must still reach (both sides); the
            orientation of the two must agree.
        min_long_side: least length of the reduced image's longer side (e.g. an
            overlay's), pixels; capped at the full image's.

    Returns:
        1, 2, 4 or 8.

    Example:
        >>> reduction_factor((4032, 3024), (384, 288)), reduction_factor((4032, 3024), (1920, 1))
        (8, 2)
        >>> reduction_factor((4001, 3000), (384, 288))
        1
    """
    w, h = stored_size
    mw, mh = min_size
    long_side = min(int(min_long_side), max(w, h))
    best = 1
    for f in (2, 4, 8):
        if w % f == 0 and h % f == 0 and w // f >= mw and h // f >= mh and max(w, h) // f >= long_side:
            best = f
    return best


def read_image_reduced(
    path: str | os.PathLike[str], min_size: tuple[int, int], min_long_side: int = 1
) -> tuple[NDArray[np.uint8], int]:
    """Read an image at the smallest JPEG reduction that is still at least ``min_size``.

    A 12-megapixel phone photo decoded whole takes about 0.3 s and 36 MB, to be shrunk to
    a 384 x 288 backend input right after. libjpeg can decode at 1/2, 1/4 or 1/8 of each
    side for a fraction of that (20-70 ms), so where the photo is a JPEG and a factor
    (:func:`reduction_factor`) divides its size and keeps both sides at least
    ``min_size``, it is decoded reduced. Everything else is :func:`read_image`.

    The result is upright (EXIF orientation honoured, as by :func:`read_image`): its size
    times ``factor`` is the upright size of the full photo, and
    ``camera_of_full_photo.resized(w, h)`` is exactly its camera (pixel centres
    ``u_reduced = (u + 0.5) / factor - 0.5``). Pixel values differ from an area resize of
    the full decode by the JPEG's own rounding (the DCT-domain scaling).

    Args:
        path: image file path.
        min_size: (width, height), upright, that the reduced image must reach, e.g. the
            backend's input size (the reduced image is then only shrunk, never enlarged).
        min_long_side: least length of its longer side, pixels (e.g. an overlay's size).

    Returns:
        ``(rgb, factor)``: (H, W, 3) uint8 RGB, C-contiguous, and the reduction 1, 2, 4 or 8.

    Raises:
        InputError: as :func:`read_image`, or for a malformed ``min_size``.
    """
    mw, mh = as_width_height(min_size, "min_size")
    check_range("min_long_side", min_long_side, 1, None, integer=True)
    p, data = read_bytes(path)
    return _decode_reduced(data, p, exif_info(data, p), (mw, mh), int(min_long_side))


def _decode_reduced(
    data: bytes, p: Path, info: ExifInfo, min_size: tuple[int, int], min_long_side: int
) -> tuple[NDArray[np.uint8], int]:
    """:func:`read_image_reduced` of a file's bytes and their :class:`ExifInfo` (arguments checked)."""
    upright = info.upright_size if _sniff_format(data) == "JPEG" else None
    if upright is not None:
        check_pixel_limit(data, str(p))  # the full photo's pixels, as read_image would refuse it
        factor = reduction_factor(upright, min_size, min_long_side)
        if factor > 1:
            img = decode_quietly(data, _REDUCED_JPEG[factor])
            if img is not None and img.shape[1::-1] == (upright[0] // factor, upright[1] // factor):
                return _to_rgb8(img, p), factor
            log.debug("read_image_reduced: 1/%d decode of %s failed or has another size; full decode", factor, p)
    return _decode(data, p), 1


@dataclass(frozen=True, eq=False)
class Photo:
    """An image file read once: its pixels and what its EXIF says about the camera.

    Attributes:
        rgb: (h, w, 3) uint8 RGB, upright, decoded at ``1 / factor`` of the file's size.
        factor: the JPEG reduction 1, 2, 4 or 8 of :func:`read_image_reduced` (1 = full size).
        exif: the file's :class:`~lightproto.io.exif.ExifInfo`; give it to
            :func:`lightproto.camera.camera_from_exif` for the photo's camera.
    """

    rgb: NDArray[np.uint8]
    factor: int
    exif: ExifInfo

    @property
    def full_size(self) -> tuple[int, int]:
        """(width, height) of the whole upright photo, pixels (``rgb``'s size times ``factor``)."""
        return self.rgb.shape[1] * self.factor, self.rgb.shape[0] * self.factor


def read_photo(path: str | os.PathLike[str], min_size: tuple[int, int] | None = None, min_long_side: int = 1) -> Photo:
    """Read an image file once, for its pixels and its EXIF.

    ``read_photo(path).rgb`` is :func:`read_image` and, with ``min_size``,
    ``read_photo(path, min_size, min_long_side)`` is :func:`read_image_reduced`; the
    EXIF comes from the same bytes, so the camera of the photo costs no second read::

        photo = read_photo(path, (384, 288))
        camera = camera_from_exif(photo.exif)  # for photo.full_size; None without EXIF
        camera = camera.resized(photo.rgb.shape[1], photo.rgb.shape[0])  # for photo.rgb

    Args:
        path: image file path.
        min_size: (width, height), upright, that a reduced JPEG decode must still reach;
            None decodes at full size.
        min_long_side: least length of the reduced image's longer side, pixels.

    Returns:
        :class:`Photo`.

    Raises:
        InputError: as :func:`read_image`, or for a malformed ``min_size``.
    """
    size = None if min_size is None else as_width_height(min_size, "min_size")
    check_range("min_long_side", min_long_side, 1, None, integer=True)
    p, data = read_bytes(path)
    info = exif_info(data, p)
    if size is None:
        return Photo(_decode(data, p), 1, info)
    rgb, factor = _decode_reduced(data, p, info, size, int(min_long_side))
    return Photo(rgb, factor, info)


# ----------------------------------------------------------------------------- writing


def write_image(path: str | os.PathLike[str], rgb: NDArray[np.uint8], jpeg_quality: int = 95) -> None:
    """Write an H x W x 3 uint8 RGB array to an image file, atomically.

    The format follows the extension (``.png``, ``.jpg``, ``.webp``, ``.tif``, ...). The
    encoded bytes go to a temporary file beside ``path`` that is renamed onto it, so
    ``path`` is either the complete new image or left as it was.

    Args:
        path: target file path; its extension picks the format.
        rgb: (H, W, 3) uint8 RGB image.
        jpeg_quality: JPEG quality in [0, 100] (used for .jpg/.jpeg only).

    Raises:
        InputError: if ``rgb`` is not H x W x 3 uint8, the extension is not one OpenCV
            writes, or the file cannot be written (the message names the path).
    """
    p = as_path(path)
    img = as_image(rgb, "rgb", min_size=1)
    check_range("jpeg_quality", jpeg_quality, 0, 100, integer=True)
    ext = p.suffix.lower()
    if not ext or not cv2.haveImageWriter(f"x{ext}"):
        raise InputError(f"path must end in an image extension OpenCV can write (.png, .jpg, ...), got {str(p)!r}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext in (".jpg", ".jpeg", ".jpe") else []
    try:
        ok, buf = cv2.imencode(ext, cv2.cvtColor(img, cv2.COLOR_RGB2BGR), params)
    except cv2.error as exc:
        raise InputError(f"rgb could not be encoded as {ext} for {str(p)!r}: {exc}") from None
    if not ok:
        raise InputError(f"rgb could not be encoded as {ext} for {str(p)!r}")
    try:
        atomic_write_bytes(p, buf.tobytes())
    except OSError as exc:
        raise InputError(f"path could not be written: {str(p)!r} ({exc.strerror or exc})") from exc
