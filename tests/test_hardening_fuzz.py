"""Property-based fuzzing (Hypothesis) of the boundaries a stranger's data reaches.

The property everywhere: a public entry point either returns a well-formed result or raises
lightproto's own error for that boundary (InputError for arguments, DataError for dataset
files, ModelError for model files); never another exception. The example budgets are small
and fixed, and ``derandomize=True`` makes every run try the same examples, so CI stays fast
and deterministic (no example database is written).
"""

from __future__ import annotations

import io
import pickle
import struct
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from lightproto import Camera, InputError, ModelError
from lightproto.data.safe_pickle import MAX_DEPTH, safe_loads
from lightproto.detector import Detector, DetectorOptions
from lightproto.errors import DataError
from lightproto.imageio import camera_from_exif, read_exif, read_image, write_image
from lightproto.modelfile import load_model_file
from lightproto.solvers import extract_instances, refine_9d
from lightproto.testing.models import write_tiny_model


def fuzz(n: int) -> settings:
    """A fixed, derandomized budget of ``n`` examples without deadline or example database."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip


_TMP = tempfile.TemporaryDirectory(prefix="lightproto-fuzz-")
TMP = Path(_TMP.name)


def _mutate(data: bytes, edits: list[tuple[int, int]], cut: int | None) -> bytes:
    out = bytearray(data)
    for pos, value in edits:
        out[pos % len(out)] = value
    return bytes(out[:cut] if cut is not None else out)


edits_st = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=8)
cut_st = st.none() | st.integers(0, 4000)

# ----------------------------------------------------------------------------- restricted unpickler

plain_leaf = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8) | st.binary(max_size=8)
plain_data = st.recursive(
    plain_leaf | hnp.arrays(hnp.scalar_dtypes(), hnp.array_shapes(max_dims=3, max_side=4)),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=4), kids, max_size=4)
    | st.tuples(kids, kids),
    max_leaves=20,
)


@fuzz(60)
@given(st.binary(max_size=200))
def test_unpickler_on_random_bytes_returns_or_raises_data_error(data):
    try:
        safe_loads(data, "fuzz.pkl")
    except DataError as e:
        assert str(e).startswith("fuzz.pkl: ")


@fuzz(60)
@given(plain_data, st.integers(0, pickle.HIGHEST_PROTOCOL), edits_st, cut_st)
def test_unpickler_on_mutated_pickles_of_plain_data(obj, protocol, edits, cut):
    data = pickle.dumps(obj, protocol=protocol)
    assert type(safe_loads(data, "ok.pkl")) is type(obj)  # intact plain data is admitted
    try:
        safe_loads(_mutate(data, edits, cut), "fuzz.pkl")
    except DataError:
        pass


@fuzz(20)
@given(st.integers(1, 3 * MAX_DEPTH))
def test_unpickler_nesting_bound(depth):
    x: list = []
    for _ in range(depth):
        x = [x]
    data = pickle.dumps(x)
    if depth + 1 <= MAX_DEPTH:  # depth + 1 nested lists
        assert safe_loads(data, "m") == x
    else:
        with pytest.raises(DataError, match="nested deeper"):
            safe_loads(data, "m")


# ----------------------------------------------------------------------------- PNG / JPEG / EXIF readers


def _png(width: int, height: int, payload: bytes) -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(payload)) + chunk(b"IEND", b"")


def _check_image_file(path: Path) -> None:
    try:
        img = read_image(path)
    except InputError:
        return
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.flags.c_contiguous


@pytest.fixture(scope="module")
def encoded():
    rgb = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    out = {}
    for ext in (".png", ".jpg"):
        write_image(TMP / f"base{ext}", rgb)
        out[ext] = (TMP / f"base{ext}").read_bytes()
    return out


@fuzz(60)
@given(st.sampled_from([".png", ".jpg"]), edits_st, cut_st)
def test_read_image_on_mutated_files(encoded, ext, edits, cut):
    path = TMP / f"mutated{ext}"
    path.write_bytes(_mutate(encoded[ext], edits, cut))
    _check_image_file(path)
    exif = read_exif(path)
    assert isinstance(exif, dict)


@fuzz(40)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), st.binary(max_size=64))
def test_read_image_on_any_png_header_size(width, height, payload):
    path = TMP / "header.png"
    path.write_bytes(_png(width, height, payload))
    _check_image_file(path)  # huge sizes are refused from the header, never decoded


def _jpeg_with_exif(tiff: bytes, base: bytes) -> bytes:
    app1 = b"Exif\x00\x00" + tiff
    return base[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + base[2:]


tiff_entry = st.tuples(
    st.sampled_from([0x0112, 0x8769, 0x920A, 0xA002, 0xA003, 0xA20E, 0xA210, 0xA404, 0xA405, 0x010F]),
    st.integers(0, 13),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
)


@fuzz(60)
@given(st.sampled_from([b"II", b"MM"]), st.integers(0, 64), st.lists(tiff_entry, max_size=6), st.binary(max_size=40))
def test_exif_reader_on_fuzzed_tiff_structures(encoded, order, ifd_offset, entries, tail):
    e = "<" if order == b"II" else ">"
    body = struct.pack(f"{e}H", len(entries)) + b"".join(
        struct.pack(f"{e}HHII", tag, typ, count, value) for tag, typ, count, value in entries
    )
    tiff = order + struct.pack(f"{e}HI", 42, ifd_offset) + body + tail
    path = TMP / "exif.jpg"
    path.write_bytes(_jpeg_with_exif(tiff, encoded[".jpg"]))
    exif = read_exif(path)
    assert isinstance(exif, dict) and exif.get("Orientation", 1) in range(1, 9)
    cam = camera_from_exif(path)
    assert cam is None or (isinstance(cam, Camera) and cam.fx > 0)
    _check_image_file(path)


# ----------------------------------------------------------------------------- model loader


@pytest.fixture(scope="module")
def model_payload():
    path = write_tiny_model(TMP / "model.pt", input_size=(64, 80), n_vertices=120, seed=0)
    return path.read_bytes()


junk_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=6)
    | st.just(torch.zeros(2)) | st.just(torch.full((3,), float("nan"))),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=6), kids, max_size=3),
    max_leaves=8,
)  # fmt: skip
payload_paths = st.sampled_from([
    ("format",), ("version",), ("backend",), ("backend", "name"), ("backend", "config"),
    ("backend", "config", "input_size"), ("backend", "config", "preset"), ("state_dict",), ("categories",),
    ("prototypes",), ("inference",), ("inference", "max_iters"), ("inference", "threads"),
    ("inference", "solver"), ("inference", "categories"), ("meta",), ("checksum",),
])  # fmt: skip


@fuzz(12)
@given(payload_paths, junk_values)
def test_model_loader_on_edited_files(model_payload, key_path, value):
    payload = torch.load(io.BytesIO(model_payload), weights_only=True)
    node = payload
    for k in key_path[:-1]:
        node = node[k]
    node[key_path[-1]] = value
    path = TMP / "edited.pt"
    torch.save(payload, path)
    try:
        det = Detector.load(path)
    except ModelError:
        return
    assert isinstance(det.options, DetectorOptions) and det.options.threads is None


@fuzz(30)
@given(st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255)), min_size=1, max_size=8), cut_st)
def test_model_loader_on_mutated_bytes(model_payload, edits, cut):
    path = TMP / "mutated.pt"
    path.write_bytes(_mutate(model_payload, edits, None if cut is None else cut * 1000))
    try:
        mf = load_model_file(path)
    except ModelError:
        return
    assert isinstance(mf.state_dict, dict)  # a flip inside a tensor is caught by the checksum


# ----------------------------------------------------------------------------- public entry points

finite = st.floats(-1e9, 1e9, allow_nan=False)
anything_float = st.floats(allow_nan=True, allow_infinity=True)


@fuzz(40)
@given(
    hnp.arrays(np.float64, st.tuples(st.integers(0, 60), st.integers(1, 3)), elements=anything_float),
    hnp.arrays(np.float64, st.tuples(st.integers(0, 60), st.integers(2, 4)), elements=anything_float),
    hnp.arrays(np.float64, st.sampled_from([(3, 3), (2, 3), (3,)]), elements=anything_float),
    st.integers(-3, 80),
)
def test_solvers_on_arbitrary_arrays(p2, p3, K, min_points):
    try:
        hyps = extract_instances(p2, p3, K, min_points=min_points)
    except InputError:
        hyps = None
    if hyps is not None:
        assert all(h.inliers.shape == (len(p2),) for h in hyps)
    try:
        r = refine_9d(p2, p3, K, np.eye(3), np.array([0.0, 0.0, 5.0]))
    except InputError:
        return
    assert np.all(np.isfinite(r.deformation)) and r.deformation.shape == (3,)


@fuzz(40)
@given(
    st.dictionaries(
        st.sampled_from(DetectorOptions.field_names()),
        st.none() | st.booleans() | st.integers(-(2**40), 2**40) | anything_float | st.text(max_size=6)
        | st.lists(st.text(max_size=4), max_size=2),
        max_size=4,
    )
)
def test_detector_options_accept_or_raise_input_error(kwargs):
    try:
        DetectorOptions(**kwargs)
    except InputError:
        pass


@fuzz(40)
@given(anything_float, anything_float, anything_float, anything_float,
       st.none() | st.integers(-5, 10**6) | st.text(max_size=3), st.none() | st.integers(-5, 10**6) | finite,
       st.integers(-5, 10**5) | finite | st.text(max_size=3), st.integers(-5, 10**5))  # fmt: skip
def test_camera_construction_and_resizing(fx, fy, cx, cy, w, h, new_w, new_h):
    try:
        cam = Camera(fx, fy, cx, cy, w, h)
    except InputError:
        return
    try:
        small = cam.resized(new_w, new_h)
    except InputError:
        return
    assert (small.width, small.height) == (int(new_w), int(new_h))


@pytest.fixture(scope="module")
def fuzz_detector(model_payload):
    return Detector.load(TMP / "model.pt")


@fuzz(15)
@given(
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 60), st.integers(1, 60), st.just(3)))
    | hnp.arrays(st.sampled_from([np.uint8, np.float32, np.int64]),
                 st.tuples(st.integers(1, 40), st.integers(1, 40), st.integers(1, 4)) | st.tuples(st.integers(1, 9))),
    st.none() | st.tuples(finite, finite, finite, finite) | st.just("K"),
)  # fmt: skip
def test_detector_on_arbitrary_images_and_cameras(fuzz_detector, image, cam_args):
    camera = None
    if cam_args == "K":
        camera = np.array([[100.0, 3.0, 10.0], [0.0, 100.0, 10.0], [0.0, 0.0, 1.0]])  # skewed: refused
    elif cam_args is not None:
        try:
            camera = Camera(*cam_args)
        except InputError:
            return
    try:
        dets = fuzz_detector(image, camera)
    except InputError:
        return
    assert isinstance(dets, list)
