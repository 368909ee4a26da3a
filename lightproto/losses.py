"""Training losses: the vMF contrastive loss on prototype vertices and the dice loss.

Both follow the official code (shared/PAPER_NOTES.md C.2, C.3): the contrastive loss
is a softmax cross-entropy with logit scale ``kappa = 1 / 0.07`` over every vertex slot of
every category (padded slots excluded), averaged over all visible vertices of the batch;
the dice loss uses the literal +1 smoothing.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["sample_at_cells", "vertex_contrastive_loss", "dice_loss", "KAPPA"]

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


def vertex_contrastive_loss(
    pixel_features: torch.Tensor,
    category_ids: torch.Tensor,
    vertex_ids: torch.Tensor,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    kappa: float = KAPPA,
) -> torch.Tensor:
    """Softmax cross-entropy of sampled pixel features against all vertex features.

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
    if pixel_features.shape[0] == 0:
        return vertex_features.sum() * 0.0
    C, V, D = vertex_features.shape
    memory = F.normalize(vertex_features, dim=-1).reshape(C * V, D)
    logits = kappa * (pixel_features @ memory.T)
    logits = logits.masked_fill(~valid.reshape(1, C * V), float("-inf"))
    target = category_ids * V + vertex_ids
    return F.cross_entropy(logits, target)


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
