"""``vit-adapter``: the paper's feature extractor (DINOv2 ViT + AdaptFormer adapters + geometric decoder).

Pipeline (PAPER_NOTES B): the image is resized to ``input_size`` (bilinear, pixel-centre
exact; both sides multiples of the patch size) and ImageNet-normalised; the ViT
(:mod:`lightproto.features.vit`) runs with one adapter per block
(:mod:`lightproto.features.adapters`); its final-norm patch tokens (a stride-14 map) and
CLS token feed the :class:`~lightproto.features.decoder.GeometricDecoder`, whose mean and
instance outputs are unit-normalised per cell. The output stride is the decoder's last
level stride relative to ``input_size``.

Input size: ``input_size`` is rounded *up* to a multiple of the patch size where needed
(480 x 640 -> 490 x 644, the paper's grid of 35 x 46 tokens); a side that is already a
multiple stays (the official ``get_divisible_size`` adds 14 to it, PAPER_NOTES B.1). The
official code resizes 480 x 640 to 490 x 644 with nearest interpolation; here it is
bilinear, and cameras follow :meth:`lightproto.types.Camera.resized`.

Training: with ``train_backbone=False`` (the paper) the ViT is frozen (``requires_grad``
off, kept in eval mode) and only the adapters and the decoder are trainable; with a
DINOv2 file, :meth:`VitAdapterBackend.from_dinov2` gives the paper's configuration. The
``tiny`` and ``micro`` presets train a small ViT from scratch on a CPU.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from ..errors import InputError
from ..types import FeatureMaps
from ..validation import check_bool, check_height_width, check_range
from .adapters import AdapterOptions, make_adapters
from .base import (
    FeatureBackend,
    divisible_size,
    normalize_features,
    seeded,
)
from .decoder import DECODER_PRESETS, DecoderOptions, GeometricDecoder
from .vit import VIT_PRESETS, VisionTransformer, ViTOptions, load_dinov2

__all__ = ["VitAdapterOptions", "VitAdapterBackend"]


@dataclass(frozen=True)
class VitAdapterOptions:
    """Configuration of the ``vit-adapter`` backend (defaults: the paper, PAPER_NOTES 0).

    Attributes:
        input_size: (H, W) pixels the ViT sees; rounded up to multiples of the patch size.
        backbone: the ViT architecture (:class:`~lightproto.features.vit.ViTOptions`); a
            config may give a preset name such as ``"vitb14"`` instead of a dict.
        train_backbone: False freezes the ViT (the paper); True trains it (from scratch).
        adapter: AdaptFormer settings; ``rank = 0`` builds no adapters.
        decoder: geometric decoder sizes.
        feature_dim: D of the mean and instance maps (official 128).
        seed: seed of the parameter initialisation.
    """

    input_size: tuple[int, int] = (480, 640)
    backbone: ViTOptions = field(default_factory=lambda: ViTOptions(**VIT_PRESETS["vitb14"]))
    train_backbone: bool = False
    adapter: AdapterOptions = field(default_factory=AdapterOptions)
    decoder: DecoderOptions = field(default_factory=DecoderOptions)
    feature_dim: int = 128
    seed: int = 0

    def __post_init__(self) -> None:
        check_height_width("input_size", self.input_size)
        object.__setattr__(self, "input_size", divisible_size(self.input_size, self.backbone.patch_size))
        check_range("feature_dim", self.feature_dim, 1, None, integer=True)
        check_range("seed", self.seed, 0, None, integer=True)
        check_bool("train_backbone", self.train_backbone)
        if min(self.input_size) < self.decoder.level_strides[0]:
            raise InputError(
                f"input_size must be at least decoder.level_strides[0]={self.decoder.level_strides[0]}, "
                f"got {self.input_size}"
            )


def _expand_names(config: dict[str, Any]) -> dict[str, Any]:
    """Allow ``backbone: "vitb14"`` and ``decoder: "small"`` as names in a config."""
    config = dict(config)
    if isinstance(config.get("backbone"), str):
        name = config["backbone"]
        if name not in VIT_PRESETS:
            raise InputError(f"backbone must be a dict or one of {sorted(VIT_PRESETS)}, got {name!r}")
        config["backbone"] = dataclasses.asdict(ViTOptions(**VIT_PRESETS[name]))
    if isinstance(config.get("decoder"), str):
        name = config["decoder"]
        if name not in DECODER_PRESETS:
            raise InputError(f"decoder must be a dict or one of {sorted(DECODER_PRESETS)}, got {name!r}")
        config["decoder"] = dataclasses.asdict(DecoderOptions(**DECODER_PRESETS[name]))
    return config


def _vit(name: str) -> dict[str, Any]:
    return dataclasses.asdict(ViTOptions(**VIT_PRESETS[name]))


def _dec(name: str) -> dict[str, Any]:
    return dataclasses.asdict(DecoderOptions(**DECODER_PRESETS[name]))


class VitAdapterBackend(FeatureBackend):
    """DINOv2 ViT + adapters + geometric decoder; foreground maps from the CLS-initialised tokens.

    Presets (``config["preset"]``):

    * ``paper``: ViT-B/14 frozen, adapters rank 128 / lambda 1.0, the official decoder
      (d 256, 6 + 2 x 6 layers, levels 12/6/3), D = 128, input 480 x 640 -> 490 x 644,
      stride 3. For GPUs; load the backbone with :meth:`from_dinov2`.
    * ``small``: ViT-S/14 frozen, adapters rank 64, a small decoder (d 128, levels
      16/8/4), D = 64, input 336 x 448, stride 4.
    * ``tiny``: a 6-block 192-wide ViT trained from scratch (no adapters), the tiny
      decoder, D = 64, input 336 x 448, stride 4.
    * ``micro``: a 4-block 96-wide ViT from scratch, tiny decoder, D = 64, input 336 x 448.

    Example:
        >>> import numpy as np
        >>> b = VitAdapterBackend.from_config({"preset": "micro", "input_size": [56, 84]}).eval()
        >>> fm = b(np.zeros((1, 56, 84, 3), np.uint8))
        >>> tuple(fm.mean.shape), tuple(fm.fg_mean.shape), fm.stride
        ((1, 64, 14, 21), (1, 14, 21), 4)
    """

    name = "vit-adapter"
    options_class = VitAdapterOptions
    default_preset = "paper"
    presets = {
        "paper": {},
        "small": dict(
            input_size=(336, 448), backbone=_vit("vits14"), adapter=dict(rank=64), decoder=_dec("small"),
            feature_dim=64,
        ),
        "tiny": dict(
            input_size=(336, 448), backbone=_vit("vit-tiny14"), train_backbone=True, adapter=dict(rank=0),
            decoder=_dec("tiny"), feature_dim=64,
        ),
        "micro": dict(
            input_size=(336, 448), backbone=_vit("vit-micro14"), train_backbone=True, adapter=dict(rank=0),
            decoder=_dec("tiny"), feature_dim=64,
        ),
    }  # fmt: skip

    def __init__(self, options: VitAdapterOptions, preset: str | None = None) -> None:
        super().__init__(options, preset)
        o = options
        with seeded(o.seed):
            self.backbone: VisionTransformer = VisionTransformer(o.backbone)
            self.adapters = make_adapters(o.backbone.embed_dim, o.backbone.depth, o.adapter)
            self.decoder = GeometricDecoder(o.backbone.embed_dim, o.feature_dim, o.decoder)
        self._register_pixel_stats()
        self.stride = self.decoder.stride
        self.feature_dim = o.feature_dim
        self.has_foreground = True
        if not o.train_backbone:
            self.backbone.requires_grad_(False)
            self.backbone.eval()

    @classmethod
    def options_from_config(cls, config: Mapping[str, Any] | None = None) -> tuple[Any, str | None]:  # noqa: D102
        return super().options_from_config(_expand_names(dict(config or {})))

    @classmethod
    def from_dinov2(
        cls, path: str | os.PathLike[str], config: dict[str, Any] | None = None, num_heads: int | None = None
    ) -> VitAdapterBackend:
        """The backend with its backbone architecture and weights read from an official DINOv2 file.

        ``config`` sets everything else (default preset ``paper``); its ``backbone`` is
        replaced by the file's architecture, so ``dinov2_vitb14_pretrain.pth`` with the
        default config is the paper's configuration: frozen ViT-B/14, trainable adapters
        and decoder.

        Raises:
            ModelError: if the file cannot be read as a DINOv2 state dict.
        """
        vit = load_dinov2(path, num_heads=num_heads)
        cfg = dict(config or {})
        cfg["backbone"] = vit.config
        backend = cls.from_config(cfg)
        backend.backbone.load_state_dict(vit.state_dict())
        return backend

    def train(self, mode: bool = True) -> VitAdapterBackend:
        """Set training mode; a frozen backbone stays in eval mode."""
        super().train(mode)
        if not self.options.train_backbone:
            self.backbone.eval()
        return self

    def forward_preprocessed(self, x: torch.Tensor) -> FeatureMaps:
        """Feature maps of (B, 3, H, W) float RGB in [0, 1] at ``input_size``."""
        self._check_input(x)
        feats = self.backbone.forward_features((x - self.pixel_mean) / self.pixel_std, self.adapters)
        out = self.decoder(feats.patch_map(), feats.cls_token, self.input_size, self.backbone.patch_size)
        return FeatureMaps(
            mean=normalize_features(out.mean),
            instance=normalize_features(out.instance),
            fg_mean=out.fg_mean,
            fg_instance=out.fg_instance,
            stride=self.stride,
        )
