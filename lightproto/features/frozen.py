"""``frozen``: frozen dense descriptors + a small trainable projection (no foreground head).

This is the paper's "w/o CA" variant (no cross-attention foreground tokens): the
detector takes foreground from match confidence alone, with its own threshold
(PAPER_NOTES G.8: 0.8 in the ablation). Descriptor sources:

* ``"opencv"`` (no network at all): on the grid of cell centres at ``descriptor_stride``
  (:func:`lightproto.geometry.cell_centers`), OpenCV-contrib DAISY and/or SIFT descriptors
  of the grey image, and the cell's mean CIE-Lab colour, concatenated. DAISY samples at
  the exact (sub-pixel) centre; OpenCV's SIFT rounds the keypoint to the nearest pixel
  (within 0.5 px of the centre). Computed with numpy/OpenCV without gradients.
* ``"dinov2"``: a frozen DINOv2 ViT (:mod:`lightproto.features.vit`, e.g. from
  :meth:`FrozenBackend.from_dinov2`) without adapters; its final-norm patch tokens form a
  stride-14 map. The weights are part of the backend's state dict.
* ``"module"``: any frozen ``torch.nn.Module`` given at construction, mapping an
  ImageNet-normalised (or [0, 1], see ``module_normalize``) ``(B, 3, H, W)`` batch to a
  ``(B, module_channels, H // module_stride, W // module_stride)`` map whose cells follow
  the cell convention. ``build_backend("frozen", config, module=m)`` rebuilds it.

Projection: per branch (mean, instance) ``1x1 (C -> hidden) -> ReLU`` [``-> 3x3 (hidden ->
hidden) -> ReLU`` when ``head_kernel == 3``] ``-> 1x1 (hidden -> D)``; when ``output_stride``
is finer than the descriptor stride the D-dim map is upsampled bilinearly at the exact
cell centres (:func:`~lightproto.features.base.resample_cells`); then unit-normalised.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from ..errors import InputError, ModelError
from ..geometry import cell_centers
from ..types import FeatureMaps
from ..validation import check_height_width, check_range
from .base import (
    FeatureBackend,
    check_choice,
    divisible_size,
    normalize_features,
    resample_cells,
    seeded,
)
from .vit import VIT_PRESETS, VisionTransformer, ViTOptions, load_dinov2

__all__ = ["FrozenOptions", "FrozenBackend", "opencv_descriptors", "opencv_descriptor_dim"]

_SOURCES = ("opencv", "dinov2", "module")
_KINDS = ("daisy", "sift", "lab")


@dataclass(frozen=True)
class FrozenOptions:
    """Configuration of the ``frozen`` backend (defaults: the ``opencv`` preset).

    Attributes:
        source: "opencv", "dinov2" or "module".
        input_size: (H, W) pixels; for "dinov2" rounded up to multiples of the patch size.
        descriptors: opencv: any of "daisy", "sift", "lab", in the order concatenated.
        descriptor_stride: opencv: pixels between keypoints (the descriptor map's stride).
        daisy_radius: px, DAISY radius (OpenCV default 15).
        daisy_rings: DAISY rings (q_radius, default 3).
        daisy_histograms: histograms per ring (q_theta, default 8).
        daisy_orientations: orientation bins (q_hist, default 8).
        sift_size: px, SIFT keypoint diameter; the descriptor spans about
            ``sift_size * 1.5 * 4`` pixels (OpenCV: 4 x 4 bins of 3 sigma, sigma = size / 2).
        vit: dinov2: the ViT architecture (None = ``vits14``); a preset name is accepted.
        module_stride: module: input pixels per cell of the module's map.
        module_channels: module: channels of the module's map.
        module_normalize: module: "imagenet" (mean/std normalised input) or "unit" ([0, 1]).
        output_stride: stride of the output maps; 0 = the descriptor stride. Must divide
            the descriptor stride.
        hidden_dim: width of the projection.
        head_kernel: 1 (pointwise projection) or 3 (a 3x3 conv in the middle).
        feature_dim: D of the mean and instance maps.
        seed: seed of the parameter initialisation.
    """

    _nested = {"vit": ViTOptions}

    source: str = "opencv"
    input_size: tuple[int, int] = (480, 640)
    descriptors: tuple[str, ...] = ("daisy", "lab")
    descriptor_stride: int = 8
    daisy_radius: float = 15.0
    daisy_rings: int = 3
    daisy_histograms: int = 8
    daisy_orientations: int = 8
    sift_size: float = 8.0
    vit: ViTOptions | None = None
    module_stride: int = 14
    module_channels: int = 0
    module_normalize: str = "imagenet"
    output_stride: int = 0
    hidden_dim: int = 64
    head_kernel: int = 3
    feature_dim: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        check_choice("source", self.source, _SOURCES)
        check_height_width("input_size", self.input_size)
        if self.source == "dinov2":
            if self.vit is None:
                object.__setattr__(self, "vit", ViTOptions(**VIT_PRESETS["vits14"]))
            patch = cast(ViTOptions, self.vit).patch_size
            object.__setattr__(self, "input_size", divisible_size(self.input_size, patch))
        else:
            object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))
        if not self.descriptors or any(k not in _KINDS for k in self.descriptors):
            raise InputError(f"descriptors must be a non-empty list of {list(_KINDS)}, got {list(self.descriptors)}")
        if len(set(self.descriptors)) != len(self.descriptors):
            raise InputError(f"descriptors must not repeat, got {list(self.descriptors)}")
        for name in ("descriptor_stride", "daisy_rings", "daisy_histograms", "daisy_orientations", "module_stride"):
            check_range(name, getattr(self, name), 1, None, integer=True)
        for name in ("daisy_radius", "sift_size"):
            check_range(name, getattr(self, name), 0.0, None, low_open=True)
        check_range("module_channels", self.module_channels, 0, None, integer=True)
        if self.source == "module" and self.module_channels < 1:
            raise InputError(f"module_channels must be >= 1 for source 'module', got {self.module_channels}")
        check_choice("module_normalize", self.module_normalize, ("imagenet", "unit"))
        check_range("output_stride", self.output_stride, 0, None, integer=True)
        if self.output_stride and self.source_stride % self.output_stride:
            raise InputError(
                f"output_stride must divide the descriptor stride {self.source_stride}, got {self.output_stride}"
            )
        for name in ("hidden_dim", "feature_dim"):
            check_range(name, getattr(self, name), 1, None, integer=True)
        check_choice("head_kernel", self.head_kernel, (1, 3))
        check_range("seed", self.seed, 0, None, integer=True)
        if min(self.input_size) < self.source_stride:
            raise InputError(
                f"input_size must be at least the descriptor stride {self.source_stride}, got {self.input_size}"
            )

    @property
    def source_stride(self) -> int:
        """Stride of the descriptor map."""
        if self.source == "opencv":
            return int(self.descriptor_stride)
        if self.source == "dinov2":
            return int(cast(ViTOptions, self.vit).patch_size)
        return int(self.module_stride)


def opencv_descriptor_dim(options: FrozenOptions) -> int:
    """Channels of :func:`opencv_descriptors` for the given options (DAISY: (rings * histograms + 1) * orientations)."""
    dims = {
        "daisy": (options.daisy_rings * options.daisy_histograms + 1) * options.daisy_orientations,
        "sift": 128,
        "lab": 3,
    }
    return sum(dims[k] for k in options.descriptors)


def _lab_cells(image: np.ndarray, stride: int, h: int, w: int) -> np.ndarray:
    """(3, h, w) mean CIE-Lab of each stride x stride cell, scaled to about [-1, 1] (L / 100, a / 128, b / 128).

    OpenCV's 8-bit Lab (``L * 255 / 100``, ``a + 128``, ``b + 128``, quantised to integers) is
    averaged per cell with ``INTER_AREA``, which for an integer factor is the exact block mean.
    """
    import cv2

    lab8 = cv2.cvtColor(np.ascontiguousarray(image[: h * stride, : w * stride]), cv2.COLOR_RGB2Lab)
    cells = cv2.resize(lab8.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA).reshape(h, w, 3)
    lab = (cells - np.array([0.0, 128.0, 128.0], np.float32)) * np.array([100.0 / 255.0, 1.0, 1.0], np.float32)
    return (lab / np.array([100.0, 128.0, 128.0], np.float32)).transpose(2, 0, 1)


def opencv_descriptors(image: np.ndarray, options: FrozenOptions | None = None) -> np.ndarray:
    """Dense OpenCV descriptors of one image on the cell-centre grid of ``descriptor_stride``.

    Args:
        image: (H, W, 3) uint8 RGB.
        options: which descriptors and their parameters (default :class:`FrozenOptions`).

    Returns:
        (C, H // s, W // s) float32, ``C = opencv_descriptor_dim(options)``; DAISY is
        unit-normalised per cell (``DAISY_NRM_FULL``; zero where there is no gradient),
        SIFT divided by 512 (OpenCV scales it to a norm of about 512), Lab (OpenCV's
        8-bit conversion, averaged per cell) scaled by (1/100, 1/128, 1/128).

    Raises:
        InputError: if ``image`` is not an RGB uint8 image of at least one cell.

    Example:
        >>> img = np.zeros((32, 48, 3), np.uint8); img[:, 24:] = 255
        >>> d = opencv_descriptors(img)
        >>> d.shape, float(d[200, 0, 0]), round(float(d[200, 0, -1]), 3)   # Lab L: black, white
        ((203, 4, 6), 0.0, 1.0)
    """
    import cv2

    from ..validation import as_image

    o = options or FrozenOptions()
    image = as_image(image, min_size=o.descriptor_stride)
    s = o.descriptor_stride
    h, w = image.shape[0] // s, image.shape[1] // s
    out: list[np.ndarray] = []
    gray = None
    kps = None
    for kind in o.descriptors:
        if kind == "lab":
            out.append(_lab_cells(image, s, h, w))
            continue
        if gray is None:
            gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
            pts = cell_centers(h, w, s).reshape(-1, 2).astype(np.float32)
        if kind == "daisy":
            kps = cv2.KeyPoint.convert(pts, size=float(s))  # type: ignore[call-overload]
            ext = cv2.xfeatures2d.DAISY_create(  # type: ignore[attr-defined]
                radius=float(o.daisy_radius),
                q_radius=int(o.daisy_rings),
                q_theta=int(o.daisy_histograms),
                q_hist=int(o.daisy_orientations),
                norm=cv2.xfeatures2d.DAISY_NRM_FULL,
                interpolation=True,
                use_orientation=False,
            )
            scale = 1.0
        else:
            kps = cv2.KeyPoint.convert(pts, size=float(o.sift_size))  # type: ignore[call-overload]
            ext = cv2.SIFT_create()  # type: ignore[attr-defined]
            scale = 1.0 / 512.0
        kept, desc = ext.compute(gray, kps)
        if desc is None or len(kept) != h * w:
            raise RuntimeError(f"OpenCV {kind} kept {0 if desc is None else len(kept)} of {h * w} grid keypoints")
        d = np.nan_to_num(desc.astype(np.float32) * scale, nan=0.0)
        out.append(d.reshape(h, w, -1).transpose(2, 0, 1))
    return np.ascontiguousarray(np.concatenate(out, axis=0), dtype=np.float32)


class _Projection(nn.Module):
    def __init__(self, cin: int, hidden: int, d: int, kernel: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(cin, hidden, 1), nn.ReLU(inplace=True)]
        if kernel == 3:
            layers += [nn.Conv2d(hidden, hidden, 3, padding=1), nn.ReLU(inplace=True)]
        layers.append(nn.Conv2d(hidden, d, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _PatchTokens(nn.Module):
    """A ViT as a map source: (B, 3, H, W) -> (B, D, H / 14, W / 14) final-norm patch tokens."""

    def __init__(self, vit: VisionTransformer) -> None:
        super().__init__()
        self.vit = vit

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.vit.forward_features(x).patch_map()


class FrozenBackend(FeatureBackend):
    """Frozen descriptors + trainable projection to D for both branches; no foreground maps.

    Presets: ``opencv`` (the default: DAISY + Lab every 8 px on 480 x 640, stride 8),
    ``opencv-sift`` (SIFT + Lab), ``dinov2-vits14`` (frozen ViT-S/14 at 476 x 644 ->
    34 x 46 tokens, output stride 7) and ``dinov2-vitb14``.

    Example:
        >>> import numpy as np
        >>> b = FrozenBackend.from_config({"input_size": [64, 96]}).eval()
        >>> fm = b(np.zeros((1, 64, 96, 3), np.uint8))
        >>> tuple(fm.mean.shape), fm.fg_mean, fm.stride, b.has_foreground
        ((1, 64, 8, 12), None, 8, False)
    """

    name = "frozen"
    options_class = FrozenOptions
    default_preset = "opencv"
    presets = {
        "opencv": {},
        "opencv-sift": dict(descriptors=("sift", "lab")),
        "dinov2-vits14": dict(
            source="dinov2", input_size=(476, 644), vit=dataclasses.asdict(ViTOptions(**VIT_PRESETS["vits14"])),
            output_stride=7,
        ),
        "dinov2-vitb14": dict(
            source="dinov2", input_size=(476, 644), vit=dataclasses.asdict(ViTOptions(**VIT_PRESETS["vitb14"])),
            output_stride=7,
        ),
    }  # fmt: skip

    def __init__(self, options: FrozenOptions, preset: str | None = None, module: nn.Module | None = None) -> None:
        super().__init__(options, preset)
        o = options
        self.source: nn.Module | None = None
        if o.source == "opencv":
            if module is not None:
                raise InputError("module must be None for source 'opencv', got a module")
            cin = opencv_descriptor_dim(o)
        elif o.source == "dinov2":
            if module is not None:
                raise InputError("module must be None for source 'dinov2' (use from_dinov2 for weights), got a module")
            with seeded(o.seed):
                self.source = _PatchTokens(VisionTransformer(o.vit))  # type: ignore[arg-type]
            cin = o.vit.embed_dim  # type: ignore[union-attr]
        else:
            if not isinstance(module, nn.Module):
                raise InputError(f"module must be a torch.nn.Module for source 'module', got {type(module).__name__}")
            self.source = module
            cin = o.module_channels
        if self.source is not None:
            self.source.requires_grad_(False)
            self.source.eval()
        with seeded(o.seed + 1):
            self.head_mean = _Projection(cin, o.hidden_dim, o.feature_dim, o.head_kernel)
            self.head_instance = _Projection(cin, o.hidden_dim, o.feature_dim, o.head_kernel)
        self._register_pixel_stats()
        self.descriptor_stride = o.source_stride
        self.stride = o.output_stride or o.source_stride
        self.feature_dim = o.feature_dim
        self.has_foreground = False

    @classmethod
    def options_from_config(cls, config: Mapping[str, Any] | None = None) -> tuple[Any, str | None]:  # noqa: D102
        config = dict(config or {})
        if isinstance(config.get("vit"), str):
            name = config["vit"]
            if name not in VIT_PRESETS:
                raise InputError(f"vit must be a dict or one of {sorted(VIT_PRESETS)}, got {name!r}")
            config["vit"] = dataclasses.asdict(ViTOptions(**VIT_PRESETS[name]))
        return super().options_from_config(config)

    @classmethod
    def from_dinov2(
        cls, path: str | os.PathLike[str], config: dict[str, Any] | None = None, num_heads: int | None = None
    ) -> FrozenBackend:
        """A ``dinov2`` backend whose frozen ViT is read from an official DINOv2 file.

        ``config`` sets the rest (default preset ``dinov2-vits14``); its ``vit`` is
        replaced by the file's architecture.

        Raises:
            ModelError: if the file cannot be read as a DINOv2 state dict.
        """
        vit = load_dinov2(path, num_heads=num_heads)
        cfg = {"preset": "dinov2-vits14", **dict(config or {})}
        cfg["source"] = "dinov2"
        cfg["vit"] = vit.config
        backend = cls.from_config(cfg)
        backend.source.vit.load_state_dict(vit.state_dict())  # type: ignore[union-attr]
        return backend

    def train(self, mode: bool = True) -> FrozenBackend:
        """Set training mode; the frozen descriptor module stays in eval mode."""
        super().train(mode)
        if self.source is not None:
            self.source.eval()
        return self

    @property
    def descriptor_size(self) -> tuple[int, int]:
        """(h, w) cells of the descriptor map."""
        s = self.descriptor_stride
        return (self.input_size[0] // s, self.input_size[1] // s)

    def descriptors(self, x: torch.Tensor) -> torch.Tensor:
        """The frozen descriptor map (B, C, h_d, w_d) of (B, 3, H, W) float RGB in [0, 1], without gradients."""
        self._check_input(x)
        o = self.options
        with torch.no_grad():
            if o.source == "opencv":
                imgs = (x * 255.0).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
                d = np.stack([opencv_descriptors(im, o) for im in imgs])
                return torch.from_numpy(d).to(x.device)
            z = (
                (x - self.pixel_mean) / self.pixel_std
                if o.module_normalize == "imagenet" or o.source == "dinov2"
                else x
            )
            d = self.source(z)  # type: ignore[misc]
        want = (x.shape[0], self.head_mean.net[0].in_channels, *self.descriptor_size)
        if not isinstance(d, torch.Tensor) or tuple(d.shape) != want:
            got = tuple(d.shape) if isinstance(d, torch.Tensor) else type(d).__name__
            raise ModelError(f"the descriptor module must return a {want} map, got {got}")
        return d.float()

    def forward_preprocessed(self, x: torch.Tensor) -> FeatureMaps:
        """Feature maps of (B, 3, H, W) float RGB in [0, 1] at ``input_size``."""
        d = self.descriptors(x)
        f_m, f_i = self.head_mean(d), self.head_instance(d)
        if self.stride != self.descriptor_stride:
            size = self.output_size
            f_m = resample_cells(f_m, self.descriptor_stride, self.stride, size)
            f_i = resample_cells(f_i, self.descriptor_stride, self.stride, size)
        return FeatureMaps(normalize_features(f_m), normalize_features(f_i), None, None, self.stride)
