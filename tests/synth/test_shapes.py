"""Meshes and procedural object models: closed, outward, centred, in the documented frames and sizes."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.data.synth import make_distractor, make_object
from lightproto.data.synth.mesh import Section, axis_rotation, box, merge, revolve, sweep_tube
from lightproto.errors import InputError
from lightproto.types import CATEGORIES


def _signed_volume(mesh):
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _normals_agree(mesh):
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    g = np.cross(b - a, c - a)
    return np.all(np.einsum("ij,ij->i", g, mesh.normals[mesh.faces].sum(axis=1)) > 0)


def test_revolve_cylinder_volume_is_the_polygon_prism():
    n = 32
    cyl = revolve(
        [Section((0.0, 1.0), (0.0, 0.0)), Section((1.0, 1.0), (0.0, 2.0)), Section((1.0, 0.0), (2.0, 2.0))], n
    )
    polygon_area = 0.5 * n * np.sin(2 * np.pi / n)
    assert _signed_volume(cyl) == pytest.approx(2.0 * polygon_area, rel=1e-12)  # positive: outward winding
    assert _normals_agree(cyl)
    np.testing.assert_allclose(np.linalg.norm(cyl.normals, axis=1), 1.0)


def test_revolve_shell_has_an_inside_that_faces_inwards():
    # open cup: outside up, rim, inside down; the inside normals point to the axis
    cup = revolve(
        [
            Section((0.0, 1.0), (0.0, 0.0)),
            Section((1.0, 1.0), (0.0, 1.0)),
            Section((1.0, 0.9), (1.0, 1.0)),
            Section((0.9, 0.9), (1.0, 0.1)),
            Section((0.9, 0.0), (0.1, 0.1)),
        ],
        48,
    )
    inner = (
        (np.abs(np.hypot(cup.vertices[:, 0], cup.vertices[:, 2]) - 0.9) < 1e-9)
        & (cup.vertices[:, 1] > 0.2)
        & (cup.vertices[:, 1] < 0.95)
    )
    radial = cup.vertices[inner][:, [0, 2]]
    assert np.all(np.einsum("ij,ij->i", cup.normals[inner][:, [0, 2]], radial) < 0)
    assert _signed_volume(cup) > 0 and _normals_agree(cup)


def test_revolve_uv_reads_upright_on_the_outside():
    cyl = revolve([Section((1.0, 1.0), (0.0, 2.0))], 8)
    top = cyl.vertices[:, 1] == 2.0
    assert np.all(cyl.uv[top, 1] == 0.0) and np.all(cyl.uv[~top, 1] == 1.0)  # texture row 0 at the top


def test_box_and_tube_are_closed_and_outward():
    b = box([0.2, 0.4, 0.6], [1.0, 2.0, 3.0])
    assert _signed_volume(b) == pytest.approx(0.2 * 0.4 * 0.6)
    assert _normals_agree(b)
    path = np.stack([np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)], axis=1)
    t = sweep_tube(path, 0.05, 0.1, around=64)
    assert _signed_volume(t) == pytest.approx(np.pi * 0.05 * 0.1 * 1.0, rel=0.01)
    assert _normals_agree(t)
    m = merge([b, t])
    assert len(m.faces) == len(b.faces) + len(t.faces)


def test_box_faces_read_upright_from_outside():
    b = box([2.0, 2.0, 2.0])
    front = b.normals[:, 2] == 1.0  # +z face seen from +z: u grows with x, v grows downwards
    v, uv = b.vertices[front], b.uv[front]
    np.testing.assert_array_equal(uv[:, 0], (v[:, 0] + 1) / 2)
    np.testing.assert_array_equal(uv[:, 1], (1 - v[:, 1]) / 2)


def test_axis_rotation_is_a_rotation_taking_y_to_the_axis():
    for axis, e in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1])):
        R = axis_rotation(axis)
        np.testing.assert_allclose(R @ [0, 1, 0], e, atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0)
    with pytest.raises(InputError, match="axis"):
        axis_rotation("w")


#: Documented metric ranges of the box extents (x, y, z), metres (shapes.py docstrings).
RANGES = {
    "bottle": ((0.05, 0.15, 0.05), (0.11, 0.34, 0.11)),
    "bowl": ((0.11, 0.02, 0.11), (0.23, 0.09, 0.23)),
    "camera": ((0.08, 0.04, 0.03), (0.16, 0.16, 0.18)),
    "can": ((0.05, 0.05, 0.05), (0.09, 0.18, 0.09)),
    "laptop": ((0.27, 0.1, 0.15), (0.41, 0.33, 0.45)),
    "mug": ((0.08, 0.065, 0.065), (0.17, 0.13, 0.13)),
}


@pytest.mark.parametrize("category", CATEGORIES)
def test_objects_are_centred_sized_and_outward(category):
    rng = np.random.default_rng(11)
    for _ in range(8):
        m = make_object(category, rng)
        lo, hi = m.mesh.bounds()
        np.testing.assert_allclose(lo, -hi, atol=1e-12)  # centred on the tight box
        np.testing.assert_allclose(m.extent, hi - lo)
        assert m.scale == pytest.approx(np.linalg.norm(hi - lo))
        assert np.linalg.norm(m.size_normalized) == pytest.approx(1.0)
        assert np.all(np.abs(m.mesh.vertices / m.scale) <= 0.5 + 1e-12)  # NOCS coordinates in the unit cube
        lo_r, hi_r = RANGES[category]
        assert np.all(m.extent >= lo_r) and np.all(m.extent <= hi_r), (category, m.extent)
        assert _normals_agree(m.mesh)
        assert len(m.materials) >= m.mesh.num_parts
        assert m.category == category


@pytest.mark.parametrize("category", ["bottle", "bowl", "can"])
def test_symmetric_categories_are_revolved_about_y(category):
    m = make_object(category, np.random.default_rng(2))
    v = m.mesh.vertices
    assert m.extent[0] == pytest.approx(m.extent[2], rel=1e-9)
    rot = v @ np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]).T  # 90 deg about y maps the vertex set to itself
    assert np.abs(np.sort(rot[:, 1]) - np.sort(v[:, 1])).max() < 1e-12


def test_mug_handle_points_along_plus_x():
    rng = np.random.default_rng(5)
    for _ in range(5):
        m = make_object("mug", rng)
        handle = np.unique(m.mesh.faces[m.mesh.parts == m.handle_part])
        body = np.unique(m.mesh.faces[m.mesh.parts != m.handle_part])
        hv, bv = m.mesh.vertices[handle], m.mesh.vertices[body]
        assert hv[:, 0].max() > bv[:, 0].max() + 0.01  # beyond the body on +x
        assert bv[:, 0].min() == pytest.approx(m.mesh.vertices[:, 0].min())  # nothing sticks out on -x
        assert m.extent[0] > m.extent[2]


def test_mug_axis_frame_puts_the_origin_on_the_body_axis():
    box_mug = make_object("mug", np.random.default_rng(9))
    axis_mug = make_object("mug", np.random.default_rng(9), mug_frame="axis")
    body = np.unique(axis_mug.mesh.faces[axis_mug.mesh.parts != axis_mug.handle_part])
    bv = axis_mug.mesh.vertices[body]
    r = np.hypot(bv[:, 0], bv[:, 2])
    assert bv[:, 0].min() == pytest.approx(-r.max())  # the body is centred on x = 0, z = 0
    assert axis_mug.extent[0] == pytest.approx(2 * axis_mug.mesh.vertices[:, 0].max())  # box symmetric about the axis
    assert axis_mug.extent[0] > box_mug.extent[0] and axis_mug.extent[1] == pytest.approx(box_mug.extent[1])
    assert np.all(np.abs(axis_mug.mesh.vertices / axis_mug.scale) <= 0.5 + 1e-12)
    with pytest.raises(InputError, match="frame"):
        make_object("mug", np.random.default_rng(0), mug_frame="handle")


def test_laptop_display_faces_plus_z_and_hinge_runs_along_x():
    rng = np.random.default_rng(6)
    for _ in range(5):
        m = make_object("laptop", rng)
        disp = m.mesh.parts == 2
        n = m.mesh.normals[np.unique(m.mesh.faces[disp])]
        assert np.all(n[:, 2] > 0.25)  # the display faces the user side (+z), leaning back at most 45 deg
        keys = np.unique(m.mesh.faces[m.mesh.parts == 1])
        assert np.all(m.mesh.normals[keys] == [0.0, 1.0, 0.0])  # keyboard on top, facing up
        assert m.extent[0] >= 0.28 - 1e-9  # the width, along the hinge


def test_camera_lens_points_along_plus_z():
    rng = np.random.default_rng(8)
    for _ in range(5):
        m = make_object("camera", rng)
        glass = np.unique(m.mesh.faces[m.mesh.parts == 2])
        assert np.all(m.mesh.normals[glass][:, 2] > 0.95)  # a shallow dome facing +z
        assert m.mesh.vertices[glass][:, 2].max() > m.mesh.vertices[:, 2].max() - 0.005


def test_objects_are_deterministic_and_varied():
    a = make_object("bottle", np.random.default_rng(1))
    b = make_object("bottle", np.random.default_rng(1))
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.materials[0].texture, b.materials[0].texture)
    rng = np.random.default_rng(1)
    aspects = np.array([make_object("mug", rng).size_normalized for _ in range(20)])
    assert aspects.std(axis=0).min() > 0.01  # intra-class variation of the aspect ratio


def test_distractors_are_unlabelled_and_centred():
    rng = np.random.default_rng(4)
    kinds = set()
    for _ in range(40):
        d = make_distractor(rng)
        lo, hi = d.mesh.bounds()
        np.testing.assert_allclose(lo, -hi, atol=1e-12)
        assert d.category is None and d.handle_part is None
        kinds.add(d.kind)
    assert len(kinds) >= 6


def test_make_object_rejects_unknown_categories():
    with pytest.raises(InputError, match="category"):
        make_object("teapot", np.random.default_rng(0))
