"""Cuboid prototypes and the bank of all categories' vertices and vertex features.

A prototype is one cuboid per category (shared/PAPER_NOTES.md A): the category's mean
size sets its aspect, its surface is sampled by six regular grids (the official
``meshify``, A.1), and it is centred at the origin and scaled to a unit box diagonal
(the normalised NOCS object frame, y up). :class:`PrototypeBank` holds every category's
prototype, its mean scale in metres (A.2) and one learned D-dim feature per vertex
(A.3) in one padded array with a validity mask.

This module imports numpy only (no torch): a model file embeds a bank through
:meth:`PrototypeBank.to_state` / :meth:`PrototypeBank.from_state`.

Grid layout (A.1), pinned by the tests because vertex indices must line up with
trained features: the six grids come in the order z=min, z=max (x fastest, then y),
y=min, y=max (x fastest, then z), x=min, x=max (y fastest, then z). Vertices on shared
edges and corners are duplicated, one copy per grid. A cell (m, n) of a grid with row
length L (m the slow index, n the fast one) gives the two triangles
``(mL+n, mL+n+1, (m+1)L+n)`` and ``((m+1)L+n+1, mL+n+1, (m+1)L+n)``, in that order, cells
in row-major order.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._io import atomic_write
from .errors import InputError, ModelError, describe
from .types import CATEGORIES, F64
from .validation import as_int_array, as_size, check_range

__all__ = [
    "NOCS_MEAN_SIZES_MM",
    "NOCS_MEAN_SCALES_M",
    "GRID_FIXED_AXIS",
    "GRID_FIXED_SIDE",
    "GRID_FAST_AXIS",
    "GRID_SLOW_AXIS",
    "meshify",
    "CuboidPrototype",
    "PrototypeBank",
]

#: Mean sizes x, y, z in millimetres of the six NOCS categories; the official ``UniDP.prior``
#: (shared/PAPER_NOTES.md A.2). lightproto uses them as the cuboid aspect ratios.
NOCS_MEAN_SIZES_MM: dict[str, tuple[float, float, float]] = {
    "bottle": (87.0, 220.0, 89.0),
    "bowl": (165.0, 80.0, 165.0),
    "camera": (88.0, 128.0, 156.0),
    "can": (68.0, 146.0, 72.0),
    "laptop": (346.0, 200.0, 335.0),
    "mug": (146.0, 83.0, 114.0),
}

#: Mean scales (metric box diagonals) in metres, the norms of :data:`NOCS_MEAN_SIZES_MM` / 1000
#: as rounded in the official code (PAPER_NOTES A.2, ``mean_real_scales``).
NOCS_MEAN_SCALES_M: dict[str, float] = {
    "bottle": 0.25276,
    "bowl": 0.24668,
    "camera": 0.22015,
    "can": 0.17642,
    "laptop": 0.52148,
    "mug": 0.20298,
}

#: Per grid g = 0..5 (z=min, z=max, y=min, y=max, x=min, x=max): the axis the grid is
#: perpendicular to, whether it lies on the max side, and its fast (column) and slow (row) axes.
GRID_FIXED_AXIS: tuple[int, ...] = (2, 2, 1, 1, 0, 0)
GRID_FIXED_SIDE: tuple[int, ...] = (0, 1, 0, 1, 0, 1)
GRID_FAST_AXIS: tuple[int, ...] = (0, 0, 0, 0, 1, 1)
GRID_SLOW_AXIS: tuple[int, ...] = (1, 1, 2, 2, 2, 2)

_STATE_FORMAT = "lightproto.PrototypeBank"
_STATE_VERSION = 1


def _grid_counts(size: F64, n_vertices: int) -> tuple[int, int, int]:
    """Samples per axis of ``meshify``: ``int(extent / e + 1)`` with ``e = sqrt(A / N)``.

    The operations follow the official code's order (A.1) so that the integer parts agree.
    """
    w, h, d = (float(s) for s in size)
    total_area = (w * h + h * d + w * d) * 2
    mesh_size = total_area / (n_vertices * 2)
    edge_length = (mesh_size * 2) ** 0.5
    return int(w / edge_length + 1), int(h / edge_length + 1), int(d / edge_length + 1)


def _grid_faces(row_length: int, rows: int, base: int) -> NDArray[np.int64]:
    """(2 (rows-1)(row_length-1), 3) triangles of one planar grid, in the A.1 order."""
    m, n = np.meshgrid(np.arange(rows - 1), np.arange(row_length - 1), indexing="ij")
    a = (m * row_length + n).reshape(-1)
    b, c = a + 1, a + row_length
    d = c + 1
    tri = np.stack([np.stack([a, b, c], axis=1), np.stack([d, b, c], axis=1)], axis=1)
    return tri.reshape(-1, 3).astype(np.int64) + base


def _cuboid_grids(low: F64, high: F64, counts: Sequence[int]) -> tuple[F64, NDArray[np.int64]]:
    """Vertices and faces of the six grids of a box ``[low, high]`` with ``counts`` samples per axis."""
    samples = [low[k] + np.linspace(0.0, high[k] - low[k], int(counts[k])) for k in range(3)]
    verts: list[F64] = []
    faces: list[NDArray[np.int64]] = []
    base = 0
    for g in range(6):
        fixed, fast, slow = GRID_FIXED_AXIS[g], GRID_FAST_AXIS[g], GRID_SLOW_AXIS[g]
        ff, ss = np.meshgrid(samples[fast], samples[slow])  # (rows, row_length), fast along columns
        v = np.empty((ff.size, 3))
        v[:, fast] = ff.reshape(-1)
        v[:, slow] = ss.reshape(-1)
        v[:, fixed] = samples[fixed][-1] if GRID_FIXED_SIDE[g] else samples[fixed][0]
        verts.append(v)
        faces.append(_grid_faces(len(samples[fast]), len(samples[slow]), base))
        base += v.shape[0]
    return np.concatenate(verts), np.concatenate(faces)


def meshify(size: ArrayLike, n_vertices: int = 1000) -> tuple[F64, NDArray[np.int64], tuple[int, int, int]]:
    """Sample the surface of a centred box regularly, as the official ``meshify`` (PAPER_NOTES A.1).

    The box spans ``+-size / 2``. With the total area ``A`` the edge length is
    ``e = sqrt(A / n_vertices)`` and each axis gets ``int(extent / e + 1)`` samples;
    the six faces are independent grids (edge vertices duplicated), in the module's
    grid order. The result is *not* normalised.

    Args:
        size: (3,) float, box extents along x, y, z (any unit), all > 0.
        n_vertices: the target vertex count N (the result has about N, see A.1).

    Returns:
        vertices: (V, 3) float64, same unit as ``size``, V = 2 (nx ny + nx nz + ny nz).
        faces: (F, 3) int64 vertex indices, F = 4 [(nx-1)(ny-1) + (nx-1)(nz-1) + (ny-1)(nz-1)].
        counts: (nx, ny, nz) samples per axis.

    Raises:
        InputError: if ``size`` is not 3 positive finite numbers, ``n_vertices`` < 8, or an
            axis gets fewer than 2 samples (a box too flat for ``n_vertices``).

    Example:
        >>> v, f, counts = meshify([87.0, 220.0, 89.0])
        >>> counts, v.shape, f.shape
        ((10, 23, 10), (1120, 3), (1908, 3))
    """
    s = as_size(size, "size")
    check_range("n_vertices", n_vertices, 8, None, integer=True)
    counts = _grid_counts(s, int(n_vertices))
    if min(counts) < 2:
        raise InputError(
            f"size must give at least 2 samples per axis with n_vertices={n_vertices}, "
            f"got {counts} for size {s.tolist()}; use a thicker box or more vertices"
        )
    half = s / 2.0
    verts, faces = _cuboid_grids(-half, half, counts)
    return verts, faces, counts


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CuboidPrototype:
    """The cuboid prototype of one category, in the normalised NOCS object frame.

    Build it with :meth:`from_size`; the constructor checks that the arrays form the
    A.1 grid layout (the rasterizer relies on it).

    Attributes:
        category: category name.
        vertices: (V, 3) float64 on the box surface, centred, unit box diagonal
            (normalised units), six grids with duplicated edge vertices.
        faces: (F, 3) int64 vertex indices, two triangles per grid cell (module docstring).
        grid_shape: (nx, ny, nz) samples per axis.
        mean_scale: the category's mean scale (metric box diagonal) in metres.
        extents: (3,) float64 box extents along x, y, z, ``2 max |v|``; norm 1 (derived).
        axis_samples: three (n_k,) float64 arrays, the sample coordinates per axis (derived).

    Example:
        >>> p = CuboidPrototype.from_size("bottle", [87.0, 220.0, 89.0], 0.25276)
        >>> p.num_vertices, p.num_faces, p.grid_shape
        (1120, 1908, (10, 23, 10))
        >>> round(float(np.linalg.norm(p.extents)), 12)
        1.0
    """

    category: str
    vertices: F64
    faces: NDArray[np.int64]
    grid_shape: tuple[int, int, int]
    mean_scale: float
    extents: F64 = field(init=False)
    axis_samples: tuple[F64, F64, F64] = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.category, str) or not self.category:
            raise InputError(f"category must be a non-empty str, got {describe(self.category)}")
        check_range("mean_scale", self.mean_scale, 0.0, None, low_open=True)
        if not math.isfinite(float(self.mean_scale)):
            raise InputError(f"mean_scale must be finite, got {self.mean_scale}")
        counts = tuple(int(c) for c in np.asarray(self.grid_shape).reshape(-1))
        if len(counts) != 3 or min(counts) < 2:
            raise InputError(f"grid_shape must be 3 integers >= 2, got {self.grid_shape}")
        v = np.array(self.vertices, dtype=np.float64)
        f = np.array(self.faces, dtype=np.int64)
        nx, ny, nz = counts
        n_v = 2 * (nx * ny + nx * nz + ny * nz)
        n_f = 4 * ((nx - 1) * (ny - 1) + (nx - 1) * (nz - 1) + (ny - 1) * (nz - 1))
        if v.shape != (n_v, 3) or not np.isfinite(v).all():
            raise InputError(f"vertices must be finite ({n_v}, 3) for grid_shape {counts}, got {describe(v)}")
        if f.shape != (n_f, 3):
            raise InputError(f"faces must be ({n_f}, 3) for grid_shape {counts}, got {describe(f)}")
        extents = 2.0 * np.abs(v).max(axis=0)
        if not (extents > 0).all():
            raise InputError(f"vertices must span a box of positive extents, got {extents.tolist()}")
        ref_v, ref_f = _cuboid_grids(-extents / 2.0, extents / 2.0, counts)
        if not np.array_equal(ref_f, f):
            raise InputError("faces must follow the meshify grid layout (PAPER_NOTES A.1), got another triangulation")
        if not np.allclose(ref_v, v, rtol=0.0, atol=1e-9):
            raise InputError("vertices must follow the meshify grid layout (PAPER_NOTES A.1), got other positions")
        object.__setattr__(self, "vertices", _readonly(v))
        object.__setattr__(self, "faces", _readonly(f))
        object.__setattr__(self, "grid_shape", counts)
        object.__setattr__(self, "mean_scale", float(self.mean_scale))
        object.__setattr__(self, "extents", _readonly(extents))
        samples = tuple(_readonly(np.unique(v[:, k])) for k in range(3))
        if tuple(len(s) for s in samples) != counts:
            raise InputError(f"vertices must take {counts} distinct values per axis, got {[len(s) for s in samples]}")
        object.__setattr__(self, "axis_samples", samples)

    @classmethod
    def from_size(cls, category: str, size: ArrayLike, mean_scale: float, n_vertices: int = 1000) -> CuboidPrototype:
        """The prototype of a category from its mean size: :func:`meshify`, then unit diagonal.

        The vertices are divided by ``||2 max |v| ||`` (the box diagonal), as the official
        ``generate_mean_mesh`` does, so only the aspect ratio of ``size`` matters.

        Args:
            category: category name.
            size: (3,) mean extents along x, y, z, any unit (e.g. the mm table of A.2).
            mean_scale: the category's mean scale in metres (metric box diagonal), > 0.
            n_vertices: target vertex count (default 1000, as the paper).

        Raises:
            InputError: on a bad size, scale or vertex count (see :func:`meshify`).
        """
        verts, faces, counts = meshify(size, n_vertices)
        extent = 2.0 * np.amax(np.abs(verts), axis=0)
        verts = verts / np.linalg.norm(extent)
        return cls(category, verts, faces, counts, mean_scale)

    @property
    def num_vertices(self) -> int:
        """V, the number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        """F, the number of triangles."""
        return int(self.faces.shape[0])

    @property
    def grid_vertex_offsets(self) -> NDArray[np.int64]:
        """(7,) int64: grid g's vertices are ``offsets[g] : offsets[g + 1]``."""
        nx, ny, nz = self.grid_shape
        per = [nx * ny, nx * ny, nx * nz, nx * nz, ny * nz, ny * nz]
        return np.concatenate([[0], np.cumsum(per)]).astype(np.int64)

    @property
    def grid_face_offsets(self) -> NDArray[np.int64]:
        """(7,) int64: grid g's triangles are ``offsets[g] : offsets[g + 1]``."""
        nx, ny, nz = self.grid_shape
        a, b, c = 2 * (nx - 1) * (ny - 1), 2 * (nx - 1) * (nz - 1), 2 * (ny - 1) * (nz - 1)
        return np.concatenate([[0], np.cumsum([a, a, b, b, c, c])]).astype(np.int64)

    @property
    def vertex_grid(self) -> NDArray[np.int64]:
        """(V,) int64, the grid 0..5 each vertex belongs to."""
        return np.repeat(np.arange(6), np.diff(self.grid_vertex_offsets)).astype(np.int64)

    @property
    def face_grid(self) -> NDArray[np.int64]:
        """(F,) int64, the grid 0..5 each triangle lies on."""
        return np.repeat(np.arange(6), np.diff(self.grid_face_offsets)).astype(np.int64)

    def vertex_faces(self) -> NDArray[np.int64]:
        """Face membership: (V, 6) int64, the triangles containing each vertex, padded with -1.

        A grid vertex belongs to 1 to 6 triangles of its own grid (none of another grid,
        since edge vertices are duplicated).

        Example:
            >>> p = CuboidPrototype.from_size("cube", [1.0, 1.0, 1.0], 1.0, n_vertices=100)
            >>> p.vertex_faces()[0].tolist()  # a grid corner has one triangle
            [0, -1, -1, -1, -1, -1]
        """
        v = self.faces.reshape(-1)
        f = np.repeat(np.arange(self.num_faces), 3)
        order = np.argsort(v, kind="stable")
        v, f = v[order], f[order]
        counts = np.bincount(v, minlength=self.num_vertices)
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(v.size) - start[v]
        out = np.full((self.num_vertices, 6), -1, dtype=np.int64)
        out[v, slot] = f
        return out


@dataclass(frozen=True, eq=False)
class PrototypeBank:
    """All categories' prototypes and vertex features, padded to one array.

    Build it with :meth:`default` (the six NOCS categories), :meth:`from_sizes` (your own
    categories), :meth:`load` or :meth:`from_state`. Arrays are read-only; a trained bank
    is a new bank: :meth:`with_features`.

    Attributes:
        categories: ordered category names; index = 0-based category id.
        prototypes: one :class:`CuboidPrototype` per category, same order.
        features: (C, Vmax, D) float32 vertex features; valid slots unit L2 norm,
            padded slots zero.
        valid: (C, Vmax) bool, True for real vertices (derived).
        vertices_padded: (C, Vmax, 3) float64 prototype vertices, normalised units;
            padded slots -1 as in the official code (derived; mask with ``valid``).
        faces_padded: (C, Fmax, 3) int64 triangles, padded with -1 (derived).
        num_vertices: (C,) int64 vertex counts (derived).
        num_faces: (C,) int64 triangle counts (derived).
        extents: (C, 3) float64 normalised box extents (unit norm) (derived).
        mean_scales: (C,) float64 metres (derived).
        grid_shapes: (C, 3) int64 samples per axis (derived).
        grid_vertex_offsets: (C, 7) int64, grid g of category c holds vertices
            ``[c, g] : [c, g + 1]`` (derived).
        grid_face_offsets: (C, 7) int64, the same for triangles (derived).
        axis_origin: (C, 3) float64, the first sample coordinate per axis (-extent / 2) (derived).
        axis_step: (C, 3) float64, the sample spacing per axis (derived).

    Example:
        >>> bank = PrototypeBank.default(feature_dim=16)
        >>> bank.categories[bank.index("can")], bank.features.shape
        ('can', (6, 1120, 16))
        >>> bank.xyz([0], [0]).round(4)
        array([[-0.1721, -0.4352, -0.1761]])
    """

    categories: tuple[str, ...]
    prototypes: tuple[CuboidPrototype, ...]
    features: NDArray[np.float32]
    valid: NDArray[np.bool_] = field(init=False)
    vertices_padded: F64 = field(init=False)
    faces_padded: NDArray[np.int64] = field(init=False)
    num_vertices: NDArray[np.int64] = field(init=False)
    num_faces: NDArray[np.int64] = field(init=False)
    extents: F64 = field(init=False)
    mean_scales: F64 = field(init=False)
    grid_shapes: NDArray[np.int64] = field(init=False)
    grid_vertex_offsets: NDArray[np.int64] = field(init=False)
    grid_face_offsets: NDArray[np.int64] = field(init=False)
    axis_origin: F64 = field(init=False)
    axis_step: F64 = field(init=False)

    def __post_init__(self) -> None:
        cats = tuple(self.categories)
        protos = tuple(self.prototypes)
        if not cats:
            raise InputError("categories must hold at least one name, got none")
        if not all(isinstance(c, str) and c for c in cats):
            raise InputError(f"categories must be non-empty str names, got {list(cats)}")
        if len(set(cats)) != len(cats):
            raise InputError(f"categories must be unique, got {list(cats)}")
        if len(protos) != len(cats) or not all(isinstance(p, CuboidPrototype) for p in protos):
            raise InputError(f"prototypes must be {len(cats)} CuboidPrototype, got {describe(list(protos))}")
        names = [p.category for p in protos]
        if names != list(cats):
            raise InputError(f"prototypes must be in the order of categories {list(cats)}, got {names}")
        nv = np.array([p.num_vertices for p in protos], dtype=np.int64)
        nf = np.array([p.num_faces for p in protos], dtype=np.int64)
        vmax, fmax = int(nv.max()), int(nf.max())
        feats = self.features
        if not isinstance(feats, np.ndarray) or feats.ndim != 3 or feats.shape[:2] != (len(cats), vmax):
            raise InputError(f"features must be ({len(cats)}, {vmax}, D) float32, got {describe(feats)}")
        if feats.shape[2] < 1 or not np.isfinite(feats).all():
            raise InputError(f"features must be finite with D >= 1, got {describe(feats)}")
        valid = np.arange(vmax)[None, :] < nv[:, None]
        verts = np.full((len(cats), vmax, 3), -1.0)
        faces = np.full((len(cats), fmax, 3), -1, dtype=np.int64)
        for c, p in enumerate(protos):
            verts[c, : p.num_vertices] = p.vertices
            faces[c, : p.num_faces] = p.faces
        values = {
            "categories": cats,
            "prototypes": protos,
            "features": _readonly(np.array(feats, dtype=np.float32)),
            "valid": _readonly(valid),
            "vertices_padded": _readonly(verts),
            "faces_padded": _readonly(faces),
            "num_vertices": _readonly(nv),
            "num_faces": _readonly(nf),
            "extents": _readonly(np.stack([p.extents for p in protos])),
            "mean_scales": _readonly(np.array([p.mean_scale for p in protos])),
            "grid_shapes": _readonly(np.array([p.grid_shape for p in protos], dtype=np.int64)),
            "grid_vertex_offsets": _readonly(np.stack([p.grid_vertex_offsets for p in protos])),
            "grid_face_offsets": _readonly(np.stack([p.grid_face_offsets for p in protos])),
            "axis_origin": _readonly(np.array([[a[0] for a in p.axis_samples] for p in protos])),
            "axis_step": _readonly(np.array([[(a[-1] - a[0]) / (len(a) - 1) for a in p.axis_samples] for p in protos])),
        }
        for k, val in values.items():
            object.__setattr__(self, k, val)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_prototypes(
        cls, prototypes: Sequence[CuboidPrototype], feature_dim: int = 128, seed: int = 0
    ) -> PrototypeBank:
        """A bank of the given prototypes with freshly initialised features.

        Features: uniform in ``+-sqrt(3 / fan_in)`` with ``fan_in = Vmax * D`` (torch's
        ``kaiming_uniform_(a=1)`` on the (C, Vmax, D) weight, PAPER_NOTES A.3), drawn for the
        whole array from ``numpy.random.default_rng(seed)``, then L2-normalised along D;
        padded slots are set to zero.

        Args:
            prototypes: one prototype per category, in id order.
            feature_dim: D >= 1.
            seed: the generator seed (int >= 0).
        """
        protos = tuple(prototypes)
        check_range("feature_dim", feature_dim, 1, None, integer=True)
        check_range("seed", seed, 0, None, integer=True)
        if not protos:
            raise InputError("prototypes must hold at least one CuboidPrototype, got none")
        vmax = max(p.num_vertices for p in protos) if all(isinstance(p, CuboidPrototype) for p in protos) else 0
        if vmax == 0:
            raise InputError(f"prototypes must be CuboidPrototype, got {[type(p).__name__ for p in protos]}")
        d = int(feature_dim)
        rng = np.random.default_rng(int(seed))
        bound = math.sqrt(3.0 / (vmax * d))
        f = rng.uniform(-bound, bound, size=(len(protos), vmax, d))
        f /= np.linalg.norm(f, axis=2, keepdims=True)
        nv = np.array([p.num_vertices for p in protos])
        f[np.arange(vmax)[None, :] >= nv[:, None]] = 0.0
        return cls(tuple(p.category for p in protos), protos, f.astype(np.float32))

    @classmethod
    def from_sizes(
        cls,
        sizes: Mapping[str, ArrayLike],
        mean_scales: Mapping[str, float] | None = None,
        feature_dim: int = 128,
        seed: int = 0,
        n_vertices: int = 1000,
    ) -> PrototypeBank:
        """A bank for your own categories: name -> mean size (and mean scale).

        Args:
            sizes: ordered mapping name -> (3,) mean extents x, y, z (NOCS frame, y up). In
                metres if ``mean_scales`` is None, else any unit (only the aspect is used).
            mean_scales: name -> mean box diagonal in metres; None takes ``||size||``.
            feature_dim: D of the vertex features.
            seed: feature initialisation seed.
            n_vertices: target vertex count per category.

        Raises:
            InputError: on an empty mapping, a bad size or a missing scale.

        Example:
            >>> bank = PrototypeBank.from_sizes({"box": [0.3, 0.2, 0.1]}, feature_dim=8)
            >>> bank.categories, round(float(bank.mean_scales[0]), 4), bank.grid_shapes[0].tolist()
            (('box',), 0.3742, [21, 14, 7])
        """
        if not isinstance(sizes, Mapping) or not sizes:
            raise InputError(f"sizes must be a non-empty mapping name -> (3,) size, got {describe(sizes)}")
        protos = []
        for name, size in sizes.items():
            s = as_size(size, f"sizes[{name!r}]")
            if mean_scales is None:
                scale = float(np.linalg.norm(s))
            else:
                if name not in mean_scales:
                    raise InputError(f"mean_scales must have an entry for {name!r}, got keys {list(mean_scales)}")
                scale = mean_scales[name]
            protos.append(CuboidPrototype.from_size(name, s, scale, n_vertices))
        return cls.from_prototypes(protos, feature_dim, seed)

    @classmethod
    def default(cls, feature_dim: int = 128, seed: int = 0, n_vertices: int = 1000) -> PrototypeBank:
        """The six NOCS categories with the A.2 mean sizes (mm) as aspect and A.2 mean scales (m).

        Example:
            >>> PrototypeBank.default(feature_dim=4).num_vertices.tolist()
            [1120, 1024, 1096, 1102, 1038, 1096]
        """
        return cls.from_sizes(
            {c: NOCS_MEAN_SIZES_MM[c] for c in CATEGORIES},
            {c: NOCS_MEAN_SCALES_M[c] for c in CATEGORIES},
            feature_dim=feature_dim,
            seed=seed,
            n_vertices=n_vertices,
        )

    def with_features(self, features: ArrayLike) -> PrototypeBank:
        """The same prototypes with new vertex features (e.g. after training).

        Args:
            features: (C, Vmax, D) float; stored as float32 as given (not re-normalised).
        """
        f = np.asarray(features, dtype=np.float32)
        return PrototypeBank(self.categories, self.prototypes, f)

    # ------------------------------------------------------------------ queries

    @property
    def num_categories(self) -> int:
        """C."""
        return len(self.categories)

    @property
    def max_vertices(self) -> int:
        """Vmax, the padded vertex count."""
        return int(self.features.shape[1])

    @property
    def feature_dim(self) -> int:
        """D."""
        return int(self.features.shape[2])

    def index(self, category: str) -> int:
        """The 0-based id of a category name.

        Raises:
            InputError: for an unknown name; the message lists the known ones.

        Example:
            >>> PrototypeBank.default(feature_dim=4).index("mug")
            5
        """
        try:
            return self.categories.index(category)
        except ValueError:
            raise InputError(f"category must be one of {list(self.categories)}, got {category!r}") from None

    def xyz(self, category_ids: ArrayLike, vertex_ids: ArrayLike) -> F64:
        """Object-space points of (category, vertex) pairs.

        Args:
            category_ids: (N,) int, 0-based category ids (or one int for all).
            vertex_ids: (N,) int, vertex index within the category, ``< num_vertices[c]``.

        Returns:
            (N, 3) float64, normalised prototype frame (unit box diagonal).

        Raises:
            InputError: for ids out of range or a padded vertex slot.
        """
        v = as_int_array(vertex_ids, "vertex_ids", allow_scalar=True)
        c = as_int_array(category_ids, "category_ids", allow_scalar=True)
        if c.size == 1 and v.size != 1:
            c = np.full(v.shape, int(c[0]), dtype=np.int64)
        if c.shape != v.shape:
            raise InputError(f"category_ids must have {v.shape[0]} entries like vertex_ids, got {c.shape[0]}")
        if c.size and (c.min() < 0 or c.max() >= self.num_categories):
            raise InputError(f"category_ids must be in [0, {self.num_categories - 1}], got {c.min()}..{c.max()}")
        if v.size and (v.min() < 0 or (v >= self.num_vertices[c]).any()):
            bad = int(np.flatnonzero((v < 0) | (v >= self.num_vertices[c]))[0])
            raise InputError(
                f"vertex_ids must be < the category's vertex count, got {v[bad]} for category {c[bad]} "
                f"({self.num_vertices[c[bad]]} vertices)"
            )
        return self.vertices_padded[c, v].copy()

    # ------------------------------------------------------------------ persistence

    def to_state(self) -> dict[str, Any]:
        """Plain numpy arrays, ints and lists of str, for embedding in a model file.

        Keys: ``format`` (str), ``version`` (int), ``categories`` (list of str),
        ``vertices`` (C, Vmax, 3) float64, ``faces`` (C, Fmax, 3) int64,
        ``num_vertices`` (C,), ``num_faces`` (C,), ``grid_shapes`` (C, 3) int64,
        ``mean_scales`` (C,) float64, ``features`` (C, Vmax, D) float32.
        """
        return {
            "format": _STATE_FORMAT,
            "version": _STATE_VERSION,
            "categories": list(self.categories),
            "vertices": np.array(self.vertices_padded),
            "faces": np.array(self.faces_padded),
            "num_vertices": np.array(self.num_vertices),
            "num_faces": np.array(self.num_faces),
            "grid_shapes": np.array(self.grid_shapes),
            "mean_scales": np.array(self.mean_scales),
            "features": np.array(self.features),
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> PrototypeBank:
        """Rebuild a bank from :meth:`to_state`'s dict.

        Raises:
            ModelError: if the dict is of another kind, a newer version, or inconsistent.
        """
        if not isinstance(state, Mapping):
            raise ModelError(f"prototype bank state must be a mapping, got {describe(state)}")
        fmt = state.get("format")
        if str(fmt) != _STATE_FORMAT:
            raise ModelError(f"prototype bank state must have format {_STATE_FORMAT!r}, got {fmt!r}")
        try:
            version = int(state["version"])
            if version > _STATE_VERSION:
                raise ModelError(f"prototype bank state version {version} is newer than supported {_STATE_VERSION}")
            cats = [str(c) for c in state["categories"]]
            verts = np.asarray(state["vertices"], dtype=np.float64)
            faces = np.asarray(state["faces"], dtype=np.int64)
            nv = np.asarray(state["num_vertices"], dtype=np.int64).reshape(-1)
            nf = np.asarray(state["num_faces"], dtype=np.int64).reshape(-1)
            grids = np.asarray(state["grid_shapes"], dtype=np.int64).reshape(-1, 3)
            scales = np.asarray(state["mean_scales"], dtype=np.float64).reshape(-1)
            feats = np.asarray(state["features"], dtype=np.float32)
            protos = tuple(
                CuboidPrototype(
                    cats[c],
                    verts[c, : nv[c]],
                    faces[c, : nf[c]],
                    (int(grids[c, 0]), int(grids[c, 1]), int(grids[c, 2])),
                    float(scales[c]),
                )
                for c in range(len(cats))
            )
            return cls(tuple(cats), protos, feats)
        except ModelError:
            raise
        except (KeyError, IndexError, TypeError, ValueError) as e:
            raise ModelError(f"prototype bank state is inconsistent: {e}") from None

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the bank to an ``.npz`` file atomically (no pickle)."""
        state = self.to_state()
        arrays = {k: np.asarray(v) for k, v in state.items()}
        arrays["categories"] = np.array(state["categories"], dtype=np.str_)
        with atomic_write(path, "wb") as f:
            np.savez(f, allow_pickle=False, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PrototypeBank:
        """Read a bank written by :meth:`save`.

        Raises:
            ModelError: if the file is missing, not an npz bank, or inconsistent.
        """
        try:
            with np.load(path, allow_pickle=False) as z:
                state = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise ModelError(f"prototype bank file not found: {os.fspath(path)}") from None
        except (OSError, ValueError) as e:
            raise ModelError(f"prototype bank file {os.fspath(path)} is not a readable npz: {e}") from None
        if "format" in state:
            state["format"] = str(state["format"])
        return cls.from_state(state)


