"""Procedural textures and materials of SynthNOCS: colours, stripes, labels with text, noise, wood, cloth.

A texture is a small (h, w, 3) float32 image of *linear* RGB albedo in [0, 1], sampled
bilinearly through the surface's ``uv`` (u wraps around, v is clamped). A
:class:`Material` adds a Blinn-Phong specular lobe, a metallic factor (reflections
tinted by the albedo, less diffuse light) and an emission (screens).

Everything draws from one ``numpy.random.Generator``; nothing touches global state. The
text-like marks are real glyphs drawn with ``cv2.putText`` (Hershey fonts, no font files).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ...errors import InputError, describe

__all__ = [
    "Material",
    "pick",
    "to_linear",
    "random_color",
    "solid",
    "stripes",
    "checker",
    "dots",
    "value_noise",
    "noise_texture",
    "label",
    "wood",
    "cloth",
    "tiles",
    "marble",
    "keyboard",
    "display",
    "wall",
    "object_texture",
    "sample_texture",
]

F32 = NDArray[np.float32]


@dataclass(frozen=True, eq=False)
class Material:
    """The look of one part of an object or of a background surface.

    Attributes:
        texture: (h, w, 3) float32 linear RGB albedo in [0, 1].
        specular: Blinn-Phong specular weight in [0, 1].
        shininess: Blinn-Phong exponent (> 0); higher is a sharper highlight.
        metallic: in [0, 1]; 1 reflects the environment tinted by the albedo and has
            little diffuse light (cans, silver laptops).
        emission: in [0, 1], light emitted in the albedo's colour (screens).
        wrap_v: repeat the texture along ``v`` too (seamless photo tiles on the room's
            planes); False clamps ``v`` as the procedural textures expect.
    """

    texture: F32
    specular: float = 0.2
    shininess: float = 32.0
    metallic: float = 0.0
    emission: float = 0.0
    wrap_v: bool = False

    def __post_init__(self) -> None:
        t = self.texture
        if not isinstance(t, np.ndarray) or t.ndim != 3 or t.shape[2] != 3 or t.dtype != np.float32:
            raise InputError(f"texture must be (h, w, 3) float32, got {describe(t)}")


def to_linear(srgb: NDArray[np.floating]) -> NDArray[np.float32]:
    """SRGB in [0, 1] -> linear RGB (gamma 2.2 approximation).

    Example:
        >>> to_linear(np.array([1.0, 0.5, 0.0])).round(4)
        array([1.    , 0.2176, 0.    ], dtype=float32)
    """
    return np.power(np.clip(np.asarray(srgb, dtype=np.float32), 0.0, 1.0), np.float32(2.2))


def pick(rng: np.random.Generator, options: Sequence[str], p: Sequence[float] | None = None) -> str:
    """One of ``options``, with probabilities ``p`` (relative weights; uniform when None).

    Uses a single ``rng.random()`` draw (``Generator.choice`` with ``p`` is slow for this).

    Example:
        >>> pick(np.random.default_rng(0), ["a", "b"], [0.0, 1.0])
        'b'
    """
    w = [1.0] * len(options) if p is None else [float(x) for x in p]
    x = rng.random() * sum(w)
    for option, wi in zip(options, w, strict=True):
        if x < wi:
            return str(option)
        x -= wi
    return str(options[-1])


def random_color(rng: np.random.Generator, kind: str = "any") -> NDArray[np.float32]:
    """A random sRGB colour in [0, 1]^3.

    Args:
        rng: the generator.
        kind: "any" (vivid or muted hues, greys, black and white), "vivid", "neutral"
            (greys, black, white, beige), "dark", "light", "wood", "metal".

    Returns:
        (3,) float32 sRGB.
    """
    if kind == "any":
        kind = pick(rng, ["vivid", "muted", "neutral", "dark", "light"], [0.3, 0.25, 0.2, 0.1, 0.15])
    if kind == "vivid":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.55, 1.0), rng.uniform(0.5, 1.0)
    elif kind == "muted":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.15, 0.55), rng.uniform(0.3, 0.9)
    elif kind == "neutral":
        h, s = rng.uniform(0.05, 0.15), rng.uniform(0.0, 0.15)
        v = rng.uniform(0.1, 0.3) if rng.random() < 0.5 else rng.uniform(0.4, 0.95)
    elif kind == "dark":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.6), rng.uniform(0.08, 0.28)
    elif kind == "light":
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.3), rng.uniform(0.8, 1.0)
    elif kind == "wood":
        h, s, v = rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.75), rng.uniform(0.3, 0.85)
    elif kind == "metal":
        h, s, v = rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.12), rng.uniform(0.55, 0.95)
    else:
        raise InputError(f"kind must be one of any, vivid, muted, neutral, dark, light, wood, metal; got {kind!r}")
    return _hsv_to_rgb(float(h), float(s), float(v))


def _hsv_to_rgb(h: float, s: float, v: float) -> NDArray[np.float32]:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return np.array(rgb, dtype=np.float32)


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int, octaves: int = 3) -> F32:
    """Smooth tileable-ish noise in [0, 1]: random grids upsampled bicubically, summed over octaves.

    Args:
        rng: the generator.
        shape: (h, w) of the result.
        cells: grid cells across the first octave (>= 1).
        octaves: number of octaves, each twice as fine and half as strong.

    Returns:
        (h, w) float32 in [0, 1].
    """
    h, w = shape
    out = np.zeros((h, w), dtype=np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        n = max(1, cells * (2**o))
        gh, gw = max(2, round(n * h / max(h, w))) + 1, max(2, round(n * w / max(h, w))) + 1
        g = rng.random((gh, gw), dtype=np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
    out /= total
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / (hi - lo) if hi > lo else np.zeros_like(out)


def _mix(c1: NDArray[np.float32], c2: NDArray[np.float32], t: F32) -> F32:
    return (c1[None, None, :] * (1.0 - t[..., None]) + c2[None, None, :] * t[..., None]).astype(np.float32)


def solid(color: NDArray[np.float32], rng: np.random.Generator, variation: float = 0.06) -> F32:
    """A colour with faint low-frequency variation (sRGB in, linear out); (32, 32, 3)."""
    n = value_noise(rng, (32, 32), 2, 2) - 0.5
    return to_linear(color[None, None, :] * (1.0 + variation * n[..., None]))


def stripes(c1: NDArray[np.float32], c2: NDArray[np.float32], rng: np.random.Generator, along: str = "v") -> F32:
    """Bands of two colours, across ``v`` (rings on a revolved body) or ``u`` (vertical lines)."""
    n = int(rng.integers(2, 12))
    duty = rng.uniform(0.2, 0.8)
    soft = rng.uniform(0.0, 0.08)
    x = np.linspace(0.0, n, 128, endpoint=False) % 1.0
    t = np.clip((x - duty) / max(soft, 1e-3) + 0.5, 0.0, 1.0) if soft > 0 else (x >= duty).astype(np.float64)
    t32 = np.asarray(t, dtype=np.float32)
    img: F32 = np.repeat(t32[:, None], 8, axis=1) if along == "v" else np.repeat(t32[None, :], 8, axis=0)
    return to_linear(_mix(c1, c2, img))


def checker(c1: NDArray[np.float32], c2: NDArray[np.float32], rng: np.random.Generator) -> F32:
    """A checkerboard of 2-8 squares per side; (64, 64, 3)."""
    n = int(rng.integers(2, 9))
    i = np.arange(64) * n // 64
    t = ((i[:, None] + i[None, :]) % 2).astype(np.float32)
    return to_linear(_mix(c1, c2, t))


def dots(c1: NDArray[np.float32], c2: NDArray[np.float32], rng: np.random.Generator) -> F32:
    """Polka dots of colour ``c2`` on ``c1``; (128, 128, 3)."""
    img = np.zeros((128, 128), np.uint8)
    n = int(rng.integers(4, 10))
    r = int(rng.integers(3, max(4, 64 // n)))
    for i in range(n):
        for j in range(n):
            cx = int((j + 0.5 + 0.5 * (i % 2)) * 128 / n) % 128
            cv2.circle(img, (cx, int((i + 0.5) * 128 / n)), r, 255, -1, cv2.LINE_AA)
    return to_linear(_mix(c1, c2, img.astype(np.float32) * np.float32(1.0 / 255.0)))


def noise_texture(c1: NDArray[np.float32], c2: NDArray[np.float32], rng: np.random.Generator) -> F32:
    """Blotchy two-colour value noise (camouflage, speckled ceramic, granite); (128, 128, 3)."""
    n = value_noise(rng, (128, 128), int(rng.integers(2, 10)), 4)
    if rng.random() < 0.5:
        n = np.clip((n - 0.5) * rng.uniform(2.0, 8.0) + 0.5, 0.0, 1.0)
    return to_linear(_mix(c1, c2, n))


_GLYPHS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789abcdefghijklmnopqrstuvwxyz%&+-"
_FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_SCRIPT_SIMPLEX,
    cv2.FONT_HERSHEY_PLAIN,
)


def _random_text(rng: np.random.Generator, n: int) -> str:
    return "".join(_GLYPHS[int(i)] for i in rng.integers(0, len(_GLYPHS), n))


def label(base: NDArray[np.float32], rng: np.random.Generator, shape: tuple[int, int] = (128, 256)) -> F32:
    """A printed label: colour blocks, words of random glyphs, a barcode, a round logo.

    Args:
        base: (3,) sRGB background colour.
        rng: the generator.
        shape: (h, w) of the texture; u (the width) wraps around the object.

    Returns:
        (h, w, 3) float32 linear RGB.
    """
    h, w = shape
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _u8(base)
    for _ in range(int(rng.integers(0, 3))):  # colour bands / blocks
        y0 = int(rng.integers(0, h - 4))
        y1 = min(h, y0 + int(rng.integers(4, max(5, h // 2))))
        x0, x1 = (0, w) if rng.random() < 0.6 else sorted(int(x) for x in rng.integers(0, w, 2))
        img[y0:y1, x0 : x1 + 1] = _u8(random_color(rng))
    ink = random_color(rng, "dark") if float(base.mean()) > 0.45 else random_color(rng, "light")
    for _ in range(int(rng.integers(1, 5))):  # words
        font = _FONTS[int(rng.integers(0, len(_FONTS)))]
        scale = float(rng.uniform(0.3, 1.3)) * h / 128
        text = _random_text(rng, int(rng.integers(2, 10)))
        org = (int(rng.integers(0, w * 3 // 4)), int(rng.integers(h // 6, h)))
        color = _color_tuple(ink if rng.random() < 0.7 else random_color(rng))
        cv2.putText(img, text, org, font, scale, color, int(rng.integers(1, 3)), cv2.LINE_AA)
    if rng.random() < 0.4:  # barcode
        x0, y0 = int(rng.integers(0, w - 40)), int(rng.integers(0, h - 30))
        bars = rng.random(24) < 0.5
        bw = int(rng.integers(1, 3))
        img[y0 : y0 + 25, x0 : x0 + 24 * bw + 6] = 255
        for i in np.flatnonzero(bars):
            img[y0 + 2 : y0 + 23, x0 + 3 + i * bw : x0 + 3 + (i + 1) * bw] = 12
    if rng.random() < 0.5:  # round logo
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(6, max(7, h // 3))), _color_tuple(random_color(rng)), -1, cv2.LINE_AA)
    return to_linear(img.astype(np.float32) * np.float32(1.0 / 255.0))


def _u8(color: NDArray[np.float32]) -> NDArray[np.uint8]:
    return np.clip(np.rint(np.asarray(color, np.float32) * 255.0), 0, 255).astype(np.uint8)


def _color_tuple(color: NDArray[np.float32]) -> tuple[int, int, int]:
    c = _u8(color)
    return int(c[0]), int(c[1]), int(c[2])


def wood(rng: np.random.Generator, shape: tuple[int, int] = (256, 256)) -> F32:
    """Wood grain: warped rings along one axis, in two wood tones; planks when lucky."""
    h, w = shape
    c1 = random_color(rng, "wood")
    c2 = c1 * np.float32(rng.uniform(0.55, 0.85))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    warp = value_noise(rng, shape, 3, 3) * rng.uniform(4.0, 14.0)
    rings = np.sin((yy / h * rng.uniform(12, 40) + warp) * np.pi) * 0.5 + 0.5
    fine = value_noise(rng, shape, 24, 2)
    t = np.clip(0.65 * rings**2 + 0.35 * fine, 0.0, 1.0).astype(np.float32)
    img = _mix(c1, c2, t)
    if rng.random() < 0.5:  # planks: a dark seam and a tone shift per plank
        n = int(rng.integers(2, 6))
        for i in range(n):
            y0, y1 = i * h // n, (i + 1) * h // n
            img[y0:y1] *= np.float32(rng.uniform(0.85, 1.12))
            img[y0 : y0 + 1] *= np.float32(0.5)
    return to_linear(img)


def cloth(rng: np.random.Generator, shape: tuple[int, int] = (128, 128)) -> F32:
    """Woven cloth: a fine weave, a tartan or gingham check, or a plain felt."""
    h, w = shape
    c1 = random_color(rng)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    period = rng.uniform(2.0, 5.0)
    weave = (0.5 + 0.25 * np.sin(xx * 2 * np.pi / period) * np.sin(yy * 2 * np.pi / period)).astype(np.float32)
    kind = rng.random()
    if kind < 0.4:  # gingham / tartan
        c2 = random_color(rng)
        n = int(rng.integers(3, 10))
        bx = ((xx * n / w) % 1.0 < 0.5).astype(np.float32)
        by = ((yy * n / h) % 1.0 < 0.5).astype(np.float32)
        img = _mix(c1, c2, 0.5 * (bx + by))
    else:
        img = _mix(c1, c1 * np.float32(0.8), value_noise(rng, shape, 6, 3))
    img *= (0.8 + 0.4 * weave)[..., None]
    return to_linear(img)


def tiles(rng: np.random.Generator, shape: tuple[int, int] = (128, 128)) -> F32:
    """Square tiles with grout lines (floors, kitchen tables)."""
    h, w = shape
    c1 = random_color(rng, pick(rng, ["neutral", "light", "muted"]))
    grout = c1 * np.float32(rng.uniform(0.4, 0.8))
    n = int(rng.integers(1, 4))
    img = np.asarray(cv2.resize(noise_texture(c1, c1 * np.float32(0.85), rng), (w, h)), np.float32)
    g = to_linear(grout)
    for i in range(n + 1):
        p = min(h - 2, i * h // n)
        img[p : p + 2] = g
        img[:, p : p + 2] = g
    return img.astype(np.float32)


def marble(rng: np.random.Generator, shape: tuple[int, int] = (256, 256)) -> F32:
    """Marble / stone: veins from a sine of warped noise."""
    h, w = shape
    c1 = random_color(rng, pick(rng, ["light", "neutral", "dark"]))
    c2 = random_color(rng, "neutral")
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    n = value_noise(rng, shape, 4, 4)
    v = np.abs(np.sin((xx / w * rng.uniform(2, 6) + n * rng.uniform(3, 8)) * np.pi)) ** rng.uniform(0.2, 0.6)
    return to_linear(_mix(c2, c1, v.astype(np.float32)))


def keyboard(rng: np.random.Generator, base: NDArray[np.float32]) -> F32:
    """A laptop's top deck seen from above: key grid and touchpad (u along x, v along z, back to front)."""
    h, w = 128, 192
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    key = random_color(rng, "dark") if rng.random() < 0.75 else base * np.float32(0.8)
    rows, cols = 6, 14
    x0, x1, y0, y1 = int(w * 0.06), int(w * 0.94), int(h * 0.08), int(h * 0.55)
    kw, kh = (x1 - x0) / cols, (y1 - y0) / rows
    for r in range(rows):
        for c in range(cols):
            xa, ya = int(x0 + c * kw + 1), int(y0 + r * kh + 1)
            img[ya : int(ya + kh - 2), xa : int(xa + kw - 2)] = key
    tx0, tx1 = int(w * 0.36), int(w * 0.64)
    img[int(h * 0.62) : int(h * 0.92), tx0:tx1] = base * np.float32(rng.uniform(0.85, 0.95))
    return to_linear(img)


def display(rng: np.random.Generator) -> F32:
    """A laptop display: a bezel around a dark screen or one showing windows."""
    h, w = 128, 192
    bezel = random_color(rng, "dark")
    img = np.empty((h, w, 3), np.float32)
    img[:] = bezel
    b = int(rng.integers(4, 12))
    if rng.random() < 0.4:
        img[b : h - b, b : w - b] = np.float32(rng.uniform(0.01, 0.05))
    else:
        img[b : h - b, b : w - b] = random_color(rng)
        for _ in range(int(rng.integers(1, 6))):
            xa, xb = sorted(int(x) for x in rng.integers(b, w - b, 2))
            ya, yb = sorted(int(y) for y in rng.integers(b, h - b, 2))
            img[ya:yb, xa:xb] = random_color(rng, pick(rng, ["light", "any"]))
            img[ya : min(yb, ya + 4), xa:xb] = random_color(rng)
    return to_linear(img)


def wall(rng: np.random.Generator, shape: tuple[int, int] = (256, 256)) -> F32:
    """A wall: paint (plain, noisy or striped wallpaper) with posters, frames and shelves as clutter."""
    h, w = shape
    c1 = random_color(rng, pick(rng, ["light", "muted"], [0.6, 0.4]))
    c1 = np.maximum(c1, np.float32(0.45) * c1.max() / max(float(c1.max()), 1e-6)).astype(np.float32)
    if float(c1.max()) < 0.5:
        c1 = (c1 * np.float32(0.5 / max(float(c1.max()), 0.05))).astype(np.float32)
    if rng.random() < 0.25:
        img = cv2.resize(stripes(c1, c1 * np.float32(rng.uniform(0.8, 0.95)), rng, "u"), (w, h))
    else:
        img = cv2.resize(solid(c1, rng, 0.15), (w, h))
    for _ in range(int(rng.integers(0, 5))):
        xa = int(rng.integers(0, w - 16))
        ya = int(rng.integers(0, h - 16))
        pw, ph = int(rng.integers(12, w // 3)), int(rng.integers(12, h // 3))
        kind = rng.random()
        if kind < 0.5:  # poster / picture
            poster = cv2.resize(label(random_color(rng), rng, (64, 64)), (pw, ph))
            img[ya : ya + ph, xa : xa + pw] = poster[: h - ya, : w - xa]
        elif kind < 0.8:  # shelf with things
            img[ya : ya + 4, xa : xa + pw] = to_linear(random_color(rng, "wood"))
            x = xa
            while x < xa + pw - 4:
                bw = int(rng.integers(3, 10))
                bh = int(rng.integers(6, 30))
                img[max(0, ya - bh) : ya, x : x + bw] = to_linear(random_color(rng))
                x += bw + int(rng.integers(0, 4))
        else:  # window / door frame
            img[ya : ya + ph, xa : xa + pw] = to_linear(random_color(rng, pick(rng, ["light", "dark"])))
    return img.astype(np.float32)


def object_texture(rng: np.random.Generator, base: NDArray[np.float32] | None = None, allow_label: bool = True) -> F32:
    """A random texture for an object part: solid, stripes, checker, dots, noise or a label.

    Args:
        rng: the generator.
        base: (3,) sRGB main colour, or None for a random one.
        allow_label: whether a printed label with text may be chosen.
    """
    c1 = random_color(rng) if base is None else base
    c2 = random_color(rng)
    kinds = ["solid", "stripes", "checker", "dots", "noise", "label"]
    p = np.array([0.38, 0.14, 0.05, 0.07, 0.14, 0.22])
    if not allow_label:
        p[-1] = 0.0
    kind = pick(rng, kinds, p.tolist())
    if kind == "solid":
        return solid(c1, rng)
    if kind == "stripes":
        return stripes(c1, c2, rng, pick(rng, ["u", "v"]))
    if kind == "checker":
        return checker(c1, c2, rng)
    if kind == "dots":
        return dots(c1, c2, rng)
    if kind == "noise":
        return noise_texture(c1, c2, rng)
    return label(c1, rng)


def sample_texture(texture: F32, u: NDArray[np.floating], v: NDArray[np.floating], wrap_v: bool = False) -> F32:
    """Bilinear lookup of a texture at ``uv``; u wraps around, v is clamped (or wraps with ``wrap_v``).

    Args:
        texture: (h, w, 3) float32.
        u: (P,) texture coordinate along the width; wraps around (period 1).
        v: (P,) texture coordinate along the height, in [0, 1] (row 0 at v = 0); clamped,
            or wrapped around (period 1) with ``wrap_v``.
        wrap_v: wrap ``v`` instead of clamping it.

    Returns:
        (P, 3) float32 values.

    Example:
        >>> tex = np.zeros((2, 2, 3), np.float32); tex[:, 1] = 1.0
        >>> sample_texture(tex, np.array([0.75]), np.array([0.5]))
        array([[1., 1., 1.]], dtype=float32)
    """
    h, w = texture.shape[:2]
    n = len(u)
    if n == 0:
        return np.zeros((0, 3), np.float32)
    cols = 1024
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = (np.asarray(u) % 1.0) * w - 0.5
    if wrap_v:
        my[:n] = (np.asarray(v) % 1.0) * h - 0.5
    else:
        my[:n] = np.clip(np.asarray(v) * h - 0.5, 0.0, h - 1.0)
    out = cv2.remap(
        texture, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP
    )
    return np.asarray(out, np.float32).reshape(-1, 3)[:n]
