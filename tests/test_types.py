from __future__ import annotations

import numpy as np
import pytest

from lightproto import CATEGORIES, Camera, Correspondences, Detection, InputError
from lightproto.validation import as_image, as_K, as_points, check_range


def test_camera_K_and_from_K_round_trip():
    cam = Camera(591.0125, 590.16775, 322.525, 244.11084, 640, 480)
    assert Camera.from_K(cam.K, 640, 480) == cam
    np.testing.assert_allclose(as_K(cam), cam.K)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(fx=0.0, fy=1.0, cx=0.0, cy=0.0), "fx"),
        (dict(fx=1.0, fy=-1.0, cx=0.0, cy=0.0), "fy"),
        (dict(fx=float("nan"), fy=1.0, cx=0.0, cy=0.0), "fx"),
        (dict(fx=1.0, fy=1.0, cx=float("inf"), cy=0.0), "cx"),
        (dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=0), "width"),
    ],
)
def test_camera_rejects_bad_values(kwargs, field):
    with pytest.raises(InputError, match=field):
        Camera(**kwargs)


def test_camera_from_fov_and_resize():
    cam = Camera.from_fov(640, 480, 60.0)
    assert cam.fx == pytest.approx(320.0 / np.tan(np.radians(30.0)))
    assert (cam.cx, cam.cy) == (319.5, 239.5)
    half = cam.resized(320, 240)
    assert half.fx == pytest.approx(cam.fx / 2)
    assert (half.cx, half.cy) == (159.5, 119.5)


@pytest.mark.parametrize(
    "K, msg",
    [
        (np.eye(4), r"\(3, 3\)"),
        ([[0, 0, 1], [0, 1, 1], [0, 0, 1]], "positive focal"),
        ([[1, 0, 1], [0, 1, 1], [1, 0, 1]], "upper triangular"),
        ([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]], "finite"),
        ("K", "3x3"),
    ],
)
def test_as_K_rejects(K, msg):
    with pytest.raises(InputError, match=msg):
        as_K(K)


def test_as_image_messages():
    with pytest.raises(InputError, match="grayscale"):
        as_image(np.zeros((32, 32), np.uint8))
    with pytest.raises(InputError, match="alpha"):
        as_image(np.zeros((32, 32, 4), np.uint8))
    with pytest.raises(InputError, match="float32"):
        as_image(np.zeros((32, 32, 3), np.float32))
    with pytest.raises(InputError, match="at least"):
        as_image(np.zeros((2, 32, 3), np.uint8))
    with pytest.raises(InputError, match="numpy array"):
        as_image("img.png")
    img = np.zeros((32, 32, 3), np.uint8)
    assert as_image(img) is img


def test_as_points_and_check_range():
    assert as_points([], "p", 2).shape == (0, 2)
    with pytest.raises(InputError, match=r"points2d must be \(N, 2\)"):
        as_points(np.zeros((3, 3)), "points2d", 2)
    with pytest.raises(InputError, match="finite"):
        as_points([[np.nan, 1.0]], "points2d", 2)
    with pytest.raises(InputError, match=r"confidence must be in \(0.0, 1.0\), got 1.5"):
        check_range("confidence", 1.5, 0.0, 1.0, low_open=True, high_open=True)
    with pytest.raises(InputError, match="integer"):
        check_range("n", 1.5, 0, None, integer=True)
    with pytest.raises(InputError, match="number"):
        check_range("n", True, 0, None)


def test_correspondences_validate_lengths():
    c = Correspondences(np.zeros((4, 2)), np.zeros((4, 3)), np.ones(4), np.arange(4), 2)
    assert len(c) == 4 and len(c.subset(np.array([True, False, True, False]))) == 2
    with pytest.raises(InputError, match="points3d"):
        Correspondences(np.zeros((4, 2)), np.zeros((3, 3)), np.ones(4), np.arange(4), 0)


def test_detection_metric_values_and_dict():
    size_n = np.array([0.6, 0.64, 0.48])
    d = Detection("mug", 5, 0.9, np.eye(3), np.array([0.0, 0.0, 4.0]), size_n, 0.2)
    np.testing.assert_allclose(d.translation, [0, 0, 0.8])
    np.testing.assert_allclose(d.size, 0.2 * size_n)
    corners = d.box_corners()
    np.testing.assert_allclose(corners.mean(axis=0), [0, 0, 0.8])
    js = d.to_dict()
    assert js["category"] == "mug" and js["category_id"] == 5 and len(js["box_corners"]) == 8
    assert CATEGORIES[d.category_id] == "mug"


def test_import_lightproto_does_not_import_torch_but_detector_is_reachable():
    import subprocess
    import sys

    code = (
        "import sys, lightproto\n"
        "assert 'torch' not in sys.modules, 'import lightproto loaded torch'\n"
        "assert callable(lightproto.detect) and lightproto.Detector.__name__ == 'Detector'\n"
        "assert 'torch' in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
