"""Synthetic phone photos: a JPEG with an EXIF orientation and a 35 mm-equivalent focal length.

Tests and benchmarks of 12-megapixel input need a photo as a phone writes it: the pixels
stored sideways (a portrait photo is stored 4032 x 3024 with ``Orientation = 6``, "rotate
90 degrees clockwise to display") and the focal length in EXIF. :func:`write_phone_photo`
makes one from any upright RGB image (e.g. a shipped example, upscaled): it stores the
pixels rotated back and writes the EXIF block byte by byte (TIFF 6.0 / Exif 2.32 layout).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .._io import atomic_write_bytes
from ..errors import InputError
from ..validation import as_image, check_range

__all__ = ["gradient_photo", "phone_exif", "write_gradient_photos", "write_phone_photo"]

# np.rot90 k taking the *upright* picture to the stored pixels for each EXIF orientation
# (6: the viewer rotates the stored pixels 90 degrees clockwise, so they are stored 90 counter-clockwise).
_STORE_ROT90 = {1: 0, 3: 2, 6: 1, 8: -1}


def phone_exif(orientation: int, focal_35mm: int, width: int, height: int) -> bytes:
    """A little-endian TIFF/EXIF block as a phone writes it (the fields lightproto reads).

    IFD0 holds Make, Orientation and the Exif IFD pointer; the Exif IFD holds
    PixelXDimension / PixelYDimension (the stored size) and FocalLengthIn35mmFilm.

    Args:
        orientation: EXIF orientation 1, 3, 6 or 8.
        focal_35mm: 35 mm-equivalent focal length, mm (phones write 26 for the main camera).
        width: stored width, pixels.
        height: stored height, pixels.

    Returns:
        The TIFF bytes (the payload of a JPEG APP1 segment, after its "Exif" header).
    """

    def ifd(entries: list[tuple[int, int, int, bytes]]) -> bytes:
        """One IFD of inline values (each at most 4 bytes), no next IFD."""
        body = b"".join(struct.pack("<HHI", tag, typ, n) + value.ljust(4, b"\x00") for tag, typ, n, value in entries)
        return struct.pack("<H", len(entries)) + body + struct.pack("<I", 0)

    short, long_ = 3, 4
    ifd0_size = 2 + 12 * 3 + 4
    exif_offset = 8 + ifd0_size
    ifd0 = ifd(
        [
            (0x010F, 2, 4, b"lpr\x00"),  # Make, ASCII, inline
            (0x0112, short, 1, struct.pack("<H", orientation)),
            (0x8769, long_, 1, struct.pack("<I", exif_offset)),
        ]
    )
    exif = ifd(
        [
            (0xA002, long_, 1, struct.pack("<I", width)),
            (0xA003, long_, 1, struct.pack("<I", height)),
            (0xA405, short, 1, struct.pack("<H", focal_35mm)),
        ]
    )
    return b"II" + struct.pack("<HI", 42, 8) + ifd0 + exif


def write_phone_photo(
    path: str | os.PathLike[str],
    upright: NDArray[np.uint8],
    orientation: int = 6,
    focal_35mm: int = 26,
    quality: int = 90,
) -> None:
    """Write ``upright`` as a JPEG stored the way a phone stores it under ``orientation``.

    Args:
        path: the ``.jpg`` file to write.
        upright: (H, W, 3) uint8 RGB, the picture as a viewer shows it.
        orientation: EXIF orientation 1, 3, 6 or 8.
        focal_35mm: EXIF FocalLengthIn35mmFilm, mm.
        quality: JPEG quality in [0, 100].

    Raises:
        InputError: on a bad image, orientation, focal length or quality.

    Example:
        >>> import tempfile, pathlib
        >>> from lightproto.imageio import read_image
        >>> img = np.zeros((32, 48, 3), np.uint8); img[:16, :24] = 255
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "p.jpg"
        >>> write_phone_photo(p, img, orientation=6)
        >>> read_image(p).shape
        (32, 48, 3)
    """
    rgb = as_image(upright, "upright", min_size=1)
    if orientation not in _STORE_ROT90:
        raise InputError(f"orientation must be one of {sorted(_STORE_ROT90)}, got {orientation!r}")
    check_range("focal_35mm", focal_35mm, 1, 65535, integer=True)
    check_range("quality", quality, 0, 100, integer=True)
    stored = np.ascontiguousarray(np.rot90(rgb, _STORE_ROT90[orientation]))
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(stored, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"upright could not be encoded as JPEG for {os.fspath(path)!r}")
    jpeg = buf.tobytes()
    payload = b"Exif\x00\x00" + phone_exif(orientation, int(focal_35mm), stored.shape[1], stored.shape[0])
    app1 = b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload
    atomic_write_bytes(path, jpeg[:2] + app1 + jpeg[2:])


def gradient_photo(height: int, width: int, seed: int = 0) -> NDArray[np.uint8]:
    """A smooth photo-like picture: a random colour plus random linear ramps along x and y.

    Each channel is ``a + b * x / width + c * y / height`` with ``a`` in U(0, 255) and ``b``,
    ``c`` in U(-200, 200), clipped to [0, 255]; smooth enough to survive resizing and JPEG,
    distinct enough between seeds to tell crops apart.

    Args:
        height: rows, pixels, >= 1.
        width: columns, pixels, >= 1.
        seed: seed of the colours.

    Returns:
        (height, width, 3) uint8 (the channel order is arbitrary: the colours are random).

    Example:
        >>> gradient_photo(30, 40, seed=1).shape
        (30, 40, 3)
    """
    check_range("height", height, 1, None, integer=True)
    check_range("width", width, 1, None, integer=True)
    check_range("seed", seed, 0, None, integer=True)
    rng = np.random.default_rng(int(seed))
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    a, b, c = rng.uniform(0, 255, 3), rng.uniform(-200, 200, 3), rng.uniform(-200, 200, 3)
    img = a + b * (x / width)[..., None] + c * (y / height)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def write_gradient_photos(
    folder: str | os.PathLike[str], n: int = 3, size: tuple[int, int] = (300, 400), seed: int = 0
) -> Path:
    """Write ``g0.png`` ... ``g{n-1}.png``: :func:`gradient_photo` s with seeds ``seed``, ``seed + 1``, ...

    A folder of stand-in photos for the photo-texture options of the SynthNOCS generator
    (``SynthConfig.photo_dirs``); no real photo is needed.

    Args:
        folder: the folder to write into (created).
        n: number of photos, >= 1.
        size: (height, width) of each photo, pixels.
        seed: seed of the first photo.

    Returns:
        ``folder`` as a :class:`~pathlib.Path`.
    """
    check_range("n", n, 1, None, integer=True)
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        ok, buf = cv2.imencode(".png", gradient_photo(size[0], size[1], seed + i))
        if not ok:
            raise InputError(f"size must be an encodable image size, got {size}")
        atomic_write_bytes(out / f"g{i}.png", buf.tobytes())
    return out
