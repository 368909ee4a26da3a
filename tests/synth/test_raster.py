"""The z-buffer rasterizer against a per-pixel ray/triangle reference, and its conventions."""

from __future__ import annotations

import numpy as np
import pytest

from lightproto.data.synth.mesh import Section, box, revolve
from lightproto.data.synth.raster import face_normals, rasterize
from lightproto.errors import InputError

K16 = np.array([[20.0, 0.0, 7.5], [0.0, 20.0, 7.5], [0.0, 0.0, 1.0]])


def _reference(P, F, K, H, W, cull=True):
    """Per-pixel loop: intersect the pixel-centre ray with every triangle, keep the nearest."""
    depth = np.full((H, W), np.inf)
    face = np.full((H, W), -1)
    Kinv = np.linalg.inv(K)
    for f, (a, b, c) in enumerate(F):
        A, B, C = P[a], P[b], P[c]
        n = np.cross(B - A, C - A)
        if cull and n @ A >= 0:
            continue
        for v in range(H):
            for u in range(W):
                r = Kinv @ [u, v, 1.0]
                den = n @ r
                if den == 0:
                    continue
                X = (n @ A) / den * r
                e = [np.cross(Q1 - Q0, X - Q0) @ n for Q0, Q1 in ((A, B), (B, C), (C, A))]
                if (min(e) >= 0 or max(e) <= 0) and 0 < X[2] < depth[v, u]:
                    depth[v, u], face[v, u] = X[2], f
    return depth, face


def _dense(frag, H, W):
    d = np.full(H * W, np.inf)
    f = np.full(H * W, -1)
    d[frag.pixels] = frag.depth
    f[frag.pixels] = frag.faces
    return d.reshape(H, W), f.reshape(H, W)


@pytest.mark.parametrize("cull", [True, False])
def test_rasterize_matches_per_pixel_reference(cull):
    rng = np.random.default_rng(7)
    for _ in range(6):
        n = 6
        P = np.concatenate([rng.uniform(-0.5, 0.5, (3 * n, 2)), rng.uniform(1.0, 3.0, (3 * n, 1))], axis=1)
        F = np.arange(3 * n).reshape(n, 3)
        ref_d, ref_f = _reference(P, F, K16, 16, 16, cull)
        d, f = _dense(rasterize(P, F, K16, 16, 16, cull_backfaces=cull), 16, 16)
        hit = np.isfinite(ref_d)
        np.testing.assert_array_equal(np.isfinite(d), hit)
        np.testing.assert_allclose(d[hit], ref_d[hit], rtol=1e-12)
        np.testing.assert_array_equal(f[hit], ref_f[hit])


def test_rasterize_barycentrics_reproduce_the_ray_intersection():
    rng = np.random.default_rng(3)
    P = np.concatenate([rng.uniform(-0.6, 0.6, (30, 2)), rng.uniform(1.0, 2.0, (30, 1))], axis=1)
    F = np.arange(30).reshape(10, 3)
    frag = rasterize(P, F, K16, 16, 16, cull_backfaces=False)
    X = frag.interpolate(P, F)
    v, u = np.divmod(frag.pixels, 16)
    np.testing.assert_allclose(X[:, 2], frag.depth, rtol=1e-12)
    np.testing.assert_allclose(20.0 * X[:, 0] / X[:, 2] + 7.5, u, atol=1e-9)  # u is the column
    np.testing.assert_allclose(20.0 * X[:, 1] / X[:, 2] + 7.5, v, atol=1e-9)
    np.testing.assert_allclose(frag.bary.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(frag.bary > -1e-9)


def test_rasterize_shared_edges_leave_no_crack():
    # a 3x3 grid of quads (18 triangles) covering the whole 16x16 image at depth 2
    g = np.linspace(-1.0, 1.0, 4)
    xx, yy = np.meshgrid(g, g)
    P = np.stack([xx.ravel(), yy.ravel(), np.full(16, 2.0)], axis=1)
    F = []
    for i in range(3):
        for j in range(3):
            a, b, c, d = 4 * i + j, 4 * i + j + 1, 4 * (i + 1) + j + 1, 4 * (i + 1) + j
            F += [[a, c, b], [a, d, c]]
    frag = rasterize(P, np.array(F), K16, 16, 16)
    assert len(frag) == 256
    np.testing.assert_allclose(frag.depth, 2.0)


def test_rasterize_closed_mesh_culling_does_not_change_the_image():
    cyl = revolve(
        [Section((0.0, 0.3), (0.0, 0.0)), Section((0.3, 0.3), (0.0, 0.5)), Section((0.3, 0.0), (0.5, 0.5))], 24
    )
    c, s = np.cos(0.6), np.sin(0.6)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    P = cyl.vertices @ R.T + [0.05, -0.1, 2.0]
    a = rasterize(P, cyl.faces, K16 * [[2], [2], [1]], 32, 32, cull_backfaces=True)
    b = rasterize(P, cyl.faces, K16 * [[2], [2], [1]], 32, 32, cull_backfaces=False)
    np.testing.assert_array_equal(a.pixels, b.pixels)
    np.testing.assert_allclose(a.depth, b.depth, rtol=1e-12)


def test_rasterize_nearest_wins_and_face_order_does_not_matter():
    front = box([1.0, 1.0, 0.1], [0.0, 0.0, 2.0])
    back = box([3.0, 3.0, 0.1], [0.0, 0.0, 3.0])
    P = np.concatenate([front.vertices, back.vertices])
    F = np.concatenate([front.faces, back.faces + 24])
    frag = rasterize(P, F, K16, 16, 16)
    d, f = _dense(frag, 16, 16)
    assert d[7, 7] == pytest.approx(1.95) and f[7, 7] < 12
    assert d[0, 0] == pytest.approx(2.95) and f[0, 0] >= 12
    perm = np.random.default_rng(0).permutation(len(F))
    frag2 = rasterize(P, F[perm], K16, 16, 16)
    np.testing.assert_array_equal(frag2.pixels, frag.pixels)
    np.testing.assert_array_equal(perm[frag2.faces], frag.faces)


def test_rasterize_degenerate_inputs_give_empty_fragments():
    assert len(rasterize(np.zeros((0, 3)), np.zeros((0, 3), int), K16, 16, 16)) == 0
    # behind the camera, edge-on, and outside the image
    P = np.array(
        [[0, 0, -1], [1, 0, -1], [0, 1, -1], [0, 0, 2], [0, 1, 2], [0, 0, 3], [50, 50, 1], [51, 50, 1], [50, 51, 1]],
        float,
    )
    assert len(rasterize(P, [[0, 1, 2], [3, 4, 5], [6, 8, 7]], K16, 16, 16, cull_backfaces=False)) == 0


def test_rasterize_errors_name_the_argument():
    with pytest.raises(InputError, match="faces"):
        rasterize(np.zeros((3, 3)), [[0, 1, 3]], K16, 16, 16)
    with pytest.raises(InputError, match="points_cam"):
        rasterize(np.zeros((3, 2)), [[0, 1, 2]], K16, 16, 16)
    with pytest.raises(InputError, match="height"):
        rasterize(np.zeros((3, 3)), [[0, 1, 2]], K16, 0, 16)


def test_face_normals_right_hand_rule():
    n = face_normals([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 1]])
    np.testing.assert_array_equal(n, [[0, 0, 1], [0, 0, -1]])
