from __future__ import annotations

import numpy as np
import pytest
import torch

from lightproto.errors import InputError
from lightproto.geometry import cell_centers
from lightproto.matching import MatchOptions, match_category, match_features, nearest_vertices


def _unit(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    return x / x.norm(dim=dim, keepdim=True)


def _bank(rng: np.random.Generator, C: int = 3, V: int = 20, D: int = 16):
    vf = _unit(torch.from_numpy(rng.normal(size=(C, V, D))).float())
    valid = torch.ones(C, V, dtype=torch.bool)
    valid[0, 15:] = False  # padded slots of category 0
    verts = torch.from_numpy(rng.uniform(-0.5, 0.5, size=(C, V, 3))).float()
    return vf, valid, verts


@pytest.mark.parametrize("chunk_cells", [1, 64, 300, 4096])  # one row, a partial last chunk, exact, larger
def test_nearest_vertices_matches_brute_force_and_masks_padding(chunk_cells):
    rng = np.random.default_rng(0)
    vf, valid, _ = _bank(rng)
    feats = _unit(torch.from_numpy(rng.normal(size=(300, 16))).float())
    # Make some rows identical to a padded slot: they must not match it.
    feats[:5] = vf[0, 17]
    s, c, v = nearest_vertices(feats, vf, valid, chunk_cells=chunk_cells)
    for p in range(feats.shape[0]):  # Python double loop reference
        best = (-np.inf, -1, -1)
        for ci in range(vf.shape[0]):
            for vi in range(vf.shape[1]):
                if valid[ci, vi]:
                    sim = float(feats[p] @ vf[ci, vi])
                    if sim > best[0]:
                        best = (sim, ci, vi)
        assert (int(c[p]), int(v[p])) == best[1:]
        assert float(s[p]) == pytest.approx(best[0], abs=1e-5)
    assert not ((c[:5] == 0) & (v[:5] >= 15)).any()


def test_match_features_thresholds_and_alignment():
    rng = np.random.default_rng(1)
    vf, valid, verts = _bank(rng)
    h, w = 6, 8
    truth_c = rng.integers(0, 3, size=(h, w))
    truth_v = rng.integers(0, 15, size=(h, w))
    mean = vf[truth_c, truth_v].permute(2, 0, 1).contiguous()  # exact matches
    inst = vf[truth_c, (truth_v + 1) % 15].permute(2, 0, 1).contiguous()
    fg = torch.zeros(h, w)
    fg[:, : w // 2] = 0.9
    pix = cell_centers(h, w, 4)
    out = match_features(mean, inst, fg, fg, vf, valid, verts, pix, MatchOptions(chunk_cells=7))
    total = sum(len(m) for m in out)
    assert total == h * (w // 2)  # background half rejected by t1
    for m in out:
        r, cc = m.cells[:, 0], m.cells[:, 1]
        assert (truth_c[r, cc] == m.category_id).all()
        np.testing.assert_array_equal(m.vertex_ids, truth_v[r, cc])
        np.testing.assert_allclose(m.points2d, pix[r, cc])
        np.testing.assert_allclose(m.points3d, verts[m.category_id, truth_v[r, cc]].double().numpy())
        np.testing.assert_allclose(
            m.points3d_instance, verts[m.category_id, (truth_v[r, cc] + 1) % 15].double().numpy()
        )
        assert m.instance_valid.all()
        assert len(m.correspondences()) == len(m)


def test_match_features_similarity_threshold_and_no_fg():
    rng = np.random.default_rng(2)
    vf, valid, verts = _bank(rng)
    h, w = 4, 4
    noise = _unit(torch.from_numpy(rng.normal(size=(16, h, w))).float(), dim=0)
    out = match_features(noise, noise, None, None, vf, valid, verts, cell_centers(h, w, 1),
                         MatchOptions(similarity_threshold=0.99))
    assert out == []


def test_match_features_rejects_bad_shapes():
    rng = np.random.default_rng(3)
    vf, valid, verts = _bank(rng)
    with pytest.raises(InputError, match="mean"):
        match_features(torch.zeros(16, 4), torch.zeros(16, 4), None, None, vf, valid, verts, np.zeros((4, 4, 2)))
    with pytest.raises(InputError, match="pixels"):
        match_features(torch.zeros(16, 4, 4), torch.zeros(16, 4, 4), None, None, vf, valid, verts, np.zeros((3, 4, 2)))
    with pytest.raises(InputError, match="fg_threshold"):
        MatchOptions(fg_threshold=2.0)


def test_category_matches_select_and_instance_correspondences():
    from lightproto.matching import CategoryMatches

    n = 5
    rng = np.random.default_rng(0)
    m = CategoryMatches(2, rng.normal(size=(n, 2)), np.arange(2 * n).reshape(n, 2), rng.normal(size=(n, 3)),
                        np.arange(n), np.linspace(0, 1, n), rng.normal(size=(n, 3)), np.linspace(1, 0, n),
                        np.array([True, False, True, True, False]))
    keep = np.array([True, True, False, False, True])
    s = m.select(keep)
    assert len(s) == 3 and s.category_id == 2
    np.testing.assert_array_equal(s.cells, m.cells[keep])
    np.testing.assert_array_equal(s.points3d_instance, m.points3d_instance[keep])
    c = m.instance_correspondences()
    np.testing.assert_array_equal(c.points3d, m.points3d_instance[m.instance_valid])
    np.testing.assert_array_equal(c.scores, m.scores_instance[m.instance_valid])


def test_nearest_vertices_accepts_inputs_that_require_grad():
    rng = np.random.default_rng(3)
    vf, valid, _ = _bank(rng)
    feats = _unit(torch.from_numpy(rng.normal(size=(10, 16))).float()).requires_grad_(True)
    s, c, v = nearest_vertices(feats, vf.clone().requires_grad_(True), valid, chunk_cells=4)
    # The same chunking on both sides: the same matrix products in one process give the same bits on any
    # CPU (a different chunk size may take another BLAS kernel path, whose sums round differently).
    ref = nearest_vertices(feats.detach(), vf, valid, chunk_cells=4)
    assert torch.equal(c, ref[1]) and torch.equal(v, ref[2]) and torch.equal(s, ref[0])
    default_chunks = nearest_vertices(feats.detach(), vf, valid)
    torch.testing.assert_close(s, default_chunks[0], rtol=0, atol=1e-6)
    assert not s.requires_grad


def _brute_nearest(feats: torch.Tensor, vf: torch.Tensor, valid: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Best valid vertex of one category per row, by a loop over the vertices."""
    sims = np.full((feats.shape[0], vf.shape[0]), -np.inf)
    for v in range(vf.shape[0]):
        if valid[v]:
            sims[:, v] = (feats @ vf[v]).numpy()
    return sims.max(axis=1), sims.argmax(axis=1)


@pytest.mark.parametrize("category", [0, 2])  # category 0 has padded slots
def test_match_category_matches_a_brute_force_within_the_category(category):
    rng = np.random.default_rng(5)
    vf, valid, verts = _bank(rng)
    h, w, D = 7, 9, 16
    # Cells hold another category's vertex plus noise: their best vertex overall is not of `category`.
    other = (category + 1) % 3
    mean = _unit(vf[other, rng.integers(0, 15, size=(h, w))] + 0.1 * torch.from_numpy(rng.normal(size=(h, w, D))).float())
    inst = _unit(torch.from_numpy(rng.normal(size=(h, w, D))).float() + vf[category, 3])
    mean, inst = mean.permute(2, 0, 1).contiguous(), inst.permute(2, 0, 1).contiguous()
    fg_m = torch.from_numpy(rng.uniform(size=(h, w))).float()
    fg_i = torch.from_numpy(rng.uniform(size=(h, w))).float()
    region = rng.uniform(size=(h, w)) < 0.6
    pix = cell_centers(h, w, 4)
    opts = MatchOptions(fg_threshold=0.3, similarity_threshold=0.0, instance_similarity_threshold=0.2, chunk_cells=5)
    m = match_category(mean, inst, fg_m, fg_i, vf, valid, verts, pix, category, region, opts)
    assert m is not None and m.category_id == category
    # The reference: every cell of the region on the foreground, nearest vertex of `category` by a loop.
    r, c = np.nonzero(region & (fg_m.numpy() > 0.3))
    s, v = _brute_nearest(mean[:, r, c].T, vf[category], valid[category])
    keep = s > 0.0
    r, c, s, v = r[keep], c[keep], s[keep], v[keep]
    np.testing.assert_array_equal(m.cells, np.stack([r, c], axis=1))
    np.testing.assert_array_equal(m.vertex_ids, v)
    np.testing.assert_allclose(m.scores, s, atol=1e-6)
    np.testing.assert_allclose(m.points2d, pix[r, c])
    np.testing.assert_allclose(m.points3d, verts[category, v].double().numpy())
    s_i, v_i = _brute_nearest(inst[:, r, c].T, vf[category], valid[category])
    np.testing.assert_allclose(m.points3d_instance, verts[category, v_i].double().numpy())
    np.testing.assert_array_equal(m.instance_valid, (fg_i.numpy()[r, c] > 0.3) & (s_i > 0.2))
    # match_features puts none of these cells in `category`: the region's label is what moves them.
    assert all(mm.category_id != category for mm in match_features(mean, inst, fg_m, fg_i, vf, valid, verts, pix, opts))


def test_match_category_empty_region_none_and_bad_input():
    rng = np.random.default_rng(6)
    vf, valid, verts = _bank(rng)
    h, w = 4, 5
    feats = _unit(torch.from_numpy(rng.normal(size=(16, h, w))).float(), dim=0)
    pix = cell_centers(h, w, 4)
    empty = np.zeros((h, w), bool)
    assert match_category(feats, feats, None, None, vf, valid, verts, pix, 1, empty) is None
    strict = MatchOptions(similarity_threshold=0.999)
    assert match_category(feats, feats, None, None, vf, valid, verts, pix, 1, ~empty, strict) is None
    with pytest.raises(InputError, match="region"):
        match_category(feats, feats, None, None, vf, valid, verts, pix, 1, np.ones((h, w + 1), bool))
    with pytest.raises(InputError, match="region"):
        match_category(feats, feats, None, None, vf, valid, verts, pix, 1, np.ones((h, w)))
    with pytest.raises(InputError, match="category"):
        match_category(feats, feats, None, None, vf, valid, verts, pix, 3, ~empty)
