"""Scene layout of SynthNOCS: a room, a table, objects resting on it, a light and a camera.

The world frame has y up and the table top at y = 0; the room is an axis-aligned box
around the table with the floor at ``-table height``. Objects stand upright on the table
(random yaw) with non-overlapping footprints, so they never interpenetrate; they are
placed where a random pixel of the image sees the table, so they are in view and often
occlude each other. Large clutter objects stand on the floor along the walls.

Everything is drawn from one ``numpy.random.Generator`` in a fixed order: the layout of
image ``i`` depends only on that generator (see :func:`lightproto.data.synth.scene_rng`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...geometry import rotation_about_y
from ...types import CATEGORIES, F64, Camera
from . import appearance as ap
from .config import SynthConfig
from .shapes import ObjectModel, make_clutter, make_distractor, make_object

__all__ = ["PlacedObject", "Room", "Lighting", "SceneLayout", "sample_layout", "look_at"]

#: Gap kept between object footprints and to the table edge, metres.
_FOOTPRINT_MARGIN = 0.004
#: Clearance kept between the camera centre and an object's bounding sphere, metres.
_CAMERA_CLEARANCE = 0.08
#: Placement attempts per object before it is left out.
_PLACE_TRIES = 40


@dataclass(frozen=True, eq=False)
class PlacedObject:
    """An object model with its pose in the world.

    Attributes:
        model: the :class:`ObjectModel` (NOCS frame, metres).
        rotation: (3, 3) float64 world_from_obj rotation (a yaw about y).
        position: (3,) float64 world position of the object's box centre, metres.
        role: "target" (labelled), "distractor" (in the instance map, class 0) or
            "clutter" (background).
    """

    model: ObjectModel
    rotation: F64
    position: F64
    role: str


@dataclass(frozen=True, eq=False)
class Room:
    """The static background: a table slab inside a box-shaped room.

    Attributes:
        table: (x0, x1, z0, z1) extent of the table top (at y = 0), metres.
        table_thickness: metres.
        bounds: (x0, x1, y0, y1, z0, z1) of the room; y0 is the floor, y1 the ceiling.
        materials: materials of the table top, table edge, floor, walls (+x, -x, +z, -z)
            and ceiling, in this order.
        tiles: metres per texture repeat of the same surfaces.
    """

    table: tuple[float, float, float, float]
    table_thickness: float
    bounds: tuple[float, float, float, float, float, float]
    materials: tuple[ap.Material, ...]
    tiles: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class Lighting:
    """One directional light plus hemispheric ambient light (linear RGB).

    Attributes:
        direction: (3,) unit vector from the scene toward the light, world frame.
        color: (3,) light colour times intensity.
        sky: (3,) ambient light from above.
        ground: (3,) ambient light from below.
        shadow_strength: darkening of the table in full shadow, in [0, 1].
        softness: penumbra width on the table, metres.
        fill_direction: (3,) unit vector toward a second, weaker light without shadows
            or highlights (a window, a lamp).
        fill_color: (3,) its colour times intensity (zero when there is none).
    """

    direction: F64
    color: F64
    sky: F64
    ground: F64
    shadow_strength: float
    softness: float
    fill_direction: F64
    fill_color: F64


@dataclass(frozen=True, eq=False)
class SceneLayout:
    """Everything a renderer needs: camera, objects, room and light.

    Attributes:
        camera: intrinsics with the image size.
        rotation: (3, 3) float64 cam_from_world rotation (OpenCV camera).
        translation: (3,) float64 cam_from_world translation, metres.
        objects: targets first (in instance-id order), then distractors, then clutter.
        room: the :class:`Room`.
        light: the :class:`Lighting`.
    """

    camera: Camera
    rotation: F64
    translation: F64
    objects: tuple[PlacedObject, ...]
    room: Room
    light: Lighting

    @property
    def center(self) -> F64:
        """(3,) camera centre in the world, metres."""
        return -self.rotation.T @ self.translation


def look_at(eye: F64, target: F64, roll_rad: float = 0.0) -> tuple[F64, F64]:
    """cam_from_world (R, t) of an OpenCV camera at ``eye`` looking at ``target``, y up in the world.

    The image x axis is horizontal (before the roll) and the image y axis points down.

    Example:
        >>> R, t = look_at(np.array([0.0, 0.0, 2.0]), np.zeros(3))
        >>> R.round(6) + 0.0, t.round(6) + 0.0
        (array([[ 1.,  0.,  0.],
               [ 0., -1.,  0.],
               [ 0.,  0., -1.]]), array([0., 0., 2.]))
    """
    f = target - eye
    f = f / np.linalg.norm(f)
    right = np.cross(f, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    R = np.stack([right, down, f])
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
    return R, -R @ eye


def _sample_categories(config: SynthConfig, rng: np.random.Generator, n: int) -> list[str]:
    cats: list[str] = []
    for _ in range(n):
        if cats and rng.random() < config.repeat_prob:
            cats.append(cats[int(rng.integers(0, len(cats)))])
        else:
            cats.append(ap.pick(rng, CATEGORIES, config.category_weights))
    return cats


def _footprint(model: ObjectModel, yaw: float, center: F64) -> F64:
    """(4, 2) world (x, z) corners of the object's box footprint, grown by the margin."""
    e = model.extent / 2.0 + _FOOTPRINT_MARGIN
    local = np.array([[e[0], e[2]], [-e[0], e[2]], [-e[0], -e[2]], [e[0], -e[2]]])
    c, s = math.cos(yaw), math.sin(yaw)
    # rotation_about_y maps object (x, z) to world (c x + s z, -s x + c z)
    return np.stack([c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1]], axis=1) + center


def _overlap(a: F64, b: F64) -> bool:
    """Separating-axis test of two convex quads (4, 2), after a cheap bounding-circle test."""
    ax, az = (a[0] + a[2]) / 2.0  # quads from _footprint: the centre is the mean of opposite corners
    bx, bz = (b[0] + b[2]) / 2.0
    ra = math.hypot(*(a[0] - (ax, az)))
    rb = math.hypot(*(b[0] - (bx, bz)))
    if math.hypot(ax - bx, az - bz) > ra + rb:
        return False
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.max(axis=0) < pb.min(axis=0)) | (pb.max(axis=0) < pa.min(axis=0))):
            return False
    return True


def _sample_room(rng: np.random.Generator) -> tuple[tuple[float, float, float, float], float, float]:
    hx, hz = rng.uniform(0.45, 1.2), rng.uniform(0.35, 0.8)
    return (-hx, hx, -hz, hz), float(rng.uniform(0.02, 0.05)), float(rng.uniform(0.68, 0.8))


def _room_materials(rng: np.random.Generator) -> tuple[tuple[ap.Material, ...], tuple[float, ...]]:
    kind = rng.random()
    if kind < 0.35:
        top = ap.wood(rng)
    elif kind < 0.55:
        top = ap.cloth(rng)
    elif kind < 0.7:
        top = ap.noise_texture(ap.random_color(rng), ap.random_color(rng), rng)
    elif kind < 0.8:
        top = ap.tiles(rng)
    elif kind < 0.9:
        top = ap.marble(rng)
    else:
        top = ap.solid(ap.random_color(rng), rng, 0.2)
    table = ap.Material(top, specular=float(rng.uniform(0.0, 0.5)), shininess=float(rng.uniform(5, 80)))
    edge = ap.Material((top * np.float32(rng.uniform(0.5, 0.9))).astype(np.float32), specular=0.1, shininess=10.0)
    fk = rng.random()
    small = (128, 128)
    floor_tex = (
        ap.wood(rng, small)
        if fk < 0.4
        else ap.tiles(rng, small)
        if fk < 0.7
        else ap.cloth(rng, small)
        if fk < 0.85
        else ap.marble(rng, small)
    )
    floor = ap.Material(floor_tex, specular=float(rng.uniform(0.0, 0.3)), shininess=20.0)
    walls = []
    base = ap.wall(rng, small)
    for _ in range(4):
        tex = base if rng.random() < 0.6 else ap.wall(rng, small)
        walls.append(
            ap.Material((tex * np.float32(rng.uniform(0.8, 1.1))).astype(np.float32), specular=0.02, shininess=5.0)
        )
    ceiling = ap.Material(ap.solid(ap.random_color(rng, "light"), rng, 0.05), specular=0.0, shininess=1.0)
    tiles = (
        float(rng.uniform(0.3, 1.5)),
        0.3,
        float(rng.uniform(0.5, 2.0)),
        *(float(rng.uniform(1.5, 3.5)) for _ in range(4)),
        2.0,
    )
    return (table, edge, floor, *walls, ceiling), tiles


def _sample_light(rng: np.random.Generator) -> Lighting:
    el = math.radians(rng.uniform(25.0, 85.0))
    az = rng.uniform(0.0, 2 * math.pi)
    d = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    warm = rng.uniform(-1.0, 1.0)
    tint = np.array([1.0 + 0.12 * warm, 1.0, 1.0 - 0.15 * warm])
    color = tint * rng.uniform(0.7, 1.6)
    amb = rng.uniform(0.15, 0.45)
    sky = amb * np.array([1.0 - 0.05 * warm, 1.0, 1.0 + 0.08 * warm])
    ground = sky * rng.uniform(0.4, 0.8)
    fel = math.radians(rng.uniform(10.0, 70.0))
    faz = az + math.pi + rng.uniform(-1.5, 1.5)  # mostly from the other side
    fd = np.array([math.cos(fel) * math.sin(faz), math.sin(fel), math.cos(fel) * math.cos(faz)])
    fill = (
        color * rng.uniform(0.0, 0.4) * (1.0 + 0.1 * rng.uniform(-1.0, 1.0, 3)) if rng.random() < 0.7 else np.zeros(3)
    )
    return Lighting(d, color, sky, ground, float(rng.uniform(0.35, 0.85)), float(rng.uniform(0.004, 0.03)), fd, fill)


def _ray_to_table(camera: Camera, R: F64, center: F64, u: float, v: float) -> F64 | None:
    ray = R.T @ np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    if ray[1] >= -1e-6:
        return None
    t = -center[1] / ray[1]
    return center + t * ray


def sample_layout(config: SynthConfig, rng: np.random.Generator) -> SceneLayout:
    """Draw the layout of one scene.

    Args:
        config: the :class:`SynthConfig`.
        rng: the scene's generator; the layout is a function of its state.

    Returns:
        The :class:`SceneLayout`. Objects that found no free place on the visible table
        after a few tries are left out, so a scene can hold fewer objects than drawn
        (the first, largest target is always placed at the point the camera looks at).
    """
    cam = config.intrinsics
    table, thickness, table_h = _sample_room(rng)
    hx, hz = table[1], table[3]
    target = np.array([rng.uniform(-1, 1) * max(0.0, hx - 0.4), 0.0, rng.uniform(-1, 1) * max(0.0, hz - 0.4)])
    el = math.radians(rng.uniform(*config.elevation_deg))
    az = rng.uniform(0.0, 2 * math.pi)
    dist = rng.uniform(*config.distance_m)
    eye = target + dist * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    roll = math.radians(rng.uniform(-config.roll_deg, config.roll_deg))
    R, t = look_at(eye, target, roll)

    n_t = int(rng.integers(config.objects[0], config.objects[1] + 1))
    n_d = int(rng.integers(config.distractors[0], config.distractors[1] + 1))
    models = [make_object(c, rng, config.mug_frame) for c in _sample_categories(config, rng, n_t)]
    models += [make_distractor(rng) for _ in range(n_d)]
    roles = ["target"] * n_t + ["distractor"] * n_d
    area = np.array([m.extent[0] * m.extent[2] for m in models])
    order = np.argsort(-area[:n_t], kind="stable").tolist() + list(range(n_t, n_t + n_d))
    placed: dict[int, PlacedObject] = {}
    feet: list[F64] = []
    W, H = config.width, config.height
    for rank, i in enumerate(order):
        m = models[i]
        radius = float(np.linalg.norm(m.extent)) / 2.0
        for attempt in range(_PLACE_TRIES):
            yaw = rng.uniform(0.0, 2 * math.pi)
            hit = target.copy() if rank == 0 and attempt < 8 else None
            if hit is None:
                hit = _ray_to_table(cam, R, eye, rng.uniform(0.05, 0.95) * W, rng.uniform(0.12, 0.97) * H)
                if hit is None:
                    continue
            p = hit
            foot = _footprint(m, yaw, p[[0, 2]])
            if not (
                np.all(foot[:, 0] > table[0])
                and np.all(foot[:, 0] < table[1])
                and np.all(foot[:, 1] > table[2])
                and np.all(foot[:, 1] < table[3])
            ):
                continue
            centre = np.array([p[0], m.extent[1] / 2.0, p[2]])
            if np.linalg.norm(centre - eye) < radius + _CAMERA_CLEARANCE:
                continue
            if any(_overlap(foot, f) for f in feet):
                continue
            feet.append(foot)
            placed[i] = PlacedObject(m, rotation_about_y(yaw), centre, roles[i])
            break
    objects = [placed[i] for i in range(n_t + n_d) if i in placed]

    # room box around the table and the camera
    lo = np.minimum([table[0], table[2]], [eye[0], eye[2]]) - rng.uniform(0.6, 2.5, 2)
    hi = np.maximum([table[1], table[3]], [eye[0], eye[2]]) + rng.uniform(0.6, 2.5, 2)
    floor = -table_h
    ceil = max(floor + rng.uniform(2.4, 3.2), eye[1] + 0.3)
    bounds = (float(lo[0]), float(hi[0]), float(floor), float(ceil), float(lo[1]), float(hi[1]))
    n_c = int(rng.integers(config.clutter[0], config.clutter[1] + 1))
    for _ in range(n_c):
        m = make_clutter(rng)
        for _attempt in range(10):
            wall = int(rng.integers(0, 4))
            gap = rng.uniform(0.02, 0.4) + max(m.extent[0], m.extent[2]) / 2
            if wall < 2:
                x = bounds[1] - gap if wall == 0 else bounds[0] + gap
                z = rng.uniform(bounds[4] + gap, bounds[5] - gap)
            else:
                z = bounds[5] - gap if wall == 2 else bounds[4] + gap
                x = rng.uniform(bounds[0] + gap, bounds[1] - gap)
            yaw = rng.uniform(-0.3, 0.3) + (math.pi / 2 if wall < 2 else 0.0)
            foot = _footprint(m, yaw, np.array([x, z]))
            tab = np.array([[table[0], table[2]], [table[1], table[2]], [table[1], table[3]], [table[0], table[3]]])
            centre = np.array([x, floor + m.extent[1] / 2.0, z])
            if _overlap(foot, tab * 1.1) or np.linalg.norm(centre - eye) < float(np.linalg.norm(m.extent)) / 2 + 0.3:
                continue
            if any(_overlap(foot, f) for f in feet):
                continue
            feet.append(foot)
            objects.append(PlacedObject(m, rotation_about_y(yaw), centre, "clutter"))
            break
    materials, tiles = _room_materials(rng)
    room = Room(table, thickness, bounds, materials, tiles)
    return SceneLayout(cam, R, t, tuple(objects), room, _sample_light(rng))
