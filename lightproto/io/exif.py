"""EXIF of JPEG and PNG files, read without any dependency, and the focal length it implies.

A small parser of the TIFF structure inside a JPEG ``APP1`` "Exif" segment or a PNG
``eXIf`` chunk (byte order, IFD0 and the Exif sub-IFD), and the header's stored image
size. Everything here works on the bytes of a file already read
(:func:`exif_info`), so that :func:`lightproto.io.images.read_photo` reads a photo once
for its pixels and its EXIF; :func:`read_exif` and :func:`read_exif_info` read a path.

The focal length in pixels that EXIF implies (:func:`focal_length_px`) is the EXIF
half of the camera guess; :func:`lightproto.camera.camera_from_exif` makes the
:class:`~lightproto.camera.Camera` of it.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from ..validation import as_width_height
from ._files import read_bytes

__all__ = [
    "ExifInfo",
    "exif_info",
    "read_exif",
    "read_exif_info",
    "focal_length_px",
    "stored_size",
    "FULL_FRAME_DIAGONAL_MM",
]

log = logging.getLogger(__name__)

#: Diagonal of the 36 x 24 mm frame, ``sqrt(36**2 + 24**2)`` = 43.2666 mm. A 35 mm
#: equivalent focal length gives the same *diagonal* angle of view on this frame
#: (CIPA guideline DCG-001; the usual definition, used by phone makers).
FULL_FRAME_DIAGONAL_MM: float = math.hypot(36.0, 24.0)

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


# ----------------------------------------------------------------------------- parsing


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


def stored_size(data: bytes) -> tuple[int, int] | None:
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
    _, data = read_bytes(path)
    return _exif_of(data, path)


@dataclass(frozen=True)
class ExifInfo:
    """What one read of a photo's bytes tells about its camera.

    Attributes:
        tags: the EXIF tags of :func:`read_exif` ({} when the file has none).
        stored_size: (width, height) of the stored pixels from the JPEG SOF or PNG IHDR
            header, before EXIF orientation; None for other formats or a damaged header.
    """

    tags: dict[str, Any] = field(default_factory=dict)
    stored_size: tuple[int, int] | None = None

    @property
    def orientation(self) -> int:
        """EXIF orientation 1..8 (1 = upright; 5..8 swap width and height)."""
        return int(self.tags.get("Orientation", 1))

    @property
    def upright_size(self) -> tuple[int, int] | None:
        """(width, height) after EXIF orientation, as :func:`~lightproto.io.images.read_image` returns it."""
        if self.stored_size is None:
            return None
        return self.stored_size[::-1] if self.orientation >= 5 else self.stored_size


def exif_info(data: bytes, source: Any = "<bytes>") -> ExifInfo:
    """The :class:`ExifInfo` of a file's bytes (``source`` names it in log lines)."""
    return ExifInfo(_exif_of(data, source), stored_size(data))


def read_exif_info(path: str | os.PathLike[str]) -> ExifInfo:
    """The :class:`ExifInfo` of a JPEG or PNG file (one read of the file).

    Raises:
        InputError: if the file is missing or unreadable (not for bad EXIF).
    """
    _, data = read_bytes(path)
    return exif_info(data, path)


def _same_aspect(exif: dict[str, Any], width: int, height: int) -> bool:
    """False when EXIF's stored pixel dimensions have another aspect ratio than the image (a crop)."""
    px, py = exif.get("PixelXDimension"), exif.get("PixelYDimension")
    if not px or not py or px <= 0 or py <= 0:
        return True
    a_exif = max(px, py) / min(px, py)
    a_img = max(width, height) / min(width, height)
    return abs(a_img / a_exif - 1.0) <= _ASPECT_RTOL


def focal_length_px(
    info: ExifInfo, image_size: tuple[int, int] | None = None, source: Any = "<bytes>"
) -> tuple[float, tuple[int, int]] | None:
    """The focal length in pixels that a photo's EXIF implies, or None where EXIF cannot tell.

    1. ``FocalLengthIn35mmFilm`` (what phones write): the 35 mm equivalent focal length
       gives the same diagonal angle of view on the 36 x 24 mm frame (CIPA DCG-001), so
       ``f_px = f35 * hypot(W, H) / 43.27``.
    2. Otherwise ``FocalLength`` (mm) with ``FocalPlaneXResolution`` (pixels per
       ``FocalPlaneResolutionUnit``, the sensor's own pixel pitch) and
       ``PixelXDimension``/``PixelYDimension`` (the pixel count that pitch refers to):
       ``f_px = FocalLength * FocalPlaneXResolution / unit_mm * max(W, H) / max(PixelX, PixelY)``.
       No sensor-size table is guessed from ``Model``; without these tags there is no answer.

    Note:
        Both rules hold for the whole frame at any resize. A cropped image is not
        described by its EXIF: when ``PixelXDimension``/``PixelYDimension`` have another
        aspect ratio than the image (1 % tolerance), the result is None. A crop that keeps
        the aspect ratio, or an editor that rewrote the pixel dimensions, cannot be seen.
        Digital zoom (``DigitalZoomRatio`` > 1) makes rule 2 give None, since EXIF does
        not say whether the resolution tags include it. Lens distortion is ignored.

    Args:
        info: the photo's :class:`ExifInfo`.
        image_size: (width, height) in pixels of the image the focal length is for,
            upright (after EXIF orientation); the default is ``info.upright_size``.
        source: what to call the file in log lines.

    Returns:
        ``(f_px, (width, height))``: square-pixel focal length and the image size it is
        for; None where EXIF gives no focal length or describes another frame.

    Raises:
        InputError: if ``image_size`` is malformed.
    """
    if image_size is None:
        upright = info.upright_size
        if upright is None:
            log.debug("camera_from_exif: no image size in the header of %s", source)
            return None
        width, height = upright
    else:
        width, height = as_width_height(image_size, "image_size")
    exif = info.tags
    if not exif:
        log.debug("camera_from_exif: %s has no EXIF", source)
        return None
    if not _same_aspect(exif, width, height):
        log.info(
            "camera_from_exif: EXIF of %s describes a %sx%s frame, the image is %dx%d (cropped?); no camera",
            source,
            exif.get("PixelXDimension"),
            exif.get("PixelYDimension"),
            width,
            height,
        )
        return None
    f35 = exif.get("FocalLengthIn35mmFilm", 0)
    if f35 > 0:
        return f35 * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM, (width, height)
    f_mm = exif.get("FocalLength", 0.0)
    res = exif.get("FocalPlaneXResolution", 0.0)
    unit_mm = _UNIT_MM.get(exif.get("FocalPlaneResolutionUnit", 2))
    px, py = exif.get("PixelXDimension", 0), exif.get("PixelYDimension", 0)
    zoom = exif.get("DigitalZoomRatio", 0.0)
    if f_mm > 0 and res > 0 and unit_mm is not None and px > 0 and py > 0 and zoom <= 1.0:
        f_stored = f_mm * res / unit_mm
        return f_stored * max(width, height) / max(px, py), (width, height)
    log.debug("camera_from_exif: %s has no usable focal length (%s)", source, exif)
    return None
