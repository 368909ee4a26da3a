"""Procedural object models of the six NOCS categories and of unlabelled distractors.

Every model is built in metres and then centred on its tight 3D bounding box, so its
vertices are in the NOCS canonical frame up to the scale (``ObjectModel.scale``, the
metric box diagonal); ``vertices / scale`` are the NOCS coordinates minus 0.5.

Canonical axes (NOCS frame: right-handed, y up):

============  ==========================================================================
bottle        revolved about y (symmetric): body, shoulder, neck, cap; some with a waist.
bowl          revolved about y (symmetric): foot ring, outer wall, rounded rim, inside.
can           revolved about y (symmetric): bottom dome, chamfers, body, rim, recessed lid.
mug           revolved body about y, open with an inside; the handle points along **+x**
              (as in object-deformnet's mug relabelling, where the handle extends toward
              +x of the body axis). By default centred on the tight box, so the body
              axis is at x = -handle reach / 2; ``SynthConfig(mug_frame="axis")`` keeps
              the origin on the body axis with a box symmetric about it, as REAL275's
              preprocessed labels have it.
laptop        base in the xz plane with the keyboard on top (+y); the hinge runs along
              **x** at the back (-z) edge; the display faces **+z** (the user sits at +z)
              and opens 70-135 deg from the keyboard.
camera        body box with the lens barrel along **+z**; viewfinder hump and shutter
              button on top (+y), grip on the -x side of the front.
============  ==========================================================================

Sizes are drawn from ranges around the REAL275 mean sizes (shared/PAPER_NOTES.md A.2) with
aspect ratios varied independently, so every category has real intra-class variation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from ...errors import InputError
from ...types import CATEGORIES, F64
from . import appearance as ap
from .mesh import Mesh, Section, axis_rotation, box, merge, revolve, sweep_tube

__all__ = ["ObjectModel", "make_object", "make_distractor", "make_clutter", "SHAPE_MAKERS"]


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One procedural object in its canonical frame, with its materials.

    Attributes:
        category: a name of ``CATEGORIES``, or None for a distractor / clutter object.
        kind: the generator that made it ("bottle", ..., "box", "ball", ...).
        mesh: the :class:`Mesh` in metres, in the NOCS frame: centred on its axis-aligned
            box (a mug made with ``frame="axis"`` is centred on its body axis instead).
        materials: one :class:`Material` per part of the mesh.
        handle_part: the part index of a mug's handle, else None.
        extent: (3,) float64 metres, the box extents along object x, y, z:
            ``2 * max |vertex|`` per axis (object-deformnet's ``size``), i.e. the tight box
            for a model centred on its box, the box symmetric about the axis otherwise.
    """

    category: str | None
    kind: str
    mesh: Mesh
    materials: tuple[ap.Material, ...]
    handle_part: int | None = None
    extent: F64 = field(init=False, repr=False)

    def __post_init__(self) -> None:
        lo, hi = self.mesh.bounds()
        object.__setattr__(self, "extent", 2.0 * np.maximum(np.abs(lo), np.abs(hi)))

    @property
    def scale(self) -> float:
        """The metric box diagonal (metres): the NOCS -> metric scale."""
        return float(np.linalg.norm(self.extent))

    @property
    def size_normalized(self) -> F64:
        """(3,) float64 box extents in units of the scale (norm 1)."""
        e = self.extent
        return e / np.linalg.norm(e)


def _centred(
    category: str | None,
    kind: str,
    mesh: Mesh,
    materials: list[ap.Material],
    handle: int | None = None,
    keep_x: bool = False,
) -> ObjectModel:
    """The model centred on its box (along y and z only with ``keep_x``: x = 0 stays the origin)."""
    lo, hi = mesh.bounds()
    shift = -(lo + hi) / 2.0
    if keep_x:
        shift[0] = 0.0
    m = mesh.transformed(np.eye(3), shift)
    if m.num_parts > len(materials):
        raise InputError(f"{kind}: mesh has {m.num_parts} parts but {len(materials)} materials")
    return ObjectModel(category, kind, m, tuple(materials), handle)


def _glossy(rng: np.random.Generator, tex: ap.F32, lo: float = 0.2, hi: float = 0.7) -> ap.Material:
    return ap.Material(tex, specular=float(rng.uniform(lo, hi)), shininess=float(rng.uniform(20, 120)))


def _matte(rng: np.random.Generator, tex: ap.F32) -> ap.Material:
    return ap.Material(tex, specular=float(rng.uniform(0.0, 0.15)), shininess=float(rng.uniform(4, 20)))


def _metal(rng: np.random.Generator, color: np.ndarray | None = None) -> ap.Material:
    c = ap.random_color(rng, "metal") if color is None else color
    return ap.Material(
        ap.solid(c, rng, 0.04),
        specular=float(rng.uniform(0.5, 0.9)),
        shininess=float(rng.uniform(40, 200)),
        metallic=float(rng.uniform(0.6, 1.0)),
    )


def _arc(
    c: tuple[float, float], radius: float, a0: float, a1: float, n: int
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    a = np.linspace(a0, a1, n)
    return tuple(c[0] + radius * np.cos(a)), tuple(c[1] + radius * np.sin(a))


# ----------------------------------------------------------------------------- bottle


def make_bottle(rng: np.random.Generator, segments: int = 40) -> ObjectModel:
    """A bottle: bottom, body (label band), shoulder, neck and cap; 55-100 mm wide, 150-300 mm tall."""
    R = rng.uniform(0.028, 0.05)
    H = rng.uniform(0.15, 0.30)
    rn = max(0.010, R * rng.uniform(0.28, 0.55))
    hc = rng.uniform(0.012, 0.03)
    rc = rn * rng.uniform(1.04, 1.25)
    body_h = H * rng.uniform(0.42, 0.68)
    shoulder_h = H * rng.uniform(0.08, 0.25)
    neck_h = max(0.01, H - hc - body_h - shoulder_h)
    waist = rng.uniform(0.0, 0.1) if rng.random() < 0.35 else 0.0
    heel = min(R * 0.25, 0.008)
    push = rng.uniform(0.0, 0.008)
    y_body0, y_body1 = heel, body_h
    lab0, lab1 = sorted(rng.uniform(y_body0 + 0.1 * body_h, y_body1 - 0.05 * body_h, 2))
    if lab1 - lab0 < 0.25 * body_h:
        lab0, lab1 = y_body0 + 0.2 * body_h, y_body1 - 0.1 * body_h

    def body_r(y: np.ndarray) -> np.ndarray:
        t = (y - y_body0) / (y_body1 - y_body0)
        return R * (1.0 - waist * np.sin(np.pi * t) ** 2)

    sh_p = rng.uniform(1.5, 4.0)
    t = np.linspace(0.0, 1.0, 10)
    sh_r = rn + (R - rn) * (1.0 - t**sh_p) ** (1.0 / sh_p)
    sh_y = body_h + shoulder_h * t
    yb = [np.linspace(y_body0, lab0, 4), np.linspace(lab0, lab1, 6), np.linspace(lab1, y_body1, 4)]
    hx, hy = _arc((R - heel, heel), heel, -np.pi / 2, 0.0, 4)
    y_neck1 = body_h + shoulder_h + neck_h
    lip = rn * 1.08
    sections = [
        Section((0.0, R - heel), (push, 0.0), 0, (0.5, 0.6)),
        Section(hx, hy, 0, (0.7, 0.9)),
        Section(tuple(body_r(yb[0])), tuple(yb[0]), 0),
        Section(tuple(body_r(yb[1])), tuple(yb[1]), 1),
        Section(tuple(body_r(yb[2])), tuple(yb[2]), 0),
        Section(tuple(sh_r), tuple(sh_y), 0),
        Section((rn, rn, lip, rn), (body_h + shoulder_h, y_neck1 - 0.006, y_neck1 - 0.004, y_neck1), 0),
        Section((rc, rc), (y_neck1 - 0.002, y_neck1 + hc), 2),
        Section((rc, rc * 0.96, 0.0), (y_neck1 + hc, y_neck1 + hc + 0.0015, y_neck1 + hc + 0.0015), 2),
    ]
    # the cap's underside closes the step from the neck to the cap radius
    sections.insert(7, Section((rn, rc), (y_neck1 - 0.002, y_neck1 - 0.002), 2))
    mesh = revolve(sections, segments)
    glass = rng.random()
    if glass < 0.35:  # glass: green, brown, clear-ish, blue
        tint = [ap.random_color(rng, "vivid") * 0.5, np.array([0.35, 0.2, 0.08]), np.array([0.75, 0.8, 0.8])][
            int(rng.integers(0, 3))
        ]
        body = ap.Material(
            ap.solid(np.asarray(tint, np.float32), rng, 0.1),
            specular=float(rng.uniform(0.6, 1.0)),
            shininess=float(rng.uniform(80, 300)),
        )
    else:  # plastic
        body = _glossy(rng, ap.object_texture(rng, allow_label=False), 0.3, 0.8)
    lab = _glossy(rng, ap.label(ap.random_color(rng), rng), 0.05, 0.4) if rng.random() < 0.8 else body
    cap = _metal(rng) if rng.random() < 0.3 else _glossy(rng, ap.solid(ap.random_color(rng), rng))
    return _centred("bottle", "bottle", mesh, [body, lab, cap])


# ----------------------------------------------------------------------------- bowl


def make_bowl(rng: np.random.Generator, segments: int = 48) -> ObjectModel:
    """A bowl: foot ring, curved outer wall, rounded rim and a visible inside; 120-220 mm wide."""
    R = rng.uniform(0.06, 0.11)
    h = R * rng.uniform(0.35, 0.75)
    wall = rng.uniform(0.003, 0.007)
    rf = R * rng.uniform(0.32, 0.55)
    fh = rng.uniform(0.004, 0.011)
    ft = rng.uniform(0.003, 0.007)
    tmax = rng.uniform(0.55, 1.0) * np.pi / 2
    n = 14
    th = np.linspace(0.0, tmax, n)
    ro = rf + (R - rf) * np.sin(th) / np.sin(tmax)
    yo = fh + (h - fh) * (1 - np.cos(th)) / (1 - np.cos(tmax))
    # inner wall: the outer curve shrunk by the wall thickness, walked downwards
    rb = max(0.3 * rf, rf - wall)
    ri = rb + (R - wall - rb) * np.sin(th) / np.sin(tmax)
    yi = fh + wall + (h - fh - wall) * (1 - np.cos(th)) / (1 - np.cos(tmax))
    ao_in = rng.uniform(0.45, 0.75)
    rx, ry = _arc((R - wall / 2, h), wall / 2, 0.0, np.pi, 6)
    sections = [
        Section((0.0, rf - ft), (fh * 0.7, fh * 0.7), 3, (0.35, 0.4)),
        Section((rf - ft, rf - ft), (fh * 0.7, 0.0), 3, (0.4, 0.5)),
        Section((rf - ft, rf), (0.0, 0.0), 3, (0.5, 0.5)),
        Section((rf, rf), (0.0, fh), 3, (0.6, 0.75)),
        Section(tuple(ro), tuple(yo), 0, (0.8, 1.0)),
        Section(rx, ry, 1),
        Section(tuple(ri[::-1]), tuple(yi[::-1]), 2, (1.0, ao_in)),
        Section((rb, 0.0), (fh + wall, fh + wall), 2, (ao_in, ao_in * 0.95)),
    ]
    mesh = revolve(sections, segments)
    outer_tex = ap.object_texture(rng, allow_label=False)
    same = rng.random() < 0.5
    inner_tex = outer_tex if same else ap.solid(ap.random_color(rng, ap.pick(rng, ["light", "any"])), rng)
    outer = _glossy(rng, outer_tex, 0.15, 0.6)
    inner = _glossy(rng, inner_tex, 0.15, 0.6)
    rim = inner if rng.random() < 0.5 else outer
    foot = _matte(rng, ap.solid(ap.random_color(rng, "neutral"), rng)) if rng.random() < 0.4 else outer
    return _centred("bowl", "bowl", mesh, [outer, rim, inner, foot])


# ----------------------------------------------------------------------------- can


def make_can(rng: np.random.Generator, segments: int = 40) -> ObjectModel:
    """A drink or food can: domed bottom, chamfers, printed body, rim and a recessed lid; 52-84 mm wide."""
    R = rng.uniform(0.026, 0.042)
    H = rng.uniform(0.09, 0.17) if rng.random() < 0.8 else rng.uniform(0.05, 0.09)
    ch_b = rng.uniform(0.004, 0.012)
    ch_t = rng.uniform(0.004, 0.014)
    neck = R * rng.uniform(0.82, 0.95)
    lid_r = neck * rng.uniform(0.9, 0.97)
    rim_h = rng.uniform(0.001, 0.003)
    recess = rng.uniform(0.002, 0.006)
    sections = [
        Section((0.0, R * 0.6), (rng.uniform(0.002, 0.008), 0.0), 0, (0.4, 0.5)),
        Section((R * 0.6, R * 0.85, R), (0.0, 0.0, ch_b), 0, (0.5, 0.8)),
        Section((R, R), (ch_b, H - ch_t), 1),
        Section((R, neck, neck), (H - ch_t, H - rim_h - 0.001, H - rim_h), 0),
        Section((neck, neck * 1.01, neck * 0.99, lid_r), (H - rim_h, H, H, H - rim_h), 0),
        Section((lid_r, lid_r), (H - rim_h, H - recess), 0, (0.9, 0.7)),
        Section((lid_r, 0.0), (H - recess, H - recess), 0, (0.7, 0.75)),
    ]
    mesh = revolve(sections, segments)
    rim = _metal(rng)
    if rng.random() < 0.75:
        body = ap.Material(
            ap.label(ap.random_color(rng), rng),
            specular=float(rng.uniform(0.3, 0.8)),
            shininess=float(rng.uniform(30, 150)),
            metallic=float(rng.uniform(0.0, 0.4)),
        )
    else:
        body = ap.Material(
            ap.object_texture(rng),
            specular=float(rng.uniform(0.4, 0.9)),
            shininess=float(rng.uniform(30, 150)),
            metallic=float(rng.uniform(0.3, 0.9)),
        )
    return _centred("can", "can", mesh, [rim, body])


# ----------------------------------------------------------------------------- mug


def make_mug(rng: np.random.Generator, segments: int = 40, frame: str = "box") -> ObjectModel:
    """A mug: open body with an inside and a handle along +x; 70-115 mm wide, 70-120 mm tall.

    Args:
        rng: the generator.
        segments: angular segments of the body.
        frame: "box" centres the mug on its tight box (the body axis is then at
            x = -handle reach / 2); "axis" keeps the origin on the body axis with a box
            symmetric about it (``size = 2 max |x|``), object-deformnet's relabelling of the
            REAL275 / CAMERA25 mugs (shared/PAPER_NOTES.md E.4), under which a mug with a
            hidden handle has an unambiguous translation.
    """
    if frame not in ("box", "axis"):
        raise InputError(f"frame must be 'box' or 'axis', got {frame!r}")
    Rb = rng.uniform(0.035, 0.056)
    Rt = Rb * rng.uniform(0.9, 1.15)
    h = rng.uniform(0.07, 0.12)
    wall = rng.uniform(0.0035, 0.006)
    bot = rng.uniform(0.005, 0.011)
    bev = min(0.006, 0.25 * Rb)
    belly = rng.uniform(-0.06, 0.08) if rng.random() < 0.4 else 0.0
    n = 10
    s = np.linspace(0.0, 1.0, n)
    y_out = bev + (h - bev) * s
    r_out = Rb + (Rt - Rb) * s + belly * Rb * np.sin(np.pi * s)
    bx, by = _arc((Rb - bev, bev), bev, -np.pi / 2, 0.0, 4)
    ri_top = Rt - wall
    ri_bot = Rb - wall
    y_in = bot + (h - bot) * s
    r_in = ri_bot + (ri_top - ri_bot) * s + belly * Rb * np.sin(np.pi * s)
    ao_in = rng.uniform(0.4, 0.7)
    rx, ry = _arc((Rt - wall / 2, h), wall / 2, 0.0, np.pi, 6)
    inner_corner = min(0.006, 0.3 * ri_bot)
    cx_, cy_ = _arc((ri_bot - inner_corner, bot + inner_corner), inner_corner, 0.0, -np.pi / 2, 4)
    sections = [
        Section((0.0, Rb - bev), (0.0015, 0.0), 0, (0.4, 0.5)),
        Section(bx, by, 0, (0.6, 0.8)),
        Section(tuple(r_out), tuple(y_out), 0, (0.85, 1.0)),
        Section(rx, ry, 1),
        Section(tuple(r_in[::-1]), tuple(y_in[::-1]), 2, (1.0, ao_in)),
        Section(cx_, cy_, 2, (ao_in, ao_in)),
        Section((ri_bot - inner_corner, 0.0), (bot, bot), 2, (ao_in, ao_in * 0.9)),
    ]
    body = revolve(sections, segments)
    # handle: a (super)elliptic arc in the xy plane from the upper to the lower attachment
    span = h * rng.uniform(0.28, 0.42)
    yc = h * rng.uniform(0.45, 0.58)
    reach = rng.uniform(0.018, 0.035)
    p = rng.uniform(2.0, 4.0)
    th = np.linspace(np.pi / 2, -np.pi / 2, 24)
    c, s_ = np.cos(th), np.sin(th)
    ce = np.sign(c) * np.abs(c) ** (2.0 / p)
    se = np.sign(s_) * np.abs(s_) ** (2.0 / p)
    yy = yc + span * se
    r_at = Rb + (Rt - Rb) * np.clip((yy - bev) / (h - bev), 0.0, 1.0)
    xx = r_at - 0.4 * wall + reach * ce
    ht = rng.uniform(0.003, 0.0055)
    hw = rng.uniform(ht * 1.0, ht * 2.2)
    handle = sweep_tube(np.stack([xx, yy, np.zeros_like(xx)], axis=1), ht, hw, 12, part=3)
    mesh = merge([body, handle])
    outer_tex = ap.object_texture(rng)
    outer = _glossy(rng, outer_tex, 0.2, 0.7)
    inner = (
        outer
        if rng.random() < 0.4
        else _glossy(rng, ap.solid(ap.random_color(rng, ap.pick(rng, ["light", "any"])), rng))
    )
    rim = inner if rng.random() < 0.6 else outer
    hcol = outer if rng.random() < 0.7 else _glossy(rng, ap.solid(ap.random_color(rng), rng))
    return _centred("mug", "mug", mesh, [outer, rim, inner, hcol], handle=3, keep_x=frame == "axis")


# ----------------------------------------------------------------------------- laptop


def make_laptop(rng: np.random.Generator) -> ObjectModel:
    """A laptop: base with keyboard, screen hinged along x at the back, display facing +z, open 70-135 deg."""
    W = rng.uniform(0.28, 0.40)
    D = W * rng.uniform(0.62, 0.75)
    tb = rng.uniform(0.010, 0.024)
    ts = rng.uniform(0.004, 0.010)
    Ls = D * rng.uniform(0.88, 1.0)
    alpha = np.radians(rng.uniform(70.0, 135.0))
    # parts: 0 shell, 1 keyboard deck, 2 display
    base = box([W, tb, D], [0.0, tb / 2, 0.0], parts=[0, 0, 1, 0, 0, 0])
    screen = box([W, Ls, ts], [0.0, Ls / 2, -ts / 2], parts=[0, 0, 0, 0, 2, 0])
    phi = np.pi / 2 - alpha  # rotation about x: the screen leans back (toward -z) when alpha > 90 deg
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(phi), -np.sin(phi)], [0.0, np.sin(phi), np.cos(phi)]])
    screen = screen.transformed(Rx, [0.0, tb, -D / 2 + ts])
    mesh = merge([base, screen])
    shell_c = ap.random_color(rng, ap.pick(rng, ["metal", "dark", "neutral", "any"], [0.4, 0.3, 0.2, 0.1]))
    metallic = float(rng.uniform(0.3, 0.8)) if rng.random() < 0.5 else 0.0
    shell = ap.Material(
        ap.solid(shell_c, rng, 0.05),
        specular=float(rng.uniform(0.2, 0.6)),
        shininess=float(rng.uniform(20, 80)),
        metallic=metallic,
    )
    deck = ap.Material(
        ap.keyboard(rng, shell_c), specular=shell.specular * 0.6, shininess=shell.shininess, metallic=metallic * 0.5
    )
    disp = ap.Material(
        ap.display(rng),
        specular=float(rng.uniform(0.3, 0.9)),
        shininess=float(rng.uniform(60, 250)),
        emission=float(rng.uniform(0.0, 0.6)),
    )
    return _centred("laptop", "laptop", mesh, [shell, deck, disp])


# ----------------------------------------------------------------------------- camera


def make_camera(rng: np.random.Generator, segments: int = 32) -> ObjectModel:
    """A camera: body box, lens barrel along +z with glass, viewfinder hump, shutter button, grip."""
    W = rng.uniform(0.09, 0.15)
    Hb = W * rng.uniform(0.55, 0.8)
    T = rng.uniform(0.03, 0.07)
    rl = min(Hb * rng.uniform(0.28, 0.45), 0.04)
    Ll = rng.uniform(0.012, 0.10)
    lx = W * rng.uniform(-0.05, 0.15)
    ly = Hb * rng.uniform(-0.08, 0.05)
    # parts: 0 body, 1 lens barrel, 2 glass, 3 details (buttons, grip), 4 focus ring
    meshes = [box([W, Hb, T], [0.0, Hb / 2, 0.0], parts=0)]
    r1 = rl * rng.uniform(0.9, 1.05)
    r2 = rl * rng.uniform(1.0, 1.12)
    r3 = rl * rng.uniform(0.85, 1.05)
    glass_r = r3 * rng.uniform(0.6, 0.85)
    y0 = -0.004
    ring0, ring1 = Ll * rng.uniform(0.2, 0.4), Ll * rng.uniform(0.55, 0.8)
    lens_sections = [
        Section((0.0, r1), (y0, y0), 1),
        Section((r1, r1), (y0, ring0), 1),
        Section((r1, r2), (ring0, ring0), 4),
        Section((r2, r2), (ring0, ring1), 4),
        Section((r2, r3), (ring1, ring1), 1),
        Section((r3, r3), (ring1, Ll), 1),
        Section((r3, glass_r), (Ll, Ll), 1),
        Section((glass_r, glass_r), (Ll, Ll - 0.003), 1, (1.0, 0.7)),
        Section((glass_r, glass_r * 0.5, 0.0), (Ll - 0.003, Ll - 0.0025, Ll - 0.0015), 2),
    ]
    lens = revolve(lens_sections, segments).transformed(axis_rotation("z"), [lx, Hb / 2 + ly, T / 2])
    meshes.append(lens)
    if rng.random() < 0.7:  # viewfinder / flash hump
        hw, hh, hd = W * rng.uniform(0.2, 0.4), Hb * rng.uniform(0.12, 0.3), T * rng.uniform(0.5, 0.9)
        meshes.append(box([hw, hh, hd], [lx, Hb + hh / 2 - 0.001, 0.0], parts=0))
    br = rng.uniform(0.004, 0.007)
    bh = rng.uniform(0.002, 0.005)
    button = revolve(
        [Section((0.0, br), (0.0, 0.0), 3), Section((br, br), (0.0, bh), 3), Section((br, 0.0), (bh, bh), 3)], 16
    )
    meshes.append(button.transformed(np.eye(3), [-W * rng.uniform(0.25, 0.4), Hb - 0.001, T * rng.uniform(-0.2, 0.2)]))
    if rng.random() < 0.6:  # grip on the -x side of the front
        gw, gd = W * rng.uniform(0.12, 0.22), rng.uniform(0.006, 0.02)
        meshes.append(box([gw, Hb * 0.9, gd], [-W / 2 + gw / 2, Hb * 0.47, T / 2 + gd / 2 - 0.001], parts=3))
    mesh = merge(meshes)
    body_c = ap.random_color(rng, ap.pick(rng, ["dark", "metal", "neutral", "any"], [0.5, 0.25, 0.15, 0.1]))
    body = ap.Material(
        ap.noise_texture(body_c, body_c * np.float32(0.8), rng) if rng.random() < 0.5 else ap.solid(body_c, rng),
        specular=float(rng.uniform(0.1, 0.5)),
        shininess=float(rng.uniform(10, 60)),
        metallic=float(rng.uniform(0.3, 0.9)) if rng.random() < 0.25 else 0.0,
    )
    barrel_c = ap.random_color(rng, ap.pick(rng, ["dark", "metal"]))
    barrel = ap.Material(
        ap.solid(barrel_c, rng),
        specular=float(rng.uniform(0.2, 0.6)),
        shininess=float(rng.uniform(20, 80)),
        metallic=float(rng.uniform(0.0, 0.8)),
    )
    glass = ap.Material(
        ap.solid(np.array(rng.uniform(0.02, 0.12, 3), np.float32), rng),
        specular=0.95,
        shininess=float(rng.uniform(100, 400)),
        metallic=0.3,
    )
    detail = _glossy(rng, ap.solid(ap.random_color(rng, ap.pick(rng, ["dark", "metal", "vivid"])), rng))
    ring = ap.Material(ap.stripes(barrel_c * np.float32(0.6), barrel_c, rng, "u"), specular=0.2, shininess=20.0)
    return _centred("camera", "camera", mesh, [body, barrel, glass, detail, ring])


# ----------------------------------------------------------------------------- distractors


def _dist_material(rng: np.random.Generator) -> ap.Material:
    tex = ap.object_texture(rng)
    if rng.random() < 0.15:
        return _metal(rng)
    return _glossy(rng, tex, 0.0, 0.6)


def make_distractor(rng: np.random.Generator) -> ObjectModel:
    """An unlabelled object unlike the six categories: box, book stack, ball, fruit, torus, cone, tube or flat slab."""
    kind = ap.pick(
        rng,
        ["box", "books", "ball", "fruit", "torus", "cone", "tube", "slab"],
        [0.2, 0.1, 0.12, 0.13, 0.1, 0.1, 0.13, 0.12],
    )
    mat = _dist_material(rng)
    if kind == "box":
        s = rng.uniform([0.04, 0.02, 0.04], [0.22, 0.16, 0.22])
        mesh = box(s, [0.0, s[1] / 2, 0.0])
    elif kind == "books":
        meshes, height, mats = [], 0.0, []
        for i in range(int(rng.integers(2, 5))):
            s = rng.uniform([0.12, 0.012, 0.16], [0.25, 0.05, 0.30])
            c = rng.uniform(-0.02, 0.02, 2)
            meshes.append(box(s, [c[0], height + s[1] / 2, c[1]], parts=i))
            height += s[1]
            mats.append(_glossy(rng, ap.object_texture(rng), 0.0, 0.3))
        return _centred(None, kind, merge(meshes), mats)
    elif kind == "ball":
        r = rng.uniform(0.02, 0.07)
        x, y = _arc((0.0, r), r, -np.pi / 2, np.pi / 2, 14)
        mesh = revolve([Section(x, y, 0)], 28)
    elif kind == "fruit":
        r = rng.uniform(0.03, 0.06)
        a = np.linspace(-np.pi / 2, np.pi / 2, 16)
        rr = r * np.cos(a) * (1 + rng.uniform(-0.1, 0.15) * np.sin(a))
        yy = r * (1 + np.sin(a)) * rng.uniform(0.8, 1.2)
        rr[0] = rr[-1] = 0.0
        yy[-1] -= r * rng.uniform(0.0, 0.15)
        mesh = revolve([Section(tuple(np.abs(rr)), tuple(yy), 0)], 28)
        mat = _glossy(
            rng, ap.noise_texture(ap.random_color(rng, "vivid"), ap.random_color(rng, "vivid"), rng), 0.2, 0.7
        )
    elif kind == "torus":
        R, r = rng.uniform(0.03, 0.07), rng.uniform(0.008, 0.025)
        x, y = _arc((R, r), r, -np.pi / 2, 3 * np.pi / 2, 14)
        mesh = revolve([Section(tuple(np.maximum(x, 0.0)), y, 0)], 32)
    elif kind == "cone":
        r, h = rng.uniform(0.02, 0.06), rng.uniform(0.04, 0.15)
        rt = r * rng.uniform(0.0, 0.3)
        mesh = revolve(
            [Section((0.0, r), (0.0, 0.0), 0), Section((r, rt), (0.0, h), 0), Section((rt, 0.0), (h, h), 0)], 24
        )
    elif kind == "tube":  # lying on its side along x: a marker, a rolling pin, a tube
        r, L = rng.uniform(0.007, 0.03), rng.uniform(0.08, 0.22)
        m = revolve([Section((0.0, r), (0.0, 0.0), 0), Section((r, r), (0.0, L), 0), Section((r, 0.0), (L, L), 0)], 20)
        mesh = m.transformed(axis_rotation("x"), [-L / 2, r, 0.0])
    else:  # slab: phone, remote, tablet, coaster
        s = rng.uniform([0.05, 0.006, 0.1], [0.2, 0.02, 0.28])
        mesh = box(s, [0.0, s[1] / 2, 0.0], parts=[0, 0, 1, 0, 0, 0])
        return _centred(
            None, kind, mesh, [mat, _glossy(rng, ap.display(rng) if rng.random() < 0.5 else ap.object_texture(rng))]
        )
    return _centred(None, kind, mesh, [mat])


def make_clutter(rng: np.random.Generator) -> ObjectModel:
    """A large background object standing on the floor: cabinet, shelf block, chair-like box stack or bin."""
    kind = ap.pick(rng, ["cabinet", "stack", "bin"], [0.5, 0.3, 0.2])
    if kind == "cabinet":
        s = rng.uniform([0.4, 0.5, 0.3], [1.2, 1.8, 0.6])
        mesh = box(s, [0.0, s[1] / 2, 0.0], parts=[0, 0, 0, 0, 1, 0])
        mats = [
            _matte(rng, ap.wood(rng) if rng.random() < 0.5 else ap.solid(ap.random_color(rng), rng)),
            _matte(rng, ap.wall(rng, (128, 128))),
        ]
        return _centred(None, kind, mesh, mats)
    if kind == "stack":
        meshes, y = [], 0.0
        for _ in range(int(rng.integers(2, 4))):
            s = rng.uniform([0.25, 0.15, 0.25], [0.6, 0.5, 0.6])
            meshes.append(box(s, [rng.uniform(-0.05, 0.05), y + s[1] / 2, rng.uniform(-0.05, 0.05)]))
            y += s[1]
        return _centred(None, kind, merge(meshes), [_matte(rng, ap.object_texture(rng))])
    r, h = rng.uniform(0.12, 0.3), rng.uniform(0.3, 0.8)
    mesh = revolve(
        [Section((0.0, r * 0.85), (0.0, 0.0), 0), Section((r * 0.85, r), (0.0, h), 0), Section((r, 0.0), (h, h), 0)], 24
    )
    return _centred(None, kind, mesh, [_matte(rng, ap.object_texture(rng))])


#: Category name -> generator ``f(rng) -> ObjectModel`` (the six NOCS categories).
SHAPE_MAKERS: Mapping[str, Callable[[np.random.Generator], ObjectModel]] = MappingProxyType(
    {
        "bottle": make_bottle,
        "bowl": make_bowl,
        "camera": make_camera,
        "can": make_can,
        "laptop": make_laptop,
        "mug": make_mug,
    }
)


def make_object(category: str, rng: np.random.Generator, mug_frame: str = "box") -> ObjectModel:
    """A random instance of a NOCS category, centred on its box in the canonical frame.

    Args:
        category: one of ``CATEGORIES``.
        rng: the generator (all randomness comes from it).
        mug_frame: the origin of mugs, "box" or "axis" (see :func:`make_mug`).

    Returns:
        The :class:`ObjectModel`.

    Raises:
        InputError: for an unknown category.

    Example:
        >>> m = make_object("mug", np.random.default_rng(0))
        >>> m.category, bool(np.allclose(m.mesh.vertices.min(0), -m.mesh.vertices.max(0)))
        ('mug', True)
    """
    if category not in SHAPE_MAKERS:
        raise InputError(f"category must be one of {list(CATEGORIES)}, got {category!r}")
    if category == "mug":
        return make_mug(rng, frame=mug_frame)
    return SHAPE_MAKERS[category](rng)
