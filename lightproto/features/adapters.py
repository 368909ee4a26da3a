"""AdaptFormer adapters for a frozen ViT (PAPER_NOTES B.2).

One adapter per transformer block runs parallel to the block's MLP and reads the
post-attention tokens ``x``::

    x <- x + ls1(attn(norm1(x)))
    x <- x + ls2(mlp(norm2(x))) + scale * up(dropout(GELU(down(LN(x)))))

with its own LayerNorm (eps 1e-6, separate from ``norm2``), ``down = Linear(D, rank)``
(PyTorch's default kaiming-uniform(a=sqrt 5) weight, zero bias) and
``up = Linear(rank, D)`` with zero weight and bias, so that at initialisation every block
and the whole ViT compute exactly what the frozen backbone computes. The official
code's rank is 128, scale (lambda) 1.0 and dropout 0.0; AdaptFormer's own default scale
is 0.1.

References:
    Chen et al., "AdaptFormer: Adapting Vision Transformers for Scalable Visual
    Recognition", NeurIPS 2022, arXiv:2205.13535.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..validation import check_range

__all__ = ["AdapterOptions", "Adapter", "make_adapters"]


@dataclass(frozen=True)
class AdapterOptions:
    """AdaptFormer adapter settings.

    Attributes:
        rank: bottleneck width; 0 builds no adapters (official code: 128).
        scale: lambda, the factor on the adapter output (official code: 1.0).
        dropout: dropout between the GELU and the up-projection (official code: 0.0).
    """

    rank: int = 128
    scale: float = 1.0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        check_range("rank", self.rank, 0, None, integer=True)
        check_range("scale", self.scale)
        check_range("dropout", self.dropout, 0.0, 1.0, high_open=True)


class Adapter(nn.Module):
    """``scale * up(dropout(GELU(down(LN(x)))))``, zero at initialisation.

    Args:
        dim: token width D.
        rank: bottleneck width.
        scale: lambda.
        dropout: dropout probability.

    Example:
        >>> a = Adapter(8, 4)
        >>> bool((a(torch.randn(2, 5, 8)) == 0).all())
        True
    """

    def __init__(self, dim: int, rank: int, scale: float = 1.0, dropout: float = 0.0) -> None:
        super().__init__()
        self.scale = float(scale)
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.down = nn.Linear(dim, rank)
        self.act = nn.GELU()
        self.dropout = nn.Dropout(dropout)
        self.up = nn.Linear(rank, dim)
        nn.init.zeros_(self.down.bias)
        nn.init.zeros_(self.up.weight)
        nn.init.zeros_(self.up.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, D) -> (B, N, D) adapter contribution."""
        return self.scale * self.up(self.dropout(self.act(self.down(self.norm(x)))))


def make_adapters(dim: int, depth: int, options: AdapterOptions) -> nn.ModuleList | None:
    """One :class:`Adapter` per block, or None when ``options.rank == 0``."""
    if options.rank == 0:
        return None
    return nn.ModuleList([Adapter(dim, options.rank, options.scale, options.dropout) for _ in range(depth)])
