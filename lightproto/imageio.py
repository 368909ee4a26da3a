"""Image files in and out, a small EXIF reader, and the camera that EXIF implies.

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

EXIF is read by a dependency-free parser of the TIFF structure inside a JPEG ``APP1``
segment or a PNG ``eXIf`` chunk. HEIC/HEIF files are out of scope: OpenCV cannot decode
them here and :func:`read_image` says so.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ._io import atomic_write_bytes
from ._scoped import SharedSetting
from .errors import InputError, as_image, check_range, check_width_height, describe
from .types import Camera

__all__ = [
    "read_image",
    "read_image_reduced",
    "reduction_factor",
    "write_image",
    "read_exif",
    "camera_from_exif",
    "guess_camera",
    "DEFAULT_FOV_DEG",
    "FULL_FRAME_DIAGONAL_MM",
    "MAX_IMAGE_PIXELS",
    "check_pixel_limit",
    "decode_quietly",
]

log = logging.getLogger(__name__)

#: Diagonal of the 36 x 24 mm frame, ``sqrt(36**2 + 24**2)`` = 43.2666 mm. A 35 mm
#: equivalent focal length gives the same *diagonal* angle of view on this frame
#: (CIPA guideline DCG-001; the usual definition, used by phone makers).
FULL_FRAME_DIAGONAL_MM: float = math.hypot(36.0, 24.0)

#: Field of view across the *longer* image side, in degrees, assumed when no camera is
#: given. It is that of a 26 mm (35 mm equivalent) lens on a 4:3 image, the main camera
#: of recent phones (Apple lists 26 mm for the iPhone XS to 14 wide cameras; EXIF of such
#: photos carries ``FocalLengthIn35mmFilm = 26``): the long side of a 4:3 image is 0.8 of
#: the diagonal, so ``2 * atan(0.8 * 43.27 / 2 / 26)`` = 67.3 degrees. Phones crop 16:9
#: photos from the 4:3 sensor, which keeps the long-side field of view, hence the long
#: side rather than the horizontal one (a portrait photo is 67.3 degrees tall).
DEFAULT_FOV_DEG: float = 67.3

#: Most pixels (width x height, from the PNG IHDR or JPEG SOF header) an image file may
#: declare; larger ones are refused before decoding. Pillow's decompression-bomb error
#: threshold (2 x its ``MAX_IMAGE_PIXELS`` of 89,478,485): about 537 MB as 8-bit RGB.
#: Read at every call; set it to None to disable the check (trusted files only).
MAX_IMAGE_PIXELS: int | None = 178_956_970

# EXIF tags read by read_exif: tag -> (name, kind). IFD0 and the Exif sub-IFD share the
# numbering space, so one table serves both.
_IFD0_TAGS: dict[int, tuple[str, str]] = {
    0x010F: ("Make", "str"),
    0x0110: ("Model", "str"),
    0x0112: ("Orientation", "int"),
}
_EXIF_TAGS: dict[int, tuple[str, str]] = {
    0x9003: ("DateTimeOriginal", "str"),
    0x920A: ("FocalLength", "float"),
    0xA002: ("PixelXDimension", "int"),
    0xA003: ("PixelYDimension", "int"),
    0xA20E: ("FocalPlaneXResolution", "float"),
    0xA20F: ("FocalPlaneYResolution", "float"),
    0xA210: ("FocalPlaneResolutionUnit", "int"),
    0xA404: ("DigitalZoomRatio", "float"),
    0xA405: ("FocalLengthIn35mmFilm", "int"),
    0xA434: ("LensModel", "str"),
}
_EXIF_IFD_POINTER = 0x8769
# TIFF field type -> bytes per value (TIFF 6.0 section 2; 1 BYTE .. 12 DOUBLE).
_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8}
# FocalPlaneResolutionUnit -> millimetres per unit (Exif 2.32: 2 = inch, 3 = centimetre).
_UNIT_MM = {2: 25.4, 3: 10.0}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Relative tolerance on the aspect ratio when checking that EXIF describes this image.
_ASPECT_RTOL = 0.01


# ----------------------------------------------------------------------------- reading


def _as_path(path: Any, name: str = "path") -> Path:
    if isinstance(path, (str, os.PathLike)):
        return Path(path)
    raise InputError(f"{name} must be a file path (str or os.PathLike), got {describe(path)}")


def _read_bytes(path: Any, name: str = "path") -> tuple[Path, bytes]:
    p = _as_path(path, name)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{name} must be an existing image file, got {str(p)!r} (no such file)") from None
    except IsADirectoryError:
        raise InputError(f"{name} must be an image file, got {str(p)!r} (a directory)") from None
    except PermissionError:
        raise InputError(f"{name} must be a readable image file, got {str(p)!r} (permission denied)") from None
    except OSError as exc:
        raise InputError(f"{name} must be a readable image file, got {str(p)!r} ({exc.strerror or exc})") from None
    return p, data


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
    size = _stored_size(data)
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
    p, data = _read_bytes(path)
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
    :meth:`~lightproto.types.Camera.resized` maps the camera exactly.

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
    mw, mh = check_width_height(min_size, "min_size")
    check_range("min_long_side", min_long_side, 1, None, integer=True)
    p, data = _read_bytes(path)
    stored = _stored_size(data) if _sniff_format(data) == "JPEG" else None
    if stored is not None:
        check_pixel_limit(data, str(p))  # the full photo's pixels, as read_image would refuse it
        upright = stored[::-1] if _exif_of(data, path).get("Orientation", 1) >= 5 else stored
        factor = reduction_factor(upright, (mw, mh), min_long_side)
        if factor > 1:
            img = decode_quietly(data, _REDUCED_JPEG[factor])
            if img is not None and img.shape[1::-1] == (upright[0] // factor, upright[1] // factor):
                return _to_rgb8(img, p), factor
            log.debug("read_image_reduced: 1/%d decode of %s failed or has another size; full decode", factor, p)
    return read_image(path), 1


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
    p = _as_path(path)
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


# ----------------------------------------------------------------------------- EXIF


def _jpeg_segments(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(marker, payload) of each JPEG marker segment up to the first SOS; stops quietly on damage."""
    if data[:2] != b"\xff\xd8":
        return
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # TEM, RSTn, SOI: no length field
            pos += 2
            continue
        if marker == 0xD9:  # EOI
            return
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if length < 2:
            return
        yield marker, data[pos + 4 : pos + 2 + length]
        if marker == 0xDA:  # SOS: entropy-coded data follows, no more headers
            return
        pos += 2 + length


def _png_chunks(data: bytes) -> Iterator[tuple[bytes, bytes]]:
    """(type, payload) of each PNG chunk; stops quietly at IEND or on truncation."""
    if data[:8] != _PNG_SIGNATURE:
        return
    pos, n = 8, len(data)
    while pos + 8 <= n:
        length = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        yield kind, data[pos + 8 : pos + 8 + length]
        if kind == b"IEND":
            return
        pos += 12 + length


def _exif_tiff(data: bytes) -> bytes | None:
    """The TIFF structure holding the EXIF of a JPEG or PNG file, or None."""
    for marker, payload in _jpeg_segments(data):
        if marker == 0xE1 and payload[:6] == b"Exif\x00\x00":
            return payload[6:]
    for kind, payload in _png_chunks(data):
        if kind == b"eXIf":
            return payload
    return None


def _stored_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of the stored (not yet EXIF-oriented) pixels from a JPEG SOF or PNG IHDR."""
    for marker, payload in _jpeg_segments(data):
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC) and len(payload) >= 5:
            h, w = int.from_bytes(payload[1:3], "big"), int.from_bytes(payload[3:5], "big")
            return (w, h) if w > 0 and h > 0 else None
    for kind, payload in _png_chunks(data):
        if kind == b"IHDR" and len(payload) >= 8:
            w, h = int.from_bytes(payload[0:4], "big"), int.from_bytes(payload[4:8], "big")
            return (w, h) if w > 0 and h > 0 else None
        return None  # IHDR must be the first chunk
    return None


def _read_value(tiff: bytes, e: str, typ: int, count: int, pos: int) -> Any:
    """Decode one IFD entry's value; None when the type is unknown or the data is out of range."""
    size = _TYPE_SIZE.get(typ)
    if size is None or count == 0:
        return None
    total = size * count
    if total <= 4:
        start = pos
    else:
        start = int.from_bytes(tiff[pos : pos + 4], "little" if e == "<" else "big")
    if start + total > len(tiff):
        return None
    raw = tiff[start : start + total]
    if typ == 2:  # ASCII, NUL-terminated
        return raw.split(b"\x00", 1)[0].decode("latin-1").strip()
    if typ == 7:  # UNDEFINED
        return raw
    if typ in (5, 10):  # (SIGNED) RATIONAL: two 32-bit integers
        ints = struct.unpack(f"{e}{2 * count}{'I' if typ == 5 else 'i'}", raw)
        if any(d == 0 for d in ints[1::2]):
            return None
        values: tuple[Any, ...] = tuple(a / b for a, b in zip(ints[::2], ints[1::2], strict=True))
    else:
        code = {1: "B", 3: "H", 4: "I", 6: "b", 8: "h", 9: "i", 11: "f", 12: "d"}[typ]
        values = struct.unpack(f"{e}{count}{code}", raw)
    return values[0] if count == 1 else values


def _read_ifd(tiff: bytes, offset: int, e: str) -> dict[int, Any]:
    """Map tag -> decoded value of the entries of the IFD at ``offset`` that lie inside ``tiff``."""
    entries: dict[int, Any] = {}
    if offset < 8 or offset + 2 > len(tiff):
        return entries
    (n,) = struct.unpack_from(f"{e}H", tiff, offset)
    n = min(n, (len(tiff) - offset - 2) // 12)  # a truncated IFD: read the entries that are there
    for i in range(n):
        pos = offset + 2 + 12 * i
        tag, typ, count = struct.unpack_from(f"{e}HHI", tiff, pos)
        value = _read_value(tiff, e, typ, count, pos + 8)
        if value is not None:
            entries[tag] = value
    return entries


def _named(entries: dict[int, Any], table: dict[int, tuple[str, str]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for tag, (name, kind) in table.items():
        v = entries.get(tag)
        if kind == "str" and isinstance(v, str) and v:
            out[name] = v
        elif kind == "int" and isinstance(v, int) and not isinstance(v, bool):
            out[name] = v
        elif kind == "float" and isinstance(v, (int, float)) and math.isfinite(v):
            out[name] = float(v)
    return out


def _parse_exif(tiff: bytes) -> dict[str, Any]:
    """Named tags of a TIFF/EXIF structure; whatever could be read, {} when the header is bad."""
    if len(tiff) < 8 or tiff[:2] not in (b"II", b"MM"):
        return {}
    e = "<" if tiff[:2] == b"II" else ">"
    magic, ifd0_offset = struct.unpack_from(f"{e}HI", tiff, 2)
    if magic != 42:
        return {}
    ifd0 = _read_ifd(tiff, ifd0_offset, e)
    out = _named(ifd0, _IFD0_TAGS)
    if out.get("Orientation") not in range(1, 9):
        out.pop("Orientation", None)
    sub = ifd0.get(_EXIF_IFD_POINTER)
    if isinstance(sub, int) and sub != ifd0_offset:
        out.update(_named(_read_ifd(tiff, sub, e), _EXIF_TAGS))
    return out


def _exif_of(data: bytes, path: Any) -> dict[str, Any]:
    tiff = _exif_tiff(data)
    if tiff is None:
        return {}
    try:
        return _parse_exif(tiff)
    except (struct.error, ValueError, KeyError) as exc:  # pragma: no cover - the parser bounds-checks
        log.debug("EXIF of %s is corrupt: %s", path, exc)
        return {}


def read_exif(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read the EXIF tags lightproto uses from a JPEG or PNG file, without any dependency.

    Parses the TIFF structure of a JPEG ``APP1`` "Exif" segment or a PNG ``eXIf`` chunk:
    byte order, IFD0 and the Exif sub-IFD. Damaged data gives what could be read: a
    truncated IFD gives its complete entries, an entry pointing outside the data is
    skipped, a bad header gives ``{}``. Other formats (WebP, TIFF, HEIC, ...) give ``{}``.

    Returns:
        dict with those of these keys the file has: ``Make``, ``Model``, ``LensModel``,
        ``DateTimeOriginal`` (str); ``Orientation`` (int 1..8, 1 = upright),
        ``PixelXDimension``, ``PixelYDimension`` (int, stored pixels),
        ``FocalLengthIn35mmFilm`` (int, mm), ``FocalPlaneResolutionUnit`` (int, 2 = inch,
        3 = cm); ``FocalLength`` (float, mm), ``FocalPlaneXResolution``,
        ``FocalPlaneYResolution`` (float, pixels per unit), ``DigitalZoomRatio`` (float).

    Raises:
        InputError: if the file is missing or unreadable (not for bad EXIF).
    """
    _, data = _read_bytes(path)
    return _exif_of(data, path)


# ----------------------------------------------------------------------------- cameras


def _same_aspect(exif: dict[str, Any], width: int, height: int) -> bool:
    """False when EXIF's stored pixel dimensions have another aspect ratio than the image (a crop)."""
    px, py = exif.get("PixelXDimension"), exif.get("PixelYDimension")
    if not px or not py or px <= 0 or py <= 0:
        return True
    a_exif = max(px, py) / min(px, py)
    a_img = max(width, height) / min(width, height)
    return abs(a_img / a_exif - 1.0) <= _ASPECT_RTOL


def _centred(f: float, width: int, height: int) -> Camera:
    return Camera(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def camera_from_exif(path: str | os.PathLike[str], image_size: tuple[int, int] | None = None) -> Camera | None:
    """The pinhole camera of a photo from its EXIF focal length, or None where EXIF cannot tell.

    1. ``FocalLengthIn35mmFilm`` (what phones write): the 35 mm equivalent focal length
       gives the same diagonal angle of view on the 36 x 24 mm frame (CIPA DCG-001), so
       ``f_px = f35 * hypot(W, H) / 43.27``.
    2. Otherwise ``FocalLength`` (mm) with ``FocalPlaneXResolution`` (pixels per
       ``FocalPlaneResolutionUnit``, the sensor's own pixel pitch) and
       ``PixelXDimension``/``PixelYDimension`` (the pixel count that pitch refers to):
       ``f_px = FocalLength * FocalPlaneXResolution / unit_mm * max(W, H) / max(PixelX, PixelY)``.
       No sensor-size table is guessed from ``Model``; without these tags there is no answer.

    Square pixels, no skew, principal point at the centre ``((W - 1) / 2, (H - 1) / 2)``.

    Note:
        Both rules hold for the whole frame at any resize. A cropped image is not
        described by its EXIF: when ``PixelXDimension``/``PixelYDimension`` have another
        aspect ratio than the image (1 % tolerance), the result is None. A crop that keeps
        the aspect ratio, or an editor that rewrote the pixel dimensions, cannot be seen.
        Digital zoom (``DigitalZoomRatio`` > 1) makes rule 2 give None, since EXIF does
        not say whether the resolution tags include it. Lens distortion is ignored.

    Args:
        path: JPEG or PNG file.
        image_size: (width, height) in pixels of the image the camera is for, upright
            (after EXIF orientation), e.g. ``read_image(path).shape[1::-1]``; the default
            reads the stored size from the file header and applies the orientation.

    Returns:
        A :class:`~lightproto.types.Camera` with ``width``/``height`` set, or None.

    Raises:
        InputError: if the file is missing or unreadable, or ``image_size`` is malformed.
    """
    _, data = _read_bytes(path)
    exif = _exif_of(data, path)
    if image_size is None:
        stored = _stored_size(data)
        if stored is None:
            log.debug("camera_from_exif: no image size in the header of %s", path)
            return None
        width, height = stored[::-1] if exif.get("Orientation", 1) >= 5 else stored
    else:
        width, height = check_width_height(image_size, "image_size")
    if not exif:
        log.debug("camera_from_exif: %s has no EXIF", path)
        return None
    if not _same_aspect(exif, width, height):
        log.info(
            "camera_from_exif: EXIF of %s describes a %sx%s frame, the image is %dx%d (cropped?); no camera",
            path,
            exif.get("PixelXDimension"),
            exif.get("PixelYDimension"),
            width,
            height,
        )
        return None
    f35 = exif.get("FocalLengthIn35mmFilm", 0)
    if f35 > 0:
        return _centred(f35 * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM, width, height)
    f_mm = exif.get("FocalLength", 0.0)
    res = exif.get("FocalPlaneXResolution", 0.0)
    unit_mm = _UNIT_MM.get(exif.get("FocalPlaneResolutionUnit", 2))
    px, py = exif.get("PixelXDimension", 0), exif.get("PixelYDimension", 0)
    zoom = exif.get("DigitalZoomRatio", 0.0)
    if f_mm > 0 and res > 0 and unit_mm is not None and px > 0 and py > 0 and zoom <= 1.0:
        f_stored = f_mm * res / unit_mm
        return _centred(f_stored * max(width, height) / max(px, py), width, height)
    log.debug("camera_from_exif: %s has no usable focal length (%s)", path, exif)
    return None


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
        :class:`~lightproto.types.Camera` with ``width``/``height`` set.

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
