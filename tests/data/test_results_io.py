from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lightproto.data import read_results, read_sample, record_from_sample, result_filename, write_result
from lightproto.data.results import REQUIRED_KEYS
from lightproto.errors import DataError, InputError
from lightproto.testing.nocs_files import write_real_test


def _record(n: int = 2, m: int = 3, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)

    def rts(k: int) -> np.ndarray:
        T = np.zeros((k, 4, 4))
        T[:, :3, :3] = rng.uniform(0.1, 0.3, (k, 1, 1)) * Rotation.random(k, random_state=seed).as_matrix()
        T[:, :3, 3] = rng.uniform(-0.3, 0.3, (k, 3)) + [0, 0, 1]
        T[:, 3, 3] = 1
        return T

    return {
        "image_path": f"data/real_test/scene_1/{seed:04d}",
        "image_id": seed,
        "gt_class_ids": rng.integers(1, 7, n).astype(np.int32),
        "gt_RTs": rts(n),
        "gt_scales": rng.uniform(0.3, 0.8, (n, 3)),
        "gt_handle_visibility": np.ones(n, np.int32),
        "gt_bboxes": np.ones((n, 4), np.int32),
        "pred_class_ids": rng.integers(1, 7, m).astype(np.int32),
        "pred_RTs": rts(m),
        "pred_scales": rng.uniform(0.3, 0.8, (m, 3)),
        "pred_scores": rng.uniform(0, 1, m),
        "pred_bboxes": np.ones((m, 4), np.int32),
    }


def _same_record(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype, k
            np.testing.assert_array_equal(a[k], b[k])
        else:
            assert a[k] == b[k], k


@pytest.mark.parametrize(
    "path, name",
    [
        ("/data/NOCS/real_test/scene_1/0000", "results_real_test_scene_1_0000.pkl"),
        ("real_test/scene_1/0000", "results_real_test_scene_1_0000.pkl"),
        ("OUT/val/00012/0003_color.png", "results_val_00012_0003.pkl"),
        ("C:\\NOCS\\val\\00012\\0003", "results_val_00012_0003.pkl"),
        ("0003", "results_0003.pkl"),
    ],
)
def test_result_filename_known_answers(path, name):
    assert result_filename(path) == name


@pytest.mark.parametrize("bad", ["", "///", None, 3])
def test_result_filename_bad_input(bad):
    with pytest.raises(InputError, match="image_path"):
        result_filename(bad)


def test_write_read_round_trip(tmp_path):
    rec = _record()
    path = tmp_path / result_filename(rec["image_path"])
    write_result(path, rec)
    (back,) = read_results(path)
    _same_record(back, rec)
    _same_record(pickle.loads(path.read_bytes()), rec)  # the field's plain pickle.load
    assert b"numpy._core" not in path.read_bytes()  # numpy 1.x tools can load it


def test_read_results_directory_sorted_and_filtered(tmp_path):
    recs = {name: _record(seed=i) for i, name in enumerate(["results_b.pkl", "results_a.pkl", "results_c.pkl"])}
    for name, rec in recs.items():
        write_result(tmp_path / name, rec)
    (tmp_path / "other.pkl").write_bytes(b"garbage")  # not a results_*.pkl: ignored
    got = read_results(tmp_path)
    for g, name in zip(got, ["results_a.pkl", "results_b.pkl", "results_c.pkl"], strict=True):
        _same_record(g, recs[name])


def test_read_results_list_pickle(tmp_path):
    recs = [_record(seed=i) for i in range(3)]
    (tmp_path / "pred_result.pkl").write_bytes(pickle.dumps(recs))
    got = read_results(tmp_path / "pred_result.pkl")
    assert len(got) == 3
    for g, r in zip(got, recs, strict=True):
        _same_record(g, r)


def test_empty_images_round_trip(tmp_path):
    rec = _record(n=0, m=0)
    rec["gt_RTs"] = np.zeros((0, 4, 4))
    rec["pred_scores"] = np.zeros(0)
    write_result(tmp_path / "results_x.pkl", rec)
    (back,) = read_results(tmp_path / "results_x.pkl")
    assert back["gt_RTs"].shape == (0, 4, 4) and back["pred_RTs"].shape == (0, 4, 4)


def test_records_are_returned_as_stored(tmp_path):
    rec = _record()
    rec["gt_class_ids"] = [1, 2]  # a list in the file stays a list: nothing is converted
    del rec["gt_handle_visibility"]  # optional: not filled in either
    (tmp_path / "results_0.pkl").write_bytes(pickle.dumps(rec))
    (back,) = read_results(tmp_path)
    assert back["gt_class_ids"] == [1, 2] and "gt_handle_visibility" not in back


@pytest.mark.parametrize("key", REQUIRED_KEYS)
def test_missing_key_names_file_and_key(tmp_path, key):
    rec = _record()
    del rec[key]
    path = tmp_path / "results_real_test_scene_1_0000.pkl"
    path.write_bytes(pickle.dumps(rec))
    with pytest.raises(DataError, match=f"results_real_test_scene_1_0000.pkl: result record is missing key '{key}'"):
        read_results(path)
    with pytest.raises(DataError, match=key):
        read_results(tmp_path)
    with pytest.raises(InputError, match=f"record is missing key '{key}'"):
        write_result(tmp_path / "results_new.pkl", rec)
    assert not (tmp_path / "results_new.pkl").exists()


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("gt_RTs", np.zeros((3, 4, 4)), r"'gt_RTs' must have shape \(2, 4, 4\)"),
        ("gt_scales", np.zeros((2, 4)), "'gt_scales'"),
        ("pred_RTs", np.zeros((3, 3, 4)), "'pred_RTs'"),
        ("pred_scores", np.zeros(2), "'pred_scores'"),
        ("gt_handle_visibility", np.zeros(3), "'gt_handle_visibility'"),
        ("pred_class_ids", np.array([1.0, 2.0, 3.0]), "'pred_class_ids' must hold integers"),
        ("gt_class_ids", np.ones((2, 1), int), "'gt_class_ids' must be 1D"),
        ("pred_scales", "abc", "'pred_scales' must be numeric"),
    ],
)
def test_inconsistent_record_is_refused(tmp_path, key, value, match):
    rec = _record()
    rec[key] = value
    (tmp_path / "results_0.pkl").write_bytes(pickle.dumps(rec))
    with pytest.raises(DataError, match=match):
        read_results(tmp_path / "results_0.pkl")
    with pytest.raises(InputError, match=match):
        write_result(tmp_path / "results_1.pkl", rec)


def test_list_pickle_error_names_record_index(tmp_path):
    recs = [_record(seed=0), {"gt_class_ids": np.array([1])}]
    (tmp_path / "all.pkl").write_bytes(pickle.dumps(recs))
    with pytest.raises(DataError, match=r"all.pkl \[record 1\]: result record is missing key 'gt_RTs'"):
        read_results(tmp_path / "all.pkl")


def test_read_results_bad_paths(tmp_path):
    with pytest.raises(DataError, match="no results_"):
        read_results(tmp_path)
    with pytest.raises(DataError, match="no such file"):
        read_results(tmp_path / "missing.pkl")
    (tmp_path / "results_0.pkl").write_bytes(pickle.dumps("a string"))
    with pytest.raises(DataError, match="must be a dict"):
        read_results(tmp_path)


class _Evil:
    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_result_pickle_is_refused(tmp_path):
    rec = _record()
    rec["image_path"] = _Evil(tmp_path / "pwned")
    (tmp_path / "results_0.pkl").write_bytes(pickle.dumps(rec))
    with pytest.raises(DataError, match=r"results_0.pkl: refused .*system"):
        read_results(tmp_path)
    assert not (tmp_path / "pwned").exists()


def test_record_from_sample(tmp_path):
    truth = write_real_test(tmp_path)
    s = read_sample(truth.prefix)
    rec = record_from_sample(s, image_id=7)
    assert rec["gt_class_ids"].tolist() == [1, 6, 3] and rec["gt_class_ids"].dtype == np.int32  # 1-based
    sRT = np.zeros((3, 4, 4))
    sRT[:, :3, :3] = truth.scales[:, None, None] * truth.rotations
    sRT[:, :3, 3] = truth.translations
    sRT[:, 3, 3] = 1
    np.testing.assert_array_equal(rec["gt_RTs"], sRT)
    assert (rec["gt_RTs"][:, 3] == [0, 0, 0, 1]).all()  # exact: the official scripts exit() otherwise
    np.testing.assert_allclose(np.cbrt(np.linalg.det(rec["gt_RTs"][:, :3, :3])), truth.scales, rtol=1e-6)
    np.testing.assert_array_equal(rec["gt_scales"], truth.sizes)
    assert rec["gt_handle_visibility"].tolist() == [1, 0, 1]
    assert rec["gt_bboxes"].tolist() == truth.bboxes.tolist()
    assert rec["image_path"] == str(truth.prefix) and rec["image_id"] == 7
    rec.update(pred_class_ids=rec["gt_class_ids"], pred_RTs=rec["gt_RTs"], pred_scales=rec["gt_scales"])
    write_result(tmp_path / result_filename(rec["image_path"]), rec)
    (back,) = read_results(tmp_path / "results_real_test_scene_1_0000.pkl")
    _same_record(back, rec)
    assert "image_id" not in record_from_sample(s)
