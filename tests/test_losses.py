from __future__ import annotations

import math

import numpy as np
import torch

from lightproto.losses import KAPPA, dice_loss, sample_at_cells, vertex_contrastive_loss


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
