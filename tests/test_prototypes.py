from __future__ import annotations

import os

import numpy as np
import pytest

from lightproto.errors import InputError, ModelError
from lightproto.prototypes import (
    NOCS_MEAN_SCALES_M,
    NOCS_MEAN_SIZES_MM,
    CuboidPrototype,
    PrototypeBank,
    meshify,
)
from lightproto.types import CATEGORIES


@pytest.fixture(scope="module")
def bank() -> PrototypeBank:
    return PrototypeBank.default(feature_dim=16, seed=0)


# PAPER_NOTES A.1 "typical counts" table: grid, V, F per category.
A1_TABLE = {
    "bottle": ((10, 23, 10), 1120, 1908),
    "bowl": ((16, 8, 16), 1024, 1740),
    "camera": ((10, 14, 17), 1096, 1876),
    "can": ((10, 21, 11), 1102, 1880),
    "laptop": ((16, 9, 15), 1038, 1768),
    "mug": ((17, 10, 14), 1096, 1876),
}


def test_default_bank_grids_match_paper_notes_table(bank):
    assert bank.categories == CATEGORIES
    for c, name in enumerate(CATEGORIES):
        grid, n_v, n_f = A1_TABLE[name]
        p = bank.prototypes[c]
        assert p.grid_shape == grid and p.num_vertices == n_v and p.num_faces == n_f
        nx, ny, nz = grid
        assert n_v == 2 * (nx * ny + nx * nz + ny * nz)
        assert n_f == 4 * ((nx - 1) * (ny - 1) + (nx - 1) * (nz - 1) + (ny - 1) * (nz - 1))
    assert bank.max_vertices == 1120 and bank.features.shape == (6, 1120, 16)


def test_default_bank_mean_scales_are_a2_norms(bank):
    expected = [0.25276, 0.24668, 0.22015, 0.17642, 0.52148, 0.20298]
    np.testing.assert_array_equal(bank.mean_scales, expected)
    norms = [np.linalg.norm(NOCS_MEAN_SIZES_MM[c]) / 1000 for c in CATEGORIES]
    np.testing.assert_allclose(bank.mean_scales, norms, atol=5e-6)
    assert set(NOCS_MEAN_SCALES_M) == set(CATEGORIES)


def test_prototype_unit_diagonal_centred_with_mean_aspect(bank):
    for c, name in enumerate(CATEGORIES):
        p = bank.prototypes[c]
        size = np.array(NOCS_MEAN_SIZES_MM[name])
        np.testing.assert_allclose(np.linalg.norm(p.extents), 1.0, atol=1e-12)
        np.testing.assert_allclose(p.extents, size / np.linalg.norm(size), atol=1e-12)
        np.testing.assert_allclose(p.vertices.max(0), -p.vertices.min(0), atol=1e-12)
        np.testing.assert_allclose(bank.extents[c], p.extents)
        # Every vertex is on the surface: at least one coordinate at +-extent / 2.
        on_face = np.isclose(np.abs(p.vertices), p.extents / 2, atol=1e-12).any(axis=1)
        assert on_face.all()


def test_meshify_grid_order_and_triangle_layout():
    # A 3 x 4 x 5-sample box: check the A.1 layout literally.
    v, f, counts = meshify([2.0, 3.0, 4.0], n_vertices=60)  # e = sqrt(52 / 60)
    nx, ny, nz = counts
    assert counts == (3, 4, 5)
    xs, ys, zs = np.linspace(-1, 1, nx), np.linspace(-1.5, 1.5, ny), np.linspace(-2, 2, nz)
    # Grid 0: z = min, x fastest then y.
    g0 = v[: nx * ny]
    np.testing.assert_allclose(g0[:, 2], -2.0)
    np.testing.assert_allclose(g0[:nx, 0], xs)
    np.testing.assert_allclose(g0[::nx, 1], ys)
    # Grid 1: z = max; grid 2: y = min with x fastest then z; grid 4: x = min with y fastest then z.
    np.testing.assert_allclose(v[nx * ny : 2 * nx * ny, 2], 2.0)
    b2 = 2 * nx * ny
    np.testing.assert_allclose(v[b2 : b2 + nx * nz, 1], -1.5)
    np.testing.assert_allclose(v[b2 : b2 + nx, 0], xs)
    np.testing.assert_allclose(v[b2 : b2 + nx * nz : nx, 2], zs)
    b3 = b2 + nx * nz
    np.testing.assert_allclose(v[b3 : b3 + nx * nz, 1], 1.5)
    b4 = b3 + nx * nz
    np.testing.assert_allclose(v[b4 : b4 + ny * nz, 0], -1.0)
    np.testing.assert_allclose(v[b4 : b4 + ny, 1], ys)
    np.testing.assert_allclose(v[b4 : b4 + ny * nz : ny, 2], zs)
    np.testing.assert_allclose(v[b4 + ny * nz :, 0], 1.0)
    # Triangles of cell (m, n) with row length L: (mL+n, mL+n+1, (m+1)L+n), ((m+1)L+n+1, mL+n+1, (m+1)L+n).
    L = nx
    assert f[0].tolist() == [0, 1, L] and f[1].tolist() == [L + 1, 1, L]
    m, n = 1, 1  # cell index 1 * (L - 1) + 1 = 3 of grid 0
    assert f[2 * 3].tolist() == [m * L + n, m * L + n + 1, (m + 1) * L + n]
    assert f[2 * 3 + 1].tolist() == [(m + 1) * L + n + 1, m * L + n + 1, (m + 1) * L + n]
    fb4 = 4 * (nx - 1) * (ny - 1) + 4 * (nx - 1) * (nz - 1)  # first triangle of grid 4 (row length ny)
    assert f[fb4].tolist() == [b4, b4 + 1, b4 + ny]


def test_prototype_faces_tile_each_side_without_crossing_grids(bank):
    p = bank.prototypes[2]
    tri = p.vertices[p.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert (area > 0).all()
    ex, ey, ez = p.extents
    np.testing.assert_allclose(area.sum(), 2 * (ex * ey + ey * ez + ex * ez), rtol=1e-12)
    # Each triangle's vertices are on the triangle's own grid; edge vertices are duplicated.
    np.testing.assert_array_equal(p.vertex_grid[p.faces], np.repeat(p.face_grid[:, None], 3, axis=1))
    corner = p.extents / 2
    copies = np.isclose(p.vertices, corner, atol=1e-12).all(axis=1).sum()
    assert copies == 3


def test_vertex_faces_membership(bank):
    p = bank.prototypes[0]
    vf = p.vertex_faces()
    assert vf.shape == (p.num_vertices, 6)
    n = (vf >= 0).sum(axis=1)
    assert n.min() == 1 and n.max() == 6
    assert (vf[:, 0] >= 0).all()
    for k in (0, 1, 57, p.num_vertices - 1):
        expected = np.flatnonzero((p.faces == k).any(axis=1))
        assert sorted(vf[k][vf[k] >= 0].tolist()) == expected.tolist()


def test_bank_padding_xyz_and_index(bank):
    assert bank.valid.sum(axis=1).tolist() == [1120, 1024, 1096, 1102, 1038, 1096]
    assert (bank.vertices_padded[~bank.valid] == -1).all()
    np.testing.assert_array_equal(bank.xyz([1, 1], [0, 1023]), bank.prototypes[1].vertices[[0, 1023]])
    np.testing.assert_array_equal(bank.xyz(5, [3, 4]), bank.prototypes[5].vertices[[3, 4]])
    assert bank.index("bottle") == 0 and bank.index("mug") == 5
    with pytest.raises(InputError, match="category must be one of"):
        bank.index("teapot")
    with pytest.raises(InputError, match="vertex_ids"):
        bank.xyz([1], [1024])  # a padded slot of bowl
    with pytest.raises(InputError, match="category_ids"):
        bank.xyz([6], [0])
    with pytest.raises(InputError, match="vertex_ids"):
        bank.xyz([0], [0.5])
    with pytest.raises(InputError, match="category_ids"):
        bank.xyz([0, 1], [0, 1, 2])
    assert (bank.faces_padded[1, bank.num_faces[1] :] == -1).all()


def test_features_unit_norm_zero_padding_seeded(bank):
    f = bank.features
    assert f.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(f[bank.valid], axis=1), 1.0, atol=1e-6)
    assert (f[~bank.valid] == 0).all()
    again = PrototypeBank.default(feature_dim=16, seed=0)
    np.testing.assert_array_equal(again.features, f)
    other = PrototypeBank.default(feature_dim=16, seed=1)
    assert not np.allclose(other.features, f)
    # Random unit vectors in 16-D are far from identical: no two valid features coincide.
    g = f[0, :200] @ f[0, :200].T
    assert (g - np.eye(200)).max() < 0.95


def test_bank_arrays_are_read_only(bank):
    with pytest.raises(ValueError):
        bank.features[0, 0, 0] = 1.0
    with pytest.raises(ValueError):
        bank.prototypes[0].vertices[0, 0] = 1.0


def test_save_load_round_trip(tmp_path, bank):
    path = tmp_path / "sub" / "bank.npz"
    bank.save(path)
    assert os.listdir(path.parent) == ["bank.npz"]  # no temporary left behind
    back = PrototypeBank.load(path)
    assert back.categories == bank.categories
    for name in ("features", "valid", "vertices_padded", "faces_padded", "extents", "mean_scales", "grid_shapes"):
        np.testing.assert_array_equal(getattr(back, name), getattr(bank, name))
    # A path without the .npz suffix stays as given.
    plain = tmp_path / "bank.bin"
    bank.save(plain)
    assert plain.exists() and not (tmp_path / "bank.bin.npz").exists()
    np.testing.assert_array_equal(PrototypeBank.load(plain).features, bank.features)


def test_state_round_trip_is_plain_data(bank):
    state = bank.to_state()
    assert isinstance(state["categories"], list) and all(isinstance(c, str) for c in state["categories"])
    assert all(isinstance(v, (np.ndarray, list, str, int)) for v in state.values())
    back = PrototypeBank.from_state(state)
    np.testing.assert_array_equal(back.features, bank.features)
    np.testing.assert_array_equal(back.vertices_padded, bank.vertices_padded)
    assert [p.grid_shape for p in back.prototypes] == [p.grid_shape for p in bank.prototypes]


def test_from_state_rejects_bad_states(bank):
    state = bank.to_state()
    with pytest.raises(ModelError, match="format"):
        PrototypeBank.from_state({**state, "format": "something else"})
    with pytest.raises(ModelError, match="newer"):
        PrototypeBank.from_state({**state, "version": 99})
    moved = state["vertices"].copy()
    moved[0, 5] += 0.01
    with pytest.raises(ModelError, match="inconsistent"):
        PrototypeBank.from_state({**state, "vertices": moved})
    with pytest.raises(ModelError, match="inconsistent"):
        PrototypeBank.from_state({k: v for k, v in state.items() if k != "faces"})
    with pytest.raises(ModelError, match="inconsistent"):
        PrototypeBank.from_state({**state, "features": state["features"][:, :10]})


def test_load_missing_or_corrupt_file(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        PrototypeBank.load(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="bad.npz"):
        PrototypeBank.load(bad)


def test_from_sizes_custom_categories():
    b = PrototypeBank.from_sizes({"box": [0.3, 0.2, 0.1], "tube": [0.05, 0.4, 0.05]}, feature_dim=8, n_vertices=300)
    assert b.categories == ("box", "tube")
    np.testing.assert_allclose(b.mean_scales, [np.linalg.norm([0.3, 0.2, 0.1]), np.linalg.norm([0.05, 0.4, 0.05])])
    b2 = PrototypeBank.from_sizes({"box": [3.0, 2.0, 1.0]}, mean_scales={"box": 0.5}, feature_dim=8, n_vertices=300)
    np.testing.assert_allclose(b2.prototypes[0].vertices, b.prototypes[0].vertices, atol=1e-12)
    assert b2.mean_scales[0] == 0.5
    assert 250 <= b.num_vertices[0] <= 400


def test_with_features_and_validation(bank):
    new = np.zeros((6, 1120, 3), np.float32)
    b = bank.with_features(new)
    assert b.feature_dim == 3 and b.prototypes is bank.prototypes
    with pytest.raises(InputError, match="features"):
        bank.with_features(np.zeros((6, 100, 3)))
    with pytest.raises(InputError, match="features"):
        bank.with_features(np.full((6, 1120, 3), np.nan))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: meshify([1.0, 1.0]), "size"),
        (lambda: meshify([1.0, -1.0, 1.0]), "size"),
        (lambda: meshify([1.0, 1.0, 1e-4]), "size"),  # too flat: one sample across z
        (lambda: meshify([1.0, 1.0, 1.0], n_vertices=2), "n_vertices"),
        (lambda: CuboidPrototype.from_size("x", [1.0, 1.0, 1.0], 0.0), "mean_scale"),
        (lambda: CuboidPrototype.from_size("", [1.0, 1.0, 1.0], 1.0), "category"),
        (lambda: PrototypeBank.from_sizes({}), "sizes"),
        (lambda: PrototypeBank.from_sizes({"a": [1, 1, 1]}, mean_scales={"b": 1.0}), "mean_scales"),
        (lambda: PrototypeBank.from_sizes({"a": [1, 1, 1]}, feature_dim=0), "feature_dim"),
        (lambda: PrototypeBank.from_sizes({"a": [1, 1, 1]}, seed=-1), "seed"),
        (lambda: PrototypeBank.from_prototypes([]), "prototypes"),
    ],
)
def test_bad_input_names_argument(call, match):
    with pytest.raises(InputError, match=match):
        call()


def test_prototype_constructor_checks_layout():
    p = CuboidPrototype.from_size("box", [1.0, 2.0, 3.0], 1.0, n_vertices=60)
    v = np.array(p.vertices)
    v[3, 0] += 0.05
    with pytest.raises(InputError, match="vertices"):
        CuboidPrototype("box", v, p.faces, p.grid_shape, 1.0)
    f = np.array(p.faces)
    f[0] = f[0, ::-1]
    with pytest.raises(InputError, match="faces"):
        CuboidPrototype("box", p.vertices, f, p.grid_shape, 1.0)
    with pytest.raises(InputError, match="grid_shape"):
        CuboidPrototype("box", p.vertices, p.faces, (1, 2, 3), 1.0)
    with pytest.raises(InputError, match="prototypes must be in the order"):
        PrototypeBank(("other",), (p,), np.zeros((1, p.num_vertices, 2), np.float32))
    with pytest.raises(InputError, match="unique"):
        PrototypeBank(("box", "box"), (p, p), np.zeros((2, p.num_vertices, 2), np.float32))
