from __future__ import annotations

import os
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lightproto.data import NOCSDataset, NOCSSample, is_complete, read_sample, write_sample
from lightproto.data.nocs import (
    CAMERA25_CAMERA,
    REAL275_CAMERA,
    bboxes_from_instance_map,
    camera_for_path,
    decode_depth,
    decode_nocs,
    encode_nocs,
    list_split,
)
from lightproto.errors import DataError, InputError
from lightproto.testing.nocs_files import HEIGHT as H
from lightproto.testing.nocs_files import WIDTH as W
from lightproto.testing.nocs_files import write_camera_train, write_real_test, write_split_lists
from lightproto.types import Camera

Q = 1.0 / 255.0  # one 8-bit NOCS step


def _check_sample(s: NOCSSample, truth) -> None:
    np.testing.assert_array_equal(s.image, truth.image)
    np.testing.assert_array_equal(s.category_ids, truth.category_ids)
    np.testing.assert_array_equal(s.instance_ids, truth.instance_ids)
    assert s.model_names == truth.model_names
    np.testing.assert_array_equal(s.rotations, truth.rotations)
    np.testing.assert_array_equal(s.translations, truth.translations)
    np.testing.assert_array_equal(s.scales, truth.scales)
    np.testing.assert_array_equal(s.sizes, truth.sizes)
    np.testing.assert_array_equal(s.bboxes, truth.bboxes)
    np.testing.assert_array_equal(s.handle_visible, truth.handle_visible)
    np.testing.assert_array_equal(s.masks, truth.instance_map[None] == truth.instance_ids[:, None, None])
    np.testing.assert_array_equal(s.unlabeled_ids, truth.unlabeled_ids)
    np.testing.assert_array_equal(s.unlabeled_category_ids, truth.unlabeled_category_ids)
    assert s.category_ids.dtype == np.int64 and s.rotations.dtype == np.float64 and s.masks.dtype == bool


# ------------------------------------------------------------------ the field's files


def test_read_sample_real_test_fixture(tmp_path):
    truth = write_real_test(tmp_path)
    s = read_sample(truth.prefix, with_nocs=True, with_depth=True)
    _check_sample(s, truth)
    assert s.path == str(truth.prefix)
    assert s.categories == ("bottle", "mug", "camera")
    np.testing.assert_allclose(s.depth, truth.depth_m)
    np.testing.assert_allclose(s.nocs, truth.nocs, atol=1e-12)
    assert not s.ignore_mask.any() and s.unlabeled_ids.size == 0


def test_read_sample_camera_train_fixture(tmp_path):
    truth = write_camera_train(tmp_path)
    s = read_sample(truth.prefix, with_nocs=True, with_depth=True)
    _check_sample(s, truth)
    assert s.categories == ("bowl", "laptop")
    np.testing.assert_allclose(s.depth, truth.depth_m)
    np.testing.assert_allclose(s.nocs, truth.nocs, atol=1e-12)


def test_read_sample_optional_maps_are_none_unless_requested(tmp_path):
    s = read_sample(write_real_test(tmp_path).prefix)
    assert s.depth is None and s.nocs is None


def test_convention_image_is_rgb_not_bgr(tmp_path):
    s = read_sample(write_real_test(tmp_path).prefix)
    assert s.image[0, 0].tolist() == [200, 10, 30]  # as written in RGB; a BGR reading gives [30, 10, 200]


def test_convention_category_ids_are_zero_based(tmp_path):
    truth = write_real_test(tmp_path)
    s = read_sample(truth.prefix)
    on_disk = pickle.loads(Path(str(truth.prefix) + "_label.pkl").read_bytes())["class_ids"]
    assert on_disk.tolist() == [1, 6, 3]
    assert s.category_ids.tolist() == [0, 5, 2]


def test_convention_mask_channel_2_and_255_background(tmp_path):
    truth = write_real_test(tmp_path)
    # channel 0 of the 3-channel fixture is noise: only a reader of channel 2 gets the instances right
    s = read_sample(truth.prefix)
    assert s.masks[0].sum() == 15 * 14 and s.masks[1].sum() == 18 * 30
    background = ~s.masks.any(axis=0)
    np.testing.assert_array_equal(background, truth.instance_map == 255)


def test_convention_nocs_z_is_flipped_on_disk(tmp_path):
    truth = write_real_test(tmp_path)
    s = read_sample(truth.prefix, with_nocs=True)
    raw = cv2.imread(str(truth.prefix) + "_coord.png")[..., ::-1] / 255.0  # RGB without the flip
    fg = truth.instance_map != 255
    np.testing.assert_allclose(s.nocs[fg][:, :2], raw[fg][:, :2] - 0.5)
    np.testing.assert_allclose(s.nocs[fg][:, 2], 0.5 - raw[fg][:, 2])  # 1 - z, then - 0.5
    assert np.abs(s.nocs[fg][:, 2] - (raw[fg][:, 2] - 0.5)).max() > 0.1  # the unflipped reading is wrong
    assert np.isnan(s.nocs[~fg]).all()


def test_convention_bboxes_are_y1_x1_y2_x2_exclusive(tmp_path):
    truth = write_real_test(tmp_path)
    s = read_sample(truth.prefix)
    assert s.bboxes[0].tolist() == [5, 4, 20, 18]  # mask rows 5..19, columns 4..17
    assert s.bboxes[1].tolist() == [22, 30, 40, 60]


def test_label_instance_without_pixels_gets_empty_mask(tmp_path):
    s = read_sample(write_real_test(tmp_path).prefix)
    assert s.instance_ids[2] == 5 and not s.masks[2].any()


def test_unlabeled_instances_distractors_and_filtered(tmp_path):
    truth = write_camera_train(tmp_path)
    s = read_sample(truth.prefix)
    # id 2 is a class-0 distractor, id 3 a can in meta.txt that the label lacks
    assert s.unlabeled_ids.tolist() == [2, 3] and s.unlabeled_category_ids.tolist() == [-1, 3]
    np.testing.assert_array_equal(s.ignore_mask, np.isin(truth.instance_map, [2, 3]))
    assert not (s.ignore_mask & s.masks.any(axis=0)).any()


def test_train_label_defaults_handle_visible(tmp_path):
    s = read_sample(write_camera_train(tmp_path).prefix)
    assert s.handle_visible.tolist() == [True, True]


def test_label_without_bboxes_boxes_from_mask(tmp_path):
    truth = write_real_test(tmp_path)
    p = Path(str(truth.prefix) + "_label.pkl")
    label = pickle.loads(p.read_bytes())
    del label["bboxes"]
    p.write_bytes(pickle.dumps(label))
    np.testing.assert_array_equal(read_sample(truth.prefix).bboxes, truth.bboxes)


def test_sample_properties_srt_and_metric_sizes(tmp_path):
    truth = write_real_test(tmp_path)
    s = read_sample(truth.prefix)
    label = pickle.loads(Path(str(truth.prefix) + "_label.pkl").read_bytes())
    np.testing.assert_allclose(s.sRTs, label["poses"], atol=1e-6)
    np.testing.assert_allclose(s.metric_sizes, truth.scales[:, None] * truth.sizes)
    assert s.num_instances == 3


# ------------------------------------------------------------------ pixel conversions


def test_decode_depth_composite_known_answer():
    raw = np.zeros((1, 3, 3), np.uint8)
    raw[0, 0] = (9, 3, 232)  # 3*256 + 232 = 1000 mm; channel 0 ignored
    raw[0, 1] = (0, 125, 1)  # 32001 -> no depth
    raw[0, 2] = (0, 0, 7)
    np.testing.assert_allclose(decode_depth(raw), [[1.0, 0.0, 0.007]])


def test_encode_decode_nocs_round_trip_within_one_step():
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 0.5, (5, 6, 3))
    x[0, 0] = np.nan
    back = decode_nocs(encode_nocs(x))
    np.testing.assert_allclose(back[1:], x[1:], atol=0.5 * Q + 1e-12)
    assert encode_nocs(x)[0, 0].tolist() == [0, 0, 0]


def test_encode_nocs_rejects_out_of_range():
    with pytest.raises(InputError, match="nocs"):
        encode_nocs(np.full((2, 2, 3), 0.7))
    with pytest.raises(InputError, match="nocs"):
        encode_nocs(np.zeros((2, 2)))


def test_bboxes_from_instance_map_brute_force():
    rng = np.random.default_rng(4)
    m = rng.choice(np.array([1, 2, 255], np.uint8), size=(9, 11), p=[0.05, 0.1, 0.85])
    got = bboxes_from_instance_map(m, [1, 2, 3])
    for row, i in zip(got, [1, 2, 3], strict=True):
        ys, xs = np.nonzero(m == i)
        want = [ys.min(), xs.min(), ys.max() + 1, xs.max() + 1] if len(ys) else [0, 0, 0, 0]
        assert row.tolist() == want


# ------------------------------------------------------------------ cameras


def test_camera_for_path_real_and_camera():
    assert camera_for_path("/d/real_train/scene_3/0001") is REAL275_CAMERA
    assert camera_for_path("/d/val/00001/0001") is CAMERA25_CAMERA
    assert camera_for_path("/home/x/val/00001/real_0001") is CAMERA25_CAMERA  # only folders count


def test_default_camera_per_subset(tmp_path):
    real = read_sample(write_real_test(tmp_path).prefix)
    cam = read_sample(write_camera_train(tmp_path).prefix)
    # a 64x48 fixture: the 640x480 dataset cameras rescaled by 1/10
    assert real.camera == REAL275_CAMERA.resized(W, H)
    assert cam.camera == CAMERA25_CAMERA.resized(W, H)
    assert (real.camera.width, real.camera.height) == (W, H)
    assert real.camera.fx == pytest.approx(59.10125)


def test_default_camera_unchanged_at_640x480(tmp_path):
    prefix = tmp_path / "real_test" / "scene_1" / "0000"
    _write_minimal(prefix, h=480, w=640)
    assert read_sample(prefix).camera == REAL275_CAMERA


def test_explicit_camera(tmp_path):
    truth = write_camera_train(tmp_path)
    s = read_sample(truth.prefix, camera=Camera(100.0, 100.0, 31.5, 23.5))
    assert s.camera == Camera(100.0, 100.0, 31.5, 23.5, W, H)
    s = read_sample(truth.prefix, camera=np.array([[50.0, 0, 30], [0, 50, 20], [0, 0, 1]]))
    assert s.camera.fx == 50.0 and s.camera.width == W
    with pytest.raises(DataError, match="camera"):
        read_sample(truth.prefix, camera=Camera(100.0, 100.0, 319.5, 239.5, 640, 480))
    with pytest.raises(InputError, match="camera"):
        read_sample(truth.prefix, camera=np.eye(2))


# ------------------------------------------------------------------ writer


def _scene(rng: np.random.Generator, n: int = 3, h: int = H, w: int = W) -> dict:
    m = np.full((h, w), 255, np.uint8)
    ids = [3, 7, 11][:n]
    for k, i in enumerate(ids):
        m[2 + 10 * k : 9 + 10 * k, 3 + 5 * k : 20 + 5 * k] = i
    m[40:44, 50:60] = 200  # a distractor
    nocs = np.where((m == 255)[..., None], np.nan, rng.uniform(-0.5, 0.5, (h, w, 3)))
    size = rng.uniform(0.3, 1.0, (n, 3))
    return dict(
        image=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        instance_map=m,
        category_ids=np.array([0, 5, 2][:n]),
        instance_ids=np.array(ids),
        model_names=[f"model_{k}" for k in range(n)],
        rotations=Rotation.random(n, random_state=5).as_matrix().reshape(n, 3, 3),
        translations=rng.uniform(-0.5, 0.5, (n, 3)) + [0, 0, 1.5],
        scales=rng.uniform(0.1, 0.4, n),
        sizes=size / np.linalg.norm(size, axis=1, keepdims=True),
        handle_visible=np.array([True, False, True][:n]),
        nocs=nocs,
        depth=np.where(m == 255, 0.0, rng.uniform(0.4, 3.0, (h, w))),
        distractor_ids=[200],
        distractor_models=["clutter_box"],
    )


def _write_minimal(prefix: Path, h: int = H, w: int = W) -> dict:
    kw = _scene(np.random.default_rng(0), n=1, h=h, w=w)
    write_sample(prefix, **kw)
    return kw


def test_write_read_round_trip(tmp_path):
    kw = _scene(np.random.default_rng(1))
    prefix = tmp_path / "train" / "00000" / "0003"
    write_sample(prefix, **kw)
    assert is_complete(prefix)
    s = read_sample(prefix, with_nocs=True, with_depth=True)
    np.testing.assert_array_equal(s.image, kw["image"])
    np.testing.assert_array_equal(s.category_ids, kw["category_ids"])
    np.testing.assert_array_equal(s.instance_ids, kw["instance_ids"])
    assert s.model_names == tuple(kw["model_names"])
    np.testing.assert_allclose(s.rotations, kw["rotations"], atol=1e-6)  # float32 on disk
    np.testing.assert_allclose(s.translations, kw["translations"], rtol=1e-6)
    np.testing.assert_allclose(s.scales, kw["scales"], rtol=1e-6)
    np.testing.assert_allclose(s.sizes, kw["sizes"], rtol=1e-6)
    np.testing.assert_array_equal(s.handle_visible, kw["handle_visible"])
    np.testing.assert_array_equal(s.masks, kw["instance_map"][None] == kw["instance_ids"][:, None, None])
    np.testing.assert_allclose(s.nocs, kw["nocs"], atol=0.5 * Q + 1e-9, equal_nan=True)
    np.testing.assert_allclose(s.depth, kw["depth"], atol=0.5e-3)
    assert s.unlabeled_ids.tolist() == [200] and s.unlabeled_category_ids.tolist() == [-1]
    assert s.camera == CAMERA25_CAMERA.resized(W, H)


def test_write_sample_files_in_the_field_format(tmp_path):
    kw = _scene(np.random.default_rng(2))
    prefix = tmp_path / "0000"
    write_sample(prefix, **kw)
    label = pickle.loads(Path(str(prefix) + "_label.pkl").read_bytes())  # plain pickle, as the field loads it
    assert set(label) == {
        "class_ids", "instance_ids", "model_list", "bboxes", "scales", "size", "rotations", "translations",
        "poses", "handle_visibility",
    }  # fmt: skip
    assert "sizes" not in label
    assert label["class_ids"] == [1, 6, 3] and label["instance_ids"] == [3, 7, 11]
    assert label["bboxes"].dtype == np.int32 and label["bboxes"][0].tolist() == [2, 3, 9, 20]  # y1 x1 y2 x2
    assert label["rotations"].dtype == np.float32 and label["poses"].shape == (3, 4, 4)
    sRt = np.concatenate([kw["scales"][:, None, None] * kw["rotations"], kw["translations"][:, :, None]], axis=2)
    np.testing.assert_allclose(label["poses"][:, :3], sRt, atol=1e-6)
    assert (label["poses"][:, 3] == [0, 0, 0, 1]).all()
    assert label["handle_visibility"].tolist() == [1, 0, 1]
    meta = Path(str(prefix) + "_meta.txt").read_text().splitlines()
    assert meta == ["3 1 model_0", "7 6 model_1", "11 3 model_2", "200 0 clutter_box"]
    mask = cv2.imread(str(prefix) + "_mask.png", cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and mask.ndim == 2 and mask[0, 0] == 255
    assert (cv2.imread(str(prefix) + "_mask.png")[:, :, 2] == kw["instance_map"]).all()  # NOCS's own reading
    assert (cv2.imread(str(prefix) + "_color.png")[..., ::-1] == kw["image"]).all()
    depth = cv2.imread(str(prefix) + "_depth.png", cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth[0, 0] == 0
    coord = cv2.imread(str(prefix) + "_coord.png")[..., ::-1] / 255.0  # NOCS dataset.py's reading
    coord[..., 2] = 1 - coord[..., 2]
    fg = kw["instance_map"] != 255
    np.testing.assert_allclose(coord[fg] - 0.5, kw["nocs"][fg], atol=0.5 * Q + 1e-9)


def test_write_sample_optional_files(tmp_path):
    kw = _scene(np.random.default_rng(3))
    kw.update(nocs=None, depth=None, handle_visible=None, distractor_models=())
    write_sample(tmp_path / "0000", **kw)
    assert not (tmp_path / "0000_coord.png").exists() and not (tmp_path / "0000_depth.png").exists()
    assert (tmp_path / "0000_meta.txt").read_text().splitlines()[-1] == "200 0 distractor"
    s = read_sample(tmp_path / "0000")
    assert s.handle_visible.all()
    with pytest.raises(DataError, match="0000_coord.png"):
        read_sample(tmp_path / "0000", with_nocs=True)


def test_write_sample_uint16_depth_and_empty_scene(tmp_path):
    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(0, 5000, (H, W)).astype(np.uint16)
    write_sample(
        tmp_path / "e", image=img, instance_map=np.full((H, W), 255, np.uint8), category_ids=[], instance_ids=[],
        model_names=[], rotations=np.zeros((0, 3, 3)), translations=np.zeros((0, 3)), scales=[], sizes=np.zeros((0, 3)),
        depth=depth,
    )  # fmt: skip
    s = read_sample(tmp_path / "e", with_depth=True)
    assert s.num_instances == 0 and s.masks.shape == (0, H, W) and s.rotations.shape == (0, 3, 3)
    np.testing.assert_allclose(s.depth, depth / 1000.0)


def test_write_sample_is_deterministic(tmp_path):
    kw = _scene(np.random.default_rng(5))
    write_sample(tmp_path / "a", **kw)
    write_sample(tmp_path / "b", **kw)
    for suffix in ("_color.png", "_mask.png", "_coord.png", "_depth.png", "_meta.txt", "_label.pkl"):
        assert (tmp_path / ("a" + suffix)).read_bytes() == (tmp_path / ("b" + suffix)).read_bytes(), suffix


def test_write_sample_interrupted_is_not_complete(tmp_path):
    kw = _scene(np.random.default_rng(6))
    prefix = tmp_path / "0000"
    write_sample(prefix, **kw)
    assert is_complete(prefix)
    os.remove(str(prefix) + "_depth.png")
    os.mkdir(str(prefix) + "_depth.png")  # the depth write now fails half-way through the sample
    with pytest.raises(DataError, match="0000"):
        write_sample(prefix, **kw)
    assert not is_complete(prefix)  # the old label was removed first and no new one was written
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # no temporary files left behind


def test_write_sample_leaves_no_temporaries_and_overwrites(tmp_path):
    kw = _scene(np.random.default_rng(7))
    write_sample(tmp_path / "0000", **kw)
    kw["category_ids"] = np.array([1, 1, 1])
    write_sample(tmp_path / "0000", **kw)
    assert read_sample(tmp_path / "0000").category_ids.tolist() == [1, 1, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "0000_color.png", "0000_coord.png", "0000_depth.png", "0000_label.pkl", "0000_mask.png", "0000_meta.txt",
    ]  # fmt: skip


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("image", np.zeros((H, W, 3), np.float32), "image"),
        ("instance_map", np.full((H, W + 1), 255, np.uint8), "instance_map"),
        ("instance_map", np.full((H, W), 255, np.int32), "instance_map"),
        ("category_ids", np.array([0, 6, 1]), "category_ids"),
        ("category_ids", np.array([0.0, 1.0, 2.0]), "category_ids"),
        ("instance_ids", np.array([3, 7]), "instance_ids"),
        ("instance_ids", np.array([3, 7, 255]), "instance_ids"),
        ("model_names", ["a", "b c", "d"], "model_names"),
        ("model_names", "abc", "model_names"),
        ("rotations", np.tile(np.diag([1.0, 1.0, -1.0]), (3, 1, 1)), "rotations"),
        ("rotations", np.zeros((3, 3)), "rotations"),
        ("translations", np.full((3, 3), np.nan), "translations"),
        ("scales", np.array([0.1, 0.0, 0.2]), "scales"),
        ("sizes", np.ones((3, 2)), "sizes"),
        ("handle_visible", np.array([1, 2, 0]), "handle_visible"),
        ("nocs", np.zeros((H, W)), "nocs"),
        ("nocs", np.full((H, W, 3), 0.9), "nocs"),
        ("depth", np.zeros((H, W), np.int32), "depth"),
        ("depth", np.full((H, W), 70.0), "depth"),
        ("distractor_ids", [7], "distinct"),
        ("distractor_ids", [], "instance_map contains ids"),
        ("distractor_models", ["a", "b"], "distractor_models"),
    ],
)
def test_write_sample_bad_input_names_argument(tmp_path, key, value, match):
    kw = _scene(np.random.default_rng(8))
    kw[key] = value
    if key == "distractor_ids" and not value:
        kw["distractor_models"] = ()
    with pytest.raises(InputError, match=match):
        write_sample(tmp_path / "0000", **kw)
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("prefix", ["x/0000_color.png", "x/0000_label.pkl", "x/", ""])
def test_write_sample_bad_prefix(tmp_path, prefix):
    with pytest.raises(InputError, match="prefix"):
        write_sample(prefix, **_scene(np.random.default_rng(9)))


# ------------------------------------------------------------------ bad files


def test_missing_label_raises_data_error_naming_file(tmp_path):
    truth = write_real_test(tmp_path)
    os.remove(str(truth.prefix) + "_label.pkl")
    with pytest.raises(DataError, match=r"0000_label\.pkl: file not found"):
        read_sample(truth.prefix)


@pytest.mark.parametrize("suffix", ["_color.png", "_mask.png", "_meta.txt"])
def test_missing_file_raises_data_error_naming_file(tmp_path, suffix):
    truth = write_real_test(tmp_path)
    os.remove(str(truth.prefix) + suffix)
    with pytest.raises(DataError, match=f"0000{suffix}"):
        read_sample(truth.prefix)


def test_corrupt_png_raises_data_error(tmp_path):
    truth = write_real_test(tmp_path)
    Path(str(truth.prefix) + "_color.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(DataError, match="_color.png: cannot decode"):
        read_sample(truth.prefix)


def test_mask_of_other_size_raises(tmp_path):
    truth = write_real_test(tmp_path)
    cv2.imwrite(str(truth.prefix) + "_mask.png", np.full((H, W + 2), 255, np.uint8))
    with pytest.raises(DataError, match="_mask.png"):
        read_sample(truth.prefix)


def test_malformed_meta_line_raises(tmp_path):
    truth = write_real_test(tmp_path)
    Path(str(truth.prefix) + "_meta.txt").write_text("1 1 a\nnot a line\n")
    with pytest.raises(DataError, match="_meta.txt: line 2"):
        read_sample(truth.prefix)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda lb: lb.pop("size"), "missing key 'size'"),
        (lambda lb: lb.pop("rotations"), "missing key 'rotations'"),
        (lambda lb: lb.update(rotations=np.zeros((2, 3, 3))), "'rotations' must have shape"),
        (lambda lb: lb.update(translations=np.full((3, 3), np.nan)), "'translations' holds NaN"),
        (lambda lb: lb.update(class_ids=np.array([0, 1, 2])), "'class_ids' must be 1-based"),
        (lambda lb: lb.update(class_ids=np.array([1, 7, 2])), "'class_ids' must be 1-based"),
        (lambda lb: lb.update(class_ids=[1.5, 1, 2]), "'class_ids' must be 1-based"),
        (lambda lb: lb.update(class_ids=7), "'class_ids' must be a 1D"),
        (lambda lb: lb.update(instance_ids=[1, 1, 5]), "'instance_ids' must be distinct"),
        (lambda lb: lb.update(model_list=["a"]), "'model_list'"),
        (lambda lb: lb.update(handle_visibility=[1]), "'handle_visibility'"),
    ],
)
def test_malformed_label_raises_data_error(tmp_path, edit, match):
    truth = write_real_test(tmp_path)
    p = Path(str(truth.prefix) + "_label.pkl")
    label = pickle.loads(p.read_bytes())
    edit(label)
    p.write_bytes(pickle.dumps(label))
    with pytest.raises(DataError, match=match) as e:
        read_sample(truth.prefix)
    assert "0000_label.pkl" in str(e.value)


def test_label_not_a_dict(tmp_path):
    truth = write_real_test(tmp_path)
    Path(str(truth.prefix) + "_label.pkl").write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(DataError, match="expected a dict"):
        read_sample(truth.prefix)


class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_label_pickle_is_refused_and_does_not_run(tmp_path):
    truth = write_real_test(tmp_path)
    marker = tmp_path / "pwned"
    p = Path(str(truth.prefix) + "_label.pkl")
    label = pickle.loads(p.read_bytes())
    label["model_list"] = [_Evil(marker), "b", "c"]
    p.write_bytes(pickle.dumps(label))
    with pytest.raises(DataError, match=r"0000_label\.pkl: refused .*system"):
        read_sample(truth.prefix)
    assert not marker.exists()


# ------------------------------------------------------------------ dataset


def test_dataset_split_list_file_and_order(tmp_path):
    t1 = write_real_test(tmp_path, scene=1, index=0, seed=0)
    t2 = write_real_test(tmp_path, scene=2, index=3, seed=1)
    write_real_test(tmp_path, scene=2, index=4, seed=2)  # not in the list: the preprocessing dropped it
    write_split_lists(tmp_path, {"real_test": ["real_test/scene_2/0003", "real_test/scene_1/0000"]})
    ds = NOCSDataset(tmp_path, split="real_test")
    assert len(ds) == 2 and ds.paths == [str(t2.prefix), str(t1.prefix)]
    _check_sample(ds[0], t2)
    _check_sample(ds[-1], t1)
    assert [s.path for s in ds] == ds.paths
    assert "images=2" in repr(ds)


def test_dataset_list_file_preference(tmp_path):
    write_real_test(tmp_path, scene=1, index=0)
    write_real_test(tmp_path, scene=1, index=1)
    write_split_lists(tmp_path, {}, {"real_test": ["real_test/scene_1/0000", "real_test/scene_1/0001"]})
    assert len(NOCSDataset(tmp_path, "real_test")) == 2  # _list_all.txt when there is no _list.txt
    write_split_lists(tmp_path, {"real_test": ["real_test/scene_1/0001"]})
    assert NOCSDataset(tmp_path, "real_test").paths == [str(tmp_path / "real_test/scene_1/0001")]


def test_dataset_list_entries_relative_to_split(tmp_path):
    t = write_real_test(tmp_path, scene=1, index=0)
    write_split_lists(tmp_path, {"real_test": ["scene_1/0000"]})
    assert NOCSDataset(tmp_path, "real_test").paths == [str(t.prefix)]


def test_dataset_glob_without_list(tmp_path):
    truths = [write_camera_train(tmp_path, folder=f, index=i, seed=10 * f + i) for f in (1, 0) for i in (2, 0)]
    ds = NOCSDataset(tmp_path, split="train", with_depth=True)
    assert ds.paths == sorted(str(t.prefix) for t in truths)
    assert ds[0].depth is not None and ds[0].nocs is None


def test_dataset_flat_folder_without_split(tmp_path):
    kws = []
    for i in (1, 0):
        kw = _scene(np.random.default_rng(i))
        write_sample(tmp_path / f"{i:04d}", **kw)
        kws.append(kw)
    ds = NOCSDataset(tmp_path, with_nocs=True, camera=Camera(60.0, 60.0, 31.5, 23.5))
    assert ds.paths == [str(tmp_path / "0000"), str(tmp_path / "0001")]
    s = ds[0]
    np.testing.assert_array_equal(s.image, kws[1]["image"])
    assert s.nocs is not None and s.camera.fx == 60.0


def test_dataset_opening_is_lazy(tmp_path):
    folder = tmp_path / "train" / "00000"
    folder.mkdir(parents=True)
    for i in range(200):  # files that are not images at all: opening must not read them
        (folder / f"{i:04d}_color.png").write_bytes(b"")
        (folder / f"{i:04d}_label.pkl").write_bytes(b"")  # the walk checks that the label exists, never reads it
    ds = NOCSDataset(tmp_path, "train")
    assert len(ds) == 200
    with pytest.raises(DataError, match="0007_label.pkl"):
        ds[7]


def _interrupt_before_label(prefix: Path, kw: dict) -> None:
    """Write ``prefix`` as an interrupted write_sample leaves it: every file but the label (the depth is a folder)."""
    os.makedirs(str(prefix) + "_depth.png")
    with pytest.raises(DataError, match="cannot write sample"):
        write_sample(prefix, **kw)
    assert Path(str(prefix) + "_color.png").is_file() and not is_complete(prefix)


@pytest.mark.parametrize("split", [None, "train"])
def test_dataset_walk_skips_a_half_written_sample(tmp_path, split, caplog):
    folder = tmp_path / "train" / "00000"
    kw = _scene(np.random.default_rng(3))
    write_sample(folder / "0000", **kw)
    write_sample(folder / "0002", **kw)
    _interrupt_before_label(folder / "0001", kw)
    with caplog.at_level("WARNING", logger="lightproto.data.nocs"):
        ds = NOCSDataset(tmp_path, split=split, camera=Camera(60.0, 60.0, 31.5, 23.5))
    assert ds.paths == [str(folder / "0000"), str(folder / "0002")]
    assert "skipped 1 of 3 images without _label.pkl" in caplog.text and "0001" in caplog.text
    assert [s.num_instances for s in ds] == [3, 3]  # every listed sample reads
    os.rmdir(folder / "0001_depth.png")
    write_sample(folder / "0001", **kw)  # a rerun completes it: the walk lists it again
    assert list_split(tmp_path, split) == [str(folder / f"{i:04d}") for i in range(3)]


def test_dataset_walk_keeps_datasets_without_new_files(tmp_path):
    # A REAL275 / CAMERA25 copy as the field's preprocessing leaves it (fixtures write the files
    # directly, not through write_sample): every image with a label is listed, as before.
    truths = [write_camera_train(tmp_path, folder=0, index=i, seed=i) for i in (0, 1)]
    assert NOCSDataset(tmp_path).paths == [str(t.prefix) for t in truths]


def test_dataset_indexing_errors(tmp_path):
    write_real_test(tmp_path)
    ds = NOCSDataset(tmp_path, "real_test")
    with pytest.raises(IndexError):
        ds[1]
    with pytest.raises(IndexError):
        ds[-2]
    with pytest.raises(InputError, match="index"):
        ds[0:1]
    assert ds[np.int64(0)].num_instances == 3


def test_dataset_bad_root_and_split(tmp_path):
    with pytest.raises(InputError, match="root"):
        NOCSDataset(tmp_path / "nope")
    with pytest.raises(InputError, match="root"):
        NOCSDataset(123)
    write_real_test(tmp_path)
    with pytest.raises(InputError, match=r"split.*'val'.*real_test"):
        NOCSDataset(tmp_path, split="val")
    with pytest.raises(InputError, match="split"):
        NOCSDataset(tmp_path, split="../x")
    with pytest.raises(InputError, match="camera"):
        NOCSDataset(tmp_path, camera="K")


def test_list_split_empty_folder(tmp_path):
    (tmp_path / "val").mkdir()
    assert list_split(tmp_path, "val") == []


def test_read_is_deterministic(tmp_path):
    truth = write_camera_train(tmp_path)
    a = read_sample(truth.prefix, with_nocs=True, with_depth=True)
    b = read_sample(truth.prefix, with_nocs=True, with_depth=True)
    for name in ("image", "masks", "rotations", "nocs", "depth", "ignore_mask"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_camera_file_is_used_and_validated(tmp_path):
    from lightproto import Camera
    from lightproto.data import NOCSDataset
    from lightproto.data.nocs import CAMERA_FILE, read_camera_file, write_camera_file
    from lightproto.errors import DataError

    assert read_camera_file(tmp_path) is None
    cam = Camera(600.0, 601.0, 300.5, 200.5, 640, 480)
    write_camera_file(tmp_path, cam)
    assert read_camera_file(tmp_path) == cam
    (tmp_path / "test").mkdir()
    assert read_camera_file(tmp_path, "test") == cam  # falls back to the root's file
    split_cam = Camera(500.0, 500.0, 319.5, 239.5, 640, 480)
    write_camera_file(tmp_path / "test", split_cam)
    assert read_camera_file(tmp_path, "test") == split_cam
    assert NOCSDataset(tmp_path, split="test").camera == split_cam
    (tmp_path / CAMERA_FILE).write_text("{not json")
    with pytest.raises(DataError, match="camera.json"):
        read_camera_file(tmp_path)


def test_nocs_package_imports_go_one_way():
    # layout <- read, write <- dataset: a module may import only the ones below it (no circles)
    import ast

    import lightproto.data.nocs as pkg

    allowed = {"layout": set(), "read": {"layout"}, "write": {"layout"}, "dataset": {"layout", "read"}}
    folder = Path(pkg.__file__).parent
    assert {p.stem for p in folder.glob("*.py")} == set(allowed) | {"__init__"}
    for name, below in allowed.items():
        tree = ast.parse((folder / f"{name}.py").read_text())
        siblings = set()
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.level == 1:  # from .x import y / from . import x
                siblings |= {n.module.split(".")[0]} if n.module else {a.name for a in n.names}
        assert siblings <= below, f"{name}.py imports {sorted(siblings - below)}"
