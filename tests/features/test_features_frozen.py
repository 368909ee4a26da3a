"""OpenCV dense descriptors of the ``frozen`` backend: grid, colour, normalisation, degenerate images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lightproto.errors import InputError
from lightproto.features.frozen import FrozenOptions, opencv_descriptor_dim, opencv_descriptors
from lightproto.geometry import cell_centers


def _textured(h: int = 64, w: int = 96, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    return cv2.GaussianBlur(img, (0, 0), 1.5)


def test_lab_colour_responds_at_the_cell_of_a_single_bright_pixel():
    o = FrozenOptions(descriptors=("lab",), descriptor_stride=8)
    img = np.zeros((64, 96, 3), np.uint8)
    img[21, 13] = 255  # (v, u) = (21, 13): cell (i, j) = (21 // 8, 13 // 8) = (2, 1)
    d = opencv_descriptors(img, o)
    assert d.shape == (3, 8, 12)
    assert np.argwhere(d[0] > 0).tolist() == [[2, 1]]
    assert d[0, 2, 1] == pytest.approx(1.0 / 64, rel=1e-4)  # L = 100 on 1 of 64 pixels, scaled by 1/100
    # a cell's colour is its mean: a red half-cell
    img2 = np.zeros((16, 16, 3), np.uint8)
    img2[:, :4] = (255, 0, 0)
    lab_red = cv2.cvtColor(np.float32([[[1.0, 0.0, 0.0]]]), cv2.COLOR_RGB2Lab)[0, 0]
    d2 = opencv_descriptors(img2, o)
    # OpenCV's 8-bit Lab is quantised (a, b to integers, L to 100 / 255)
    np.testing.assert_allclose(d2[:, 0, 0], lab_red / 2 / np.array([100, 128, 128]), atol=0.5 / 128)


def test_daisy_is_sampled_at_the_subpixel_cell_centre():
    o = FrozenOptions(descriptors=("daisy",), descriptor_stride=8)
    img = _textured()
    d = opencv_descriptors(img, o)
    assert d.shape == (opencv_descriptor_dim(o), 8, 12) == (200, 8, 12)
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    daisy = cv2.xfeatures2d.DAISY_create(norm=cv2.xfeatures2d.DAISY_NRM_FULL)
    # cell (3, 5): centre (u, v) = (8 * 5 + 3.5, 8 * 3 + 3.5) = (43.5, 27.5)
    assert tuple(cell_centers(8, 12, 8)[3, 5]) == (43.5, 27.5)
    _, at_centre = daisy.compute(gray, [cv2.KeyPoint(43.5, 27.5, 8)])
    _, at_corner = daisy.compute(gray, [cv2.KeyPoint(40.0, 24.0, 8)])
    np.testing.assert_allclose(d[:, 3, 5], at_centre[0], atol=1e-6)
    assert not np.allclose(d[:, 3, 5], at_corner[0], atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=0), 1.0, atol=1e-4)  # DAISY_NRM_FULL


def test_sift_and_concatenation_order():
    o = FrozenOptions(descriptors=("sift", "lab", "daisy"), descriptor_stride=16)
    img = _textured(64, 64, seed=1)
    d = opencv_descriptors(img, o)
    assert d.shape == (128 + 3 + 200, 4, 4)
    np.testing.assert_allclose(
        d[128:131], opencv_descriptors(img, FrozenOptions(descriptors=("lab",), descriptor_stride=16))
    )
    norms = np.linalg.norm(d[:128], axis=0)
    assert np.all((norms > 0.5) & (norms < 1.01))  # OpenCV SIFT has norm ~512 (scaled by 1/512)


def test_uniform_image_gives_finite_zero_gradient_descriptors():
    o = FrozenOptions(descriptors=("daisy", "sift", "lab"))
    d = opencv_descriptors(np.full((32, 48, 3), 128, np.uint8), o)
    assert np.isfinite(d).all()
    assert np.count_nonzero(d[:200]) == 0 and np.count_nonzero(d[200:328]) == 0


def test_opencv_descriptors_reject_bad_images():
    with pytest.raises(InputError, match="image"):
        opencv_descriptors(np.zeros((32, 32), np.uint8))
    with pytest.raises(InputError, match="float32"):
        opencv_descriptors(np.zeros((32, 32, 3), np.float32))
    with pytest.raises(InputError, match="at least 8x8"):
        opencv_descriptors(np.zeros((4, 32, 3), np.uint8))
