"""Training losses: the vMF contrastive loss on prototype vertices and the dice loss.

Both follow the official code (shared/PAPER_NOTES.md C.2, C.3): the contrastive loss
is a softmax cross-entropy with logit scale ``kappa = 1 / 0.07`` over every vertex slot of
every category (padded slots excluded), averaged over all rows of the batch; the dice
loss uses the literal +1 smoothing.

The rows of the contrastive loss are features read off the batch's maps, either at the
projections of visible vertices (the paper: :func:`gather_bilinear`, one batched bilinear
gather for the whole batch) or at the map cells themselves (dense cell targets:
:func:`gather_cells`). A row's target is one vertex (:func:`vertex_contrastive_loss`) or
a distribution over its category's vertices (:func:`soft_vertex_targets`,
:func:`soft_contrastive_loss`).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
import torch.nn.functional as F

__all__ = [
    "sample_at_cells",
    "gather_bilinear",
    "gather_cells",
    "vertex_contrastive_loss",
    "soft_vertex_targets",
    "soft_contrastive_loss",
    "dice_loss",
    "foreground_bce_loss",
    "KAPPA",
]

#: Logit scale of the vMF contrastive loss (1 / 0.07; PAPER_NOTES C.2).
KAPPA = 1.0 / 0.07


def sample_at_cells(features: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample a feature map at continuous cell coordinates.

    Cell (i, j) is at coordinates (x = j, y = i), so ``align_corners=True`` with
    ``2 x / (w - 1) - 1`` hits cell centres exactly (PAPER_NOTES C.1).

    Args:
        features: (D, h, w) float map.
        cells: (N, 2) float coordinates (x, y) in cells.

    Returns:
        (N, D) sampled features (zeros outside the map).

    Example:
        >>> f = torch.arange(6.0).reshape(1, 2, 3)
        >>> sample_at_cells(f, torch.tensor([[2.0, 1.0], [0.5, 0.0]])).flatten().tolist()
        [5.0, 0.5]
    """
    D, h, w = features.shape
    gx = 2.0 * cells[:, 0] / max(w - 1, 1) - 1.0
    gy = 2.0 * cells[:, 1] / max(h - 1, 1) - 1.0
    grid = torch.stack([gx, gy], dim=-1).reshape(1, 1, -1, 2).to(features.dtype)
    out = F.grid_sample(features[None], grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out[0, :, 0].T


def _cell_rows(maps: torch.Tensor) -> torch.Tensor:
    """(B, D, h, w) maps -> (B * h * w, D) rows, row ``(b * h + i) * w + j`` = cell (i, j) of map b.

    One channels-last copy per batch: its backward is one (B, D, h, w) gradient, however many
    rows are read (each ``grid_sample`` call back-propagates a zero-filled gradient of its whole map).
    """
    return maps.permute(0, 2, 3, 1).reshape(-1, maps.shape[1])


def gather_bilinear(maps: torch.Tensor, batch_index: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample a batch of feature maps at continuous cell coordinates, in one gather.

    The same values and gradients as :func:`sample_at_cells` on each row's own map
    (``grid_sample``, ``align_corners=True``, zero padding: a corner outside the map
    contributes 0), for all rows of all maps at once.

    Args:
        maps: (B, D, h, w) float maps.
        batch_index: (N,) int64, the map of each row, in [0, B).
        cells: (N, 2) float coordinates (x, y) in cells (cell (i, j) is at x = j, y = i).

    Returns:
        (N, D) sampled features, differentiable with respect to ``maps``.

    Example:
        >>> f = torch.arange(12.0).reshape(2, 1, 2, 3)
        >>> gather_bilinear(f, torch.tensor([0, 1]), torch.tensor([[2.0, 1.0], [0.5, 0.0]])).flatten().tolist()
        [5.0, 6.5]
    """
    B, D, h, w = maps.shape
    if cells.shape[0] == 0:
        return maps.new_zeros((0, D))
    xy = cells.to(torch.float64)
    x0 = torch.floor(xy[:, 0])
    y0 = torch.floor(xy[:, 1])
    fx = (xy[:, 0] - x0).to(maps.dtype)
    fy = (xy[:, 1] - y0).to(maps.dtype)
    x0l, y0l = x0.long(), y0.long()
    xs = torch.stack([x0l, x0l + 1, x0l, x0l + 1], dim=1)  # (N, 4) corners: (x0,y0) (x1,y0) (x0,y1) (x1,y1)
    ys = torch.stack([y0l, y0l, y0l + 1, y0l + 1], dim=1)
    weights = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], dim=1)
    inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    weights = weights * inside.to(maps.dtype)
    flat = (batch_index.long()[:, None] * h + ys.clamp(0, h - 1)) * w + xs.clamp(0, w - 1)
    return F.embedding_bag(flat, _cell_rows(maps), per_sample_weights=weights, mode="sum")


def gather_cells(maps: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
    """Features of whole cells of a batch of maps, in one gather.

    Args:
        maps: (B, D, h, w) float maps.
        flat_index: (N,) int64 cell indices ``(b * h + i) * w + j`` into the batch.

    Returns:
        (N, D) features, differentiable with respect to ``maps``.

    Example:
        >>> f = torch.arange(12.0).reshape(2, 1, 2, 3)
        >>> gather_cells(f, torch.tensor([5, 6])).flatten().tolist()
        [5.0, 6.0]
    """
    return _cell_rows(maps).index_select(0, flat_index.long())


#: Rows per block of the contrastive loss: one (block, C * V) logit buffer is reused for all
#: blocks, in the forward and the backward pass. Dense logits of a batch (7k rows x 6.7k slots,
#: 190 MB, and as much again for the softmax and its gradient) are fresh allocations each step,
#: and their page faults cost as much CPU time as the products themselves.
LOSS_BLOCK_ROWS = 1024


def _memory_and_penalty(
    vertex_features: torch.Tensor, valid: torch.Tensor, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """(C * V, D) unit vertex features, the (C * V,) logit penalty (-inf on padded slots) and V."""
    C, V, D = vertex_features.shape
    memory = F.normalize(vertex_features, dim=-1).reshape(C * V, D).to(dtype)
    penalty = torch.zeros(C * V, dtype=dtype, device=vertex_features.device)
    penalty = penalty.masked_fill(~valid.reshape(-1), float("-inf"))
    return memory, penalty, V


def _block_logits(
    f: torch.Tensor, memory: torch.Tensor, penalty: torch.Tensor, kappa: float
) -> Iterator[tuple[int, int, torch.Tensor]]:
    """``(lo, hi, z)`` per block of :data:`LOSS_BLOCK_ROWS` rows: ``z = kappa f[lo:hi] M^T + penalty``.

    Every block's logits are written into one reused buffer: ``z`` is valid (and may be
    changed in place) until the next block is drawn.
    """
    N = f.shape[0]
    buf = torch.empty(min(LOSS_BLOCK_ROWS, N), memory.shape[0], dtype=f.dtype, device=f.device)
    for lo in range(0, N, LOSS_BLOCK_ROWS):
        hi = min(lo + LOSS_BLOCK_ROWS, N)
        z = buf[: hi - lo]
        torch.mm(f[lo:hi], memory.T, out=z)
        yield lo, hi, z.mul_(kappa).add_(penalty)


def _rows_by_category(category_ids: torch.Tensor) -> Iterator[tuple[int, torch.Tensor]]:
    """``(c, rows)`` for each category present: the (n_c,) int64 indices of its rows, in order."""
    for c in torch.unique(category_ids).tolist():
        yield c, torch.nonzero(category_ids == c).flatten()


class _BlockedContrastive(torch.autograd.Function):
    """Mean softmax cross-entropy ``logsumexp(kappa f M^T + penalty) - kappa f . t`` over rows, in blocks.

    ``t`` is the row's target in memory space: its vertex's row of ``M`` (hard) or the
    target-weighted sum of its category's rows (soft). The backward pass recomputes each
    block's logits instead of storing them (a row's logit gradient is ``softmax - target``).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, f: torch.Tensor, memory: torch.Tensor, penalty: torch.Tensor, kappa: float,
        category_ids: torch.Tensor, vertex_ids: torch.Tensor | None, target_probs: torch.Tensor | None, V: int,
    ) -> torch.Tensor:
        lse = torch.empty(f.shape[0], dtype=f.dtype, device=f.device)
        for lo, hi, z in _block_logits(f, memory, penalty, kappa):
            m = z.max(dim=1).values
            lse[lo:hi] = m + z.sub_(m[:, None]).exp_().sum(dim=1).log_()
        target = _target_rows(memory, category_ids, vertex_ids, target_probs, V)
        tgt = vertex_ids if vertex_ids is not None else target_probs
        ctx.save_for_backward(f, memory, penalty, category_ids, lse, tgt)
        ctx.kappa, ctx.V, ctx.hard = kappa, V, vertex_ids is not None
        return (lse - kappa * (f * target).sum(dim=1)).mean()

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[Any, ...]:  # type: ignore[override]
        f, memory, penalty, category_ids, lse, tgt = ctx.saved_tensors
        kappa, V = ctx.kappa, ctx.V
        N = f.shape[0]
        grad_f = torch.empty_like(f)
        grad_memory = torch.zeros_like(memory)
        for lo, hi, z in _block_logits(f, memory, penalty, kappa):
            p = z.sub_(lse[lo:hi, None]).exp_()  # softmax
            rows = torch.arange(hi - lo, device=f.device)
            if ctx.hard:
                p[rows, category_ids[lo:hi] * V + tgt[lo:hi]] -= 1.0
            else:
                p.view(hi - lo, -1, V)[rows, category_ids[lo:hi]] -= tgt[lo:hi].to(p.dtype)
            p.mul_(grad * (kappa / N))  # d loss / d (f M^T)
            torch.mm(p, memory, out=grad_f[lo:hi])
            grad_memory.addmm_(p.T, f[lo:hi])
        return grad_f, grad_memory, None, None, None, None, None, None


def _target_rows(memory: torch.Tensor, category_ids: torch.Tensor, vertex_ids: torch.Tensor | None,
                 target_probs: torch.Tensor | None, V: int) -> torch.Tensor:
    """(N, D) target of each row in memory space: its vertex's row, or its target-weighted category rows."""
    if vertex_ids is not None:
        return memory[category_ids * V + vertex_ids]
    assert target_probs is not None
    out = torch.empty(category_ids.shape[0], memory.shape[1], dtype=memory.dtype, device=memory.device)
    for c, rows in _rows_by_category(category_ids):
        out[rows] = target_probs[rows].to(memory.dtype) @ memory[c * V : (c + 1) * V]
    return out


def _contrastive(
    pixel_features: torch.Tensor, category_ids: torch.Tensor, vertex_ids: torch.Tensor | None,
    target_probs: torch.Tensor | None, vertex_features: torch.Tensor, valid: torch.Tensor, kappa: float,
) -> torch.Tensor:
    """The blocked loss with a hard (``vertex_ids``) or soft (``target_probs``) target; 0 without rows."""
    if pixel_features.shape[0] == 0:
        return vertex_features.sum() * 0.0  # still differentiable, so that backward() works on any batch
    memory, penalty, V = _memory_and_penalty(vertex_features, valid, pixel_features.dtype)
    return _BlockedContrastive.apply(pixel_features, memory, penalty, float(kappa), category_ids.long(), vertex_ids,
                                     target_probs, V)


def vertex_contrastive_loss(
    pixel_features: torch.Tensor,
    category_ids: torch.Tensor,
    vertex_ids: torch.Tensor,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    kappa: float = KAPPA,
) -> torch.Tensor:
    """Softmax cross-entropy of sampled pixel features against all vertex features.

    ``logits = kappa * f @ normalize(vertex_features)^T`` over every slot of every
    category (padded slots -inf), the target the row's own vertex, averaged over rows
    (what ``F.cross_entropy`` gives), computed in blocks of :data:`LOSS_BLOCK_ROWS` rows.

    Args:
        pixel_features: (N, D) features sampled where the N visible vertices project.
        category_ids: (N,) int64 category of each row.
        vertex_ids: (N,) int64 vertex slot of each row within its category.
        vertex_features: (C, V, D) learnable vertex features (normalised here).
        valid: (C, V) bool, False for padded slots (their logits are -inf).
        kappa: logit scale.

    Returns:
        Scalar mean loss over the N rows (0 when N == 0, still differentiable).
    """
    return _contrastive(pixel_features, category_ids, vertex_ids.long(), None, vertex_features, valid, kappa)


def soft_vertex_targets(
    points: torch.Tensor,
    category_ids: torch.Tensor,
    vertices: torch.Tensor,
    valid: torch.Tensor,
    sigma: float,
) -> torch.Tensor:
    """Gaussian target distributions over each row's own category's vertices.

    ``q_k ∝ exp(-|p - v_k|^2 / (2 sigma^2))`` over the valid vertices ``v_k`` of the row's
    category (padded slots get 0), normalised to sum to 1.

    Args:
        points: (N, 3) float points in the prototype frame (unit box diagonal).
        category_ids: (N,) int64 category of each row.
        vertices: (C, V, 3) float prototype vertices in the same frame.
        valid: (C, V) bool, False for padded slots.
        sigma: the Gaussian's standard deviation, in the frame's unit (a fraction of the diagonal).

    Returns:
        (N, V) float32, rows summing to 1 (no gradient).

    Example:
        >>> v = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
        >>> ok = torch.ones(1, 2, dtype=torch.bool)
        >>> soft_vertex_targets(torch.tensor([[0.5, 0, 0]]), torch.tensor([0]), v, ok, 0.1).tolist()
        [[0.5, 0.5]]
    """
    with torch.no_grad():
        cats = category_ids.long()
        p = points.to(torch.float32)
        out = torch.empty(p.shape[0], vertices.shape[1], dtype=torch.float32, device=p.device)
        for c, rows in _rows_by_category(cats):  # |p|^2 + |v|^2 - 2 p.v, one product (no (N, V, 3) tensor)
            v = vertices[c].to(torch.float32)
            d2 = torch.addmm(v.square().sum(1)[None], p[rows], v.T, alpha=-2.0).add_(p[rows].square().sum(1)[:, None])
            logits = d2.clamp_(min=0.0).mul_(-0.5 / float(sigma) ** 2).masked_fill_(~valid[c][None], float("-inf"))
            out[rows] = torch.softmax(logits, dim=1)
        return out


def soft_contrastive_loss(
    pixel_features: torch.Tensor,
    category_ids: torch.Tensor,
    target_probs: torch.Tensor,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    kappa: float = KAPPA,
) -> torch.Tensor:
    """Cross-entropy of sampled pixel features against a target distribution over vertices.

    The logits are those of :func:`vertex_contrastive_loss` (every vertex slot of every
    category, padded slots excluded); the target puts ``target_probs`` on the row's own
    category's slots and 0 elsewhere. A one-hot ``target_probs`` gives exactly
    :func:`vertex_contrastive_loss`.

    Args:
        pixel_features: (N, D) features of the rows.
        category_ids: (N,) int64 category of each row.
        target_probs: (N, V) float target over the row's category's slots (rows sum to 1,
            0 on padded slots), e.g. from :func:`soft_vertex_targets`.
        vertex_features: (C, V, D) learnable vertex features (normalised here).
        valid: (C, V) bool, False for padded slots.
        kappa: logit scale.

    Returns:
        Scalar mean loss over the N rows (0 when N == 0, still differentiable).
    """
    return _contrastive(pixel_features, category_ids, None, target_probs.detach(), vertex_features, valid, kappa)


def dice_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Dice loss ``1 - (2 sum(p g) + 1) / (sum(p) + sum(g) + 1)`` per image, batch mean.

    Args:
        pred: (B, h, w) foreground in [0, 1].
        target: (B, h, w) {0, 1} mask.

    Example:
        >>> m = torch.ones(1, 2, 2)
        >>> float(dice_loss(m, m))
        0.0
    """
    p = pred.flatten(1)
    g = target.flatten(1).to(p.dtype)
    num = 2.0 * (p * g).sum(1) + 1.0
    den = p.sum(1) + g.sum(1) + 1.0
    return (1.0 - num / den).mean()


def foreground_bce_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-cell binary cross-entropy of foreground maps, mean over all cells of the batch.

    The dice loss alone barely teaches the foreground heads on an image without objects: there
    it is ``1 - 1 / (sum(p) + 1)``, whose gradient ``1 / (sum(p) + 1) ** 2`` per cell vanishes
    exactly when much of the image is wrongly predicted foreground (2e-6 per cell at 700 cells).
    The cross-entropy's gradient per cell does not depend on the rest of the image.

    Args:
        pred: (B, h, w) foreground in [0, 1] (sigmoid outputs).
        target: (B, h, w) {0, 1} mask.

    Returns:
        scalar tensor, nats per cell (``log`` terms clamped at -100, as torch's BCE does).

    Example:
        >>> p = torch.tensor([[[0.5, 0.5]]])
        >>> round(float(foreground_bce_loss(p, torch.tensor([[[1.0, 0.0]]]))), 6)  # ln 2
        0.693147
    """
    return F.binary_cross_entropy(pred, target.to(pred.dtype))
