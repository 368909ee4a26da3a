"""The geometric feature decoder of the paper (PAPER_NOTES B.3, B.4), sizes configurable.

Input: the ViT's patch-token map ``(B, C, h_t, w_t)`` (stride = patch size) and its CLS
token ``(B, C)``. The token map is resampled to every level stride (coarse to fine,
official: 12, 6, 3 relative to the image) with :func:`~lightproto.features.base.resample_cells`
(the official code resamples the *same* final-layer map with nearest interpolation; it
is not a multi-layer FPN).

* **Input 1x1 convs**, separate for the mean (``m``) and instance (``i``) branch: level 0
  ``Conv1x1(C -> d)`` with bias; levels >= 1 ``Conv1x1`` without bias + GroupNorm (the 1x1
  conv runs before the resampling, which is exactly equivalent and cheaper).
* **Level 0, dual transformer**: ``in_proj = Conv1x1(2d -> d)`` on the concatenated
  branches, a shared post-norm encoder, then two decoders (separate weights) whose
  targets are the branch tokens and whose memory is the encoder output; sine positional
  encoding (DETR, ``normalize=True``, scale 2 pi, temperature 1e4) added to queries and
  keys. After every decoder layer a foreground-token cross-attention layer updates that
  branch's token; a final LayerNorm closes each decoder.
* **Levels**: ``y = out_conv[l](in_conv[l](x_l) + up(y))`` with ``out_conv[l]`` = Conv3x3 + GN
  + ReLU shared by both branches; ``up`` is bilinear (the paper) or nearest (the
  official code), cell-centre exact. After each level's ``out_conv`` the branch token
  cross-attends to ``y + pos``.
* **Foreground tokens** start, for both branches, from one ``Linear(C -> d)`` of the CLS
  token. The foreground map of a branch is the last level's cross-attention weights
  (softmax over cells, averaged over heads), min-max normalised per image.
  The official code takes these weights from PyTorch's attention call, which in
  training includes attention dropout (PAPER_NOTES B.4 quirk); here they are recomputed
  without dropout.
* **Output**: ``out_proj = Conv1x1(d -> D)`` shared by both branches (the backend
  unit-normalises per cell).

Initialisation as the official code: convs c2_xavier_fill (kaiming-uniform a=1, zero
bias), every parameter of dim > 1 in the dual transformer xavier-uniform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError
from ..validation import check_choice, check_range
from .base import group_norm, minmax_normalize, resample_cells

__all__ = [
    "DecoderOptions",
    "DECODER_PRESETS",
    "GeometricDecoder",
    "DecoderOutput",
    "sine_position_encoding",
]


@dataclass(frozen=True)
class DecoderOptions:
    """Sizes of the geometric decoder (defaults: the official code, PAPER_NOTES 0 and B.4).

    Attributes:
        dim: hidden width d of every level and transformer layer (official 256).
        num_heads: attention heads of all attention layers (official 4).
        enc_layers: shared encoder layers (official 6).
        dec_layers: layers of each of the two decoders (official 6).
        ffn_dim: FFN width of the encoder/decoder layers (official 512).
        dropout: dropout of the encoder/decoder layers (official 0.2).
        fg_ffn_dim: FFN width of the foreground cross-attention layers (official 2048).
        fg_dropout: dropout of the foreground cross-attention layers (official 0.1).
        level_strides: strides of the levels relative to the backend input, coarse to
            fine, strictly decreasing; the last one is the output stride (official
            (12, 6, 3) relative to the 480 x 640 image).
        upsample: "bilinear" (the paper) or "nearest" (the official code) between levels.
        token_resample: "bilinear" or "nearest" (the official code) from tokens to levels.
        gn_groups: GroupNorm groups, at most (``gcd(dim, gn_groups)`` are used; official 32).
    """

    dim: int = 256
    num_heads: int = 4
    enc_layers: int = 6
    dec_layers: int = 6
    ffn_dim: int = 512
    dropout: float = 0.2
    fg_ffn_dim: int = 2048
    fg_dropout: float = 0.1
    level_strides: tuple[int, ...] = (12, 6, 3)
    upsample: str = "bilinear"
    token_resample: str = "bilinear"
    gn_groups: int = 32

    def __post_init__(self) -> None:
        for name in ("dim", "num_heads", "ffn_dim", "fg_ffn_dim", "gn_groups"):
            check_range(name, getattr(self, name), 1, None, integer=True)
        for name in ("enc_layers", "dec_layers"):
            check_range(name, getattr(self, name), 0, None, integer=True)
        for name in ("dropout", "fg_dropout"):
            check_range(name, getattr(self, name), 0.0, 1.0, high_open=True)
        if self.dim % self.num_heads:
            raise InputError(f"dim must be divisible by num_heads={self.num_heads}, got {self.dim}")
        if self.dim % 4:
            raise InputError(f"dim must be divisible by 4 (sine positional encoding), got {self.dim}")
        s = tuple(self.level_strides)
        if not s or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in s):
            raise InputError(f"level_strides must be a non-empty list of positive integers, got {list(s)}")
        if any(a <= b for a, b in zip(s, s[1:], strict=False)):
            raise InputError(f"level_strides must be strictly decreasing (coarse to fine), got {list(s)}")
        check_choice("upsample", self.upsample, ("bilinear", "nearest"))
        check_choice("token_resample", self.token_resample, ("bilinear", "nearest"))


#: Decoder sizes: "paper" = the official code; "small"/"tiny" for CPU training and inference.
DECODER_PRESETS: dict[str, dict] = {
    "paper": {},
    "small": dict(
        dim=128, num_heads=4, enc_layers=2, dec_layers=2, ffn_dim=256, dropout=0.1, fg_ffn_dim=256,
        level_strides=(16, 8, 4),
    ),
    "tiny": dict(
        dim=64, num_heads=2, enc_layers=1, dec_layers=1, ffn_dim=128, dropout=0.0, fg_ffn_dim=128, fg_dropout=0.0,
        level_strides=(16, 8, 4),
    ),
}  # fmt: skip


def sine_position_encoding(height: int, width: int, dim: int, temperature: float = 10000.0) -> torch.Tensor:
    """DETR's normalised sine positional encoding of an ``height x width`` grid.

    ``y = 2 pi (i + 1) / height``, ``x = 2 pi (j + 1) / width``; channel ``c`` of each
    half uses frequency ``temperature ** (2 (c // 2) / (dim / 2))``, sine at even and
    cosine at odd ``c``; the first ``dim / 2`` channels encode y, the rest x. (DETR adds
    1e-6 to the denominators; here there is no eps.)

    Args:
        height: grid rows.
        width: grid columns.
        dim: channels, divisible by 4.
        temperature: frequency base.

    Returns:
        (1, dim, height, width) float32 tensor.

    Example:
        >>> pe = sine_position_encoding(2, 3, 8)
        >>> pe.shape, round(float(pe[0, 5, 0, 2]), 6)   # x channel 1: cos(2 pi * 3 / 3)
        (torch.Size([1, 8, 2, 3]), 1.0)
    """
    if dim % 4:
        raise InputError(f"dim must be divisible by 4, got {dim}")
    npf = dim // 2
    dim_t = temperature ** (2 * torch.div(torch.arange(npf, dtype=torch.float32), 2, rounding_mode="floor") / npf)
    y = torch.arange(1, height + 1, dtype=torch.float32) / height * (2 * math.pi)
    x = torch.arange(1, width + 1, dtype=torch.float32) / width * (2 * math.pi)

    def enc(t: torch.Tensor) -> torch.Tensor:
        p = t[:, None] / dim_t
        return torch.stack((p[:, 0::2].sin(), p[:, 1::2].cos()), dim=2).flatten(1)  # (n, npf)

    py, px = enc(y), enc(x)
    pos = torch.cat((py[:, None, :].expand(height, width, npf), px[None, :, :].expand(height, width, npf)), dim=-1)
    return pos.permute(2, 0, 1).unsqueeze(0).contiguous()


def _c2_xavier_fill(m: nn.Conv2d) -> None:
    nn.init.kaiming_uniform_(m.weight, a=1)
    if m.bias is not None:
        nn.init.zeros_(m.bias)


class EncoderLayer(nn.Module):
    """Post-norm transformer encoder layer (DETR); positions added to queries and keys."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(d, ffn)
        self.linear2 = nn.Linear(ffn, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, src: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        q = src + pos
        src = self.norm1(src + self.dropout1(self.self_attn(q, q, src, need_weights=False)[0]))
        return self.norm2(src + self.dropout2(self.linear2(self.dropout(F.relu(self.linear1(src))))))


class DecoderLayer(nn.Module):
    """Post-norm transformer decoder layer: self-attention, cross-attention to memory, FFN."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.multihead_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(d, ffn)
        self.linear2 = nn.Linear(ffn, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.norm3 = nn.LayerNorm(d)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.dropout3 = nn.Dropout(dropout)

    def forward(self, tgt: torch.Tensor, memory: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        q = tgt + pos
        tgt = self.norm1(tgt + self.dropout1(self.self_attn(q, q, tgt, need_weights=False)[0]))
        a = self.multihead_attn(tgt + pos, memory + pos, memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.dropout2(a))
        return self.norm3(tgt + self.dropout3(self.linear2(self.dropout(F.relu(self.linear1(tgt))))))


class TokenCrossAttention(nn.Module):
    """A foreground token attends to the cells: ``q = token``, ``k = v = features + pos``; post-norm, FFN."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(d, ffn)
        self.linear2 = nn.Linear(ffn, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, token: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        """Token (B, 1, d), kv (B, N, d) -> updated token (B, 1, d)."""
        token = self.norm1(token + self.dropout1(self.attn(token, kv, kv, need_weights=False)[0]))
        return self.norm2(token + self.dropout2(self.linear2(self.dropout(F.relu(self.linear1(token))))))

    def attention_weights(self, token: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        """(B, N) softmax attention of the token over the cells, averaged over heads, without dropout."""
        d = token.shape[-1]
        h = self.attn.num_heads
        w, b = self.attn.in_proj_weight, self.attn.in_proj_bias
        q = F.linear(token, w[:d], None if b is None else b[:d])  # (B, 1, d)
        k = F.linear(kv, w[d : 2 * d], None if b is None else b[d : 2 * d])  # (B, N, d)
        B, N, _ = k.shape
        q = q.reshape(B, 1, h, d // h).transpose(1, 2)  # (B, h, 1, hd)
        k = k.reshape(B, N, h, d // h).transpose(1, 2)  # (B, h, N, hd)
        logits = (q @ k.transpose(-1, -2)) / math.sqrt(d // h)  # (B, h, 1, N)
        return logits.softmax(dim=-1).mean(dim=1)[:, 0]


class _BranchDecoder(nn.Module):
    def __init__(self, o: DecoderOptions) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            [DecoderLayer(o.dim, o.num_heads, o.ffn_dim, o.dropout) for _ in range(o.dec_layers)]
        )
        self.crs_attn_layers = nn.ModuleList(
            [TokenCrossAttention(o.dim, o.num_heads, o.fg_ffn_dim, o.fg_dropout) for _ in range(o.dec_layers)]
        )
        self.norm = nn.LayerNorm(o.dim)

    def forward(
        self, tgt: torch.Tensor, memory: torch.Tensor, pos: torch.Tensor, token: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        for layer, crs in zip(self.layers, self.crs_attn_layers, strict=True):
            tgt = layer(tgt, memory, pos)
            token = crs(token, tgt + pos)
        return self.norm(tgt), token


class DualTransformer(nn.Module):
    """Shared encoder and the two branch decoders of level 0 (sequences are (B, h * w, d))."""

    def __init__(self, o: DecoderOptions) -> None:
        super().__init__()
        self.in_proj = nn.Conv2d(2 * o.dim, o.dim, 1)
        self.encoder = nn.ModuleList(
            [EncoderLayer(o.dim, o.num_heads, o.ffn_dim, o.dropout) for _ in range(o.enc_layers)]
        )
        self.decoder_m = _BranchDecoder(o)
        self.decoder_i = _BranchDecoder(o)
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def forward(
        self, src_m: torch.Tensor, src_i: torch.Tensor, pos: torch.Tensor, tok_m: torch.Tensor, tok_i: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        B, d, h, w = src_m.shape
        seq = lambda t: t.flatten(2).transpose(1, 2)  # noqa: E731
        memory = seq(self.in_proj(torch.cat((src_m, src_i), dim=1)))
        pos_s = seq(pos)
        for layer in self.encoder:
            memory = layer(memory, pos_s)
        f_m, tok_m = self.decoder_m(seq(src_m), memory, pos_s, tok_m)
        f_i, tok_i = self.decoder_i(seq(src_i), memory, pos_s, tok_i)
        grid = lambda t: t.transpose(1, 2).reshape(B, d, h, w)  # noqa: E731
        return grid(f_m), grid(f_i), tok_m, tok_i


@dataclass(eq=False)
class DecoderOutput:
    """What :class:`GeometricDecoder` returns (features not yet normalised).

    Attributes:
        mean, instance: (B, D, h, w) float tensors at the last level's stride.
        fg_mean, fg_instance: (B, h, w) in [0, 1], min-max normalised per image.
        stride: the last level's stride.
    """

    mean: torch.Tensor
    instance: torch.Tensor
    fg_mean: torch.Tensor
    fg_instance: torch.Tensor
    stride: int


class _InConv(nn.Module):
    """Input projection of one level: 1x1 conv at token resolution, resample, [GroupNorm].

    A 1x1 conv commutes exactly with bilinear / nearest resampling (a linear map per cell,
    interpolation weights summing to one), so projecting the tokens *before* resampling
    them to the level equals the official order (resample, then conv) and costs
    ``C / d`` times less; the GroupNorm (levels >= 1) runs at the level's resolution.
    """

    def __init__(self, in_dim: int, d: int, level: int, groups: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_dim, d, 1, bias=level == 0)
        _c2_xavier_fill(self.conv)
        self.norm: nn.Module = nn.Identity() if level == 0 else group_norm(d, groups)

    def forward(
        self, tokens: torch.Tensor, token_stride: int, stride: int, size: tuple[int, int], mode: str
    ) -> torch.Tensor:
        return self.norm(resample_cells(self.conv(tokens), token_stride, stride, size, mode))


class GeometricDecoder(nn.Module):
    """Dual-branch (mean / instance) decoder with foreground tokens (see the module docstring).

    Args:
        in_dim: channels C of the token map and CLS token.
        out_dim: output feature channels D.
        options: sizes (:class:`DecoderOptions`).

    Example:
        >>> o = DecoderOptions(**DECODER_PRESETS["tiny"])
        >>> dec = GeometricDecoder(32, 16, o).eval()
        >>> out = dec(torch.randn(1, 32, 4, 6), torch.randn(1, 32), (56, 84), 14)
        >>> out.mean.shape, out.fg_mean.shape, out.stride
        (torch.Size([1, 16, 14, 21]), torch.Size([1, 14, 21]), 4)
    """

    def __init__(self, in_dim: int, out_dim: int, options: DecoderOptions) -> None:
        super().__init__()
        o = options
        self.options = o
        d, L = o.dim, len(o.level_strides)
        self.in_convs_m = nn.ModuleList([_InConv(in_dim, d, lv, o.gn_groups) for lv in range(L)])
        self.in_convs_i = nn.ModuleList([_InConv(in_dim, d, lv, o.gn_groups) for lv in range(L)])
        self.transformer = DualTransformer(o)
        self.out_convs = nn.ModuleList()
        for _ in range(L):
            conv = nn.Conv2d(d, d, 3, padding=1, bias=False)
            _c2_xavier_fill(conv)
            self.out_convs.append(nn.Sequential(conv, group_norm(d, o.gn_groups), nn.ReLU()))
        self.crs_attn_layers_m = nn.ModuleList(
            [TokenCrossAttention(d, o.num_heads, o.fg_ffn_dim, o.fg_dropout) for _ in range(L)]
        )
        self.crs_attn_layers_i = nn.ModuleList(
            [TokenCrossAttention(d, o.num_heads, o.fg_ffn_dim, o.fg_dropout) for _ in range(L)]
        )
        self.bg_input_proj = nn.Linear(in_dim, d)
        self.out_proj = nn.Conv2d(d, out_dim, 1)
        _c2_xavier_fill(self.out_proj)

    @property
    def stride(self) -> int:
        """Output stride: the last level's."""
        return int(self.options.level_strides[-1])

    def level_sizes(self, image_size: tuple[int, int]) -> list[tuple[int, int]]:
        """(h, w) of every level: ``(H // r, W // r)``."""
        return [(image_size[0] // r, image_size[1] // r) for r in self.options.level_strides]

    def forward(
        self, tokens: torch.Tensor, cls_token: torch.Tensor, image_size: tuple[int, int], token_stride: int
    ) -> DecoderOutput:
        """Decode a token map.

        Args:
            tokens: (B, C, h_t, w_t) patch-token map of stride ``token_stride``.
            cls_token: (B, C).
            image_size: (H, W) pixels of the backend input.
            token_stride: input pixels per token (the patch size).

        Returns:
            DecoderOutput at stride ``level_strides[-1]``.
        """
        o = self.options
        sizes = self.level_sizes(image_size)
        if min(min(s) for s in sizes) < 1:
            raise InputError(f"image_size must be at least level_strides[0]={o.level_strides[0]}, got {image_size}")
        strides = o.level_strides

        def level_input(convs: nn.ModuleList, lv: int) -> torch.Tensor:
            return convs[lv](tokens, token_stride, strides[lv], sizes[lv], o.token_resample)

        tok = self.bg_input_proj(cls_token).unsqueeze(1)  # (B, 1, d), shared start of both branches
        pos = sine_position_encoding(*sizes[0], o.dim).to(tokens)
        seq = lambda t: t.flatten(2).transpose(1, 2)  # noqa: E731
        f_m, f_i, tok_m, tok_i = self.transformer(
            level_input(self.in_convs_m, 0), level_input(self.in_convs_i, 0), pos, tok, tok
        )
        y_m, y_i = self.out_convs[0](f_m), self.out_convs[0](f_i)
        last = len(strides) - 1
        for lv in range(len(strides)):
            if lv > 0:
                pos = sine_position_encoding(*sizes[lv], o.dim).to(tokens)
                up_m = resample_cells(y_m, strides[lv - 1], strides[lv], sizes[lv], o.upsample)
                up_i = resample_cells(y_i, strides[lv - 1], strides[lv], sizes[lv], o.upsample)
                y_m = self.out_convs[lv](level_input(self.in_convs_m, lv) + up_m)
                y_i = self.out_convs[lv](level_input(self.in_convs_i, lv) + up_i)
            kv_m, kv_i = seq(y_m + pos), seq(y_i + pos)
            if lv == last:
                w_m = cast(TokenCrossAttention, self.crs_attn_layers_m[lv]).attention_weights(tok_m, kv_m)
                w_i = cast(TokenCrossAttention, self.crs_attn_layers_i[lv]).attention_weights(tok_i, kv_i)
            else:
                tok_m = self.crs_attn_layers_m[lv](tok_m, kv_m)
                tok_i = self.crs_attn_layers_i[lv](tok_i, kv_i)
        h, w = sizes[-1]
        B = tokens.shape[0]
        fg_m = minmax_normalize(w_m.reshape(B, h, w))
        fg_i = minmax_normalize(w_i.reshape(B, h, w))
        return DecoderOutput(self.out_proj(y_m), self.out_proj(y_i), fg_m, fg_i, self.stride)
