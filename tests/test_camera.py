"""Tests of lightproto.camera (the one home of Camera) and of reading a photo once for pixels and EXIF."""

from __future__ import annotations

import builtins
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest
from test_imageio import encode, jpeg_with_exif, phone_tiff, quadrant_image

from lightproto import Camera, InputError
from lightproto.camera import as_camera, camera_from_exif, guess_camera
from lightproto.geometry import apply_intrinsics, unproject_pixels
from lightproto.io.exif import ExifInfo, read_exif_info
from lightproto.io.images import read_image, read_image_reduced, read_photo
from lightproto.validation import as_K

SKEWED = np.array([[500.0, 3.0, 320.0], [0.0, 480.0, 240.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- one home, old paths


def test_camera_has_one_home_and_the_old_paths_reexport_it():
    import lightproto
    import lightproto.camera
    import lightproto.detector
    import lightproto.imageio
    import lightproto.types

    assert lightproto.Camera is lightproto.types.Camera is lightproto.camera.Camera
    assert lightproto.detector.as_camera is as_camera
    assert lightproto.imageio.camera_from_exif is camera_from_exif
    assert lightproto.imageio.guess_camera is guess_camera
    assert lightproto.imageio.read_image is read_image
    assert lightproto.types.F64 is lightproto._typing.F64


def test_imageio_max_image_pixels_is_the_setting_of_io_images(monkeypatch):
    import lightproto.imageio as imageio
    import lightproto.io.images as images

    monkeypatch.setattr(imageio, "MAX_IMAGE_PIXELS", 123)
    assert images.MAX_IMAGE_PIXELS == 123 and imageio.MAX_IMAGE_PIXELS == 123
    monkeypatch.undo()
    assert images.MAX_IMAGE_PIXELS == 178_956_970 == imageio.MAX_IMAGE_PIXELS


# --------------------------------------------------------------------------- as_K skew


def test_as_K_refuses_skew_by_default():
    with pytest.raises(InputError, match=r"K must have zero skew \(K\[0, 1\] = 0\), got K\[0, 1\] = 3.0"):
        as_K(SKEWED)
    with pytest.raises(InputError, match="camera must have zero skew"):
        as_K(SKEWED, "camera")
    with pytest.raises(InputError, match="zero skew"):
        Camera.from_K(SKEWED)
    with pytest.raises(InputError, match="zero skew"):
        as_camera(SKEWED, 640, 480)


def test_as_K_with_allow_skew_keeps_it_and_the_geometry_models_it():
    np.testing.assert_array_equal(as_K(SKEWED, allow_skew=True), SKEWED)
    with pytest.raises(InputError, match="upper triangular"):  # the other checks still apply
        as_K(SKEWED.T, allow_skew=True)
    X = np.array([[0.1, -0.2, 2.0], [0.3, 0.4, 1.5]])
    uv = apply_intrinsics(X, SKEWED)
    expected = (SKEWED @ X.T).T  # the full K, skew included, then divide by depth
    np.testing.assert_allclose(uv, expected[:, :2] / expected[:, 2:], rtol=1e-12)
    np.testing.assert_allclose(unproject_pixels(uv, X[:, 2], SKEWED), X, rtol=1e-12)


# --------------------------------------------------------------------------- as_camera, resizing


def test_as_camera_sets_checks_and_converts():
    bare = Camera(500.0, 500.0, 320.0, 240.0)
    assert (as_camera(bare, 640, 480).width, as_camera(bare, 640, 480).height) == (640, 480)
    sized = Camera(500.0, 500.0, 320.0, 240.0, 640, 480)
    assert as_camera(sized, 640, 480) is sized
    with pytest.raises(InputError, match=r"camera is for a 640x480 image, got a 320x240 image; use camera.resized"):
        as_camera(sized, 320, 240)
    with pytest.raises(InputError, match="got None"):
        as_camera(None, 640, 480)
    assert as_camera(sized.K, 640, 480) == sized


def test_resized_round_trip_maps_pixel_centres():
    cam = Camera(500.0, 480.0, 319.5, 239.5, 640, 480)
    half = cam.resized(320, 240)
    assert (half.fx, half.fy, half.cx, half.cy) == (250.0, 240.0, 159.5, 119.5)
    back = half.resized(640, 480)
    assert back == cam  # factors 1/2 and 2 are exact in binary floating point
    X = np.array([[0.05, -0.03, 1.2]])
    u_full, u_half = apply_intrinsics(X, cam)[0], apply_intrinsics(X, half)[0]
    np.testing.assert_allclose((u_full + 0.5) / 2 - 0.5, u_half, rtol=1e-12)
    with pytest.raises(InputError, match="width and height"):
        Camera(500.0, 500.0, 320.0, 240.0).resized(10, 10)


# --------------------------------------------------------------------------- one read per photo


def _phone_photo(tmp_path: Path, orientation: int = 1, h: int = 48, w: int = 64) -> Path:
    path = tmp_path / "phone.jpg"
    path.write_bytes(jpeg_with_exif(encode(quadrant_image(h, w)), phone_tiff(orientation, 26, px=4032, py=3024)))
    return path


@pytest.fixture()
def opens(monkeypatch):
    """Paths opened for reading through ``open``/``io.open`` (which ``Path.read_bytes`` uses), in order."""
    seen: list[Path] = []
    real = io.open

    def counting(file, mode="r", *args, **kwargs):
        if isinstance(file, (str, os.PathLike)) and not set(mode) & set("wax+"):
            seen.append(Path(file).resolve())
        return real(file, mode, *args, **kwargs)

    monkeypatch.setattr(io, "open", counting)
    monkeypatch.setattr(builtins, "open", counting)
    return seen


def test_counting_opens_sees_every_read(tmp_path, opens):
    path = _phone_photo(tmp_path)
    read_image(path)
    camera_from_exif(path)
    assert opens == [path.resolve(), path.resolve()]  # the two-read way this module replaces


@pytest.mark.parametrize("orientation", [1, 6])
def test_read_photo_reads_once_and_gives_what_two_reads_gave(tmp_path, opens, orientation):
    path = _phone_photo(tmp_path, orientation)
    full = read_photo(path)
    cam = camera_from_exif(full.exif)
    assert opens == [path.resolve()]
    opens.clear()
    assert full.factor == 1
    np.testing.assert_array_equal(full.rgb, read_image(path))
    assert cam == camera_from_exif(path)
    assert (cam.width, cam.height) == full.full_size == full.rgb.shape[1::-1]
    assert full.exif == read_exif_info(path) and full.exif.orientation == orientation


def test_read_photo_reduced_matches_read_image_reduced(tmp_path, opens):
    path = tmp_path / "big.jpg"
    path.write_bytes(jpeg_with_exif(encode(quadrant_image(96, 128)), phone_tiff(6, 26, px=4032, py=3024)))
    photo = read_photo(path, (24, 16))
    assert opens == [path.resolve()]
    rgb, factor = read_image_reduced(path, (24, 16))
    assert photo.factor == factor == 4
    np.testing.assert_array_equal(photo.rgb, rgb)
    assert photo.full_size == (96, 128)  # upright: orientation 6 swaps the stored 128 x 96
    assert camera_from_exif(photo.exif) == camera_from_exif(path)


def test_detector_reads_a_photo_once(tmp_path, opens, model_path):
    from lightproto.detector import Detector

    det = Detector.load(model_path)
    path = _phone_photo(tmp_path, h=192, w=256)
    opens.clear()
    rgb, cam, factor = det._read_reduced(path, None)
    assert opens == [path.resolve()]
    assert factor == 2 and rgb.shape[:2] == (96, 128)
    assert cam == camera_from_exif(path).resized(128, 96)
    opens.clear()
    rgb_full, cam_full = det._read(path, None)
    assert opens == [path.resolve()] and cam_full == camera_from_exif(path)


def test_detect_command_reads_each_photo_once(tmp_path, opens, model_path):
    from lightproto.cli import main

    path = _phone_photo(tmp_path)
    out = tmp_path / "out.json"
    opens.clear()
    assert main(["detect", str(path), "--model", str(model_path), "--json", str(out), "--quiet"]) == 0
    assert opens.count(path.resolve()) == 1
    assert json.loads(out.read_text())[0]["camera"] == camera_from_exif(path).to_dict()


def test_exif_info_upright_size_follows_the_orientation():
    assert ExifInfo({"Orientation": 6}, (40, 30)).upright_size == (30, 40)
    assert ExifInfo({"Orientation": 3}, (40, 30)).upright_size == (40, 30)
    assert ExifInfo({}, None).upright_size is None
    assert camera_from_exif(ExifInfo({}, (40, 30))) is None  # no EXIF, no camera


def test_to_dict_round_trips_and_is_json_ready():
    cam = Camera(591.0125, 590.16775, 322.525, 244.11084, 640, 480)
    d = json.loads(json.dumps(cam.to_dict()))
    assert d == {"fx": 591.0125, "fy": 590.16775, "cx": 322.525, "cy": 244.11084, "width": 640, "height": 480}
    assert Camera(**d) == cam
