from __future__ import annotations

import itertools

import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.geometry import intrinsics_for_stride, project_points
from lightproto.prototypes import PrototypeBank
from lightproto.rasterize import OCCLUSION_RULES, Rasterization, rasterize
from lightproto.testing.poses import random_rotation
from lightproto.types import Camera


@pytest.fixture(scope="module")
def bank() -> PrototypeBank:
    # Two small categories of different aspect keep the brute force fast.
    return PrototypeBank.from_sizes(
        {"tall": [0.3, 0.8, 0.35], "flat": [0.7, 0.3, 0.6]}, feature_dim=4, seed=0, n_vertices=150
    )


# ----------------------------------------------------------------------------- brute force


def _moller_trumbore(d: np.ndarray, v0: np.ndarray, v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """Ray parameter of the hits of the ray o = 0, direction d with T triangles; inf for a miss."""
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = -v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
    hit = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(hit, t, np.inf)


def _box_triangles(half: np.ndarray) -> np.ndarray:
    """(12, 3, 3) triangles of the box +-half, two per side."""
    tris = []
    for axis, sign in itertools.product(range(3), (-1.0, 1.0)):
        a, b = [k for k in range(3) if k != axis]
        quad = []
        for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            c = np.zeros(3)
            c[axis], c[a], c[b] = sign * half[axis], sa * half[a], sb * half[b]
            quad.append(c)
        tris += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    return np.array(tris)


def _brute_force(bank, cats, R, t, K, h, w, stride, sd, occlusion):
    """Per-pixel Python loop: Möller–Trumbore against each box's 12 triangles and mesh triangles."""
    m = len(cats)
    K = np.asarray(K, float)
    Kinv = np.linalg.inv(K)
    objs = []
    for i in range(m):
        p = bank.prototypes[cats[i]]
        half = p.extents / 2
        cam_obj = R[i].T @ (-t[i]) / sd[i]
        inside = bool(np.all(np.abs(cam_obj) < half))
        to_cam = lambda x, i=i: (x * sd[i]) @ R[i].T + t[i]  # noqa: E731
        box = to_cam(_box_triangles(half).reshape(-1, 3)).reshape(12, 3, 3)
        mesh = to_cam(p.vertices)[p.faces]
        objs.append((inside, box, mesh, p))
    owner = np.full((h, w), -1)
    dep = np.full((h, w), np.inf)
    pts = np.full((h, w, 3), np.nan)
    face = np.full((h, w), -1)
    vert = np.full((h, w), -1)
    sil = np.zeros((m, h, w), bool)
    for i_row, j in itertools.product(range(h), range(w)):
        u, v = stride * j + (stride - 1) / 2, stride * i_row + (stride - 1) / 2
        d = Kinv @ np.array([u, v, 1.0])
        d = d / d[2]
        hits = {}
        for i, (inside, box, mesh, p) in enumerate(objs):
            if inside:
                continue
            tb = _moller_trumbore(d, box[:, 0], box[:, 1], box[:, 2]).min()
            if not np.isfinite(tb):
                continue
            tm = _moller_trumbore(d, mesh[:, 0], mesh[:, 1], mesh[:, 2])
            f = int(np.argmin(tm))
            x_obj = R[i].T @ (tb * d - t[i]) / sd[i]
            on_grid = np.flatnonzero(p.vertex_grid == p.face_grid[f])
            vtx = int(on_grid[np.argmin(np.linalg.norm(p.vertices[on_grid] - x_obj, axis=1))])
            hits[i] = (tb, f, x_obj, vtx, tm[f])
            sil[i, i_row, j] = True
        if occlusion == "paper":
            win = next(iter(hits)) if len(hits) == 1 else None
        else:
            win = min(hits, key=lambda i: hits[i][0]) if hits else None
        if win is not None:
            tb, f, x_obj, vtx, _ = hits[win]
            owner[i_row, j], dep[i_row, j], pts[i_row, j], face[i_row, j], vert[i_row, j] = win, tb, x_obj, f, vtx
    vmax = bank.max_vertices
    vis = np.zeros((m, vmax), bool)
    for i, (_, _, _, p) in enumerate(objs):
        owned = set(face[owner == i].tolist())
        uv = project_points(p.vertices * sd[i], R[i], t[i], K)
        xy = (uv - (stride - 1) / 2) / stride
        for k in range(p.num_vertices):
            in_map = 0 <= xy[k, 0] <= w - 1 and 0 <= xy[k, 1] <= h - 1
            vis[i, k] = in_map and any(f in owned for f in np.flatnonzero((p.faces == k).any(axis=1)))
    return owner, dep, pts, face, vert, sil, vis


def _scene(bank, seed, m, depth=(2.2, 3.2), spread=0.35):
    rng = np.random.default_rng(seed)
    cats = rng.integers(0, bank.num_categories, m)
    R = np.stack([random_rotation(rng) for _ in range(m)])
    t = np.column_stack([rng.uniform(-spread, spread, (m, 2)), rng.uniform(*depth, m)])
    scales = rng.uniform(0.9, 1.4, m)
    deform = rng.uniform(0.8, 1.25, (m, 3))
    return cats, R, t, scales, deform


def _check_against_brute_force(bank, cats, R, t, K, h, w, stride, scales, deform, occlusion):
    r = rasterize(bank, cats, R, t, K, h, w, stride=stride, scales=scales, deformations=deform, occlusion=occlusion)
    sd = scales[:, None] * deform
    owner, dep, pts, face, vert, sil, vis = _brute_force(bank, cats, R, t, K, h, w, stride, sd, occlusion)
    np.testing.assert_array_equal(r.silhouettes, sil)
    np.testing.assert_array_equal(r.object_index, owner)
    np.testing.assert_array_equal(r.foreground, sil.any(axis=0))
    np.testing.assert_allclose(r.depth, dep, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.points_obj, pts, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(r.face_index, face)
    np.testing.assert_array_equal(r.vertex_index, vert)
    np.testing.assert_array_equal(r.category_id, np.where(owner >= 0, cats[np.maximum(owner, 0)], -1))
    np.testing.assert_array_equal(r.vertex_visible, vis)
    return r


K16 = np.array([[40.0, 0.0, 7.5], [0.0, 40.0, 7.5], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("occlusion", OCCLUSION_RULES)
def test_rasterize_matches_brute_force_overlapping_objects(bank, occlusion):
    cats, R, t, scales, deform = _scene(bank, seed=2, m=3)
    r = _check_against_brute_force(bank, cats, R, t, K16, 16, 16, 1, scales, deform, occlusion)
    assert r.overlap.sum() > 50  # the scene really overlaps
    assert (r.object_index >= 0).sum() > 60


@pytest.mark.parametrize("occlusion", OCCLUSION_RULES)
def test_rasterize_matches_brute_force_stride2_skewed_K_default_bank(occlusion):
    bank = PrototypeBank.default(feature_dim=4)
    cats, R, t, scales, deform = _scene(bank, seed=7, m=3, depth=(1.3, 2.0), spread=0.2)
    K = np.array([[70.0, 0.5, 16.0], [0.0, 66.0, 15.5], [0.0, 0.0, 1.0]])  # a 32x32 image, skew
    r = _check_against_brute_force(bank, cats, R, t, K, 16, 16, 2, scales * 0.0 + 1.0, deform, occlusion)
    assert r.overlap.any() and (r.object_index >= 0).sum() > 40


@pytest.mark.parametrize(
    "seed, t, scale, min_fg",
    [(3, [0.55, 0.1, 0.15], 1.5, 20), (3, [0.45, 0.0, -0.25], 1.5, 20), (4, [0.45, 0.0, -0.25], 1.0, 0)],
)
def test_rasterize_matches_brute_force_object_through_image_plane(bank, seed, t, scale, min_fg):
    # The box straddles the plane Z = 0 beside the camera: only its part in front is seen, and
    # rays must not hit it backwards (negative ray parameter).
    R = random_rotation(np.random.default_rng(seed))[None]
    K_wide = np.array([[8.0, 0.0, 7.5], [0.0, 8.0, 7.5], [0.0, 0.0, 1.0]])
    s = np.array([scale])
    t = np.array([t])
    r = _check_against_brute_force(bank, np.array([0]), R, t, K_wide, 16, 16, 1, s, np.ones((1, 3)), "paper")
    assert r.foreground.sum() >= min_fg
    assert np.isnan(r.vertex_pixels[0, : bank.num_vertices[0]]).any()  # some vertices have Z <= 0
    assert not r.vertex_visible[0][np.isnan(r.vertex_pixels[0, :, 0])].any()


def test_rasterize_camera_inside_box_is_not_rasterized(bank):
    r = rasterize(bank, [0, 1], np.stack([np.eye(3)] * 2), [[0.0, 0.0, 0.05], [0.0, 0.0, 3.0]], K16, 16, 16)
    assert not r.silhouettes[0].any() and not r.vertex_visible[0].any()
    assert r.silhouettes[1].any()
    np.testing.assert_array_equal(r.object_index[r.foreground], 1)  # no overlap with the skipped object


def test_rasterize_object_behind_camera_or_outside_map(bank):
    t = [[0.0, 0.0, -3.0], [30.0, 0.0, 3.0]]
    r = rasterize(bank, [0, 1], np.stack([np.eye(3)] * 2), t, K16, 16, 16)
    assert not r.foreground.any() and not r.vertex_visible.any()
    assert np.isnan(r.vertex_pixels[0]).all()
    assert (r.vertex_cells[1, : bank.num_vertices[1], 0] > 15).all()
    assert np.isinf(r.depth).all() and np.isnan(r.points_obj).all()
    assert (r.object_index == -1).all() and (r.vertex_index == -1).all() and (r.face_index == -1).all()


def test_rasterize_no_objects(bank):
    r = rasterize(bank, np.zeros(0, int), np.zeros((0, 3, 3)), np.zeros((0, 3)), K16, 5, 7)
    assert r.silhouettes.shape == (0, 5, 7) and r.vertex_visible.shape == (0, bank.max_vertices)
    assert r.shape == (5, 7) and r.num_objects == 0
    assert (r.object_index == -1).all() and not r.foreground.any()


def test_rasterize_identity_pose_sees_exactly_the_front_grid(bank):
    # Known answer: a box straight ahead shows its z = min face (grid 0) and nothing else; its
    # centre projects onto the principal point.
    K = np.array([[800.0, 0.0, 99.5], [0.0, 800.0, 99.5], [0.0, 0.0, 1.0]])
    r = rasterize(bank, [1], np.eye(3)[None], [[0.0, 0.0, 4.0]], K, 200, 200)
    p = bank.prototypes[1]
    expected = np.zeros(bank.max_vertices, bool)
    expected[: p.num_vertices] = p.vertex_grid == 0
    np.testing.assert_array_equal(r.vertex_visible[0], expected)
    np.testing.assert_allclose(r.points_obj[r.foreground][:, 2], -p.extents[2] / 2, atol=1e-12)
    np.testing.assert_allclose(r.depth[r.foreground], 4.0 - p.extents[2] / 2, atol=1e-12)
    centre = project_points(np.zeros((1, 3)), np.eye(3), [0.0, 0.0, 4.0], K)
    np.testing.assert_allclose(centre, [[99.5, 99.5]])
    assert r.foreground[99, 99] and r.foreground[100, 100]
    assert not r.vertex_visible[0, p.num_vertices :].any()  # padded slots


def test_rasterize_hits_are_consistent_with_pose(bank):
    # Property: each owned pixel's point, placed with the pose, has the pixel's depth and
    # projects onto the pixel's ray; its vertex lies on the hit triangle.
    cats, R, t, scales, deform = _scene(bank, seed=11, m=4)
    K = np.array([[160.0, 0.0, 31.5], [0.0, 160.0, 31.5], [0.0, 0.0, 1.0]])
    r = rasterize(bank, cats, R, t, K, 32, 32, stride=2, scales=scales, deformations=deform, occlusion="zbuffer")
    ii, jj = np.nonzero(r.object_index >= 0)
    for i, j in zip(ii, jj, strict=True):
        o = r.object_index[i, j]
        x = R[o] @ (scales[o] * deform[o] * r.points_obj[i, j]) + t[o]
        assert abs(x[2] - r.depth[i, j]) < 1e-9
        uv = K[:2] @ (x / x[2])
        np.testing.assert_allclose(uv, [2 * j + 0.5, 2 * i + 0.5], atol=1e-9)
        p = bank.prototypes[cats[o]]
        assert r.vertex_index[i, j] in p.faces[r.face_index[i, j]]
        assert r.category_id[i, j] == cats[o]


def test_rasterize_paper_and_zbuffer_agree_off_overlaps(bank):
    cats, R, t, scales, deform = _scene(bank, seed=5, m=5)
    kw = dict(scales=scales, deformations=deform)
    rp = rasterize(bank, cats, R, t, K16, 16, 16, occlusion="paper", **kw)
    rz = rasterize(bank, cats, R, t, K16, 16, 16, occlusion="zbuffer", **kw)
    ov = rp.overlap
    assert ov.any()
    np.testing.assert_array_equal(rp.silhouettes, rz.silhouettes)
    np.testing.assert_array_equal(rp.object_index[~ov], rz.object_index[~ov])
    assert (rp.object_index[ov] == -1).all() and (rz.object_index[ov] >= 0).all()
    assert np.isinf(rp.depth[ov]).all() and np.isnan(rp.points_obj[ov]).all()
    # Paper-rule ownership is a subset of z-buffer ownership, so is vertex visibility.
    assert (rp.vertex_visible <= rz.vertex_visible).all()
    assert (rp.vertex_visible < rz.vertex_visible).any()
    for i, j in zip(*np.nonzero(ov), strict=True):
        covering = np.flatnonzero(rz.silhouettes[:, i, j])
        assert rz.object_index[i, j] in covering


def test_rasterize_zbuffer_exact_tie_goes_to_lower_object(bank):
    # The same object twice: identical depths everywhere; object 0 owns all, object 1 nothing.
    cats, R, t, _, _ = _scene(bank, seed=2, m=1)
    r = rasterize(bank, np.r_[cats, cats], np.r_[R, R], np.r_[t, t], K16, 16, 16, occlusion="zbuffer")
    assert r.foreground.any()
    np.testing.assert_array_equal(r.object_index[r.foreground], 0)
    assert r.vertex_visible[0].any() and not r.vertex_visible[1].any()
    rp = rasterize(bank, np.r_[cats, cats], np.r_[R, R], np.r_[t, t], K16, 16, 16, occlusion="paper")
    assert (rp.object_index == -1).all() and not rp.vertex_visible.any()


def test_rasterize_stride_convention(bank):
    # A vertex projected into map coordinates with stride 4 is its full-res projection mapped by
    # (u - 1.5) / 4, not u / 4; and a stride-4 map is the stride-1 map of intrinsics_for_stride(K, 4).
    cats, R, t, scales, deform = _scene(bank, seed=4, m=2)
    K = np.array([[160.0, 0.0, 31.5], [0.0, 160.0, 31.5], [0.0, 0.0, 1.0]])
    kw = dict(scales=scales, deformations=deform)
    r4 = rasterize(bank, cats, R, t, K, 16, 16, stride=4, **kw)
    for i in range(2):
        p = bank.prototypes[cats[i]]
        uv = project_points(p.vertices * scales[i] * deform[i], R[i], t[i], K)
        np.testing.assert_allclose(r4.vertex_pixels[i, : p.num_vertices], uv, atol=1e-9)
        np.testing.assert_allclose(r4.vertex_cells[i, : p.num_vertices], (uv - 1.5) / 4, atol=1e-9)
        assert np.abs(r4.vertex_cells[i, : p.num_vertices] - uv / 4).min() > 0.37
        assert np.isnan(r4.vertex_pixels[i, p.num_vertices :]).all()
    r1 = rasterize(bank, cats, R, t, intrinsics_for_stride(K, 4), 16, 16, stride=1, **kw)
    np.testing.assert_array_equal(r4.object_index, r1.object_index)
    np.testing.assert_array_equal(r4.face_index, r1.face_index)
    np.testing.assert_array_equal(r4.vertex_visible, r1.vertex_visible)
    np.testing.assert_allclose(r4.depth, r1.depth, atol=1e-9)
    np.testing.assert_allclose(r4.vertex_cells, r1.vertex_cells, atol=1e-9)


def test_rasterize_scale_and_translation_in_one_unit(bank):
    # Metres (scale s, t) and normalised units (scale 1, t / s) give the same map; depth scales.
    cats, R, t, _, deform = _scene(bank, seed=8, m=2)
    s = np.array([0.25, 0.25])
    rm = rasterize(bank, cats, R, t * 0.25, K16, 16, 16, scales=s, deformations=deform)
    rn = rasterize(bank, cats, R, t, K16, 16, 16, deformations=deform)
    np.testing.assert_array_equal(rm.object_index, rn.object_index)
    np.testing.assert_allclose(rm.depth[rm.foreground], 0.25 * rn.depth[rn.foreground], atol=1e-12)
    np.testing.assert_allclose(rm.points_obj, rn.points_obj, atol=1e-12)


def test_rasterize_accepts_camera_and_is_deterministic(bank):
    cats, R, t, scales, deform = _scene(bank, seed=9, m=3)
    cam = Camera.from_K(K16)
    a = rasterize(bank, cats, R, t, cam, 16, 16, scales=scales, deformations=deform)
    b = rasterize(bank, list(cats), R.tolist(), t.tolist(), K16, 16, 16, scales=scales, deformations=deform)
    assert isinstance(a, Rasterization)
    for f in ("object_index", "vertex_index", "face_index", "depth", "points_obj", "vertex_visible", "vertex_cells"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.stride == 1 and a.occlusion == "paper"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(bank="bank"), "bank"),
        (dict(category_ids=[0.5]), "category_ids"),
        (dict(category_ids=[2]), "category_ids"),
        (dict(category_ids=[[0]]), "category_ids"),
        (dict(rotations=np.eye(3)), "rotations"),
        (dict(rotations=2 * np.eye(3)[None]), "rotations"),
        (dict(rotations=np.diag([1.0, 1.0, -1.0])[None]), "rotations"),
        (dict(rotations=np.full((1, 3, 3), np.nan)), "rotations"),
        (dict(translations=[0.0, 0.0, 3.0]), "translations"),
        (dict(translations=[[0.0, 0.0, np.inf]]), "translations"),
        (dict(K=np.eye(2)), "K"),
        (dict(height=0), "height"),
        (dict(width=2.5), "width"),
        (dict(stride=0), "stride"),
        (dict(scales=[-1.0]), "scales"),
        (dict(scales=[1.0, 1.0]), "scales"),
        (dict(deformations=[1.0, 1.0, 1.0]), "deformations"),
        (dict(deformations=[[1.0, 0.0, 1.0]]), "deformations"),
        (dict(occlusion="nearest"), "occlusion"),
    ],
)
def test_rasterize_bad_input_names_argument(bank, kwargs, match):
    args = dict(
        bank=bank,
        category_ids=[0],
        rotations=np.eye(3)[None],
        translations=[[0.0, 0.0, 3.0]],
        K=K16,
        height=16,
        width=16,
    )
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        rasterize(**args)
