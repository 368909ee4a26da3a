"""``conv``: a small fully-convolutional encoder-decoder that trains from scratch on a CPU.

Architecture (ResNet-style basic blocks, an FPN top-down path, two feature heads and
two foreground heads):

* **stem**: an overlapping patchify ``Conv8x8/4`` (padding 2) -> norm -> ReLU, stride 4;
* **stages** at strides 4, 8, 16, 32: each after the first starts with a ``Conv2x2/2``
  patch merge (-> norm -> ReLU); then ``depths[k]`` basic blocks (two ``Conv3x3`` + norm,
  residual, the second norm's scale zero-initialised so that every block starts as the
  identity);
* **FPN**: ``1x1`` laterals to ``fpn_dim``, top-down ``x2`` bilinear upsampling + add, down to
  ``output_stride`` (4 or 8);
* **heads**, per branch (mean, instance): ``Conv3x3(fpn_dim -> head_dim)`` -> norm -> ReLU ->
  ``1x1`` to D (unit-normalised per cell) and ``1x1`` to one foreground logit (sigmoid;
  bias initialised to a 10 % foreground prior).

Cell alignment: the strided kernels are even and centred on their cell (the 8x8/4 stem
with padding 2 covers pixels ``4i - 2 .. 4i + 5``, centre ``4i + 1.5``; a 2x2/2 merge covers
cells ``2i, 2i + 1``, centre ``2i + 0.5``),
3x3 convs are symmetric and the x2 upsampling is bilinear with ``align_corners=False``,
so cell (i, j) of the stride-s output is centred on input pixel ``s*j + (s-1)/2``
exactly (up to the zero padding at the image border). Every level has ``floor(H / s)``
cells; where a level is not exactly twice the next coarser one (``H`` not divisible by
32, e.g. 240 x 320), the top-down path resamples at the exact cell centres
(:func:`~lightproto.features.base.resample_cells`) instead of the x2 upsampling.

Norm: ``"group"`` (GroupNorm, batch-size independent, the default) or ``"batch"``
(BatchNorm, slightly faster at inference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError
from ..types import FeatureMaps
from ..validation import check_height_width, check_range
from .base import (
    FeatureBackend,
    check_choice,
    normalize_features,
    resample_cells,
    seeded,
)

__all__ = ["ConvOptions", "ConvBackend"]

_FG_PRIOR = 0.1  # initial foreground probability of the fg heads (logit bias -2.197)


@dataclass(frozen=True)
class ConvOptions:
    """Configuration of the ``conv`` backend (defaults: the ``small`` preset).

    Attributes:
        input_size: (H, W) pixels, at least 32 each (divisible by 32 keeps every level
            exact; otherwise each level has floor(H / s) cells).
        widths: channels of the stages at strides 4, 8, 16, 32.
        depths: basic blocks per stage (after its patch merge).
        fpn_dim: channels of the FPN path.
        head_dim: channels of each head's 3x3 conv.
        feature_dim: D of the mean and instance maps.
        output_stride: 4 or 8.
        norm: "group" or "batch".
        seed: seed of the parameter initialisation.
    """

    input_size: tuple[int, int] = (480, 640)
    widths: tuple[int, int, int, int] = (32, 64, 128, 192)
    depths: tuple[int, int, int, int] = (1, 2, 2, 2)
    fpn_dim: int = 64
    head_dim: int = 48
    feature_dim: int = 64
    output_stride: int = 4
    norm: str = "group"
    seed: int = 0

    def __post_init__(self) -> None:
        check_decoder_fields(self)
        for name, low in (("widths", 1), ("depths", 0)):
            v = getattr(self, name)
            if len(v) != 4 or any(isinstance(e, bool) or not isinstance(e, int) or e < low for e in v):
                raise InputError(f"{name} must be 4 integers >= {low}, got {list(v)}")


def check_decoder_fields(options: object) -> None:
    """Validate the fields every FPN-decoder backend's options share (``conv``, ``mobilenet``).

    ``input_size`` (H, W) of at least 32 x 32, positive ``fpn_dim`` / ``head_dim`` /
    ``feature_dim``, ``output_stride`` 4 or 8, ``norm`` "group" or "batch" and a
    non-negative ``seed``.

    Raises:
        InputError: naming the first field that is out of range.
    """
    size = options.input_size
    check_height_width("input_size", size)
    if min(size) < 32:
        raise InputError(f"input_size must be at least 32 x 32, got {tuple(size)}")
    for name in ("fpn_dim", "head_dim", "feature_dim"):
        check_range(name, getattr(options, name), 1, None, integer=True)
    check_choice("output_stride", options.output_stride, (4, 8))
    check_choice("norm", options.norm, ("group", "batch"))
    check_range("seed", options.seed, 0, None, integer=True)


def _norm(kind: str, c: int) -> nn.GroupNorm | nn.BatchNorm2d:
    return nn.GroupNorm(math.gcd(c, 8), c) if kind == "group" else nn.BatchNorm2d(c)


def _conv_norm_relu(cin: int, cout: int, k: int, s: int, p: int, norm: str) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, p, bias=False), _norm(norm, cout), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """``relu(x + norm(conv3x3(relu(norm(conv3x3(x))))))``; the last norm's scale starts at 0."""

    def __init__(self, c: int, norm: str) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c, c, 3, 1, 1, bias=False)
        self.norm1 = _norm(norm, c)
        self.conv2 = nn.Conv2d(c, c, 3, 1, 1, bias=False)
        self.norm2 = _norm(norm, c)
        nn.init.zeros_(self.norm2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)), inplace=True)
        return F.relu(x + self.norm2(self.conv2(y)), inplace=True)


class _Head(nn.Module):
    def __init__(self, cin: int, c: int, d: int, norm: str) -> None:
        super().__init__()
        self.conv = _conv_norm_relu(cin, c, 3, 1, 1, norm)
        self.features = nn.Conv2d(c, d, 1)
        self.foreground = nn.Conv2d(c, 1, 1)
        nn.init.normal_(self.foreground.weight, std=0.01)
        nn.init.constant_(cast(torch.Tensor, self.foreground.bias), -math.log((1 - _FG_PRIOR) / _FG_PRIOR))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.conv(x)
        return self.features(h), torch.sigmoid(self.foreground(h))[:, 0]


def _upsample2(x: torch.Tensor, size: torch.Size, stride: int) -> torch.Tensor:
    """Upsample a stride-``stride`` map to ``size`` cells of stride ``stride / 2`` (bilinear, exact centres)."""
    if tuple(size) == (2 * x.shape[-2], 2 * x.shape[-1]):  # the same mapping, faster
        return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)
    return resample_cells(x, stride, stride // 2, (int(size[0]), int(size[1])))


class ConvBackend(FeatureBackend):
    """A ResNet/FPN-style CNN with mean, instance and two foreground heads (stride 4 or 8).

    Presets: ``tiny`` (widths 24-160, 1.0 M parameters, 4.1 GFLOPs), ``small`` (the
    default, 32-192, 2.3 M, 7.3 GFLOPs), ``base`` (48-384, 8.4 M, 22 GFLOPs); all at
    480 x 640, stride 4, D = 64.

    Example:
        >>> import numpy as np
        >>> b = ConvBackend.from_config({"preset": "tiny", "input_size": [64, 96]}).eval()
        >>> fm = b(np.zeros((2, 64, 96, 3), np.uint8))
        >>> tuple(fm.mean.shape), tuple(fm.fg_instance.shape), fm.stride
        ((2, 64, 16, 24), (2, 16, 24), 4)
    """

    name = "conv"
    options_class = ConvOptions
    default_preset = "small"
    presets = {
        "tiny": dict(widths=(24, 48, 96, 160), depths=(1, 1, 2, 1), fpn_dim=48, head_dim=48),
        "small": {},
        "base": dict(widths=(48, 96, 192, 384), depths=(2, 2, 3, 2), fpn_dim=96, head_dim=96),
    }

    def __init__(self, options: ConvOptions, preset: str | None = None) -> None:
        super().__init__(options, preset)
        o = options
        n = o.norm
        with seeded(o.seed):
            self.stem = _conv_norm_relu(3, o.widths[0], 8, 4, 2, n)
            stages = []
            cin = o.widths[0]
            for k, (c, d) in enumerate(zip(o.widths, o.depths, strict=True)):
                merge = [] if k == 0 else [_conv_norm_relu(cin, c, 2, 2, 0, n)]
                stages.append(nn.Sequential(*merge, *[BasicBlock(c, n) for _ in range(d)]))
                cin = c
            self.stages = nn.ModuleList(stages)
            n_lat = 4 if o.output_stride == 4 else 3
            self.laterals = nn.ModuleList([nn.Conv2d(c, o.fpn_dim, 1) for c in o.widths[-n_lat:]])
            self.head_mean = _Head(o.fpn_dim, o.head_dim, o.feature_dim, n)
            self.head_instance = _Head(o.fpn_dim, o.head_dim, o.feature_dim, n)
            for m in self.modules():
                if isinstance(m, nn.Conv2d) and m not in (self.head_mean.foreground, self.head_instance.foreground):
                    nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                    if m.bias is not None:
                        nn.init.zeros_(m.bias)
        self._register_pixel_stats()
        self.stride = o.output_stride
        self.feature_dim = o.feature_dim
        self.has_foreground = True

    def forward_preprocessed(self, x: torch.Tensor) -> FeatureMaps:
        """Feature maps of (B, 3, H, W) float RGB in [0, 1] at ``input_size``."""
        self._check_input(x)
        y = self.stem((x - self.pixel_mean) / self.pixel_std)
        feats = []
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        feats = feats[-len(self.laterals) :]
        p = self.laterals[-1](feats[-1])
        s = 32
        for lat, f in zip(reversed(self.laterals[:-1]), reversed(feats[:-1]), strict=True):
            p = lat(f) + _upsample2(p, f.shape[-2:], s)
            s //= 2
        f_m, fg_m = self.head_mean(p)
        f_i, fg_i = self.head_instance(p)
        return FeatureMaps(normalize_features(f_m), normalize_features(f_i), fg_m, fg_i, self.stride)
