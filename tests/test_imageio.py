"""Tests of lightproto.imageio: reading/writing images, the EXIF parser, cameras from EXIF.

The EXIF blocks are built here byte by byte with struct (TIFF 6.0 / Exif 2.32 layout), so
the parser is checked against an independent writer, and OpenCV's own decoding of the
same files pins what "orientation honoured" means.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from lightproto import Camera, InputError
from lightproto.imageio import (
    DEFAULT_FOV_DEG,
    FULL_FRAME_DIAGONAL_MM,
    camera_from_exif,
    guess_camera,
    read_exif,
    read_image,
    write_image,
)

# --------------------------------------------------------------------------- EXIF writer

BYTE, ASCII, SHORT, LONG, RATIONAL = 1, 2, 3, 4, 5


def _pack(bo: str, typ: int, value) -> tuple[int, bytes]:
    """(count, bytes) of one TIFF value in byte order bo ('<' or '>')."""
    if typ == ASCII:
        raw = value.encode("ascii") + b"\x00"
        return len(raw), raw
    if typ == SHORT:
        return 1, struct.pack(bo + "H", value)
    if typ == LONG:
        return 1, struct.pack(bo + "I", value)
    if typ == RATIONAL:
        num, den = value
        return 1, struct.pack(bo + "II", num, den)
    raise AssertionError(typ)


def _ifd(bo: str, entries: list[tuple[int, int, object]], offset: int) -> bytes:
    """One IFD at absolute TIFF offset `offset`, its out-of-line values right after it."""
    entries = sorted(entries)
    head = struct.pack(bo + "H", len(entries))
    data_start = offset + 2 + 12 * len(entries) + 4
    body, data = b"", b""
    for tag, typ, value in entries:
        count, raw = _pack(bo, typ, value)
        if len(raw) <= 4:
            field = raw.ljust(4, b"\x00")
        else:
            field = struct.pack(bo + "I", data_start + len(data))
            data += raw + (b"\x00" if len(raw) % 2 else b"")
        body += struct.pack(bo + "HHI", tag, typ, count) + field
    return head + body + struct.pack(bo + "I", 0) + data


def make_tiff(ifd0: list, exif: list | None = None, bo: str = "<") -> bytes:
    """A TIFF/EXIF structure: header, IFD0 (+ Exif IFD pointer), Exif IFD."""
    header = (b"II" if bo == "<" else b"MM") + struct.pack(bo + "HI", 42, 8)
    if exif is None:
        return header + _ifd(bo, ifd0, 8)
    with_pointer = ifd0 + [(0x8769, LONG, 0)]
    size0 = len(_ifd(bo, with_pointer, 8))
    first = _ifd(bo, ifd0 + [(0x8769, LONG, 8 + size0)], 8)
    return header + first + _ifd(bo, exif, 8 + size0)


def phone_tiff(orientation: int = 1, f35: int | None = 26, bo: str = "<", px: int = 4032, py: int = 3024) -> bytes:
    ifd0 = [(0x010F, ASCII, "Apple"), (0x0110, ASCII, "iPhone 12"), (0x0112, SHORT, orientation)]
    exif = [(0x920A, RATIONAL, (425, 100)), (0xA002, LONG, px), (0xA003, SHORT, py)]
    if f35 is not None:
        exif.append((0xA405, SHORT, f35))
    return make_tiff(ifd0, exif, bo)


def jpeg_with_exif(jpeg: bytes, tiff: bytes) -> bytes:
    payload = b"Exif\x00\x00" + tiff
    app1 = b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload
    assert jpeg[:2] == b"\xff\xd8"
    return jpeg[:2] + app1 + jpeg[2:]


def png_with_exif(png: bytes, tiff: bytes) -> bytes:
    chunk = struct.pack(">I", len(tiff)) + b"eXIf" + tiff + struct.pack(">I", zlib.crc32(b"eXIf" + tiff))
    return png[:33] + chunk + png[33:]  # after the signature (8) and IHDR (25)


def quadrant_image(h: int = 40, w: int = 60) -> np.ndarray:
    """RGB image: red top-left quadrant, green top-right, blue bottom-left, white bottom-right."""
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2, : w // 2] = (255, 0, 0)
    img[: h // 2, w // 2 :] = (0, 255, 0)
    img[h // 2 :, : w // 2] = (0, 0, 255)
    img[h // 2 :, w // 2 :] = (255, 255, 255)
    return img


def encode(rgb: np.ndarray, ext: str = ".jpg") -> bytes:
    params = [cv2.IMWRITE_JPEG_QUALITY, 100] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    assert ok
    return buf.tobytes()


# --------------------------------------------------------------------------- read_image


# np.rot90 k: 1 = counter-clockwise. EXIF 6 = "rotate 90 CW to display", 8 = 90 CCW, 3 = 180.
ORIENTATION_ROT = {1: 0, 3: 2, 6: -1, 8: 1}


@pytest.mark.parametrize("orientation", [1, 3, 6, 8])
def test_read_image_honours_exif_orientation(tmp_path, orientation):
    rgb = quadrant_image()
    path = tmp_path / f"o{orientation}.jpg"
    path.write_bytes(jpeg_with_exif(encode(rgb), phone_tiff(orientation)))
    got = read_image(path)
    raw = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(got, np.rot90(raw, ORIENTATION_ROT[orientation]))
    assert read_exif(path)["Orientation"] == orientation
    # The stored red quadrant (top-left) must show up where a viewer shows it.
    expect_red_at = {1: (5, 5), 3: (-5, -5), 6: (5, -5), 8: (-5, 5)}[orientation]
    wrong_red_at = {1: (-5, -5), 3: (5, 5), 6: (-5, 5), 8: (5, -5)}[orientation]  # the opposite rotation
    assert got[expect_red_at][0] > 200 and got[expect_red_at][1:].max() < 60
    assert not (got[wrong_red_at][0] > 200 and got[wrong_red_at][1:].max() < 60)
    assert got.shape == ((40, 60, 3) if orientation in (1, 3) else (60, 40, 3))


def test_read_image_png_round_trip_exact_and_rgb_order(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (23, 37, 3), dtype=np.uint8)
    write_image(tmp_path / "a.png", rgb)
    back = read_image(tmp_path / "a.png")
    np.testing.assert_array_equal(back, rgb)
    assert back.dtype == np.uint8 and back.flags.c_contiguous
    # BGR exists only in the file: OpenCV's raw read of a red pixel has it in channel 2.
    red = np.zeros((8, 8, 3), np.uint8)
    red[..., 0] = 255
    write_image(tmp_path / "red.png", red)
    raw = cv2.imread(str(tmp_path / "red.png"), cv2.IMREAD_UNCHANGED)
    assert tuple(raw[0, 0]) == (0, 0, 255)
    assert tuple(read_image(tmp_path / "red.png")[0, 0]) == (255, 0, 0)


def test_read_image_png_exif_orientation(tmp_path):
    rgb = quadrant_image()
    path = tmp_path / "o6.png"
    path.write_bytes(png_with_exif(encode(rgb, ".png"), phone_tiff(6)))
    np.testing.assert_array_equal(read_image(path), np.rot90(rgb, -1))
    assert read_exif(path)["Orientation"] == 6


def test_read_image_16bit_gray_and_rgba(tmp_path):
    v16 = np.array([[0, 128, 129, 257, 385, 386, 65406, 65407]], np.uint16)  # rounding boundaries of v / 257
    cv2.imwrite(str(tmp_path / "g16.png"), np.repeat(v16, 8, axis=0))
    got = read_image(tmp_path / "g16.png")
    assert got.shape == (8, 8, 3)
    np.testing.assert_array_equal(got[0, :, 0], [0, 0, 1, 1, 1, 2, 254, 255])
    np.testing.assert_array_equal(got[..., 0], got[..., 2])  # gray replicated to equal channels
    # 16-bit colour keeps the channel order.
    c16 = np.zeros((8, 8, 3), np.uint16)
    c16[..., 2] = 65535  # BGR in the file: red
    cv2.imwrite(str(tmp_path / "c16.png"), c16)
    assert tuple(read_image(tmp_path / "c16.png")[0, 0]) == (255, 0, 0)
    # RGBA: alpha dropped, stored colour kept (not composited).
    bgra = np.zeros((8, 8, 4), np.uint8)
    bgra[..., 1] = 200
    bgra[..., 3] = 0
    cv2.imwrite(str(tmp_path / "rgba.png"), bgra)
    assert tuple(read_image(tmp_path / "rgba.png")[0, 0]) == (0, 200, 0)


def test_read_image_refuses_float_images(tmp_path):
    cv2.imwrite(str(tmp_path / "f.pfm"), np.ones((8, 8, 3), np.float32))
    with pytest.raises(InputError, match="floating-point"):
        read_image(tmp_path / "f.pfm")


def test_read_image_bad_files_name_the_path(tmp_path):
    with pytest.raises(InputError, match=r"no such file") as e:
        read_image(tmp_path / "missing.jpg")
    assert "missing.jpg" in str(e.value)
    with pytest.raises(InputError, match="directory"):
        read_image(tmp_path)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_image(tmp_path / "empty.png")
    (tmp_path / "notes.txt").write_text("not an image\n" * 20)
    with pytest.raises(InputError, match=r"notes\.txt.*not a known image format"):
        read_image(tmp_path / "notes.txt")
    jpg = encode(np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8))
    (tmp_path / "cut.jpg").write_bytes(jpg[: len(jpg) // 2])
    with pytest.raises(InputError, match=r"cut\.jpg.*truncated or corrupt JPEG"):
        read_image(tmp_path / "cut.jpg")
    png = encode(np.zeros((64, 64, 3), np.uint8), ".png")
    (tmp_path / "cut.png").write_bytes(png[:-20])
    with pytest.raises(InputError, match="truncated or corrupt PNG"):
        read_image(tmp_path / "cut.png")
    (tmp_path / "x.heic").write_bytes(b"\x00\x00\x00\x18ftypheic" + bytes(100))
    with pytest.raises(InputError, match="HEIC"):
        read_image(tmp_path / "x.heic")
    with pytest.raises(InputError, match="path must be a file path"):
        read_image(123)  # type: ignore[arg-type]


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads every file")
def test_read_image_unreadable_file(tmp_path):
    p = tmp_path / "locked.png"
    write_image(p, np.zeros((8, 8, 3), np.uint8))
    p.chmod(0)
    try:
        with pytest.raises(InputError, match="permission denied"):
            read_image(p)
    finally:
        p.chmod(0o644)


# --------------------------------------------------------------------------- write_image


def test_write_image_jpeg_and_errors(tmp_path):
    rgb = quadrant_image(64, 64)
    write_image(tmp_path / "sub" / "q.jpg", rgb, jpeg_quality=100)  # creates the folder
    back = read_image(tmp_path / "sub" / "q.jpg")
    err = np.abs(back.astype(int) - rgb)
    assert err.mean() < 3 and err[4:28, 4:28].max() < 8  # JPEG: exact away from the colour edges
    with pytest.raises(InputError, match="extension"):
        write_image(tmp_path / "q.unknown", rgb)
    with pytest.raises(InputError, match="extension"):
        write_image(tmp_path / "noext", rgb)
    with pytest.raises(InputError, match="rgb must be HxWx3 uint8"):
        write_image(tmp_path / "f.png", rgb.astype(np.float32))
    with pytest.raises(InputError, match="jpeg_quality"):
        write_image(tmp_path / "q.jpg", rgb, jpeg_quality=101)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


def test_write_image_failure_leaves_target_and_no_partial_file(tmp_path):
    # 1. Renaming onto a directory fails after the data was written: nothing is left behind.
    (tmp_path / "img.png").mkdir()
    with pytest.raises(InputError, match=r"could not be written: .*img\.png"):
        write_image(tmp_path / "img.png", np.zeros((8, 8, 3), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["img.png"]
    # 2. The write itself fails half-way (file-size limit, EFBIG) in a child process: the old
    #    file keeps its content and no temporary file remains.
    target = tmp_path / "out" / "big.png"
    target.parent.mkdir()
    target.write_bytes(b"old content")
    code = textwrap.dedent(
        f"""
        import resource, signal
        import numpy as np
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        from lightproto.errors import InputError
        from lightproto.imageio import write_image
        noise = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
        try:
            write_image({str(target)!r}, noise)
        except InputError as exc:
            print("InputError:", exc)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "InputError: path could not be written" in out.stdout, out.stdout + out.stderr
    assert target.read_bytes() == b"old content"
    assert [p.name for p in target.parent.iterdir()] == ["big.png"]


# --------------------------------------------------------------------------- read_exif


@pytest.mark.parametrize("bo", ["<", ">"])
def test_read_exif_known_values_both_byte_orders(tmp_path, bo):
    path = tmp_path / "phone.jpg"
    path.write_bytes(jpeg_with_exif(encode(quadrant_image()), phone_tiff(6, 26, bo)))
    exif = read_exif(path)
    assert exif == {
        "Make": "Apple",
        "Model": "iPhone 12",
        "Orientation": 6,
        "FocalLength": 4.25,
        "PixelXDimension": 4032,
        "PixelYDimension": 3024,
        "FocalLengthIn35mmFilm": 26,
    }


def test_read_exif_opencv_sees_the_same_orientation_tag(tmp_path):
    # Independent oracle: OpenCV's own EXIF reader applies the orientation our writer stores.
    path = tmp_path / "o8.jpg"
    path.write_bytes(jpeg_with_exif(encode(quadrant_image()), phone_tiff(8, bo=">")))
    assert cv2.imread(str(path)).shape[:2] == (60, 40)
    assert read_exif(path)["Orientation"] == 8


def test_read_exif_truncated_returns_what_it_could_read(tmp_path):
    tiff = phone_tiff(3, 26)
    full = read_exif_bytes(tmp_path, tiff)
    assert full["FocalLengthIn35mmFilm"] == 26
    seen_partial = False
    for cut in range(0, len(tiff) + 1):
        got = read_exif_bytes(tmp_path, tiff[:cut])
        assert isinstance(got, dict)
        assert all(full[k] == v for k, v in got.items())  # never a wrong value, only fewer
        seen_partial |= 0 < len(got) < len(full)
    assert seen_partial
    # Cut inside the Exif IFD: IFD0's tags survive.
    assert read_exif_bytes(tmp_path, tiff[: len(tiff) - 30]).get("Make") == "Apple"


def read_exif_bytes(tmp_path: Path, tiff: bytes) -> dict:
    path = tmp_path / "t.jpg"
    path.write_bytes(jpeg_with_exif(encode(np.zeros((8, 8, 3), np.uint8)), tiff))
    return read_exif(path)


def test_read_exif_garbage_never_raises(tmp_path):
    rng = np.random.default_rng(0)
    tiff = bytearray(phone_tiff(6, 26, ">"))
    for _ in range(300):
        bad = bytearray(tiff)
        idx = rng.integers(0, len(bad), size=rng.integers(1, 8))
        bad_vals = rng.integers(0, 256, size=len(idx))
        for i, v in zip(idx, bad_vals, strict=True):
            bad[i] = v
        got = read_exif_bytes(tmp_path, bytes(bad))
        assert isinstance(got, dict)
        if "Orientation" in got:
            assert 1 <= got["Orientation"] <= 8
    assert read_exif_bytes(tmp_path, b"XX*\x00" + bytes(40)) == {}  # bad byte order mark
    assert read_exif_bytes(tmp_path, b"II+\x00\x08\x00\x00\x00" + bytes(40)) == {}  # bad magic
    assert read_exif_bytes(tmp_path, rng.integers(0, 256, 500, dtype=np.uint8).tobytes()) == {}
    # Zero denominators and self-pointing sub-IFDs are skipped, not divided or followed.
    loop = make_tiff([(0x0112, SHORT, 1), (0x8769, LONG, 8)])
    assert read_exif_bytes(tmp_path, loop) == {"Orientation": 1}
    zero = make_tiff([(0x0112, SHORT, 1)], [(0x920A, RATIONAL, (425, 0))])
    assert read_exif_bytes(tmp_path, zero) == {"Orientation": 1}
    assert read_exif_bytes(tmp_path, make_tiff([(0x0112, SHORT, 9)])) == {}  # orientation out of range


def test_read_exif_files_without_exif(tmp_path):
    write_image(tmp_path / "a.png", np.zeros((8, 8, 3), np.uint8))
    write_image(tmp_path / "a.jpg", np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "t.txt").write_text("hello")
    assert read_exif(tmp_path / "a.png") == {}
    assert read_exif(tmp_path / "a.jpg") == {}
    assert read_exif(tmp_path / "t.txt") == {}
    with pytest.raises(InputError, match="no such file"):
        read_exif(tmp_path / "missing.jpg")


# --------------------------------------------------------------------------- cameras


def _phone_jpeg(tmp_path: Path, orientation=1, f35=26, w=400, h=300, px=4032, py=3024, name="p.jpg") -> Path:
    path = tmp_path / name
    path.write_bytes(jpeg_with_exif(encode(np.zeros((h, w, 3), np.uint8)), phone_tiff(orientation, f35, px=px, py=py)))
    return path


def test_camera_from_exif_35mm_is_diagonal_based(tmp_path):
    # A 4032x3024 phone photo resized to 400x300: the angle of view is that of the full frame.
    cam = camera_from_exif(_phone_jpeg(tmp_path))
    assert isinstance(cam, Camera)
    f = 26 * 500 / math.hypot(36, 24)  # diag of 400x300 is 500 px
    assert cam.fx == pytest.approx(f) and cam.fy == pytest.approx(f)
    assert cam.fx == pytest.approx(300.4626, abs=1e-4)
    assert abs(cam.fx - 26 / 36 * 400) > 10  # not the width-based reading (288.9 px)
    assert (cam.cx, cam.cy, cam.width, cam.height) == (199.5, 149.5, 400, 300)
    assert FULL_FRAME_DIAGONAL_MM == pytest.approx(43.2666, abs=1e-4)


def test_camera_from_exif_uses_upright_size(tmp_path):
    cam = camera_from_exif(_phone_jpeg(tmp_path, orientation=6))
    assert (cam.width, cam.height, cam.cx, cam.cy) == (300, 400, 149.5, 199.5)
    assert cam.fx == pytest.approx(26 * 500 / FULL_FRAME_DIAGONAL_MM)
    img = read_image(_phone_jpeg(tmp_path, orientation=6))
    assert img.shape[1::-1] == (cam.width, cam.height)
    # An explicit image size (the caller resized to 600x800) scales the focal length.
    big = camera_from_exif(_phone_jpeg(tmp_path, orientation=6), image_size=(600, 800))
    assert big.fx == pytest.approx(2 * cam.fx) and (big.cx, big.cy) == (299.5, 399.5)


def test_camera_from_exif_none_cases(tmp_path):
    assert camera_from_exif(_phone_jpeg(tmp_path, f35=None)) is None  # FocalLength alone: sensor unknown
    assert camera_from_exif(_phone_jpeg(tmp_path, f35=0)) is None  # 0 = unknown (Exif 2.32)
    assert camera_from_exif(_phone_jpeg(tmp_path, w=300, h=300)) is None  # a square crop of a 4:3 frame
    write_image(tmp_path / "plain.jpg", np.zeros((30, 40, 3), np.uint8))
    assert camera_from_exif(tmp_path / "plain.jpg") is None
    with pytest.raises(InputError, match="image_size"):
        camera_from_exif(_phone_jpeg(tmp_path), image_size=(400,))
    with pytest.raises(InputError, match="image_size"):
        camera_from_exif(_phone_jpeg(tmp_path), image_size=(0, 300))
    with pytest.raises(InputError, match="no such file"):
        camera_from_exif(tmp_path / "missing.jpg")


@pytest.mark.parametrize("unit, res_per_mm", [(2, 25.4), (3, 10.0)])
def test_camera_from_exif_focal_plane_fallback(tmp_path, unit, res_per_mm):
    # APS-C camera: 5184 px over 22.3 mm, 50 mm lens, photo resized to 480x320.
    pitch = 5184 / 22.3  # px / mm
    res = round(pitch * res_per_mm * 1000)
    exif = [
        (0x920A, RATIONAL, (50, 1)),
        (0xA002, LONG, 5184),
        (0xA003, LONG, 3456),
        (0xA20E, RATIONAL, (res, 1000)),
        (0xA20F, RATIONAL, (res, 1000)),
        (0xA210, SHORT, unit),
    ]
    path = tmp_path / "dslr.jpg"
    path.write_bytes(jpeg_with_exif(encode(np.zeros((320, 480, 3), np.uint8)), make_tiff([(0x010F, ASCII, "X")], exif)))
    cam = camera_from_exif(path)
    assert cam.fx == pytest.approx(50 * pitch * 480 / 5184, rel=1e-6)  # = 50 / 22.3 * 480 = 1076.2 px
    assert cam.fx == pytest.approx(1076.23, abs=0.01)
    zoomed = exif + [(0xA404, RATIONAL, (2, 1))]
    path.write_bytes(jpeg_with_exif(encode(np.zeros((320, 480, 3), np.uint8)), make_tiff([], zoomed)))
    assert camera_from_exif(path) is None


def test_camera_from_exif_png(tmp_path):
    path = tmp_path / "p.png"
    path.write_bytes(png_with_exif(encode(np.zeros((300, 400, 3), np.uint8), ".png"), phone_tiff(8)))
    cam = camera_from_exif(path)
    assert (cam.width, cam.height) == (300, 400)
    assert cam.fx == pytest.approx(26 * 500 / FULL_FRAME_DIAGONAL_MM)


def test_guess_camera_default_fov():
    # 26 mm equivalent on a 4:3 image: long side = 0.8 of the 43.27 mm diagonal.
    derived = math.degrees(2 * math.atan(0.8 * FULL_FRAME_DIAGONAL_MM / 2 / 26))
    assert DEFAULT_FOV_DEG == pytest.approx(derived, abs=0.05)
    land = guess_camera(640, 480)
    ref = Camera.from_fov(640, 480, DEFAULT_FOV_DEG)
    assert (land.fx, land.fy, land.cx, land.cy) == pytest.approx((ref.fx, ref.fy, ref.cx, ref.cy))
    portrait = guess_camera(480, 640)
    assert portrait.fx == pytest.approx(land.fx) and (portrait.cx, portrait.cy) == (239.5, 319.5)
    assert portrait.fx != pytest.approx(Camera.from_fov(480, 640, DEFAULT_FOV_DEG).fx)  # not the width-based reading
    # Consistent with what a 26 mm phone photo's EXIF gives (to the 0.1 degree rounding).
    assert land.fx == pytest.approx(26 * 800 / FULL_FRAME_DIAGONAL_MM, rel=1e-3)
    with pytest.raises(InputError, match="fov_deg"):
        guess_camera(640, 480, fov_deg=180.0)
    with pytest.raises(InputError, match="width"):
        guess_camera(0, 480)


def test_camera_from_exif_classmethod(tmp_path):
    from lightproto import Camera, InputError

    rgb = quadrant_image(30, 40)
    path = tmp_path / "phone.jpg"
    path.write_bytes(jpeg_with_exif(encode(rgb), phone_tiff(f35=26, px=40, py=30)))
    cam = Camera.from_exif(path)
    assert (cam.width, cam.height) == (40, 30)
    assert cam.fx == pytest.approx(26 * np.hypot(40, 30) / np.hypot(36, 24), rel=1e-3)
    bare = tmp_path / "bare.jpg"
    bare.write_bytes(encode(rgb))
    with pytest.raises(InputError, match="from_fov"):
        Camera.from_exif(bare)
