"""The public test-scene builders of ``lightproto.testing``: seeded, shaped as documented, readable back."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lightproto import Camera
from lightproto.data import NOCSDataset, read_sample
from lightproto.data.nocs import REAL275_CAMERA
from lightproto.errors import InputError
from lightproto.geometry import rotation_angle_deg
from lightproto.prototypes import PrototypeBank
from lightproto.testing.datasets import write_cuboid_dataset, write_cuboid_sample
from lightproto.testing.photos import gradient_photo, write_gradient_photos
from lightproto.testing.poses import random_axis_angle_rotation, random_rotation, similarity_matrix

SMALL_CAMERA = REAL275_CAMERA.resized(160, 120)


@pytest.fixture(scope="module")
def bank() -> PrototypeBank:
    return PrototypeBank.default(feature_dim=8, n_vertices=300)


# ----------------------------------------------------------------------------- poses


def test_random_rotation_is_a_seeded_proper_rotation():
    a = [random_rotation(np.random.default_rng(3)) for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    rng = np.random.default_rng(0)
    Rs = np.stack([random_rotation(rng) for _ in range(2000)])
    assert Rs.shape == (2000, 3, 3)
    np.testing.assert_allclose(Rs @ Rs.transpose(0, 2, 1), np.broadcast_to(np.eye(3), Rs.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-12)
    # uniform on SO(3): E[R] = 0 (each entry's standard deviation is 1/sqrt(3), so 2000 draws give ~0.013)
    assert np.abs(Rs.mean(axis=0)).max() < 0.06


def test_random_axis_angle_rotation_stays_within_its_angle():
    rng = np.random.default_rng(1)
    angles = [rotation_angle_deg(random_axis_angle_rotation(rng, 15.0), np.eye(3)) for _ in range(300)]
    assert max(angles) <= 15.0 + 1e-9 and max(angles) > 14.0 and min(angles) < 1.0
    R = random_axis_angle_rotation(np.random.default_rng(2))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(R, random_axis_angle_rotation(np.random.default_rng(2)))
    np.testing.assert_array_equal(random_axis_angle_rotation(np.random.default_rng(2), 0.0), np.eye(3))
    with pytest.raises(InputError, match="max_deg"):
        random_axis_angle_rotation(rng, 181.0)


def test_similarity_matrix_maps_points_by_scale_rotation_translation():
    R = random_rotation(np.random.default_rng(4))
    T = similarity_matrix(R, 0.3, [0.1, -0.2, 1.5])
    X = np.random.default_rng(5).normal(size=(10, 3))
    np.testing.assert_allclose((np.c_[X, np.ones(10)] @ T.T)[:, :3], 0.3 * X @ R.T + [0.1, -0.2, 1.5], atol=1e-12)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


# ----------------------------------------------------------------------------- datasets


def test_cuboid_dataset_reads_back_through_nocs_dataset(tmp_path, bank):
    truth = write_cuboid_dataset(tmp_path / "ds", bank, 2, seed=0, n_objects=2, camera=SMALL_CAMERA)
    ds = NOCSDataset(tmp_path / "ds")  # the camera comes from the written camera.json
    assert len(ds) == len(truth) == 2
    for s, t in zip(ds, truth, strict=True):
        assert s.image.shape == (120, 160, 3) and s.camera.K.tolist() == SMALL_CAMERA.K.tolist()
        assert t.category_ids.dtype == np.int64 and len(set(t.category_ids.tolist())) == 2
        np.testing.assert_array_equal(s.category_ids, t.category_ids)
        np.testing.assert_allclose(s.rotations, t.rotations, atol=1e-6)  # float32 on disk
        np.testing.assert_allclose(s.translations, t.translations, rtol=1e-6)
        np.testing.assert_allclose(s.scales, t.scales, rtol=1e-6)
        np.testing.assert_allclose(s.sizes, t.sizes, rtol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(t.sizes, axis=1), 1.0)
        assert all(m.sum() > 20 for m in s.masks)  # each object is seen


def test_cuboid_sample_nocs_lies_in_each_box(tmp_path, bank):
    t = write_cuboid_sample(tmp_path / "0000", bank, np.random.default_rng(1), n_objects=3, camera=SMALL_CAMERA)
    s = read_sample(tmp_path / "0000", camera=SMALL_CAMERA, with_nocs=True)
    for k, mask in enumerate(s.masks):
        xyz = s.nocs[mask]
        assert np.isfinite(xyz).all()
        assert (np.abs(xyz) <= t.sizes[k] / 2 + 1.5 / 255).all()  # 8-bit storage
    assert np.isnan(s.nocs[~s.masks.any(axis=0)]).all()


def test_cuboid_dataset_is_seeded(tmp_path, bank):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        write_cuboid_dataset(tmp_path / name, bank, 1, seed=seed, n_objects=1, camera=SMALL_CAMERA)
    files = [(tmp_path / n / "0000_color.png").read_bytes() for n in "abc"]
    assert files[0] == files[1] != files[2]
    assert (tmp_path / "a" / "0000_label.pkl").read_bytes() == (tmp_path / "b" / "0000_label.pkl").read_bytes()


def test_cuboid_sample_refuses_a_bad_request(tmp_path, bank):
    with pytest.raises(InputError, match="n_objects"):
        write_cuboid_sample(tmp_path / "x", bank, np.random.default_rng(0), n_objects=7, camera=SMALL_CAMERA)
    with pytest.raises(InputError, match="camera must have a width"):
        write_cuboid_sample(tmp_path / "x", bank, np.random.default_rng(0), camera=Camera(200.0, 200.0, 80.0, 60.0))


# ----------------------------------------------------------------------------- photos


def test_gradient_photo_is_seeded_and_smooth():
    a, b, c = gradient_photo(30, 40, 1), gradient_photo(30, 40, 1), gradient_photo(30, 40, 2)
    assert a.shape == (30, 40, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # ramps of at most 200 levels across the picture: neighbours differ by at most 200 / 30 levels (+1 rounding)
    step = max(np.abs(np.diff(a.astype(int), axis=ax)).max() for ax in (0, 1))
    assert step <= 200 / 30 + 1


def test_write_gradient_photos_reads_back_losslessly(tmp_path):
    folder = write_gradient_photos(tmp_path / "p", n=2, size=(20, 24), seed=5)
    assert sorted(p.name for p in Path(folder).iterdir()) == ["g0.png", "g1.png"]
    for i in range(2):
        np.testing.assert_array_equal(cv2.imread(str(folder / f"g{i}.png")), gradient_photo(20, 24, 5 + i))


# ----------------------------------------------------------------------------- models


def test_tiny_model_is_seeded_loads_and_leaves_the_global_torch_state(tmp_path):
    torch = pytest.importorskip("torch")
    from lightproto.detector import Detector
    from lightproto.modelfile import load_model_file
    from lightproto.testing.models import write_tiny_model

    state = torch.get_rng_state()
    paths = [
        write_tiny_model(tmp_path / f"{k}.pt", (64, 80), 120, seed=s, meta={"k": k}) for k, s in enumerate((0, 0, 1))
    ]
    assert torch.equal(torch.get_rng_state(), state)
    m0, m1, m2 = (load_model_file(p) for p in paths)
    assert m0.meta["k"] == 0 and m0.backend_config["input_size"] == [64, 80]
    assert all(torch.equal(m0.state_dict[k], m1.state_dict[k]) for k in m0.state_dict)
    assert any(not torch.equal(m0.state_dict[k], m2.state_dict[k]) for k in m0.state_dict)
    det = Detector.load(paths[0])
    assert det.categories == ("bottle", "bowl", "camera", "can", "laptop", "mug")
    with pytest.raises(InputError, match="n_vertices"):
        write_tiny_model(tmp_path / "bad.pt", n_vertices=0)
