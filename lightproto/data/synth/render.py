"""Rendering of a SynthNOCS layout: z-buffered objects, ray-cast room, shading, shadows, sensor.

Objects are triangle meshes rasterised together with one z-buffer
(:func:`lightproto.data.synth.raster.rasterize`), so the nearest surface wins every pixel
and the insides of bowls and mugs are visible. The background (table slab, floor, walls,
ceiling) is ray-cast analytically for the pixels no object covers. Shading is in linear
RGB: textured albedo, hemispheric ambient light with baked ambient occlusion, one
directional light with Lambertian and Blinn-Phong terms, environment reflections for
metals, and soft shadows of the objects on the table (the convex hull of each object's
shadow, blurred by the penumbra width). Sensor effects (exposure, white balance,
vignetting, blur, noise) come last, before the gamma-2.2 encoding to 8 bits.

The ground truth comes from the same fragments as the colour: for each pixel of a
target, the NOCS coordinate and the depth are both interpolated at the exact ray/triangle
intersection, so depth, pose and NOCS agree to floating-point precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ...errors import InputError
from ...geometry import project_camera_points
from ...types import F64
from .appearance import Material, sample_texture
from .raster import rasterize
from .scene import SceneLayout

__all__ = ["RenderedLayout", "render_layout", "develop"]

F32 = NDArray[np.float32]

#: Resolution divisor of the shadow masks (blurred at low resolution, then upsampled).
_SHADOW_DOWNSCALE = 4
#: Resolution divisor of the background shading (upsampled bilinearly).
_BACKGROUND_DOWNSCALE = 2


@dataclass(frozen=True, eq=False)
class RenderedLayout:
    """The pixels of a rendered layout, before labelling.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        object_index: (H, W) int32, index into ``layout.objects`` of the visible object,
            -1 for the background.
        part: (H, W) int32, the mesh part of the visible object's surface, -1 for background.
        nocs: (H, W, 3) float32 object coordinates (NOCS - 0.5) of the visible object
            (all objects, targets or not), NaN on the background.
        depth: (H, W) float32 metres, camera-frame Z of every pixel (background included).
    """

    image: NDArray[np.uint8]
    object_index: NDArray[np.int32]
    part: NDArray[np.int32]
    nocs: F32
    depth: F32


def _camera_rays(layout: SceneLayout) -> tuple[F64, F64]:
    """Camera-frame ray coordinates x/z of each column (W,) and y/z of each row (H,)."""
    cam = layout.camera
    H, W = int(cam.height or 0), int(cam.width or 0)
    xs = (np.arange(W, dtype=np.float64) - cam.cx) / cam.fx
    ys = (np.arange(H, dtype=np.float64) - cam.cy) / cam.fy
    return xs, ys


def _gather_objects(
    layout: SceneLayout,
) -> tuple[F64, NDArray[np.int64], F32, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], list[Material]]:
    """All object meshes in the camera frame.

    Returns vertices (V, 3), faces (F, 3), per-vertex attributes (V, 9) float32 = camera
    normal (3), uv (2), ao (1), NOCS (3), and per-face object index, material index and
    mesh part, and the list of materials.
    """
    R_cw, t_cw = layout.rotation, layout.translation
    verts, attrs, faces, fobj, fmat, fpart = [], [], [], [], [], []
    materials: list[Material] = []
    base = 0
    for k, obj in enumerate(layout.objects):
        m = obj.model.mesh
        R = R_cw @ obj.rotation
        t = R_cw @ obj.position + t_cw
        verts.append(m.vertices @ R.T + t)
        attrs.append(np.concatenate([m.normals @ R.T, m.uv, m.ao[:, None], m.vertices / obj.model.scale], axis=1))
        faces.append(m.faces + base)
        fobj.append(np.full(len(m.faces), k, dtype=np.int64))
        fmat.append(m.parts + len(materials))
        fpart.append(m.parts)
        materials.extend(obj.model.materials)
        base += len(m.vertices)
    if not verts:
        e = np.zeros(0, dtype=np.int64)
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 9), np.float32), e, e, e, materials
    return (
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(attrs).astype(np.float32),
        np.concatenate(fobj),
        np.concatenate(fmat),
        np.concatenate(fpart),
        materials,
    )


def _groups(ids: NDArray[np.int64], n: int) -> list[tuple[int, NDArray[np.int64]]]:
    """(id, positions) of each id in [0, n) that occurs in ``ids``, by a counting sort."""
    order = np.argsort(ids.astype(np.uint16 if n < 65536 else np.int64), kind="stable")
    counts = np.bincount(ids, minlength=n)
    ends = np.cumsum(counts)
    return [(i, order[ends[i] - counts[i] : ends[i]]) for i in np.flatnonzero(counts).tolist()]


def _blinn_phong(normal: F32, view: F32, L: F32, material: Material) -> F32:
    """(P,) specular term of one material (without the light colour)."""
    half = L[None, :] + view
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    ndh = np.clip(np.einsum("ij,ij->i", normal, half), 0.0, 1.0)
    return np.float32(material.specular) * ndh ** np.float32(material.shininess)


def _shade_objects(layout: SceneLayout, materials: list[Material], mat: NDArray[np.int64], at: F32, rays: F32) -> F32:
    """Linear RGB of object fragments: ambient + Lambert + Blinn-Phong + metal reflections, per material."""
    light = layout.light
    L = (layout.rotation @ light.direction).astype(np.float32)
    up = (layout.rotation @ np.array([0.0, 1.0, 0.0])).astype(np.float32)
    sky, ground, lc = (x.astype(np.float32) for x in (light.sky, light.ground, light.color))
    Lf = (layout.rotation @ light.fill_direction).astype(np.float32)
    fc = light.fill_color.astype(np.float32)
    fill = bool(np.any(fc > 0))
    out = np.empty((len(mat), 3), np.float32)
    for m, sel in _groups(mat, len(materials)):
        material = materials[m]
        a = at[sel]
        normal = a[:, 0:3]
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        view = -rays[sel]
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        albedo = sample_texture(material.texture, a[:, 3], a[:, 4])
        ao = a[:, 5:6]
        ndl = np.clip(normal @ L, 0.0, None)
        hemi = (0.5 + 0.5 * (normal @ up))[:, None]
        amb = (ground + (sky - ground) * hemi) * ao
        if fill:
            amb = amb + np.clip(normal @ Lf, 0.0, None)[:, None] * fc
        col = albedo * (amb + ndl[:, None] * lc)
        metal = np.float32(material.metallic)
        if metal > 0:
            ndv = np.einsum("ij,ij->i", normal, view)
            refl_up = 2.0 * ndv * (normal @ up) - view @ up
            env_t = np.clip(0.5 + 0.5 * refl_up, 0.0, 1.0)[:, None] ** np.float32(0.7)
            env = (ground + (sky - ground) * env_t) * np.float32(2.2)
            col = col * (1 - metal) + albedo * (env * ao + np.float32(0.25) * col) * metal
        if material.specular > 0:
            spec = _blinn_phong(normal, view, L, material) * (ndl > 0)
            tint = lc * (1 - metal) + albedo * lc * metal
            col += spec[:, None] * tint
        if material.emission > 0:
            col += albedo * np.float32(material.emission)
        out[sel] = col
    return out


def _plane_inverse_depth(
    layout: SceneLayout, n_w: tuple[float, float, float], c_w: float, xs: F64, ys: F64
) -> tuple[F32, float]:
    """``(m . r) / e`` over the image for the world plane ``n . X = c``, and ``e``.

    With ``m = R n`` and ``e = c + m . t`` (camera frame: ``m . X = e``), a camera ray
    ``r = (x, y, 1)`` meets the plane at depth ``Z = e / (m . r)``, so the returned
    (H, W) array is ``1 / Z`` where the ray meets the plane in front of the camera
    (positive values) and ``<= 0`` where it does not. ``m . r`` is separable: a column term
    plus a row term.
    """
    m = layout.rotation @ np.asarray(n_w)
    e = float(c_w + m @ layout.translation)
    col = (m[0] * xs / e).astype(np.float32)
    row = ((m[1] * ys + m[2]) / e).astype(np.float32)
    return row[:, None] + col[None, :], e


def _background_depth(layout: SceneLayout, xs: F64, ys: F64, surfaces: bool) -> tuple[F32, NDArray[np.uint8]]:
    """Ray-cast depth Z (H, W) of the room and table for every pixel, and the surface ids (H, W).

    With ``surfaces=False`` the ids are not computed and an empty (0, 0) array comes back.

    Surface ids follow ``Room.materials``: 0 table top, 1 table edge, 2 floor, 3-6 walls
    (+x, -x, +z, -z), 7 ceiling. Planes are written with outward normals ``n . X <= c``.
    The camera is inside the room box, so the wall a ray meets is the plane of largest
    inverse depth. The table slab is a convex box seen from outside: a ray enters it
    through the outside plane of smallest inverse depth (all outside planes must be met in
    front) and hits it when that entry comes before every exit through an inside plane.
    """
    x0, x1, y0, y1, z0, z1 = layout.room.bounds
    room = (
        (3, (1.0, 0.0, 0.0), x1),
        (4, (-1.0, 0.0, 0.0), -x0),
        (2, (0.0, -1.0, 0.0), -y0),
        (7, (0.0, 1.0, 0.0), y1),
        (5, (0.0, 0.0, 1.0), z1),
        (6, (0.0, 0.0, -1.0), -z0),
    )
    qs = [_plane_inverse_depth(layout, n, c, xs, ys)[0] for _, n, c in room]
    inv = qs[0].copy()
    for q in qs[1:]:
        np.maximum(inv, q, out=inv)
    surf = np.zeros((0, 0), np.uint8)
    if surfaces:
        ids = np.array([sid for sid, _, _ in room], np.uint8)
        surf = ids[np.argmax(np.stack(qs), axis=0)]
    tx0, tx1, tz0, tz1 = layout.room.table
    slab = (
        ((0.0, 1.0, 0.0), 0.0),
        ((0.0, -1.0, 0.0), layout.room.table_thickness),
        ((1.0, 0.0, 0.0), tx1),
        ((-1.0, 0.0, 0.0), -tx0),
        ((0.0, 0.0, 1.0), tz1),
        ((0.0, 0.0, -1.0), -tz0),
    )
    entry: F32 | None = None
    exit_: F32 | None = None
    top: F32 | None = None
    for k, (n, c) in enumerate(slab):
        w, e = _plane_inverse_depth(layout, n, c, xs, ys)
        if e < 0:  # camera outside this plane: the ray must cross it going in
            if k == 0:
                top = w
            entry = w if entry is None else np.minimum(entry, w)
        else:
            exit_ = w if exit_ is None else np.maximum(exit_, w)
    if entry is not None:
        hit = (entry > 0) & (entry > inv)
        if exit_ is not None:
            hit &= entry >= exit_
        inv = np.where(hit, entry, inv)
        if surfaces:
            is_top = (entry == top) if top is not None else np.zeros_like(hit)
            surf = np.where(hit, np.where(is_top, 0, 1), surf).astype(np.uint8)
    return (np.float32(1.0) / inv).astype(np.float32), surf


def _shade_background(
    layout: SceneLayout,
    pix: NDArray[np.int64],
    depth: F32,
    surf: NDArray[np.uint8],
    xs: F64,
    ys: F64,
    cast: F32 | None,
    contact: F32 | None,
) -> F32:
    """Linear RGB of background pixels ``pix`` (flat indices), per surface."""
    room = layout.room
    W = len(xs)
    light = layout.light
    Rt = layout.rotation.T
    eye = layout.center
    up = np.array([0.0, 1.0, 0.0])
    Lc = (layout.rotation @ light.direction).astype(np.float32)
    out = np.empty((len(pix), 3), np.float32)
    ceiling = room.bounds[3]
    s_bg = surf.reshape(-1)[pix].astype(np.int64)
    for sid, sel in _groups(s_bg, len(room.materials)):
        p = pix[sel]
        rx = xs[p % W].astype(np.float32)
        ry = ys[p // W].astype(np.float32)
        z = depth.reshape(-1)[p]
        dw = Rt.astype(np.float32)
        wx = eye[0] + z * (dw[0, 0] * rx + dw[0, 1] * ry + dw[0, 2])
        wy = eye[1] + z * (dw[1, 0] * rx + dw[1, 1] * ry + dw[1, 2])
        wz = eye[2] + z * (dw[2, 0] * rx + dw[2, 1] * ry + dw[2, 2])
        tile = np.float32(1.0 / room.tiles[sid])
        if sid in (0, 2, 7):
            u, v = wx * tile, wz * tile
            n_w = np.array([0.0, 1.0 if sid != 7 else -1.0, 0.0])
        elif sid in (3, 4):
            u, v = wz * tile, (ceiling - wy) * tile
            n_w = np.array([-1.0 if sid == 3 else 1.0, 0.0, 0.0])
        elif sid in (5, 6):
            u, v = wx * tile, (ceiling - wy) * tile
            n_w = np.array([0.0, 0.0, -1.0 if sid == 5 else 1.0])
        else:  # table edge: which side faces the camera
            tx0, tx1, tz0, tz1 = room.table
            d = np.stack([np.abs(wx - tx1), np.abs(wx - tx0), np.abs(wz - tz1), np.abs(wz - tz0)], axis=1)
            side = np.argmin(d, axis=1)
            u, v = (wx + wz) * tile, -wy * tile
            n_w = None
        mat = room.materials[sid]
        albedo = sample_texture(mat.texture, u, v, mat.wrap_v)
        if n_w is None:
            normals = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0], [0, 0, -1.0]], np.float32)[side]
            ndl = np.clip(normals @ light.direction.astype(np.float32), 0.0, None)
            hemi = np.float32(0.5)
            normal_c = normals @ layout.rotation.T.astype(np.float32)
        else:
            ndl = np.full(len(p), max(0.0, float(n_w @ light.direction)), np.float32)
            hemi = np.float32(0.5 + 0.5 * float(n_w @ up))
            normal_c = np.broadcast_to((layout.rotation @ n_w).astype(np.float32), (len(p), 3))
        amb_w = (light.ground + (light.sky - light.ground) * float(hemi)) * _BOUNCE
        amb = amb_w.astype(np.float32)[None, :]
        if n_w is None:
            amb = amb + np.clip(normals @ light.fill_direction.astype(np.float32), 0.0, None)[
                :, None
            ] * light.fill_color.astype(np.float32)
        else:
            amb = amb + (max(0.0, float(n_w @ light.fill_direction)) * light.fill_color).astype(np.float32)[None, :]
        direct = ndl
        if sid == 0 and cast is not None and contact is not None:
            direct = ndl * (1.0 - np.float32(light.shadow_strength) * cast.reshape(-1)[p])
            amb = amb * (1.0 - np.float32(0.6) * contact.reshape(-1)[p])[:, None]
        col = albedo * (amb + direct[:, None] * light.color.astype(np.float32))
        if mat.specular > 0.01:
            view = -np.stack([rx, ry, np.ones_like(rx)], axis=1)
            view /= np.linalg.norm(view, axis=1, keepdims=True)
            spec = _blinn_phong(np.ascontiguousarray(normal_c), view, Lc, mat) * (direct > 0)
            col += (spec * direct)[:, None] * light.color.astype(np.float32)
        out[sel] = col
    return out


#: Extra ambient light on the room's surfaces (light bounced around the room).
_BOUNCE = 1.6


def _shadow_maps(layout: SceneLayout, h_out: int, w_out: int, H: int, W: int) -> tuple[F32, F32]:
    """Soft cast-shadow and contact-shadow masks (H, W) in [0, 1] of the table-top objects.

    The cast shadow of an object is the convex hull of its vertices projected along the
    light onto the table plane, blurred by the penumbra width; the contact shadow is the
    hull of the vertices touching the table, blurred by 1 cm. Both are drawn at a quarter
    of the resolution of the ``W`` x ``H`` image and resized to ``w_out`` x ``h_out``.
    """
    s = _SHADOW_DOWNSCALE
    h, w = -(-H // s), -(-W // s)
    cast = np.zeros((h, w), np.float32)
    contact = np.zeros((h, w), np.float32)
    L = layout.light.direction
    cam = layout.camera
    R, t = layout.rotation, layout.translation
    for obj in layout.objects:
        if obj.role == "clutter":
            continue
        pw = obj.model.mesh.vertices @ obj.rotation.T + obj.position
        depth = float((R @ obj.position + t)[2])
        if depth <= 0.05:
            continue
        step = max(1, len(pw) // 400)
        shadow = pw[::step] - (pw[::step, 1] / L[1])[:, None] * L[None, :]
        foot = pw[pw[:, 1] < 0.01]
        for pts, mask, sig_m in ((shadow, cast, layout.light.softness), (foot, contact, 0.01)):
            if len(pts) < 3:
                continue
            uv, front = project_camera_points(pts @ R.T + t, cam.K, min_depth=0.01)
            if not front.all():
                continue
            uv = np.clip((uv + 0.5) / s - 0.5, -4 * w, 4 * w)
            hull = cv2.convexHull(np.rint(uv * 16).astype(np.int32))
            layer = np.zeros((h, w), np.uint8)
            cv2.fillConvexPoly(layer, hull, 255, cv2.LINE_8, 4)
            sigma = max(0.5, sig_m * cam.fx / depth / s)
            blurred = cv2.GaussianBlur(layer.astype(np.float32) * np.float32(1 / 255), (0, 0), sigma)
            np.maximum(mask, blurred, out=mask)
    return (
        np.asarray(cv2.resize(cast, (w_out, h_out), interpolation=cv2.INTER_LINEAR), np.float32),
        np.asarray(cv2.resize(contact, (w_out, h_out), interpolation=cv2.INTER_LINEAR), np.float32),
    )


def _sensor(img: F32, H: int, W: int, rng: np.random.Generator) -> F32:
    """Exposure, white balance, vignetting and blur on the linear image (H*W, 3)."""
    gain = float(np.exp(rng.uniform(np.log(0.7), np.log(1.4))))
    wb = 1.0 + rng.normal(0.0, 0.04, 3)
    img = img * (gain * wb).astype(np.float32)[None, :]  # float32 times float32
    k = rng.uniform(0.0, 0.35)
    if k > 0.02:
        yy = (np.arange(H, dtype=np.float32) - H / 2) / (H / 2)
        xx = (np.arange(W, dtype=np.float32) - W / 2) / (W / 2)
        vig = 1.0 - np.float32(k) * (0.5 * (xx[None, :] ** 2 + yy[:, None] ** 2))
        img = img * vig.reshape(-1, 1).astype(np.float32)
    sigma = rng.uniform(0.0, 1.1)
    if sigma > 0.3:
        img = np.asarray(cv2.GaussianBlur(img.reshape(H, W, 3), (0, 0), sigma), np.float32).reshape(-1, 3)
    return img


def _encode(img: F32, H: int, W: int, rng: np.random.Generator | None) -> NDArray[np.uint8]:
    """Gamma-2.2 encoding of linear RGB (H*W, 3) to uint8, with sensor noise when ``rng`` is given.

    The noise is triangular (the sum of two uniform bytes), standard deviation
    ``s0 + s1 * value / 255`` in 8-bit units: cheap, and as good as Gaussian for this.
    """
    out = np.clip(img, 0.0, 1.0)
    np.power(out, np.float32(1.0 / 2.2), out=out)
    out *= np.float32(255.0)
    if rng is not None:
        s0, s1 = rng.uniform(0.3, 2.5), rng.uniform(0.0, 3.0)
        b = np.frombuffer(rng.bytes(2 * out.size), np.uint8).reshape(2, *out.shape)
        noise = b[0].astype(np.float32) + b[1] - np.float32(255.0)
        noise *= np.float32(s0 / _TRI_STD) + np.float32(s1 / (255.0 * _TRI_STD)) * out
        out += noise
    out += np.float32(0.5)
    np.clip(out, 0.0, 255.0, out=out)
    return out.astype(np.uint8).reshape(H, W, 3)


#: Standard deviation of the sum of two independent uniform bytes minus 255.
_TRI_STD = float(np.sqrt(2.0 * (256.0**2 - 1.0) / 12.0))


def _background_image(layout: SceneLayout, H: int, W: int, shadows: bool) -> F32:
    """Linear RGB (H, W, 3) of the room and table, shaded at half resolution and upsampled.

    The background is smooth at the scale of a pixel (planes, textures, soft shadows),
    so shading it on the half-resolution grid (pixel centres at full-resolution
    coordinates ``2 i + 0.5``) and upsampling bilinearly loses little and saves most of
    its cost. Depth is not taken from here: it is ray-cast exactly at full resolution.
    """
    s = _BACKGROUND_DOWNSCALE
    h, w = -(-H // s), -(-W // s)
    cam = layout.camera
    xs = ((np.arange(w) * s + (s - 1) / 2.0 - cam.cx) / cam.fx).astype(np.float64)
    ys = ((np.arange(h) * s + (s - 1) / 2.0 - cam.cy) / cam.fy).astype(np.float64)
    depth, surf = _background_depth(layout, xs, ys, surfaces=True)
    cast, contact = _shadow_maps(layout, h, w, H, W) if shadows else (None, None)
    img = _shade_background(layout, np.arange(h * w), depth, surf, xs, ys, cast, contact).reshape(h, w, 3)
    return np.asarray(cv2.resize(img, (W, H), interpolation=cv2.INTER_LINEAR), np.float32) if s > 1 else img


def _soften_edges(img: F32, surface_id: NDArray[np.int32], H: int, W: int) -> F32:
    """Blend pixels on object and part boundaries with their 3x3 mean: a cheap stand-in for anti-aliasing.

    Only the colour changes; the instance map, NOCS and depth keep one surface per pixel.
    """
    sid = surface_id.reshape(H, W)
    edge = np.zeros((H, W), bool)
    d = sid[:, 1:] != sid[:, :-1]
    edge[:, 1:] |= d
    edge[:, :-1] |= d
    d = sid[1:] != sid[:-1]
    edge[1:] |= d
    edge[:-1] |= d
    rgb = img.reshape(H, W, 3)
    soft = cv2.blur(rgb, (3, 3))
    idx = np.flatnonzero(edge)
    out = img.copy()
    out[idx] = np.float32(0.4) * img[idx] + np.float32(0.6) * soft.reshape(-1, 3)[idx]
    return out


def develop(img: F32, H: int, W: int, sensor_effects: bool, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Linear RGB (H*W, 3) or (H, W, 3) float32 -> the (H, W, 3) uint8 image, through the sensor model.

    With ``sensor_effects``: exposure, white balance, vignetting, blur, then gamma 2.2 with
    sensor noise (drawn from ``rng``); without: gamma 2.2 only.
    """
    img = np.asarray(img, np.float32).reshape(H * W, 3)
    if sensor_effects:
        return _encode(_sensor(img, H, W, rng), H, W, rng)
    return _encode(img, H, W, None)


def render_layout(
    layout: SceneLayout,
    sensor_effects: bool,
    shadows: bool,
    rng: np.random.Generator,
    backdrop: F32 | None = None,
) -> RenderedLayout:
    """Render a layout to colour, per-pixel object index, part, NOCS and depth.

    Args:
        layout: the :class:`SceneLayout`.
        sensor_effects: apply exposure, white balance, vignetting, blur and noise.
        shadows: draw soft shadows on the table.
        rng: the scene's generator (sensor effects draw from it).
        backdrop: (H, W, 3) float32 linear RGB shown instead of the room and table (a
            photo), without shadows; None renders the room. The depth, the masks and
            the depth test of the objects are the room's either way.

    Returns:
        The :class:`RenderedLayout`.
    """
    cam = layout.camera
    H, W = int(cam.height or 0), int(cam.width or 0)
    V, F, A, fobj, fmat, fpart, materials = _gather_objects(layout)
    frag = rasterize(V, F, cam.K, H, W)
    xs, ys = _camera_rays(layout)
    if backdrop is None:
        img = np.ascontiguousarray(_background_image(layout, H, W, shadows)).reshape(H * W, 3)
    else:
        if backdrop.shape != (H, W, 3) or backdrop.dtype != np.float32:
            raise InputError(f"backdrop must be ({H}, {W}, 3) float32, got {backdrop.shape} {backdrop.dtype}")
        img = np.array(backdrop, np.float32).reshape(H * W, 3)
    obj_map = np.full(H * W, -1, np.int32)
    part_map = np.full(H * W, -1, np.int32)
    nocs = np.full((H * W, 3), np.nan, np.float32)
    depth = _background_depth(layout, xs, ys, surfaces=False)[0].reshape(-1)

    # the room is part of the depth test: floor clutter behind the table is hidden by it
    front = frag.depth <= depth[frag.pixels]
    pix, faces, bary, zf = frag.pixels[front], frag.faces[front], frag.bary[front], frag.depth[front]
    if len(pix):
        tri = F[faces]
        b = bary.astype(np.float32)
        at = b[:, 0:1] * A[tri[:, 0]] + b[:, 1:2] * A[tri[:, 1]] + b[:, 2:3] * A[tri[:, 2]]
        rays = np.stack([xs[pix % W], ys[pix // W], np.ones(len(pix))], axis=1).astype(np.float32)
        img[pix] = _shade_objects(layout, materials, fmat[faces], at, rays)
        depth[pix] = zf
        obj_map[pix] = fobj[faces]
        part_map[pix] = fpart[faces]
        nocs[pix] = at[:, 6:9]

    img = _soften_edges(img, obj_map * 64 + part_map, H, W)
    return RenderedLayout(
        image=develop(img, H, W, sensor_effects, rng),
        object_index=obj_map.reshape(H, W),
        part=part_map.reshape(H, W),
        nocs=nocs.reshape(H, W, 3),
        depth=depth.reshape(H, W).astype(np.float32),
    )
