"""The training losses, kept importable here: their home is :mod:`lightproto.training.losses`."""

from __future__ import annotations

from .training.losses import (
    KAPPA,
    LOSS_BLOCK_ROWS,
    dice_loss,
    foreground_bce_loss,
    gather_bilinear,
    gather_cells,
    sample_at_cells,
    soft_contrastive_loss,
    soft_vertex_targets,
    vertex_contrastive_loss,
)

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
    "LOSS_BLOCK_ROWS",
]
