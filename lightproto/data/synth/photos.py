"""Real photos as a source of backgrounds and textures: listing, bounded decoding, a bounded cache, crops.

A :class:`PhotoLibrary` lists the image files under some folders (``.jpg``, ``.jpeg``,
``.png``, ``.webp``, ``.bmp``, ``.tif``, ``.tiff``; sorted, so the list and every draw from
it are reproducible), decodes a photo only when it is drawn, downscaled so that its long
side is at most ``max_side`` pixels (JPEGs decode directly at 1/2, 1/4 or 1/8 size through
``cv2.IMREAD_REDUCED_*``), and keeps the decoded photos in a least-recently-used cache of at
most ``cache_bytes`` bytes. Every random choice (which photo, which crop, flips) comes from
the ``numpy.random.Generator`` passed in, so a crop is a pure function of the library and
the generator's state.

Two rules keep a wallpaper package from being counted wrong:

* **Resolution variants.** Files of one folder named only by their size (``1920x1080.jpg``,
  ``5120x2880.png``: KDE Plasma's ``contents/images/``) are one picture: the library keeps
  a landscape one if there is one, the smallest whose long side reaches ``max_side`` (else
  the largest). KDE's ``contents/screenshot.*`` thumbnails are excluded (below), and so is
  ``Name_3840x2160.jpg`` beside ``Name.jpg``; a file reached twice (symlinks) counts once.
* **Excluded pictures.** :data:`DEFAULT_EXCLUDE` names the pictures of the documented Debian
  packages that show one of the six categories (a bottle, a bowl, cups, a can of brushes,
  rendered cylinders):
  unlabelled, they would teach the model that those objects are background. See
  ``docs/photo_sources.md``.

Files whose header gives more than ``max_pixels`` pixels, or that do not decode, are
skipped with a warning, so a decompression bomb or a stray file costs nothing.

The scikit-image, scikit-learn and OpenCV sample photos are the project's real-photo test
images: a library refuses files below their folders (``skimage/data``,
``sklearn/datasets/images``, ``opencv-doc``, OpenCV's ``samples/data``).
"""

from __future__ import annotations

import fnmatch
import logging
import os
import re
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from ...errors import DataError, InputError, describe
from ...validation import check_range
from .appearance import to_linear

__all__ = [
    "PhotoLibrary",
    "srgb8_to_linear",
    "IMAGE_SUFFIXES",
    "DEFAULT_EXCLUDE",
    "DEFAULT_MAX_SIDE",
    "DEFAULT_CACHE_BYTES",
]

log = logging.getLogger(__name__)

#: File suffixes listed (case-insensitive). SVG is not: OpenCV does not rasterise it.
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".bmp", ".tif", ".tiff")
#: Left out by default (fnmatch patterns, matched against every component of a file's path):
#: the pictures of the documented packages that show a target category, Plasma's ColorfulCups
#: (cups), Lomiri's Picture_0B (a bowl), Picture_1A (brushes in a can) and Wine (a bottle),
#: GNOME's licorice-* (rendered short cylinders, like cans or bowls seen from above); and
#: Plasma's ``screenshot.*`` thumbnails (copies of a wallpaper beside it).
DEFAULT_EXCLUDE = (
    "screenshot.*",
    "licorice-*",
    "ColorfulCups",
    "Picture_0B_by_freespace.*",
    "Picture_1A_by_freespace.*",
    "Wine_by_Jakkub_Mede.*",
)
#: Default bound on the long side of a decoded photo, pixels.
DEFAULT_MAX_SIDE = 1024
#: Default bound on the decoded photos kept in memory, bytes (per process).
DEFAULT_CACHE_BYTES = 256 * 2**20
#: Default bound on the pixels a photo's header may declare (Pillow's MAX_IMAGE_PIXELS is 89.5 M).
DEFAULT_MAX_PIXELS = 100_000_000

_VARIANT = re.compile(r"^\d+x\d+$")
_SIZED = re.compile(r"_\d+x\d+$")
_REDUCED = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4), (2, cv2.IMREAD_REDUCED_COLOR_2))

U8 = NDArray[np.uint8]


def _header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file header without decoding the pixels, or None if unreadable."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            w, h = im.size
    except (OSError, UnidentifiedImageError, ValueError, Image.DecompressionBombError):
        return None
    return int(w), int(h)


#: Folders of the project's real-photo test images (scikit-image, scikit-learn, OpenCV samples):
#: consecutive path components; a library refuses any file below them.
_TEST_SET_FOLDERS = (("skimage", "data"), ("sklearn", "datasets", "images"), ("opencv-doc",), ("samples", "data"))


def _in_test_set(path: Path) -> bool:
    parts = tuple(p.lower() for p in Path(os.path.realpath(path)).parts)
    for seq in _TEST_SET_FOLDERS:
        n = len(seq)
        for i in range(len(parts) - n + 1):
            if parts[i : i + n] == seq and (seq != ("samples", "data") or any("opencv" in q for q in parts[:i])):
                return True
    return False


def _excluded(path: Path, patterns: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(part, p) for part in path.parts for p in patterns)


class PhotoLibrary:
    """Photos under some folders, decoded lazily at a bounded size, drawn deterministically.

    Args:
        folders: folders to search recursively (or single image files).
        max_side: long side of a decoded photo is at most this, pixels (>= 16).
        min_side: photos whose long side is smaller (thumbnails, icons) are left out (>= 1).
        cache_bytes: decoded photos kept in memory, at most this many bytes (>= 0; 0 keeps none).
            Each worker process has its own cache.
        exclude: fnmatch patterns; a file is left out when one matches any component of its
            path (folder or file name). Defaults to :data:`DEFAULT_EXCLUDE`.
        max_pixels: photos whose header declares more pixels are left out (decompression bombs).

    Attributes:
        paths: the photos, sorted (tuple of str).

    Raises:
        InputError: for bad arguments, a folder that does not exist, or one that holds the
            project's real-photo test images (scikit-image, scikit-learn, OpenCV samples).

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> _ = cv2.imwrite(os.path.join(d, "a.png"), np.full((40, 60, 3), 128, np.uint8))
        >>> lib = PhotoLibrary([d], min_side=8)
        >>> len(lib), lib.crop(np.random.default_rng(0), (24, 32)).shape
        (1, (24, 32, 3))
    """

    def __init__(
        self,
        folders: Iterable[str | os.PathLike[str]],
        *,
        max_side: int = DEFAULT_MAX_SIDE,
        min_side: int = 256,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
        exclude: Sequence[str] = DEFAULT_EXCLUDE,
        max_pixels: int = DEFAULT_MAX_PIXELS,
    ) -> None:
        if isinstance(folders, (str, os.PathLike)):
            folders = [folders]
        roots = [Path(f) for f in folders]
        check_range("max_side", max_side, 16, 16384, integer=True)
        check_range("min_side", min_side, 1, 16384, integer=True)
        check_range("cache_bytes", cache_bytes, 0, None, integer=True)
        check_range("max_pixels", max_pixels, 1, None, integer=True)
        if isinstance(exclude, str) or not all(isinstance(p, str) for p in exclude):
            raise InputError(f"exclude must be a sequence of fnmatch patterns, got {describe(exclude)}")
        for r in roots:
            if not r.exists():
                raise InputError(f"folders must be existing folders or image files, got {str(r)!r}")
        self.max_side, self.min_side = int(max_side), int(min_side)
        self.cache_bytes, self.max_pixels = int(cache_bytes), int(max_pixels)
        self.exclude = tuple(exclude)
        self.folders = tuple(str(r) for r in roots)
        self.paths: tuple[str, ...] = tuple(self._list(roots))
        self._sizes: dict[str, tuple[int, int]] = {}
        self._cache: OrderedDict[str, U8] = OrderedDict()
        self._cached_bytes = 0
        self._lock = threading.Lock()
        log.info("photo library: %d photos under %s", len(self.paths), ", ".join(self.folders))

    def _list(self, roots: Sequence[Path]) -> list[str]:
        files: set[Path] = set()
        real: set[str] = set()
        for r in roots:
            found = [r] if r.is_file() else sorted(p for p in r.rglob("*") if p.is_file())
            for p in found:
                if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and not _excluded(p, self.exclude):
                    if _in_test_set(p):
                        raise InputError(
                            "folders must not hold the project's real-photo test images (scikit-image, "
                            f"scikit-learn or OpenCV samples), got {str(p)!r}"
                        )
                    target = os.path.realpath(p)
                    if target not in real:  # a symlink or an overlapping folder lists a file once
                        real.add(target)
                        files.add(p)
        by_folder: dict[Path, list[Path]] = {}
        for p in files:
            by_folder.setdefault(p.parent, []).append(p)
        out: list[str] = []
        for folder in sorted(by_folder):
            group = sorted(by_folder[folder])
            sized = [(p, _header_size(p)) for p in group]
            ok = []
            for p, size in sized:
                if size is None:
                    log.warning("%s: not a readable image, skipped", p)
                elif size[0] * size[1] > self.max_pixels:
                    log.warning("%s: %dx%d is more than %d pixels, skipped", p, size[0], size[1], self.max_pixels)
                elif max(size) < self.min_side:
                    log.debug("%s: %dx%d is smaller than min_side %d, skipped", p, *size, self.min_side)
                else:
                    ok.append((p, size))
            variants = [v for v in ok if _VARIANT.match(v[0].stem)]
            if len(variants) > 1:  # resolution variants of one picture: keep one, landscape if there is one
                landscape = [v for v in variants if v[1][0] >= v[1][1]] or variants
                big = [v for v in landscape if max(v[1]) >= self.max_side]
                keep = min(big, key=lambda v: v[1][0] * v[1][1]) if big else max(landscape, key=lambda v: max(v[1]))
                drop = {v[0] for v in variants} - {keep[0]}
                ok = [v for v in ok if v[0] not in drop]
            stems = {p.stem for p, _ in ok}
            # "Name_3840x2160.jpg" beside "Name.jpg" is the same picture again (MATE's Elephants)
            ok = [v for v in ok if not (_SIZED.search(v[0].stem) and _SIZED.sub("", v[0].stem) in stems)]
            out.extend(str(p) for p, _ in ok)
        return sorted(out)

    def __len__(self) -> int:
        return len(self.paths)

    def __repr__(self) -> str:
        return f"PhotoLibrary({len(self.paths)} photos, max_side={self.max_side}, cache_bytes={self.cache_bytes})"

    @property
    def cached_bytes(self) -> int:
        """Bytes of decoded photos now in the cache (<= ``cache_bytes``)."""
        return self._cached_bytes

    def fingerprint(self) -> list[list[str | int]]:
        """[name, bytes] of every photo: changes when the photo set changes (recorded by ``generate``)."""
        out: list[list[str | int]] = []
        for p in self.paths:
            try:
                size = os.stat(p).st_size
            except OSError:
                size = -1
            out.append([os.path.basename(p), int(size)])
        return out

    def load(self, index: int) -> U8:
        """Photo ``index`` as (h, w, 3) uint8 RGB with ``max(h, w) <= max_side`` (read-only, cached).

        Raises:
            IndexError: for an index out of range.
            DataError: naming the file, if it cannot be decoded any more.
        """
        path = self.paths[index]
        with self._lock:
            img = self._cache.get(path)
            if img is not None:
                self._cache.move_to_end(path)
                return img
        img = self._decode(path)
        with self._lock:
            if path not in self._cache and img.nbytes <= self.cache_bytes:
                self._cache[path] = img
                self._cached_bytes += img.nbytes
                while self._cached_bytes > self.cache_bytes:
                    _, old = self._cache.popitem(last=False)
                    self._cached_bytes -= old.nbytes
        return img

    def _decode(self, path: str) -> U8:
        size = self._sizes.get(path) or _header_size(Path(path))
        if size is None:
            raise DataError(f"{path}: cannot read the image header")
        self._sizes[path] = size
        long = max(size)
        flags = cv2.IMREAD_COLOR
        for factor, flag in _REDUCED:  # the largest reduction that still leaves max_side
            if long // factor >= self.max_side:
                flags = flag
                break
        img = cv2.imread(path, flags)
        if img is None or img.ndim != 3 or img.dtype != np.uint8:
            raise DataError(f"{path}: cannot decode the image")
        h, w = img.shape[:2]
        if max(h, w) > self.max_side:
            s = self.max_side / max(h, w)
            img = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        rgb = np.ascontiguousarray(img[..., ::-1])
        rgb.setflags(write=False)
        return rgb

    def _require(self) -> None:
        if not self.paths:
            raise InputError(f"photo folders must hold at least one image, got none under {list(self.folders)}")

    def crop(
        self,
        rng: np.random.Generator,
        size: tuple[int, int],
        scale: tuple[float, float] = (0.15, 1.0),
        flip: bool = True,
    ) -> U8:
        """A random crop of a random photo, resized to ``size``.

        The crop has the aspect ratio of ``size`` and covers a fraction in ``scale`` of the
        largest such crop of the photo (uniform in that fraction's square root, so scales
        are spread evenly); it is mirrored left-right with probability 1/2 when ``flip``.

        Args:
            rng: the generator (4 draws, plus one for the flip).
            size: (height, width) of the result, pixels.
            scale: (min, max) linear fraction in (0, 1].
            flip: allow a left-right mirror.

        Returns:
            (height, width, 3) uint8 RGB.

        Raises:
            InputError: when the library is empty or an argument is bad.
        """
        self._require()
        H, W = size
        check_range("size[0]", H, 1, 16384, integer=True)
        check_range("size[1]", W, 1, 16384, integer=True)
        lo, hi = scale
        check_range("scale[0]", lo, 1e-3, 1.0)
        check_range("scale[1]", hi, lo, 1.0)
        img = self.load(int(rng.integers(len(self.paths))))
        h, w = img.shape[:2]
        full = min(h / H, w / W)  # the largest crop with the target's aspect, in target pixels
        f = float(np.sqrt(rng.uniform(lo * lo, hi * hi)))
        ch, cw = max(1, min(h, round(H * full * f))), max(1, min(w, round(W * full * f)))
        y0 = int(rng.integers(0, h - ch + 1))
        x0 = int(rng.integers(0, w - cw + 1))
        region = img[y0 : y0 + ch, x0 : x0 + cw]
        interp = cv2.INTER_AREA if ch > H else cv2.INTER_LINEAR
        out = np.asarray(cv2.resize(region, (W, H), interpolation=interp), np.uint8)
        if flip and rng.random() < 0.5:
            out = out[:, ::-1]
        return np.ascontiguousarray(out)

    def texture(self, rng: np.random.Generator, size: int = 128, tile: bool = False) -> NDArray[np.float32]:
        """A photo crop as a linear-RGB albedo texture that wraps without a seam.

        The crop is mirrored left-right and appended (u wraps around an object without a
        seam); with ``tile`` also top-bottom (for planes that repeat it in both directions).

        Args:
            rng: the generator.
            size: side of the square crop, pixels.
            tile: mirror in both directions.

        Returns:
            (size, 2 size, 3) float32, or (2 size, 2 size, 3) with ``tile``, linear RGB in [0, 1].
        """
        lin = srgb8_to_linear(self.crop(rng, (size, size), scale=(0.1, 0.6), flip=True))
        lin = np.concatenate([lin, lin[:, ::-1]], axis=1)
        if tile:
            lin = np.concatenate([lin, lin[::-1]], axis=0)
        return lin


#: to_linear of every 8-bit value: a table lookup is ~10x faster than the power per pixel.
_LINEAR = to_linear(np.arange(256, dtype=np.float32) * np.float32(1.0 / 255.0))


def srgb8_to_linear(image: U8) -> NDArray[np.float32]:
    """(..., 3) uint8 sRGB -> float32 linear RGB in [0, 1]; equal to ``to_linear(image / 255)``.

    Example:
        >>> srgb8_to_linear(np.array([[0, 128, 255]], np.uint8)).round(4)
        array([[0.    , 0.2195, 1.    ]], dtype=float32)
    """
    return _LINEAR[image]


_SHARED: dict[tuple[tuple[str, ...], int], PhotoLibrary] = {}
_SHARED_LOCK = threading.Lock()


def shared_library(folders: Sequence[str], max_side: int = DEFAULT_MAX_SIDE) -> PhotoLibrary:
    """One :class:`PhotoLibrary` per process and folder list (the renderer's; listed once, cache kept)."""
    key = (tuple(folders), int(max_side))
    with _SHARED_LOCK:
        lib = _SHARED.get(key)
        if lib is None:
            lib = PhotoLibrary(key[0], max_side=max_side)
            _SHARED[key] = lib
        return lib
