"""Triangle meshes for SynthNOCS objects: surfaces of revolution, boxes and swept tubes.

Every primitive is a closed, consistently oriented surface: faces are wound
counter-clockwise seen from outside, so the rasterizer can cull back faces, and thin
open objects (bowls, mugs) are modelled as solid shells with an outside, a rim and an
inside. Vertices carry a unit normal (smooth within a profile section, split at creases),
texture coordinates ``uv`` in [0, 1] and an ambient-occlusion factor ``ao`` in [0, 1]
(1 = fully open to the sky); faces carry a part index that selects the material.

Lengths are metres; frames are right-handed with y up (the NOCS canonical frame once an
object is centred, see :mod:`lightproto.data.synth.shapes`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import InputError, describe
from ...types import F64

__all__ = ["Mesh", "Section", "revolve", "box", "sweep_tube", "merge", "axis_rotation"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh with per-vertex shading attributes and per-face parts.

    Attributes:
        vertices: (V, 3) float64 positions, metres.
        normals: (V, 3) float64 unit normals (outward).
        uv: (V, 2) float64 texture coordinates in [0, 1].
        ao: (V,) float64 ambient-occlusion factor in [0, 1].
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        parts: (F,) int64 part (material) index of each face.
    """

    vertices: F64
    normals: F64
    uv: F64
    ao: F64
    faces: NDArray[np.int64]
    parts: NDArray[np.int64]

    def __post_init__(self) -> None:
        V = np.shape(self.vertices)
        if len(V) != 2 or V[1] != 3:
            raise InputError(f"vertices must be (V, 3), got {describe(self.vertices)}")
        for name, shape in (("normals", (V[0], 3)), ("uv", (V[0], 2)), ("ao", (V[0],))):
            if np.shape(getattr(self, name)) != shape:
                raise InputError(f"{name} must have shape {shape}, got {describe(getattr(self, name))}")
        nf = np.shape(self.faces)
        if len(nf) != 2 or nf[1] != 3 or np.shape(self.parts) != (nf[0],):
            raise InputError(
                f"faces must be (F, 3) with parts (F,), got {describe(self.faces)} and {describe(self.parts)}"
            )

    @property
    def num_parts(self) -> int:
        """1 + the largest part index (0 for an empty mesh)."""
        return int(self.parts.max()) + 1 if len(self.parts) else 0

    def transformed(self, rotation: ArrayLike, translation: ArrayLike) -> Mesh:
        """The mesh moved by ``X -> R X + t`` (normals rotated)."""
        R = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        return Mesh(self.vertices @ R.T + t, self.normals @ R.T, self.uv, self.ao, self.faces, self.parts)

    def with_parts(self, parts: ArrayLike) -> Mesh:
        """The same mesh with another per-face part array (or one int for every face)."""
        p = np.broadcast_to(np.asarray(parts, dtype=np.int64), self.parts.shape).copy()
        return Mesh(self.vertices, self.normals, self.uv, self.ao, self.faces, p)

    def bounds(self) -> tuple[F64, F64]:
        """(3,) minimum and (3,) maximum corner of the vertices' axis-aligned box."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


def _oriented(vertices: F64, normals: F64, faces: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Drop degenerate faces and wind the others so that their normal agrees with the vertex normals.

    Returns the kept faces, re-wound, and the (F,) mask of the faces kept.
    """
    a = vertices[faces[:, 0]]
    e1, e2 = vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a
    g = np.empty_like(e1)
    g[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    g[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    g[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    area2 = np.einsum("ij,ij->i", g, g)
    ref = normals[faces[:, 0]] + normals[faces[:, 1]] + normals[faces[:, 2]]
    keep = area2 > 1e-24
    faces = faces[keep]
    flip = np.einsum("ij,ij->i", g[keep], ref[keep]) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces, keep


@dataclass(frozen=True)
class Section:
    """One smooth piece of a revolution profile.

    Attributes:
        r: radii of the profile points, metres (>= 0).
        y: heights of the profile points, metres.
        part: the part index of its faces.
        ao: ambient occlusion at the first and the last point (linear in between).
    """

    r: tuple[float, ...]
    y: tuple[float, ...]
    part: int = 0
    ao: tuple[float, float] = (1.0, 1.0)


def revolve(sections: Sequence[Section], segments: int = 40) -> Mesh:
    """A surface of revolution about the y axis.

    The profile is the concatenation of the sections, each traversed so that the solid
    lies to the left when walking along it in the (r, y) plane with r to the right: up
    the outside, over a rim, down an inside. Within a section normals are smooth;
    between sections (creases) vertices are split.

    Args:
        sections: the profile pieces; consecutive sections should share their end point.
        segments: number of angular segments (>= 3).

    Returns:
        The closed :class:`Mesh`; ``uv`` is (angle / 2 pi, 1 - arc length within the
        section / section length), so a texture reads upright on a section that goes up
        the outside (u increases to the right seen from outside).

    Example:
        >>> cyl = revolve([Section((0, 1, 1, 0), (0, 0, 2, 2))], segments=8)
        >>> [round(float(x), 6) + 0 for x in np.ptp(cyl.vertices, axis=0)]
        [2.0, 2.0, 2.0]
    """
    if segments < 3:
        raise InputError(f"segments must be >= 3, got {segments}")
    for sec in sections:
        if len(sec.r) != len(sec.y) or len(sec.r) < 2 or min(sec.r) < 0:
            raise InputError(f"section must have matching r, y of >= 2 points with r >= 0, got r={sec.r}, y={sec.y}")
    # all sections at once: points (K,), section of each point, segments within a section
    r = np.concatenate([np.asarray(sec.r, dtype=np.float64) for sec in sections])
    y = np.concatenate([np.asarray(sec.y, dtype=np.float64) for sec in sections])
    sid = np.repeat(np.arange(len(sections)), [len(sec.r) for sec in sections])
    valid = sid[1:] == sid[:-1]  # (K-1,) segment j joins points j and j+1 of one section
    dr, dy = np.diff(r), np.diff(y)
    length = np.hypot(dr, dy) * valid
    seg = np.stack([dy, -dr], axis=1)  # tangent turned clockwise: outward for the profile order
    seg *= (valid / np.where(length > 0, length, 1.0))[:, None]
    n2 = np.zeros((len(r), 2))
    n2[:-1] += seg
    n2[1:] += seg
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    first = np.concatenate([[0], np.cumsum([len(sec.r) for sec in sections])[:-1]])
    last = first + np.array([len(sec.r) for sec in sections]) - 1
    total = cum[last] - cum[first]
    arc = cum - cum[first][sid]
    vcoord = np.where(total[sid] > 0, arc / np.where(total[sid] > 0, total[sid], 1.0), 0.0)
    ao0 = np.array([sec.ao[0] for sec in sections])[sid]
    ao1 = np.array([sec.ao[1] for sec in sections])[sid]
    theta = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    cos, sin = np.cos(theta), np.sin(theta)
    cos[-1], sin[-1] = 1.0, 0.0
    S1 = segments + 1
    K = len(r)
    V = np.empty((K, S1, 3))
    V[..., 0] = r[:, None] * cos
    V[..., 1] = y[:, None]
    V[..., 2] = -r[:, None] * sin
    N = np.empty((K, S1, 3))
    N[..., 0] = n2[:, 0:1] * cos
    N[..., 1] = n2[:, 1:2]
    N[..., 2] = -n2[:, 0:1] * sin
    UV = np.empty((K, S1, 2))
    UV[..., 0] = theta / (2 * np.pi)
    UV[..., 1] = (1.0 - vcoord)[:, None]
    AO = np.broadcast_to((ao0 + (ao1 - ao0) * vcoord)[:, None], (K, S1))
    kk = np.flatnonzero(valid)
    i00 = (kk[:, None] * S1 + np.arange(segments)[None, :]).reshape(-1)
    i10 = i00 + S1
    # (i00, i10 + 1, i10) winds counter-clockwise seen from the side the profile normal points to
    F = np.concatenate([np.stack([i00, i10 + 1, i10], axis=1), np.stack([i00, i00 + 1, i10 + 1], axis=1)])
    parts = np.array([sec.part for sec in sections], dtype=np.int64)[sid[kk]]
    P = np.tile(np.repeat(parts, segments), 2)
    Vf, Nf = V.reshape(-1, 3), N.reshape(-1, 3)
    Fc, keep = _oriented(Vf, Nf, F.astype(np.int64))
    return Mesh(Vf, Nf, UV.reshape(-1, 2), np.clip(AO.reshape(-1), 0.0, 1.0), Fc, P[keep])


#: Face order of :func:`box`: the outward axis and sign of each face.
_BOX_FACES = ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))


def _face_frame(n: F64) -> tuple[F64, F64]:
    """(right, up) of a face seen from outside: up is +y for side faces, -z on top, +z below."""
    if abs(n[1]) > 0.5:
        up = np.array([0.0, 0.0, -1.0]) if n[1] > 0 else np.array([0.0, 0.0, 1.0])
    else:
        up = np.array([0.0, 1.0, 0.0])
    return np.cross(-n, up), up


def _unit_box() -> tuple[F64, F64, F64, NDArray[np.int64]]:
    """Vertices (corners of [-1, 1]^3), normals, uv and faces of the 24-vertex box template."""
    verts, norms, uvs, faces = [], [], [], []
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    for i, (axis, sign) in enumerate(_BOX_FACES):
        n = np.zeros(3)
        n[axis] = sign
        right, up = _face_frame(n)
        verts.append(n + corners[:, :1] * right + corners[:, 1:] * up)
        norms.append(np.tile(n, (4, 1)))
        uvs.append(np.stack([(corners[:, 0] + 1) / 2, (1 - corners[:, 1]) / 2], axis=1))
        faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + 4 * i)
    V, N = np.concatenate(verts), np.concatenate(norms)
    F, _ = _oriented(V, N, np.concatenate(faces).astype(np.int64))
    for a in (V, N, F):
        a.flags.writeable = False
    uv = np.concatenate(uvs)
    uv.flags.writeable = False
    return V, N, uv, F


_BOX_V, _BOX_N, _BOX_UV, _BOX_F = _unit_box()


def box(size: ArrayLike, center: ArrayLike = (0.0, 0.0, 0.0), parts: Sequence[int] | int = 0) -> Mesh:
    """An axis-aligned box with flat faces.

    Args:
        size: (3,) extents along x, y, z, metres.
        center: (3,) centre, metres.
        parts: one part for every face, or six in the order +x, -x, +y, -y, +z, -z.

    Returns:
        A 24-vertex, 12-face :class:`Mesh`. Each face's ``uv`` spans [0, 1]^2 and reads
        upright from outside: u to the right, v downwards (texture row 0 at the top;
        side faces have +y up, the top face has -z up).

    Example:
        >>> b = box([1.0, 2.0, 3.0])
        >>> b.vertices.max(axis=0).tolist(), len(b.faces)
        ([0.5, 1.0, 1.5], 12)
    """
    h = np.asarray(size, dtype=np.float64).reshape(3) / 2.0
    ctr = np.asarray(center, dtype=np.float64).reshape(3)
    plist = [int(parts)] * 6 if isinstance(parts, (int, np.integer)) else [int(p) for p in parts]
    if len(plist) != 6:
        raise InputError(f"parts must be one int or six, got {len(plist)}")
    fparts = np.repeat(np.array(plist, dtype=np.int64), 2)
    return Mesh(_BOX_V * h + ctr, _BOX_N.copy(), _BOX_UV.copy(), np.ones(24), _BOX_F.copy(), fparts)


def sweep_tube(path: ArrayLike, half_thickness: float, half_width: float, around: int = 12, part: int = 0) -> Mesh:
    """A tube of elliptical cross-section swept along a planar path in the xy plane, with end caps.

    Args:
        path: (K, 3) float64 points of the centre line, all with the same z, K >= 2.
        half_thickness: semi-axis of the cross-section in the path's plane, metres.
        half_width: semi-axis along z, metres.
        around: points around the cross-section (>= 3).
        part: part index of all faces.

    Returns:
        The closed :class:`Mesh`; ``uv`` is (position along the path, angle around).
    """
    C = np.asarray(path, dtype=np.float64)
    if C.ndim != 2 or C.shape[1] != 3 or len(C) < 2:
        raise InputError(f"path must be (K, 3) with K >= 2, got {describe(path)}")
    T = np.gradient(C, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    Bn = np.array([0.0, 0.0, 1.0])
    N = np.cross(Bn, T)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    phi = np.linspace(0.0, 2 * np.pi, around + 1)
    cp, sp = np.cos(phi), np.sin(phi)
    cp[-1], sp[-1] = 1.0, 0.0
    K = len(C)
    pos = C[:, None, :] + half_thickness * cp[None, :, None] * N[:, None, :] + half_width * sp[None, :, None] * Bn
    nrm = (cp / half_thickness)[None, :, None] * N[:, None, :] + (sp / half_width)[None, :, None] * Bn
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(C, axis=0), axis=1))])
    U, Vv = np.meshgrid(arc / arc[-1], phi / (2 * np.pi), indexing="ij")
    verts = [pos.reshape(-1, 3)]
    norms = [nrm.reshape(-1, 3)]
    uvs = [np.stack([U, Vv], axis=-1).reshape(-1, 2)]
    kk, jj = np.meshgrid(np.arange(K - 1), np.arange(around), indexing="ij")
    i00 = kk * (around + 1) + jj
    i10 = i00 + (around + 1)
    q = np.stack([i00, i10, i10 + 1, i00 + 1], axis=-1).reshape(-1, 4)
    faces = [q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    base = K * (around + 1)
    for end, sign in ((0, -1.0), (K - 1, 1.0)):  # caps: a centre vertex and a fan
        ring = pos[end, :-1]
        verts.append(np.concatenate([C[end : end + 1], ring]))
        norms.append(np.tile(sign * T[end], (around + 1, 1)))
        uvs.append(np.full((around + 1, 2), float(end > 0)))
        j = np.arange(around)
        faces.append(np.stack([np.full(around, base), base + 1 + j, base + 1 + (j + 1) % around], axis=1))
        base += around + 1
    V = np.concatenate(verts)
    Nn = np.concatenate(norms)
    F, _ = _oriented(V, Nn, np.concatenate(faces).astype(np.int64))
    return Mesh(V, Nn, np.concatenate(uvs), np.ones(len(V)), F, np.full(len(F), part, dtype=np.int64))


def merge(meshes: Sequence[Mesh]) -> Mesh:
    """One mesh holding all the given meshes (indices offset; parts kept as they are).

    Example:
        >>> len(merge([box([1, 1, 1]), box([1, 1, 1], center=[2, 0, 0])]).faces)
        24
    """
    offs = np.cumsum([0] + [len(m.vertices) for m in meshes])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.normals for m in meshes]),
        np.concatenate([m.uv for m in meshes]),
        np.concatenate([m.ao for m in meshes]),
        np.concatenate([m.faces + o for m, o in zip(meshes, offs[:-1], strict=True)]),
        np.concatenate([m.parts for m in meshes]),
    )


def axis_rotation(axis: str) -> F64:
    """The rotation that takes +y to +``axis`` ("x", "y" or "z"), e.g. to lay a revolution along z.

    Example:
        >>> (axis_rotation("z") @ [0.0, 1.0, 0.0]).round(6) + 0
        array([0., 0., 1.])
    """
    if axis == "y":
        return np.eye(3)
    if axis == "z":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    if axis == "x":
        return np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    raise InputError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
