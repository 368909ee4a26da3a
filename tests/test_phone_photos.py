"""12-megapixel phone photos: reduced JPEG decoding, the exact camera mapping, detection on a path."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lightproto import InputError
from lightproto.geometry import project_points
from lightproto.imageio import camera_from_exif, read_exif, read_image, read_image_reduced, reduction_factor
from lightproto.testing.photos import write_phone_photo

EXAMPLE = "examples/data/synthnocs/demo/00000/0001_color.png"


def _photo(tmp_path, size=(3024, 4032), orientation=6, name="photo.jpg"):
    """The shipped example upscaled to ``size`` (upright width, height) as a phone JPEG (stored sideways for 6)."""
    upright = cv2.resize(read_image(EXAMPLE), size, interpolation=cv2.INTER_LINEAR)
    path = tmp_path / name
    write_phone_photo(path, upright, orientation=orientation)
    return path, upright


def test_reduction_factor_divides_and_keeps_the_minimum():
    assert reduction_factor((4032, 3024), (384, 288)) == 8
    assert reduction_factor((3024, 4032), (384, 288)) == 4  # portrait: 378 < 384 at 1/8
    assert reduction_factor((4032, 3024), (4032, 3024)) == 1
    assert reduction_factor((4000, 3000), (384, 288)) == 8  # 500 x 375
    assert reduction_factor((4030, 3024), (384, 288)) == 2  # 4030 = 2 x 2015: only 2 divides it
    assert reduction_factor((4001, 3001), (10, 10)) == 1


def test_phone_photo_helper_writes_what_a_phone_writes(tmp_path):
    path, upright = _photo(tmp_path, size=(480, 640))
    exif = read_exif(path)
    assert (exif["Orientation"], exif["FocalLengthIn35mmFilm"]) == (6, 26)
    assert (exif["PixelXDimension"], exif["PixelYDimension"]) == (640, 480)  # a 480 x 640 portrait, stored sideways
    got = read_image(path)
    assert got.shape == upright.shape
    assert np.abs(got.astype(int) - upright).mean() < 3.0  # JPEG quality 90


def test_reduced_decode_is_oriented_and_matches_an_area_resize(tmp_path):
    path, _ = _photo(tmp_path)
    rgb, factor = read_image_reduced(path, (384, 288))
    assert factor == 4 and rgb.shape == (1008, 756, 3) and rgb.flags.c_contiguous  # upright 3024 x 4032 / 4
    full = read_image(path)
    area = cv2.resize(full, (756, 1008), interpolation=cv2.INTER_AREA)
    assert np.abs(rgb.astype(int) - area).mean() < 2.0  # the DCT-domain scaling rounds differently
    landscape, _ = _photo(tmp_path, size=(4032, 3024), orientation=1, name="landscape.jpg")
    rgb, factor = read_image_reduced(landscape, (384, 288))
    assert factor == 8 and rgb.shape == (378, 504, 3)


def test_reduced_camera_is_the_full_camera_resized_exactly(tmp_path):
    # a 3D point projects to full-photo pixel u and reduced pixel u' with u = (u' + 0.5) * factor - 0.5
    path, _ = _photo(tmp_path)
    rgb, factor = read_image_reduced(path, (384, 288))
    full = camera_from_exif(path)
    assert (full.width, full.height) == (3024, 4032)
    reduced = full.resized(rgb.shape[1], rgb.shape[0])
    X = np.array([[0.1, -0.2, 1.5], [-0.3, 0.25, 2.0]])
    u_full = project_points(X, np.eye(3), np.zeros(3), full.K)
    u_red = project_points(X, np.eye(3), np.zeros(3), reduced.K)
    np.testing.assert_allclose((u_red + 0.5) * factor - 0.5, u_full, atol=1e-9)


def test_reduced_decode_falls_back_to_the_full_image(tmp_path):
    png = tmp_path / "a.png"
    cv2.imwrite(str(png), np.zeros((300, 400, 3), np.uint8))
    rgb, factor = read_image_reduced(png, (100, 100))
    assert factor == 1 and rgb.shape == (300, 400, 3)
    odd, _ = _photo(tmp_path, size=(641, 481), name="odd.jpg")  # no factor divides 641 x 481
    rgb, factor = read_image_reduced(odd, (100, 100))
    assert factor == 1
    np.testing.assert_array_equal(rgb, read_image(odd))
    with pytest.raises(InputError, match="min_size"):
        read_image_reduced(png, (0, 10))
    with pytest.raises(InputError, match="path"):
        read_image_reduced(tmp_path / "missing.jpg", (10, 10))


@pytest.mark.slow
def test_detector_on_a_phone_photo_path_matches_the_full_decode(tmp_path):
    # A landscape picture stored sideways (orientation 6): decoded at 1/8 by the detector,
    # at full size here. The two backend inputs differ by JPEG rounding only, so the
    # confident detection agrees; the weak ones (score < 0.2) may come and go.
    from lightproto.detector import default_detector

    path, _ = _photo(tmp_path, size=(4032, 3024))
    det = default_detector().with_options(min_score=0.0, calibrated_scores=False)  # raw scores, as pinned below
    reduced = det(path)
    full = det(read_image(path), camera_from_exif(path))
    a, b = reduced[0], full[0]
    assert a.category == b.category and min(a.score, b.score) > 0.4
    assert np.linalg.norm(a.translation - b.translation) < 0.05 * np.linalg.norm(b.translation)
    assert np.degrees(np.arccos(np.clip((np.trace(a.rotation.T @ b.rotation) - 1) / 2, -1, 1))) < 5.0
    # inlier pixels come back in the full photo's pixels, where the full decode puts them
    hi = a.inlier_pixels.max(axis=0)
    assert hi[0] < 4032 and hi[1] < 3024 and hi[0] > 504
    np.testing.assert_allclose(a.inlier_pixels.mean(axis=0), b.inlier_pixels.mean(axis=0), atol=0.05 * 4032)


def test_detect_in_boxes_on_a_phone_photo_path_maps_boxes_to_the_reduced_decode(tmp_path):
    # detect_in_boxes on a 12 MP path decodes it at 1/8 and moves the boxes with it: the answer
    # is that of the same call on the reduced decode itself, in the full photo's pixels.
    from lightproto.detector import default_detector
    from lightproto.detector.core import detection_boxes_2d

    path, _ = _photo(tmp_path, size=(4032, 3024))
    det = default_detector().with_options(min_score=0.0)
    cam = camera_from_exif(path)
    H, W = det.backend.input_size
    small, factor = read_image_reduced(path, (W, H))
    assert factor == 8
    small_cam = cam.resized(small.shape[1], small.shape[0])
    seen = det(small, small_cam)
    assert seen, "the example holds objects the default model finds"
    box_small = detection_boxes_2d(seen[:1], small_cam)
    box_full = (box_small + 0.5) * factor - 0.5
    (a,) = det.detect_in_boxes(path, cam, box_full, [seen[0].category], [0.7])
    (b,) = det.detect_in_boxes(small, small_cam, box_small, [seen[0].category], [0.7])
    assert a is not None and b is not None and a.score == b.score == 0.7
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-9)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-9)
    np.testing.assert_allclose(a.inlier_pixels, (b.inlier_pixels + 0.5) * factor - 0.5)
