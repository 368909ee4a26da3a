"""Issue 13: each way a careless user, a hostile file or a host app broke lightproto, reproduced.

Every test names its item of the issue. The CLI contract: one ``error:`` line per problem,
exit code 2, the other images of a batch still processed. Memory bombs are loaded in a
subprocess under ``RLIMIT_AS`` (``_bounded``), so a regression fails instead of swapping.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import stat
import struct
import subprocess
import sys
import textwrap
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from lightproto import Camera, InputError, ModelError
from lightproto._io import atomic_write_text, is_temporary, remove_stale_temporaries
from lightproto.cli import main
from lightproto.data import read_sample
from lightproto.data.nocs import REAL275_CAMERA
from lightproto.data.results import read_results
from lightproto.data.safe_pickle import safe_loads
from lightproto.detector import CELL_CACHE_SIZE, MAX_THREADS, Detector, DetectorOptions
from lightproto.errors import DataError
from lightproto.imageio import read_image, write_image
from lightproto.modelfile import load_model_file
from lightproto.prototypes import PrototypeBank
from lightproto.solvers import ColmapOptions, UsacOptions, UsacSolver, extract_instances, refine_9d
from lightproto.testing import SceneOptions, make_scene
from lightproto.testing.datasets import write_cuboid_dataset

REPO = Path(__file__).resolve().parents[1]
K_SKEW = np.array([[500.0, 30.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _edited_model(model_path: Path, tmp_path: Path, edit) -> Path:
    payload = torch.load(model_path, weights_only=True)
    edit(payload)
    out = tmp_path / "edited.pt"
    torch.save(payload, out)
    return out


def _bounded(code: str, limit_mb: int = 1200, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter under RLIMIT_AS of ``limit_mb`` MiB (one BLAS thread)."""
    prelude = f"import resource\nresource.setrlimit(resource.RLIMIT_AS, ({limit_mb} << 20, {limit_mb} << 20))\n"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", prelude + textwrap.dedent(code)], capture_output=True, text=True,
                          env=env, timeout=timeout)  # fmt: skip


def _error_lines(err: str) -> list[str]:
    """The non-empty stderr lines, progress bars (``detect: 40%|...``) removed from them."""
    out = []
    for line in err.splitlines():
        line = line.split("\r")[-1]
        if "error:" in line:
            line = line[line.index("error:") :]
        if line.strip() and not re.match(r"^\w+:\s+\d+%\|", line):
            out.append(line)
    return out


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG signature, IHDR of the given size and a tiny IDAT (a bomb's header, without the bomb)."""

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = chunk(b"IDAT", zlib.compress(b"\0" * 1000))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + idat + chunk(b"IEND", b"")


# ----------------------------------------------------------------------------- 1-3: silent loss of results


def test_1_detect_out_keeps_every_result_when_stems_collide(model_path, tmp_path, capsys):
    for rel in ("day1/IMG_0001.png", "day2/IMG_0001.png", "mix/a.png", "mix/a.jpg"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        write_image(tmp_path / rel, np.full((64, 80, 3), 100, np.uint8))
    out = tmp_path / "out"
    inputs = [str(tmp_path / "day1" / "IMG_0001.png"), str(tmp_path / "day2" / "IMG_0001.png"), str(tmp_path / "mix")]
    code = main(["detect", *inputs, "--model", str(model_path), "--fov", "60", "--out", str(out), "--no-progress"])
    capsys.readouterr()
    assert code == 0
    jsons = sorted(out.glob("*.json"))
    # one overlay each, JPEG for the JPEG input
    assert len(jsons) == 4 and len(list(out.glob("*_overlay.png"))) == 3 and len(list(out.glob("*_overlay.jpg"))) == 1
    images = sorted(json.loads(p.read_text())["image"] for p in jsons)
    assert images == sorted([inputs[0], inputs[1], str(tmp_path / "mix" / "a.jpg"), str(tmp_path / "mix" / "a.png")])


def test_1_output_names_are_unique_and_keep_plain_stems():
    from lightproto.commands.detect import output_names

    paths = [Path("d1/x.png"), Path("d2/x.png"), Path("y.png"), Path("y.jpg"), Path("z.png"), Path("z.png")]
    names = output_names(paths)
    assert len({n.lower() for n in names}) == len(names)
    assert names[4:] == ["z", "z_2"] and names[2:4] == ["y_png", "y_jpg"] and names[:2] == ["d1_x_png", "d2_x_png"]
    assert output_names([Path("a.png"), Path("b.png")]) == ["a", "b"]


def test_2_detect_many_refuses_a_camera_count_that_differs(model_path):
    det = Detector.load(model_path)
    images = [np.zeros((48, 64, 3), np.uint8)] * 5
    cam = Camera.from_fov(64, 48, 60.0)
    with pytest.raises(InputError, match=r"one camera per image \(5\), got 2"):
        next(iter(det.detect_many(images, [cam, cam])))
    gen = det.detect_many((im for im in images), (c for c in [cam, cam]))
    assert len(next(gen)) >= 0 and len(next(gen)) >= 0
    with pytest.raises(InputError, match="got 2 cameras for more than 2 images"):
        next(gen)
    assert len(list(det.detect_many(images[:2], cam))) == 2  # one camera for all still works


def test_3_unusable_output_paths_are_refused_before_the_batch(model_path, tmp_path, capsys):
    img = tmp_path / "a.png"
    write_image(img, np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "afile").write_text("x")
    cases = [
        (["--json", str(tmp_path)], "--json must be a file path"),
        (["--json", str(tmp_path / "afile" / "all.json")], "--json must be a writable path"),
        (["--out", str(tmp_path / "afile")], "--out must be a folder"),
    ]
    for extra, message in cases:
        code = main(["detect", str(img), "--model", str(model_path), "--fov", "60", "--no-progress", *extra])
        err = capsys.readouterr().err
        assert code == 2 and _error_lines(err) == [line for line in _error_lines(err) if line.startswith("error:")]
        assert message in err and len(_error_lines(err)) == 1


def test_3_evaluate_output_folders_are_checked_before_the_run(model_path, sample_prefix, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    for flag in ("--write-results", "--plots"):
        code = main(["evaluate", "--data", str(sample_prefix.parent), "--model", str(model_path), "--oracle", flag,
                     str(tmp_path / "afile")])  # fmt: skip
        err = _error_lines(capsys.readouterr().err)
        expected = f"error: {flag} must be a folder, got {str(tmp_path / 'afile')!r} (an existing file)"
        assert code == 2 and err == [expected]


def test_3_a_failed_final_write_puts_the_records_on_stdout(model_path, tmp_path, capsys, monkeypatch):
    import lightproto._io as io_module

    img = tmp_path / "a.png"
    write_image(img, np.zeros((48, 64, 3), np.uint8))

    def broken(path, text):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(io_module, "write_text_output", broken)
    code = main(["detect", str(img), "--model", str(model_path), "--fov", "60", "--json", str(tmp_path / "x.json")])
    out, err = capsys.readouterr()
    assert code == 2 and "No space left on device" in err and "written to stdout instead" in err
    assert json.loads(out)[0]["image"] == str(img)


def test_3_json_dash_is_stdout(model_path, tmp_path, capsys):
    img = tmp_path / "a.png"
    write_image(img, np.zeros((48, 64, 3), np.uint8))
    assert main(["detect", str(img), "--model", str(model_path), "--fov", "60", "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["width"] == 64
    assert not (tmp_path / "-").exists() and not Path("-").exists()


# ----------------------------------------------------------------------------- 4-6: memory bombs, bad labels


class _Reduce:
    def __init__(self, func, args) -> None:
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


BOMBS = {
    "bytearray": pickle.dumps(_Reduce(bytearray, (2**31,))),
    "list_of_range": pickle.dumps(_Reduce(list, (range(10**8),))),
    "zero_stride_ndarray": pickle.dumps(_Reduce(np.ndarray, ((10**9,), np.dtype(np.float64), b"x" * 8, 0, (0,)))),
    "huge_reconstruct": pickle.dumps(_Reduce(np._core.multiarray._reconstruct, (np.ndarray, (10**10,), b"b"))),
    "memo_index": b"\x80\x02Nr\xff\xff\xff\x7f.",
    "nested_list": b"\x80\x02" + b"]" * 100_000 + b"a" * 99_999 + b".",
}


def _fanout_pickle(levels: int = 12, width: int = 10) -> bytes:
    """A list of ``width`` references to the previous level, ``levels`` deep: 10**12 leaves from 1 KB."""
    out = bytearray(b"\x80\x02]q\x00")  # level 0: [] memo 0
    for i in range(1, levels + 1):
        out += b"(" + (b"h" + bytes([i - 1])) * width + b"lq" + bytes([i])
    return bytes(out + b".")


BOMBS["shared_fanout"] = _fanout_pickle()
BOMBS["self_reference"] = b"\x80\x02]q\x00h\x00a."  # a list that contains itself


def test_4_shared_subtrees_count_at_the_depth_they_appear():
    deep = _nested(20)  # 21 nested lists
    shallow = [deep, 1]
    # the walk meets deep under shallow first (2 levels up), then again under k more lists
    for k, admitted in ((10, True), (11, False)):  # 1 + k + 21 levels against MAX_DEPTH = 32
        data = pickle.dumps([_wrap(deep, k), shallow])
        if admitted:
            assert safe_loads(data, "ok")[1][0] == deep
        else:
            with pytest.raises(DataError, match="nested deeper than 32"):
                safe_loads(data, "deep")


def _wrap(x, n: int):
    for _ in range(n):
        x = [x]
    return x


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_4_pickle_bombs_are_refused(name):
    with pytest.raises(DataError, match="^bomb.pkl: refused pickle"):
        safe_loads(BOMBS[name], "bomb.pkl")


def test_4_pickle_bombs_stay_within_memory_in_a_subprocess(tmp_path):
    for name, data in BOMBS.items():
        (tmp_path / f"{name}.pkl").write_bytes(data)
    r = _bounded(f"""
        import pathlib
        from lightproto.data.safe_pickle import safe_load_pickle
        from lightproto.errors import DataError
        for p in sorted(pathlib.Path({str(tmp_path)!r}).glob("*.pkl")):
            try:
                safe_load_pickle(p)
                print("LOADED", p.name)
            except DataError as e:
                print("refused", p.name)
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("refused") == len(BOMBS) and "LOADED" not in r.stdout


@pytest.mark.parametrize("opcode", [b"\x8e", b"\x8d", b"\x95"])  # BINBYTES8, BINUNICODE8, FRAME
def test_4_declared_lengths_beyond_the_data_are_refused_before_allocating(opcode):
    data = b"\x80\x04" + opcode + (2**40).to_bytes(8, "little") + b"abc."
    with pytest.raises(DataError, match="^len.pkl: malformed pickle"):
        safe_loads(data, "len.pkl")


def test_4_evaluate_results_bomb_is_one_error_line(tmp_path, capsys):
    bomb = tmp_path / "results_x.pkl"
    bomb.write_bytes(pickle.dumps({"gt_class_ids": _Reduce(np.ndarray, ((4 * 10**9,), np.dtype("f8"), b"x" * 8, 0,
                                                                         (0,)))}))  # fmt: skip
    assert main(["evaluate", "--results", str(bomb)]) == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("error:") and "refused pickle" in err[0]


def test_4_real_labels_and_results_still_load(tmp_path):
    record = {
        "gt_class_ids": np.array([1, 6], np.int32), "gt_RTs": np.tile(np.eye(4), (2, 1, 1)),
        "gt_scales": np.ones((2, 3)), "pred_class_ids": np.array([1], np.int32), "pred_RTs": np.eye(4)[None],
        "pred_scales": np.ones((1, 3)), "pred_scores": np.array([0.5]), "image_path": "real_test/scene_1/0000",
    }  # fmt: skip
    for protocol in (2, 3, 4, 5):
        (tmp_path / "r.pkl").write_bytes(pickle.dumps([record, record], protocol=protocol))
        got = read_results(tmp_path / "r.pkl")
        assert len(got) == 2 and np.array_equal(got[1]["gt_class_ids"], record["gt_class_ids"])


def test_5_png_bomb_header_is_refused_before_decoding(tmp_path):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_header_only(16000, 16000))
    with pytest.raises(InputError, match=r"16000x16000 = 256000000 pixels.*") as e:
        read_image(bomb)
    assert "MAX_IMAGE_PIXELS" in str(e.value)
    r = _bounded(f"""
        from lightproto.imageio import read_image
        from lightproto.errors import InputError
        try:
            read_image({str(bomb)!r})
        except InputError as e:
            print("refused")
    """, limit_mb=900)  # fmt: skip
    assert r.returncode == 0 and r.stdout.strip() == "refused", r.stderr


def test_5_jpeg_header_and_the_limit_is_configurable(tmp_path, monkeypatch):
    import lightproto.imageio as imageio

    path = tmp_path / "a.jpg"
    write_image(path, np.zeros((40, 50, 3), np.uint8))
    data = bytearray(path.read_bytes())
    sof = next(i for i in range(2, len(data) - 1) if data[i] == 0xFF and data[i + 1] in (0xC0, 0xC2))
    data[sof + 5 : sof + 9] = struct.pack(">HH", 60000, 60000)  # height, width of the SOF segment
    (tmp_path / "big.jpg").write_bytes(bytes(data))
    with pytest.raises(InputError, match="60000x60000"):
        read_image(tmp_path / "big.jpg")
    monkeypatch.setattr(imageio, "MAX_IMAGE_PIXELS", 40 * 50 - 1)
    with pytest.raises(InputError, match="at most 1999 pixels"):
        read_image(path)
    monkeypatch.setattr(imageio, "MAX_IMAGE_PIXELS", None)
    assert read_image(path).shape == (40, 50, 3)


@pytest.fixture
def sample_prefix(tmp_path):
    bank = PrototypeBank.default(feature_dim=8, n_vertices=300)
    write_cuboid_dataset(tmp_path / "ds", bank, 1, seed=0, n_objects=2, camera=REAL275_CAMERA.resized(160, 120))
    return tmp_path / "ds" / "0000"


def test_5_coord_png_bomb_in_a_dataset_is_a_data_error(sample_prefix):
    Path(f"{sample_prefix}_coord.png").write_bytes(_png_header_only(16000, 16000))
    with pytest.raises(DataError, match=r"_coord.png: .*16000x16000"):
        read_sample(sample_prefix, with_nocs=True)


def _edit_label(prefix: Path, edit) -> Path:
    path = Path(f"{prefix}_label.pkl")
    label = pickle.loads(path.read_bytes())
    edit(label)
    path.write_bytes(pickle.dumps(label, protocol=2))
    return path


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda lb: lb.update(model_list=[_nested(100), "m1"]), "nested deeper than"),
        (lambda lb: lb.update(model_list=[10**5000, "m1"]), "model_list' must hold names"),
        (lambda lb: lb.update(class_ids=[10**5000, 1]), "class_ids"),
        (lambda lb: lb.update(scales=[10**400, 1.0]), "scales"),
        (lambda lb: lb.update(instance_ids=[10**400, 2]), "instance_ids"),
    ],
)
def test_6_labels_with_nested_names_or_huge_integers_are_data_errors(sample_prefix, edit, match):
    path = _edit_label(sample_prefix, edit)
    with pytest.raises(DataError, match=match) as e:
        read_sample(sample_prefix)
    assert str(path) in str(e.value)


def _nested(depth: int) -> list:
    x: list = []
    for _ in range(depth):
        x = [x]
    return x


def test_6_evaluate_data_with_a_bad_label_stops_with_one_error_line(model_path, sample_prefix, capsys):
    _edit_label(sample_prefix, lambda lb: lb.update(scales=[10**400, 1.0]))
    assert main(["evaluate", "--data", str(sample_prefix.parent), "--model", str(model_path)]) == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("error:") and "_label.pkl" in err[0]


# ----------------------------------------------------------------------------- 9: stale temporary files


def test_9_temporary_files_are_ignored_on_input_and_cleaned(model_path, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    write_image(out / "real.png", np.zeros((48, 64, 3), np.uint8))
    stale = out / ".real_overlay.0123abcd.tmp.png"
    stale.write_bytes(b"half-written")
    fresh = out / ".other.89abcdef.tmp.json"
    fresh.write_text("{")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    assert is_temporary(stale) and is_temporary(fresh) and not is_temporary(out / "real.png")
    assert main(["detect", str(out), "--model", str(model_path), "--fov", "60", "--no-progress"]) == 0
    assert [r["image"] for r in json.loads(capsys.readouterr().out)] == [str(out / "real.png")]
    assert main(["detect", str(out / "real.png"), "--model", str(model_path), "--fov", "60", "--out", str(out),
                 "--no-progress"]) == 0  # fmt: skip
    capsys.readouterr()
    assert not stale.exists() and fresh.exists()  # a young temporary file may belong to a live writer
    assert remove_stale_temporaries(out, min_age_s=0.0) == [fresh]


# ----------------------------------------------------------------------------- 10-15: options and model files


def test_10_integer_options_are_bounded_at_a_c_int(model_path, tmp_path, capsys):
    for cls in (UsacOptions, ColmapOptions):
        with pytest.raises(InputError, match="max_iters must be"):
            cls(max_iters=10**12)
    with pytest.raises(InputError, match=r"max_iters must be in \[1, 2147483647\], got 1000000000000"):
        DetectorOptions(max_iters=1e12)
    with pytest.raises(InputError, match="min_points"):
        extract_instances(np.zeros((40, 2)), np.zeros((40, 3)), np.eye(3), min_points=2**40)
    img = tmp_path / "a.png"
    write_image(img, np.zeros((48, 64, 3), np.uint8))
    assert main(["detect", str(img), "--model", str(model_path), "--fov", "60", "--set", "max_iters=1e12"]) == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("error:") and "max_iters" in err[0]
    bad = _edited_model(model_path, tmp_path, lambda p: p["inference"].update(max_iters=10**12))
    with pytest.raises(ModelError, match="bad inference defaults: max_iters"):
        Detector.load(bad)


def test_11_model_input_size_is_bounded(model_path, tmp_path):
    bad = _edited_model(model_path, tmp_path, lambda p: p["backend"]["config"].update(input_size=[100000, 100000]))
    with pytest.raises(ModelError, match=r"input_size must be \(H, W\) with sides in \[1, 4096\]"):
        Detector.load(bad)


def test_12_a_model_file_cannot_set_the_host_threads(model_path, tmp_path):
    bad = _edited_model(model_path, tmp_path, lambda p: p["inference"].update(threads=300))
    before = torch.get_num_threads()
    det = Detector.load(bad)
    assert det.options.threads is None
    det(np.zeros((48, 64, 3), np.uint8), Camera.from_fov(64, 48, 60.0))
    assert torch.get_num_threads() == before
    with pytest.raises(InputError, match="threads must be"):
        DetectorOptions(threads=MAX_THREADS + 1)
    with pytest.raises(InputError, match="threads must be"):
        DetectorOptions(threads=10_000)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda p: p.update(inference="x"), "'inference' must be a dict"),
        (lambda p: p.update(state_dict=[1, 2]), "'state_dict' must be a dict of name -> tensor"),
        (lambda p: p.update(categories="mug"), "'categories' must be a non-empty list"),
        (lambda p: p.update(prototypes=[1]), "'prototypes' must be a dict"),
        (lambda p: p.update(backend={"name": 3, "config": {}}), "malformed 'backend'"),
        (lambda p: p.update(backend={"name": "conv", "config": "tiny"}), "malformed 'backend'"),
        (lambda p: p.update(meta=5), "'meta' must be a dict"),
        (lambda p: p.update(version=True), "invalid format version"),
        (lambda p: p["state_dict"].update({next(iter(p["state_dict"])): "x"}), "name -> tensor"),
    ],
)
def test_13_wrong_types_in_a_model_file_are_model_errors(model_path, tmp_path, edit, match):
    with pytest.raises(ModelError, match=match):
        Detector.load(_edited_model(model_path, tmp_path, edit))


def test_13_wrong_prototype_content_is_a_model_error(model_path, tmp_path):
    def edit(p):
        p["prototypes"] = {k: "x" for k in p["prototypes"]}
        p.pop("checksum")

    with pytest.raises(ModelError, match="bad prototype bank"):
        Detector.load(_edited_model(model_path, tmp_path, edit))


def test_14_corrupt_tensors_are_detected(model_path, tmp_path):
    def swap(p):
        sd = p["state_dict"]
        shapes: dict = {}
        for k, v in sd.items():
            shapes.setdefault((tuple(v.shape), v.dtype), []).append(k)
        a, b = next(ks for ks in shapes.values() if len(ks) >= 2 and not torch.equal(sd[ks[0]], sd[ks[1]]))[:2]
        sd[a], sd[b] = sd[b], sd[a]

    def nan(p):
        k = next(k for k, v in p["state_dict"].items() if v.is_floating_point() and v.numel())
        p["state_dict"][k] = p["state_dict"][k].clone()
        p["state_dict"][k].view(-1)[0] = float("nan")

    with pytest.raises(ModelError, match="do not match the checksum"):
        load_model_file(_edited_model(model_path, tmp_path, swap))
    with pytest.raises(ModelError, match="holds NaN or inf"):
        load_model_file(_edited_model(model_path, tmp_path, nan))
    with pytest.raises(ModelError, match="holds NaN or inf"):  # also without a checksum (an older file)
        load_model_file(_edited_model(model_path, tmp_path, lambda p: (nan(p), p.pop("checksum"))))
    older = _edited_model(model_path, tmp_path, lambda p: p.pop("checksum"))
    assert load_model_file(older).categories == load_model_file(model_path).categories  # files without one load


def test_14_strided_views_and_deep_nesting_are_refused(model_path, tmp_path):
    def view(p):
        p["prototypes"]["features"] = torch.zeros(1).expand(10**5, 10**5)  # 10**10 elements on 4 bytes
        p.pop("checksum")

    with pytest.raises(ModelError, match="is a view, not stored data"):
        load_model_file(_edited_model(model_path, tmp_path, view))
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(20_000)  # only torch.save needs it, to write the hostile file
    try:
        deep = _edited_model(model_path, tmp_path, lambda p: p["meta"].update(deep=_nested(5000)))
    finally:
        sys.setrecursionlimit(limit)
    with pytest.raises(ModelError, match="nested too deeply"):
        load_model_file(deep)


def test_14_the_shipped_default_model_still_loads():
    assert len(load_model_file(REPO / "lightproto" / "models" / "default.pt").categories) == 6


def test_15_camera_resized_checks_its_arguments():
    cam = Camera(500.0, 500.0, 319.5, 239.5, 640, 480)
    for w, h in (("640", "480"), (0, 480), (640.5, 480), (None, 480)):
        with pytest.raises(InputError, match="width|height"):
            cam.resized(w, h)  # type: ignore[arg-type]
    assert cam.resized(320, 240).fx == 250.0


# ----------------------------------------------------------------------------- 16-18: wrong answers


def test_16_skewed_K_is_refused_by_every_solver_entry_point(tmp_path, capsys):
    s = make_scene(1, SceneOptions(num_instances=(1, 1), shape_deviation=0.0))
    g = s.instances[0]
    calls = [
        lambda: extract_instances(s.points2d, s.points3d, K_SKEW),
        lambda: refine_9d(s.points2d, s.points3d, K_SKEW, g.rotation, g.translation),
        lambda: UsacSolver().estimate(s.points2d, s.points3d, K_SKEW),
    ]
    try:
        from lightproto.solvers import ColmapSolver

        calls.append(lambda: ColmapSolver().estimate(s.points2d, s.points3d, K_SKEW))
    except ImportError:  # pragma: no cover - pycolmap is optional
        pass
    for call in calls:
        with pytest.raises(InputError, match=r"K must have zero skew .* K\[0, 1\] = 30.0"):
            call()
    np.savez(tmp_path / "c.npz", points2d=s.points2d, points3d=s.points3d, K=K_SKEW)
    assert main(["solve", str(tmp_path / "c.npz")]) == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("error: K must have zero skew")


def test_17_huge_coordinates_are_an_input_error():
    p2 = np.random.default_rng(0).uniform(0, 640, (60, 2))
    p3 = np.random.default_rng(1).uniform(-0.5, 0.5, (60, 3))
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    for a2, a3, name in ((p2 * 1e198, p3, "points2d"), (p2, p3 * 1e200, "points3d")):
        with pytest.raises(InputError, match=f"{name} must lie within"):
            extract_instances(a2, a3, K)
    assert isinstance(extract_instances(p2, p3, K), list)


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("rotations", lambda n: np.full((n, 3, 3), 7.0), "rotations must be"),
        ("scales", lambda n: -np.ones(n), "scales must be > 0"),
        ("size", lambda n: np.zeros((n, 3)), "sizes must be > 0"),
    ],
)
def test_18_the_reader_refuses_what_the_writer_refuses(sample_prefix, key, value, match):
    path = _edit_label(sample_prefix, lambda lb: lb.update({key: value(len(lb["class_ids"]))}))
    with pytest.raises(DataError, match=match) as e:
        read_sample(sample_prefix)
    assert str(path) in str(e.value)


# ----------------------------------------------------------------------------- 19-22: side effects


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info

    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_19_a_shared_setting_restores_the_hosts_value_whatever_the_interleaving():
    from lightproto._scoped import SharedSetting

    state = {"threads": 8}

    def limit():
        old, state["threads"] = state["threads"], 1
        return lambda: state.update(threads=old)

    def naive():  # what a per-call save/set/restore context does; returns its restore
        old, state["threads"] = state["threads"], 1
        return lambda: state.update(threads=old)

    restore_a = naive()  # A in, B in, A out, B out: the naive pattern leaves 1 behind ...
    restore_b = naive()
    restore_a()
    restore_b()
    assert state["threads"] == 1
    state["threads"] = 8
    shared = SharedSetting(limit)  # ... the shared one gives back 8, in either exit order
    for first_out in ("a", "b"):
        a_in, b_in, a_may_exit, b_may_exit = (threading.Event() for _ in range(4))

        def a(a_in=a_in, a_may_exit=a_may_exit):
            with shared:
                a_in.set()
                a_may_exit.wait(5)

        def b(a_in=a_in, b_in=b_in, b_may_exit=b_may_exit):
            a_in.wait(5)
            with shared, shared:  # nested in one thread, too
                assert state["threads"] == 1
                b_in.set()
                b_may_exit.wait(5)

        ta, tb = threading.Thread(target=a), threading.Thread(target=b)
        ta.start()
        tb.start()
        b_in.wait(5)
        (a_may_exit if first_out == "a" else b_may_exit).set()
        (ta if first_out == "a" else tb).join(5)
        (b_may_exit if first_out == "a" else a_may_exit).set()
        ta.join(5)
        tb.join(5)
        assert state["threads"] == 8


def test_19_concurrent_calls_restore_the_callers_blas_limits():
    from threadpoolctl import threadpool_limits

    from lightproto.solvers.pose import one_blas_thread

    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        if not before or set(before) != {2}:
            pytest.skip("no BLAS that can run 2 threads here")
        worker_in, main_out = threading.Event(), threading.Event()

        def worker():
            with one_blas_thread():
                worker_in.set()
                main_out.wait(5)  # the main thread leaves while this one is inside

        t = threading.Thread(target=worker)
        with one_blas_thread():
            assert set(_blas_threads()) == {1}
            t.start()
            worker_in.wait(5)
        main_out.set()
        t.join(10)
        assert _blas_threads() == before
        s = make_scene(3, SceneOptions(num_instances=(1, 2)))
        workers = [threading.Thread(target=extract_instances, args=(s.points2d, s.points3d, s.K)) for _ in range(4)]
        [w.start() for w in workers]
        with one_blas_thread():
            extract_instances(s.points2d, s.points3d, s.K)
        [w.join(60) for w in workers]
        assert _blas_threads() == before


def test_20_the_cell_grid_cache_is_bounded(model_path):
    det = Detector.load(model_path)
    first = det._cell_pixels(24, 32, 4, 1.0, 1.0)
    for i in range(3 * CELL_CACHE_SIZE):
        det._cell_pixels(24, 32, 4, 1.0 + i, 1.0)
    assert len(det._cells) == CELL_CACHE_SIZE
    np.testing.assert_array_equal(det._cell_pixels(24, 32, 4, 1.0, 1.0), first)  # recomputed alike
    clone = det.with_options(max_instances=2)
    clone._cell_pixels(12, 16, 4, 2.0, 2.0)
    assert len(det._cells) == CELL_CACHE_SIZE  # shared, still bounded


def test_21_atomic_writes_go_through_symlinks_and_into_special_files(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real.name)
    atomic_write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    atomic_write_text("/dev/null", "nothing")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    atomic_write_text(fifo, "through the pipe")
    reader.join(10)
    assert got == ["through the pipe"] and stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(IsADirectoryError):
        atomic_write_text(tmp_path, "x")


def test_22_atomic_writes_keep_the_mode_and_honour_the_umask(tmp_path):
    private = tmp_path / "private.json"
    private.write_text("secret")
    os.chmod(private, 0o600)
    atomic_write_text(private, "still secret")
    assert stat.S_IMODE(os.stat(private).st_mode) == 0o600 and private.read_text() == "still secret"
    r = subprocess.run(
        [sys.executable, "-c", f"import os; os.umask(0o077); from lightproto._io import atomic_write_text; "
                               f"atomic_write_text({str(tmp_path / 'new.json')!r}, 'x')"],
        env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(os.stat(tmp_path / "new.json").st_mode) == 0o600
    old_umask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "shared.json", "x")
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(os.stat(tmp_path / "shared.json").st_mode) == 0o644


# ----------------------------------------------------------------------------- 23-24: messages


@pytest.mark.slow  # a fresh interpreter importing torch: 3-7 s
def test_23_a_corrupt_image_gives_only_error_lines(model_path, tmp_path):
    import cv2

    good = tmp_path / "good.png"
    write_image(good, np.zeros((48, 64, 3), np.uint8))
    data = bytearray(good.read_bytes())
    (tmp_path / "crc.png").write_bytes(bytes(data[:40]) + b"\x00" * 20 + bytes(data[60:]))
    (tmp_path / "cut.png").write_bytes(bytes(data[: len(data) // 2]))
    code = (
        "import sys; from lightproto.cli import main; "
        f"sys.exit(main(['detect', {str(good)!r}, {str(tmp_path / 'crc.png')!r}, {str(tmp_path / 'cut.png')!r}, "
        f"'--model', {str(model_path)!r}, '--fov', '60', '--no-progress']))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)  # fmt: skip
    lines = _error_lines(r.stderr)
    assert r.returncode == 2 and len(lines) == 3 and all(line.startswith("error:") for line in lines), r.stderr
    assert json.loads(r.stdout)[0]["image"] == str(good)  # the good image of the batch was processed
    level = cv2.utils.logging.getLogLevel()
    with pytest.raises(InputError):
        read_image(tmp_path / "cut.png")
    assert cv2.utils.logging.getLogLevel() == level  # OpenCV's log level is left as found


def test_24_a_refused_model_file_gives_one_line_without_the_unsafe_advice(tmp_path, capsys):
    evil = tmp_path / "evil.pt"
    torch.save({"format": "lightproto-model", "x": _Reduce(os.system, ("true",))}, evil)
    with pytest.raises(ModelError) as e:
        load_model_file(evil)
    message = str(e.value)
    assert "\n" not in message and "weights_only" not in message
    assert "refused" in message and "system" in message
    img = tmp_path / "a.png"
    write_image(img, np.zeros((48, 64, 3), np.uint8))
    assert main(["detect", str(img), "--model", str(evil), "--fov", "60"]) == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("error:") and "weights_only" not in err[0]
