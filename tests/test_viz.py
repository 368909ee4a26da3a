"""Tests of lightproto.viz: known pixels, a brute-force edge renderer, clipping pins, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lightproto import Camera, Correspondences, Detection, InputError
from lightproto.geometry import box_corners, project_points
from lightproto.viz import (
    AXIS_COLORS,
    OUTLIER_COLOR,
    PALETTE,
    category_color,
    draw_detections,
    draw_nocs_map,
    line_thickness,
    nocs_map_from_correspondences,
    overlay_inliers,
    side_by_side,
)

CAM = Camera(120.0, 120.0, 100.0, 100.0, 200, 200)
SIGNS = box_corners([2.0, 2.0, 2.0])
EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(SIGNS[i] != SIGNS[j]) == 1]


def make_det(size, t, R=None, category_id=0, score=0.9, category="bottle") -> Detection:
    size = np.asarray(size, dtype=np.float64)
    scale = float(np.linalg.norm(size))
    R = np.eye(3) if R is None else R
    return Detection(category, category_id, score, R, np.asarray(t, dtype=np.float64) / scale, size / scale, scale)


def black(h=200, w=200):
    return np.zeros((h, w, 3), np.uint8)


# --------------------------------------------------------------------------- boxes


def test_draw_detections_corners_known_pixels():
    # Box 0.4 m at (0.1, 0, 1): front face z=0.8 -> u in {85, 145}, v in {70, 130};
    # back face z=1.2 -> u in {90, 130}, v in {80, 120} (f = 120, c = 100).
    det = make_det([0.4, 0.4, 0.4], [0.1, 0.0, 1.0])
    uv = project_points(box_corners(det.size), det.rotation, det.translation, CAM)
    np.testing.assert_allclose(np.sort(np.unique(uv[:, 0])), [85, 90, 130, 145], atol=1e-9)
    img = draw_detections(black(), [det], CAM, thickness=3, axes=False, labels=False)
    color = PALETTE[0]
    for u, v in np.round(uv).astype(int):
        assert tuple(img[v, u]) == color, (u, v)
    assert tuple(img[70, 115]) == color  # middle of the front top edge
    assert tuple(img[100, 100]) == (0, 0, 0)  # inside the faces, on no edge
    # u is the column: corner (u, v) = (145, 130) is drawn, the swapped pixel (130, 145) is not.
    assert tuple(img[130, 145]) == color and tuple(img[145, 130]) == (0, 0, 0)


def test_draw_detections_axes_colours_and_labels_on_top():
    det = make_det([0.4, 0.4, 0.4], [0.1, 0.0, 1.0], category_id=4, category="laptop", score=0.8125)
    plain = draw_detections(black(), [det], CAM, thickness=3, axes=False, labels=False)
    img = draw_detections(black(), [det], CAM, thickness=3, axes=True, labels=False)
    # Axes start at the centre (112, 100) and are half the diagonal (0.346 m) long.
    assert tuple(img[100, 125]) == AXIS_COLORS[0]  # x: right
    assert tuple(img[136, 112]) == AXIS_COLORS[1]  # y: down in the image (camera Y), R = I
    assert tuple(img[100, 110]) == AXIS_COLORS[2]  # z: away from the camera, towards the centre
    assert tuple(plain[100, 125]) == (0, 0, 0)
    labelled = draw_detections(black(), [det], CAM, thickness=3, axes=False, labels=True)
    changed = np.argwhere((labelled != plain).any(axis=2))
    assert len(changed) > 50
    assert changed[:, 0].max() < 70  # the label sits above the box (top edge at v = 70)
    assert (labelled[changed[:, 0], changed[:, 1]] == PALETTE[4]).all(axis=1).sum() > 20  # on the box colour


def test_draw_detections_nearer_box_drawn_last():
    # Same projection: 0.4 m at 1 m and 0.8 m at 2 m. The nearer one's colour wins, in any list order.
    near = make_det([0.4, 0.4, 0.4], [0.0, 0.0, 1.0], category_id=1)
    far = make_det([0.8, 0.8, 0.8], [0.0, 0.0, 2.0], category_id=2)
    for order in ([near, far], [far, near]):
        img = draw_detections(black(), order, CAM, thickness=3, axes=False, labels=False)
        assert tuple(img[70, 70]) == PALETTE[1]


def test_draw_detections_clips_at_camera_plane_not_mirrored():
    cam = Camera(100.0, 100.0, 100.0, 100.0, 200, 200)
    det = make_det([0.2, 0.2, 1.0], [0.0, 0.0, 0.2])  # z from -0.3 (behind) to 0.7
    img = draw_detections(black(), [det], cam, thickness=3, axes=False, labels=False)
    # The wrong reading: projecting the corners behind the camera mirrors them through the
    # centre, and the side edges would cross pixel (100, 100).
    corners = det.box_corners()
    mirrored = corners[:, :2] / corners[:, 2:] * 100.0 + 100.0
    wrong = black()
    cv2.line(wrong, tuple(np.round(mirrored[0]).astype(int)), tuple(np.round(mirrored[1]).astype(int)), (1, 1, 1), 3)
    assert wrong[100, 100].any()
    assert tuple(img[100, 100]) == (0, 0, 0)
    # The right reading: edges leave the back face (u, v = 114.3) outwards to the border.
    assert tuple(img[150, 150]) == PALETTE[0] and tuple(img[190, 190]) == PALETTE[0]
    # Entirely behind the near plane: nothing is drawn.
    behind = make_det([0.2, 0.2, 0.2], [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(draw_detections(black(), [behind], cam), black())


def test_draw_detections_matches_brute_force_edges():
    # Reference: dense 3D samples of each edge in front of the plane z = near, projected.
    rng = np.random.default_rng(0)
    near = 0.01
    for trial in range(12):
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        t = rng.uniform([-0.3, -0.3, 0.1 if trial % 3 else -0.2], [0.3, 0.3, 1.2])
        det = make_det(rng.uniform(0.1, 0.6, 3), t, R)
        img = draw_detections(black(), [det], CAM, thickness=1, axes=False, labels=False)
        drawn = img.max(axis=2) >= 64  # ignore the faintest anti-aliasing fringe
        c = det.box_corners()
        tau = np.linspace(0.0, 1.0, 20000)
        ref = np.zeros((200, 200), bool)
        for i, j in EDGES:
            a, b = c[i], c[j]
            if a[2] < near and b[2] < near:
                continue
            if a[2] < near or b[2] < near:  # move the end behind the plane onto it
                cut = a + (near - a[2]) / (b[2] - a[2]) * (b - a)
                a, b = (cut, b) if a[2] < near else (a, cut)
            # Sample uniformly in the image (homogeneous interpolation), dense even near the plane.
            s = tau * a[2] / ((1 - tau) * b[2] + tau * a[2])
            p = a + s[:, None] * (b - a)
            uvf = p[:, :2] / p[:, 2:] * 120.0 + 100.0
            ok = (uvf >= 0).all(axis=1) & (uvf < 200).all(axis=1)  # OpenCV skips line parts off the pixel grid
            uv = np.floor(uvf[ok] + 0.5).astype(int)
            ref[np.minimum(uv[:, 1], 199), np.minimum(uv[:, 0], 199)] = True
        # Every sampled edge pixel is drawn (up to 1 px), and every drawn pixel is near an edge.
        dist_to_drawn = cv2.distanceTransform((~drawn).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        dist_to_ref = cv2.distanceTransform((~ref).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        assert (dist_to_drawn[ref] <= 1.5).all(), trial
        assert (dist_to_ref[drawn] <= 2.0).all(), trial
        assert ref.sum() == 0 or drawn.sum() > 0


def test_draw_detections_does_not_mutate_and_scales_thickness():
    img = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    before = img.copy()
    det = make_det([0.2, 0.2, 0.2], [0.0, 0.0, 1.0])
    cam = Camera(500.0, 500.0, 319.5, 239.5, 640, 480)
    out = draw_detections(img, [det], cam)
    np.testing.assert_array_equal(img, before)
    assert out is not img and out.shape == img.shape and out.dtype == np.uint8
    assert line_thickness(640, 480) == 2 and line_thickness(4032, 3024) == 13 and line_thickness(100, 100) == 1
    # A bare K and a single Detection are accepted.
    np.testing.assert_array_equal(draw_detections(img, det, cam.K), out)
    # No detections: an unchanged copy.
    np.testing.assert_array_equal(draw_detections(img, [], cam), img)


def test_draw_detections_validation():
    det = make_det([0.2, 0.2, 0.2], [0.0, 0.0, 1.0])
    with pytest.raises(InputError, match="image must be HxWx3 uint8"):
        draw_detections(black().astype(np.float32), [det], CAM)
    with pytest.raises(InputError, match=r"detections\[1\] must be a Detection"):
        draw_detections(black(), [det, "mug"], CAM)
    bad = make_det([0.2, 0.2, 0.2], [0.0, 0.0, np.nan])
    with pytest.raises(InputError, match=r"detections\[0\] must have a finite"):
        draw_detections(black(), [bad], CAM)
    with pytest.raises(InputError, match="detections must be a list"):
        draw_detections(black(), 3, CAM)
    with pytest.raises(InputError, match="camera"):
        draw_detections(black(), [det], np.eye(4))
    with pytest.raises(InputError, match=r"camera must be for the image's size 200x100"):
        draw_detections(black(100, 200), [det], CAM)
    with pytest.raises(InputError, match="thickness"):
        draw_detections(black(), [det], CAM, thickness=0)
    with pytest.raises(InputError, match="near"):
        draw_detections(black(), [det], CAM, near=0.0)
    assert category_color(7) == PALETTE[1]
    with pytest.raises(InputError, match="category_id"):
        category_color(-1)


# --------------------------------------------------------------------------- NOCS maps


def test_draw_nocs_map_known_colours():
    m = np.full((2, 3, 3), np.nan)
    m[0, 0] = (0.25, -0.5, 0.1)
    m[0, 1] = (0.5, -0.5, -0.5)  # +x side: pure red, not blue (RGB, not BGR)
    m[1, 2] = (0.9, -2.0, 0.0)  # outside the unit box: clipped
    m[1, 0] = (0.0, np.inf, 0.0)  # any non-finite coordinate = no match
    img = draw_nocs_map(m)
    assert img.shape == (2, 3, 3) and img.dtype == np.uint8
    assert tuple(img[0, 0]) == (191, 0, 153)  # round(0.75 * 255), 0, round(0.6 * 255)
    assert tuple(img[0, 1]) == (255, 0, 0)
    assert tuple(img[1, 2]) == (255, 0, 128)
    assert tuple(img[1, 0]) == (0, 0, 0) and tuple(img[1, 1]) == (0, 0, 0)
    assert tuple(draw_nocs_map(m, background=(255, 255, 255))[1, 1]) == (255, 255, 255)


def test_draw_nocs_map_resize_and_overlay():
    m = np.full((2, 3, 3), np.nan)
    m[0, 0] = (0.5, 0.5, 0.5)
    big = draw_nocs_map(m, size=(6, 4))
    assert big.shape == (4, 6, 3)
    assert (big[:2, :2] == 255).all() and (big[2:, :] == 0).all() and (big[:, 2:] == 0).all()  # nearest: 2x2 cells
    base = np.full((4, 6, 3), 100, np.uint8)
    over = draw_nocs_map(m, image=base, alpha=0.5)
    assert tuple(over[0, 0]) == (178, 178, 178)  # round(0.5 * 100 + 0.5 * 255) = 177.5 -> 178 (half to even)
    np.testing.assert_array_equal(over[2:], base[2:])  # transparent where there is no coordinate
    np.testing.assert_array_equal(base, 100)  # not mutated
    np.testing.assert_array_equal(draw_nocs_map(m, image=base, alpha=0.0), base)


def test_draw_nocs_map_validation():
    with pytest.raises(InputError, match="points_obj"):
        draw_nocs_map(np.zeros((4, 4)))
    with pytest.raises(InputError, match="points_obj"):
        draw_nocs_map([["a"]])
    with pytest.raises(InputError, match="alpha"):
        draw_nocs_map(np.zeros((2, 2, 3)), alpha=1.5)
    with pytest.raises(InputError, match="size"):
        draw_nocs_map(np.zeros((2, 2, 3)), size=(8, 8), image=black(4, 4))
    with pytest.raises(InputError, match="size"):
        draw_nocs_map(np.zeros((2, 2, 3)), size=(0, 8))
    with pytest.raises(InputError, match="background"):
        draw_nocs_map(np.zeros((2, 2, 3)), background=(0, 0, 300))


def test_nocs_map_from_correspondences_matches_loop():
    rng = np.random.default_rng(0)
    H, W, s = 30, 41, 4
    corrs = []
    for cat in range(2):
        n = 400
        p2 = rng.uniform(-3, [W + 3, H + 3], (n, 2))
        corrs.append(Correspondences(p2, rng.uniform(-0.5, 0.5, (n, 3)), rng.random(n), np.arange(n), cat))
    got = nocs_map_from_correspondences(corrs, H, W, stride=s)
    assert got.shape == (8, 11, 3)  # ceil(30 / 4), ceil(41 / 4)
    ref = np.full(got.shape, np.nan)
    best = np.full(got.shape[:2], -np.inf)
    for c in corrs:
        for (u, v), p, sc in zip(c.points2d, c.points3d, c.scores, strict=True):
            j, i = int(np.floor((u + 0.5) / s)), int(np.floor((v + 0.5) / s))
            if 0 <= i < got.shape[0] and 0 <= j < got.shape[1] and sc > best[i, j]:
                best[i, j], ref[i, j] = sc, p
    np.testing.assert_array_equal(got, ref)
    # Cell centres of geometry.cell_centers land in their own cell.
    one = Correspondences([[4 * 3 + 1.5, 4 * 2 + 1.5]], [[0.1, 0.2, 0.3]], [1.0], [0], 0)
    m = nocs_map_from_correspondences(one, H, W, stride=4)
    assert np.isfinite(m).all(axis=2).sum() == 1 and np.allclose(m[2, 3], [0.1, 0.2, 0.3])
    assert np.isnan(nocs_map_from_correspondences([], 8, 8)).all()
    with pytest.raises(InputError, match=r"correspondences\[0\]"):
        nocs_map_from_correspondences([np.zeros((3, 2))], 8, 8)
    with pytest.raises(InputError, match="stride"):
        nocs_map_from_correspondences([], 8, 8, stride=0)


# --------------------------------------------------------------------------- inliers


def test_overlay_inliers_known_pixels():
    img = np.full((20, 20, 3), 10, np.uint8)
    before = img.copy()
    out = overlay_inliers(img, [[5.4, 6.6], [15.0, 15.0]], (200, 100, 50), radius=1)
    np.testing.assert_array_equal(img, before)
    assert tuple(out[7, 5]) == (200, 100, 50)  # (u, v) = (5.4, 6.6) -> column 5, row 7
    assert tuple(out[5, 7]) == (10, 10, 10)  # not the transposed pixel
    # Radius 1 gives the 3x3 disk (r^2 + r rule): 9 pixels per dot.
    assert (out != 10).any(axis=2).sum() == 18
    half = overlay_inliers(img, [[5.0, 5.0]], (210, 10, 10), radius=0, alpha=0.5)
    assert tuple(half[5, 5]) == (110, 10, 10)


def test_overlay_inliers_labels_and_edges():
    img = black(10, 10)
    out = overlay_inliers(img, [[1, 1], [3, 3], [5, 5], [-50, 4], [9.4, 9.4]], labels=[0, 7, -1, 2, 3], radius=0)
    assert tuple(out[1, 1]) == PALETTE[0]
    assert tuple(out[3, 3]) == PALETTE[1]  # 7 % 6
    assert tuple(out[5, 5]) == OUTLIER_COLOR
    assert tuple(out[9, 9]) == PALETTE[3]
    assert (out.any(axis=2)).sum() == 4  # the point far outside is dropped
    np.testing.assert_array_equal(overlay_inliers(img, np.zeros((0, 2))), img)
    per_point = overlay_inliers(img, [[0, 0], [2, 0]], [[1, 2, 3], [4, 5, 6]], radius=0)
    assert tuple(per_point[0, 0]) == (1, 2, 3) and tuple(per_point[0, 2]) == (4, 5, 6)


def test_overlay_inliers_validation():
    img = black(10, 10)
    with pytest.raises(InputError, match="pixels"):
        overlay_inliers(img, [[np.nan, 1.0]])
    with pytest.raises(InputError, match="pixels"):
        overlay_inliers(img, [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="colors and labels"):
        overlay_inliers(img, [[1, 1]], (1, 2, 3), labels=[0])
    with pytest.raises(InputError, match="colors"):
        overlay_inliers(img, [[1, 1], [2, 2]], [[1, 2, 3]])
    with pytest.raises(InputError, match="colors"):
        overlay_inliers(img, [[1, 1]], (0, 0, 256))
    with pytest.raises(InputError, match="labels"):
        overlay_inliers(img, [[1, 1]], labels=[0, 1])
    with pytest.raises(InputError, match="labels"):
        overlay_inliers(img, [[1, 1]], labels=[0.5])
    with pytest.raises(InputError, match="radius"):
        overlay_inliers(img, [[1, 1]], radius=-1)
    with pytest.raises(InputError, match="image"):
        overlay_inliers(np.zeros((10, 10, 4), np.uint8), [[1, 1]])


# --------------------------------------------------------------------------- panels


def test_side_by_side_layout():
    a = np.full((100, 200, 3), 50, np.uint8)
    b = np.full((50, 50, 3), 150, np.uint8)  # scaled up x2 to 100 x 100
    out = side_by_side([a, b], gap=4)
    assert out.shape == (100, 304, 3)
    assert (out[:, :200] == 50).all() and (out[:, 200:204] == 255).all() and (out[:, 204:] == 150).all()
    small = side_by_side([a, b], height=50, gap=0)
    assert small.shape == (50, 150, 3)
    captioned = side_by_side([a, b], ["image", "NOCS"], gap=4)
    band = captioned.shape[0] - 100
    assert band > 5 and captioned.shape[1] == 304
    np.testing.assert_array_equal(captioned[band:], out)
    assert (captioned[:band] < 128).any()  # black text on the white band
    np.testing.assert_array_equal(a, 50)


def test_side_by_side_validation():
    a = black(10, 10)
    with pytest.raises(InputError, match="images must be a non-empty list"):
        side_by_side([])
    with pytest.raises(InputError, match="images must be a non-empty list"):
        side_by_side(a)
    with pytest.raises(InputError, match=r"images\[1\]"):
        side_by_side([a, a[..., 0]])
    with pytest.raises(InputError, match="labels must be one string per image"):
        side_by_side([a, a], ["one"])
    with pytest.raises(InputError, match="gap"):
        side_by_side([a], gap=-1)
