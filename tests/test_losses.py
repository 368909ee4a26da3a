from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lightproto.training.losses import KAPPA, dice_loss, sample_at_cells, vertex_contrastive_loss


def test_sample_at_cells_hits_cell_centres_and_interpolates():
    rng = np.random.default_rng(0)
    f = torch.from_numpy(rng.normal(size=(4, 5, 7))).float()
    cells = torch.tensor([[0.0, 0.0], [6.0, 4.0], [3.0, 2.0], [2.5, 1.0]])
    out = sample_at_cells(f, cells)
    torch.testing.assert_close(out[0], f[:, 0, 0])
    torch.testing.assert_close(out[1], f[:, 4, 6])
    torch.testing.assert_close(out[2], f[:, 2, 3])
    torch.testing.assert_close(out[3], 0.5 * (f[:, 1, 2] + f[:, 1, 3]))


def test_contrastive_loss_matches_explicit_softmax():
    rng = np.random.default_rng(1)
    C, V, D, N = 3, 5, 8, 7
    vf = torch.from_numpy(rng.normal(size=(C, V, D))).float()
    valid = torch.ones(C, V, dtype=torch.bool)
    valid[2, 3:] = False
    feats = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(N, D))).float(), dim=-1)
    cats = torch.from_numpy(rng.integers(0, 2, N))
    verts = torch.from_numpy(rng.integers(0, 5, N))
    loss = vertex_contrastive_loss(feats, cats, verts, vf, valid)
    mem = torch.nn.functional.normalize(vf, dim=-1)
    total = 0.0
    for n in range(N):
        logits = [KAPPA * float(feats[n] @ mem[c, v]) for c in range(C) for v in range(V) if valid[c, v]]
        pos = KAPPA * float(feats[n] @ mem[cats[n], verts[n]])
        total += -(pos - math.log(sum(math.exp(x) for x in logits)))
    assert abs(float(loss) - total / N) < 1e-4


def test_contrastive_loss_gradient_reaches_vertex_features_and_empty_is_zero():
    vf = torch.randn(2, 4, 6, requires_grad=True)
    valid = torch.ones(2, 4, dtype=torch.bool)
    feats = torch.nn.functional.normalize(torch.randn(3, 6), dim=-1)
    loss = vertex_contrastive_loss(feats, torch.tensor([0, 1, 1]), torch.tensor([0, 2, 3]), vf, valid)
    loss.backward()
    assert vf.grad is not None and vf.grad.abs().sum() > 0
    empty = vertex_contrastive_loss(
        feats[:0], torch.tensor([], dtype=torch.long), torch.tensor([], dtype=torch.long), vf, valid
    )
    assert float(empty) == 0.0


def test_dice_loss_known_values():
    g = torch.zeros(1, 2, 2)
    g[0, 0, 0] = 1
    p = torch.zeros(1, 2, 2)
    # (2*0 + 1) / (0 + 1 + 1) = 0.5
    assert abs(float(dice_loss(p, g)) - 0.5) < 1e-7
    assert abs(float(dice_loss(g, g))) < 1e-7


def _dense_loss(feats, cats, target, vf, valid, kappa=KAPPA):
    """The contrastive loss with all logits at once; ``target``: (N,) vertex ids or (N, V) probabilities."""
    C, V, D = vf.shape
    mem = torch.nn.functional.normalize(vf, dim=-1).reshape(C * V, D)
    logits = (kappa * feats @ mem.T).masked_fill(~valid.reshape(1, -1), float("-inf"))
    log_p = torch.log_softmax(logits, dim=1).reshape(-1, C, V)[torch.arange(feats.shape[0]), cats]
    if target.ndim == 1:
        return -log_p[torch.arange(feats.shape[0]), target].mean()
    return -(target * log_p.masked_fill(~valid[cats], 0.0)).sum(1).mean()


def _loss_case(seed=0, C=3, V=9, D=6, N=70):
    g = torch.Generator().manual_seed(seed)
    vf = torch.randn(C, V, D, generator=g, dtype=torch.float64, requires_grad=True)
    valid = torch.ones(C, V, dtype=torch.bool)
    valid[2, 6:] = False
    valid[1, 8] = False
    feats = torch.nn.functional.normalize(torch.randn(N, D, generator=g, dtype=torch.float64), dim=-1)
    cats = torch.randint(0, C, (N,), generator=g)
    verts = torch.randint(0, 6, (N,), generator=g)
    return vf, valid, feats.requires_grad_(), cats, verts


def test_gather_bilinear_equals_grid_sample_per_map_values_and_gradients():
    from lightproto.training.losses import gather_bilinear

    g = torch.Generator().manual_seed(0)
    maps = torch.randn(3, 5, 6, 7, generator=g, dtype=torch.float64, requires_grad=True)
    n = 40
    b = torch.randint(0, 3, (n,), generator=g)
    # Inside, on the last row / column (x = w - 1: the right corner is outside, weight 0) and partly outside.
    cells = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([6.0, 5.0])
    cells[:4] = torch.tensor([[6.0, 5.0], [6.0, 2.5], [-0.5, 1.0], [3.25, 5.5]], dtype=torch.float64)
    weights = torch.randn(n, 5, generator=g, dtype=torch.float64)
    out = gather_bilinear(maps, b, cells)
    ref = torch.stack([sample_at_cells(maps[int(b[i])], cells[i : i + 1])[0] for i in range(n)])
    torch.testing.assert_close(out, ref)
    (g_new,) = torch.autograd.grad((out * weights).sum(), maps)
    (g_ref,) = torch.autograd.grad((ref * weights).sum(), maps)
    torch.testing.assert_close(g_new, g_ref)


def test_gather_cells_reads_whole_cells_of_the_batch():
    from lightproto.training.losses import gather_cells

    maps = torch.randn(2, 3, 4, 5)
    flat = torch.tensor([0, 7, 20 + 19, 20 + 6])
    out = gather_cells(maps, flat)
    for row, k in zip(out, flat.tolist(), strict=True):
        b, r = divmod(k, 20)
        torch.testing.assert_close(row, maps[b, :, r // 5, r % 5])


def test_blocked_loss_equals_dense_logits_values_and_gradients(monkeypatch):
    import lightproto.training.losses as losses

    monkeypatch.setattr(losses, "LOSS_BLOCK_ROWS", 16)  # 70 rows: 5 blocks, the last one partial
    vf, valid, feats, cats, verts = _loss_case()
    new = vertex_contrastive_loss(feats, cats, verts, vf, valid)
    ref = _dense_loss(feats, cats, verts, vf, valid)
    torch.testing.assert_close(new, ref)
    for a, b in zip(torch.autograd.grad(new, (feats, vf)), torch.autograd.grad(ref, (feats, vf)), strict=True):
        torch.testing.assert_close(a, b)


def test_soft_loss_equals_explicit_soft_cross_entropy_and_one_hot_equals_hard(monkeypatch):
    import lightproto.training.losses as losses
    from lightproto.training.losses import soft_contrastive_loss, soft_vertex_targets

    monkeypatch.setattr(losses, "LOSS_BLOCK_ROWS", 32)
    vf, valid, feats, cats, verts = _loss_case(1)
    g = torch.Generator().manual_seed(2)
    vertices = torch.rand(3, 9, 3, generator=g)
    points = torch.rand(feats.shape[0], 3, generator=g)
    q = soft_vertex_targets(points, cats, vertices, valid, 0.2).double()
    new = soft_contrastive_loss(feats, cats, q, vf, valid)
    ref = _dense_loss(feats, cats, q, vf, valid)
    torch.testing.assert_close(new, ref)
    for a, b in zip(torch.autograd.grad(new, (feats, vf)), torch.autograd.grad(ref, (feats, vf)), strict=True):
        torch.testing.assert_close(a, b)
    one_hot = torch.nn.functional.one_hot(verts, 9).double()
    torch.testing.assert_close(soft_contrastive_loss(feats, cats, one_hot, vf, valid),
                               vertex_contrastive_loss(feats, cats, verts, vf, valid))


def test_soft_vertex_targets_are_the_normalised_gaussian_over_the_own_category():
    from lightproto.training.losses import soft_vertex_targets

    rng = np.random.default_rng(3)
    vertices = rng.normal(size=(2, 5, 3))
    valid = np.ones((2, 5), bool)
    valid[1, 3:] = False
    points = rng.normal(size=(4, 3))
    cats = np.array([0, 1, 1, 0])
    sigma = 0.7
    q = soft_vertex_targets(torch.from_numpy(points), torch.from_numpy(cats), torch.from_numpy(vertices),
                            torch.from_numpy(valid), sigma).numpy()
    for n in range(4):
        c = cats[n]
        w = [math.exp(-np.sum((points[n] - vertices[c, k]) ** 2) / (2 * sigma**2)) if valid[c, k] else 0.0
             for k in range(5)]
        np.testing.assert_allclose(q[n], np.array(w) / sum(w), rtol=1e-5, atol=1e-7)


def test_foreground_bce_teaches_an_object_free_image_where_dice_does_not():
    from lightproto.training.losses import dice_loss, foreground_bce_loss

    # an image without objects, 700 of its 6912 cells wrongly predicted as foreground (p = 0.9)
    p = torch.full((1, 72, 96), 0.01)
    p.view(-1)[:700] = 0.9
    p.requires_grad_(True)
    g = torch.zeros(1, 72, 96)
    dice_loss(p, g).backward()
    dice_grad = float(p.grad.view(-1)[0])
    p.grad = None
    foreground_bce_loss(p, g).backward()
    bce_grad = float(p.grad.view(-1)[0])
    assert 0 < dice_grad < 3e-6  # 1 / (sum p + 1) ** 2 = 1 / 700.7 ** 2
    assert bce_grad == pytest.approx(1 / (0.1 * 6912), rel=1e-4)  # d/dp of -log(1 - p), mean over cells
    # and a correct map costs (almost) nothing
    assert float(foreground_bce_loss(torch.full((1, 4, 4), 1e-6), torch.zeros(1, 4, 4))) < 1e-5

