"""A DINOv2-architecture Vision Transformer, its presets, and a loader for official DINOv2 weights.

The module layout and parameter names are those of DINOv2's ``DinoVisionTransformer``
built by its hub with ``block_chunks=0`` (PAPER_NOTES F), so an official
``dinov2_vit*14[_reg4]_pretrain.pth`` state dict loads with ``strict=True`` once its
unused ``mask_token`` is dropped. Nothing is downloaded: :func:`load_dinov2` reads a file
the user already has.

Forward (DINOv2 ``forward_features``): patch embedding (a 14x14 stride-14 conv), CLS
token prepended, the positional embedding interpolated to the token grid
(:meth:`VisionTransformer.interpolate_pos_encoding`, exactly DINOv2's formula), register
tokens inserted after CLS (no positional embedding), the blocks
``x += ls1 * attn(norm1 x); x += ls2 * mlp(norm2 x)`` (+ an optional AdaptFormer adapter
parallel to the MLP), the final LayerNorm.

Token (a, b) covers input pixels ``14 b .. 14 b + 13``; its centre is
``14 b + 6.5``: the token grid is a stride-14 map in the sense of
:mod:`lightproto.features.base`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError, ModelError
from ..validation import check_bool, check_range
from .adapters import Adapter
from .base import options_to_dict

__all__ = [
    "ViTOptions",
    "VIT_PRESETS",
    "vit_options",
    "VisionTransformer",
    "ViTFeatures",
    "load_dinov2",
    "to_dinov2_state_dict",
    "interpolate_pos_embed",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViTOptions:
    """Architecture of a DINOv2-style ViT (defaults: ViT-S/14 as the DINOv2 hub builds it).

    Attributes:
        embed_dim: token width D.
        depth: number of transformer blocks.
        num_heads: attention heads; D must be divisible by it (DINOv2: D / 64).
        mlp_ratio: MLP hidden width / D (hidden = int(D * mlp_ratio)).
        patch_size: pixels per patch side (14 for DINOv2).
        img_size: training image side; the positional embedding holds
            ``(img_size // patch_size) ** 2`` patch entries (518 -> 37 x 37).
        num_register_tokens: register tokens inserted after CLS (4 for ``_reg4`` models).
        init_values: LayerScale initial value; None builds no LayerScale (no ``ls1``/``ls2``).
        qkv_bias, proj_bias, ffn_bias: bias terms of the qkv, attention output and MLP linears.
        interpolate_offset: DINOv2's positional-embedding interpolation offset: > 0 resizes
            with ``scale_factor = (h0 + offset) / M`` (non-register hub models: 0.1),
            0 resizes with ``size = (h0, w0)`` (register models).
        interpolate_antialias: antialiased bicubic interpolation (register models: True).
    """

    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    mlp_ratio: float = 4.0
    patch_size: int = 14
    img_size: int = 518
    num_register_tokens: int = 0
    init_values: float | None = 1.0
    qkv_bias: bool = True
    proj_bias: bool = True
    ffn_bias: bool = True
    interpolate_offset: float = 0.1
    interpolate_antialias: bool = False

    def __post_init__(self) -> None:
        for name in ("embed_dim", "depth", "num_heads", "patch_size", "img_size"):
            check_range(name, getattr(self, name), 1, None, integer=True)
        check_range("num_register_tokens", self.num_register_tokens, 0, None, integer=True)
        check_range("mlp_ratio", self.mlp_ratio, 0.0, None, low_open=True)
        check_range("interpolate_offset", self.interpolate_offset, 0.0, 1.0, high_open=True)
        if self.init_values is not None:
            check_range("init_values", self.init_values, 0.0, None, low_open=True)
        if self.embed_dim % self.num_heads:
            raise InputError(f"embed_dim must be divisible by num_heads={self.num_heads}, got {self.embed_dim}")
        if self.img_size < self.patch_size:
            raise InputError(f"img_size must be >= patch_size={self.patch_size}, got {self.img_size}")
        for name in ("qkv_bias", "proj_bias", "ffn_bias", "interpolate_antialias"):
            check_bool(name, getattr(self, name))

    @property
    def pos_grid(self) -> int:
        """M: side of the square positional-embedding grid (37 for 518 / 14)."""
        return self.img_size // self.patch_size

    @property
    def mlp_hidden(self) -> int:
        """Hidden width of the MLP."""
        return int(self.embed_dim * self.mlp_ratio)


_REG = {"num_register_tokens": 4, "interpolate_offset": 0.0, "interpolate_antialias": True}

#: Named architectures. ``vits14``/``vitb14``/``vitl14`` (+ ``_reg4``) are DINOv2's hub models
#: (img_size 518, patch 14, LayerScale, MLP ratio 4; register models interpolate with
#: ``size`` and antialias). The ``vit-*14`` presets are small configurations for training from
#: scratch on a CPU (same architecture, fewer and narrower blocks, a 32 x 32 position grid).
VIT_PRESETS: dict[str, dict[str, Any]] = {
    "vits14": dict(embed_dim=384, depth=12, num_heads=6),
    "vitb14": dict(embed_dim=768, depth=12, num_heads=12),
    "vitl14": dict(embed_dim=1024, depth=24, num_heads=16),
    "vits14_reg4": dict(embed_dim=384, depth=12, num_heads=6, **_REG),
    "vitb14_reg4": dict(embed_dim=768, depth=12, num_heads=12, **_REG),
    "vitl14_reg4": dict(embed_dim=1024, depth=24, num_heads=16, **_REG),
    "vit-tiny14": dict(embed_dim=192, depth=6, num_heads=3, img_size=448, init_values=0.1),
    "vit-micro14": dict(embed_dim=96, depth=4, num_heads=2, img_size=448, init_values=0.1),
}


def vit_options(arch: str | ViTOptions | dict[str, Any], **overrides: Any) -> ViTOptions:
    """Options of a named ViT preset (see :data:`VIT_PRESETS`), a dict of fields, or options as given.

    Example:
        >>> vit_options("vitb14").embed_dim, vit_options("vitb14_reg4").num_register_tokens
        (768, 4)
    """
    if isinstance(arch, ViTOptions):
        return dataclasses.replace(arch, **overrides) if overrides else arch
    if isinstance(arch, dict):
        from .base import options_from_dict

        return options_from_dict(ViTOptions, {**arch, **overrides}, "vit")
    if arch not in VIT_PRESETS:
        raise InputError(f"arch must be one of {sorted(VIT_PRESETS)}, got {arch!r}")
    return ViTOptions(**{**VIT_PRESETS[arch], **overrides})


# --------------------------------------------------------------------------------------------
# Layers (DINOv2 names: patch_embed.proj, blocks.N.{norm1, attn.qkv, attn.proj, ls1.gamma, norm2,
# mlp.fc1, mlp.fc2, ls2.gamma}, norm)


class PatchEmbed(nn.Module):
    """(B, 3, H, W) -> (B, H/p * W/p, D) tokens, row-major; a p x p stride-p conv."""

    def __init__(self, patch_size: int, embed_dim: int, in_chans: int = 3) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection (DINOv2 ``Attention``).

    qkv output channels: the first D are q, the next D k, the last D v; inside each,
    heads are contiguous chunks of D / heads. Scale (D / heads) ** -0.5.
    """

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool = True, proj_bias: bool = True) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim, bias=proj_bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, C // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class Mlp(nn.Module):
    """fc1 -> exact GELU -> fc2."""

    def __init__(self, dim: int, hidden: int, bias: bool = True) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden, bias=bias)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class LayerScale(nn.Module):
    """Per-channel scale ``x * gamma`` (parameter name ``gamma`` as in DINOv2)."""

    def __init__(self, dim: int, init_values: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(init_values * torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Block(nn.Module):
    """A pre-norm transformer block with LayerScale; an optional adapter runs parallel to the MLP.

    ``x <- x + ls1(attn(norm1(x)))``; ``x <- x + ls2(mlp(norm2(x))) + adapter(x)``, the
    adapter reading the post-attention ``x`` (AdaptFormer, PAPER_NOTES B.2).
    """

    def __init__(self, o: ViTOptions) -> None:
        super().__init__()
        d = o.embed_dim
        self.norm1 = nn.LayerNorm(d, eps=1e-6)
        self.attn = Attention(d, o.num_heads, o.qkv_bias, o.proj_bias)
        self.ls1: nn.Module = LayerScale(d, o.init_values) if o.init_values is not None else nn.Identity()
        self.norm2 = nn.LayerNorm(d, eps=1e-6)
        self.mlp = Mlp(d, o.mlp_hidden, o.ffn_bias)
        self.ls2: nn.Module = LayerScale(d, o.init_values) if o.init_values is not None else nn.Identity()

    def forward(self, x: torch.Tensor, adapter: Adapter | None = None) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        y = self.ls2(self.mlp(self.norm2(x)))
        if adapter is not None:
            y = y + adapter(x)
        return x + y


@dataclass(eq=False)
class ViTFeatures:
    """Outputs of :meth:`VisionTransformer.forward_features` (DINOv2's dict, as fields).

    Attributes:
        cls_token: (B, D) ``x_norm_clstoken``, after the final LayerNorm.
        patch_tokens: (B, h * w, D) ``x_norm_patchtokens``, row-major over the (h, w) grid.
        register_tokens: (B, R, D) ``x_norm_regtokens`` (R may be 0).
        prenorm: (B, 1 + R + h * w, D) ``x_prenorm``, the last block's output.
        grid_size: (h, w) = (H // patch, W // patch).
    """

    cls_token: torch.Tensor
    patch_tokens: torch.Tensor
    register_tokens: torch.Tensor
    prenorm: torch.Tensor
    grid_size: tuple[int, int]

    def patch_map(self) -> torch.Tensor:
        """(B, D, h, w) patch tokens as a stride-``patch`` feature map."""
        B, _, D = self.patch_tokens.shape
        return self.patch_tokens.transpose(1, 2).reshape(B, D, *self.grid_size)


def interpolate_pos_embed(
    pos_embed: torch.Tensor,
    height: int,
    width: int,
    patch_size: int,
    offset: float,
    antialias: bool,
) -> torch.Tensor:
    """DINOv2's ``interpolate_pos_encoding``: the positional embedding for an image of the given size.

    With ``N = M * M`` patch entries, an image of ``h0 x w0 = (height // p) x (width // p)``
    patches gets the CLS entry unchanged and the patch grid bicubically resized:

    * if ``h0 * w0 == N`` and ``height == width``: returned unchanged (no resampling);
    * ``offset > 0``: ``scale_factor = ((h0 + offset) / M, (w0 + offset) / M)`` (the
      non-register hub models use 0.1; PyTorch then maps coordinates with that scale,
      not with ``h0 / M``, so exact reproduction must pass the scale factor);
    * ``offset == 0``: ``size = (h0, w0)`` (register models, with ``antialias=True``).

    The arithmetic runs in float32 and the result is cast back to the input dtype.

    Args:
        pos_embed: (1, 1 + M * M, D) float tensor, entry 0 = CLS, then the row-major grid.
        height: image height in pixels.
        width: image width in pixels.
        patch_size: pixels per patch.
        offset: DINOv2's ``interpolate_offset``.
        antialias: DINOv2's ``interpolate_antialias``.

    Returns:
        (1, 1 + h0 * w0, D) tensor.

    Example:
        >>> pe = torch.arange(1 + 16, dtype=torch.float32).reshape(1, 17, 1)
        >>> interpolate_pos_embed(pe, 56, 56, 14, 0.1, False).shape   # 4 x 4 patches: unchanged
        torch.Size([1, 17, 1])
        >>> interpolate_pos_embed(pe, 28, 56, 14, 0.0, True).shape
        torch.Size([1, 9, 1])
    """
    n = pos_embed.shape[1] - 1
    h0, w0 = height // patch_size, width // patch_size
    if h0 * w0 == n and height == width:
        return pos_embed
    previous_dtype = pos_embed.dtype
    pe = pos_embed.float()
    cls_pos, patch_pos = pe[:, 0], pe[:, 1:]
    dim = pe.shape[-1]
    M = int(math.sqrt(n))
    if M * M != n:
        raise InputError(f"pos_embed must hold 1 + M*M entries, got {pos_embed.shape[1]}")
    if offset:
        kwargs: dict[str, Any] = {"scale_factor": (float(h0 + offset) / M, float(w0 + offset) / M)}
    else:
        kwargs = {"size": (h0, w0)}
    grid = F.interpolate(
        patch_pos.reshape(1, M, M, dim).permute(0, 3, 1, 2), mode="bicubic", antialias=antialias, **kwargs
    )
    if tuple(grid.shape[-2:]) != (h0, w0):  # DINOv2 asserts this
        raise InputError(f"positional embedding resized to {tuple(grid.shape[-2:])}, expected {(h0, w0)}")
    grid = grid.permute(0, 2, 3, 1).reshape(1, -1, dim)
    return torch.cat((cls_pos.unsqueeze(0), grid), dim=1).to(previous_dtype)


class VisionTransformer(nn.Module):
    """DINOv2 ``DinoVisionTransformer`` (no head, no mask token, ``block_chunks=0``).

    Args:
        options: the architecture (:class:`ViTOptions`, a preset name or a dict).

    Example:
        >>> vit = VisionTransformer("vit-micro14").eval()
        >>> out = vit.forward_features(torch.zeros(1, 3, 28, 42))
        >>> out.patch_map().shape, out.cls_token.shape
        (torch.Size([1, 96, 2, 3]), torch.Size([1, 96]))
    """

    def __init__(self, options: ViTOptions | str | dict[str, Any] = "vits14") -> None:
        super().__init__()
        o = vit_options(options)
        self.options = o
        self.patch_size = o.patch_size
        self.embed_dim = o.embed_dim
        self.patch_embed = PatchEmbed(o.patch_size, o.embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, o.embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + o.pos_grid**2, o.embed_dim))
        if o.num_register_tokens:
            self.register_tokens: nn.Parameter | None = nn.Parameter(torch.zeros(1, o.num_register_tokens, o.embed_dim))
        else:
            self.register_tokens = None
        self.blocks = nn.ModuleList([Block(o) for _ in range(o.depth)])
        self.norm = nn.LayerNorm(o.embed_dim, eps=1e-6)
        self.init_weights()

    @property
    def config(self) -> dict[str, Any]:
        """The architecture as a JSON-able dict (``VisionTransformer(config)`` rebuilds it)."""
        return options_to_dict(self.options)

    def init_weights(self) -> None:
        """DINOv2's initialisation: trunc-normal(0.02) pos_embed and linears, tiny CLS/registers."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        if self.register_tokens is not None:
            nn.init.normal_(self.register_tokens, std=1e-6)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def interpolate_pos_encoding(self, height: int, width: int) -> torch.Tensor:
        """(1, 1 + h0 * w0, D) positional embedding of a ``height x width`` image (:func:`interpolate_pos_embed`)."""
        return interpolate_pos_embed(
            self.pos_embed,
            height,
            width,
            self.patch_size,
            self.options.interpolate_offset,
            self.options.interpolate_antialias,
        )

    def prepare_tokens(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised image -> (B, 1 + R + h * w, D) tokens [CLS, registers, patches]."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise InputError(f"x must be (B, 3, H, W), got shape {tuple(x.shape)}")
        H, W = x.shape[-2:]
        p = self.patch_size
        if H % p or W % p:
            raise InputError(f"x height and width must be multiples of patch_size={p}, got {H}x{W}")
        t = self.patch_embed(x)
        t = torch.cat((self.cls_token.expand(t.shape[0], -1, -1), t), dim=1)
        t = t + self.interpolate_pos_encoding(H, W)
        if self.register_tokens is not None:
            t = torch.cat((t[:, :1], self.register_tokens.expand(t.shape[0], -1, -1), t[:, 1:]), dim=1)
        return t

    def forward_features(self, x: torch.Tensor, adapters: nn.ModuleList | None = None) -> ViTFeatures:
        """Run the ViT on a normalised image batch.

        Args:
            x: (B, 3, H, W) float, ImageNet-normalised RGB; H, W multiples of the patch size.
            adapters: one :class:`~lightproto.features.adapters.Adapter` per block, or None.

        Returns:
            ViTFeatures (CLS, patch and register tokens after the final norm, pre-norm tokens).
        """
        if adapters is not None and len(adapters) != len(self.blocks):
            raise InputError(f"adapters must have one entry per block ({len(self.blocks)}), got {len(adapters)}")
        grid = (x.shape[-2] // self.patch_size, x.shape[-1] // self.patch_size)
        t = self.prepare_tokens(x)
        for i, blk in enumerate(self.blocks):
            t = blk(t, None if adapters is None else adapters[i])
        tn = self.norm(t)
        r = 0 if self.register_tokens is None else self.register_tokens.shape[1]
        return ViTFeatures(tn[:, 0], tn[:, 1 + r :], tn[:, 1 : 1 + r], t, grid)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised image -> (B, D, H / p, W / p) patch-token map."""
        return self.forward_features(x).patch_map()


# --------------------------------------------------------------------------------------------
# Official checkpoints

_CHUNKED = re.compile(r"^blocks\.(\d+)\.(\d+)\.")
_BLOCK = re.compile(r"^blocks\.(\d+)\.")


def _flatten_chunks(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``blocks.<chunk>.<i>.*`` (block_chunks > 0; i is the global index) -> ``blocks.<i>.*``."""
    if not any(_CHUNKED.match(k) for k in sd):
        return sd
    return {_CHUNKED.sub(r"blocks.\2.", k): v for k, v in sd.items()}


def _infer_options(sd: dict[str, torch.Tensor], num_heads: int | None) -> ViTOptions:
    try:
        D = int(sd["cls_token"].shape[-1])
        p = int(sd["patch_embed.proj.weight"].shape[-1])
        n = int(sd["pos_embed"].shape[1]) - 1
    except KeyError as exc:
        raise ModelError(
            f"not a DINOv2 state dict: missing key {exc.args[0]!r} (expected cls_token, pos_embed, "
            "patch_embed.proj.weight, blocks.N.*)"
        ) from None
    M = int(round(math.sqrt(n)))
    if M * M != n:
        raise ModelError(f"pos_embed must hold 1 + M*M entries, got {n + 1}")
    blocks = {int(m.group(1)) for k in sd if (m := _BLOCK.match(k))}
    if not blocks:
        raise ModelError("not a DINOv2 state dict: no blocks.N.* keys")
    if "blocks.0.mlp.w12.weight" in sd:
        raise ModelError("SwiGLU blocks (ViT-g/14) are not supported; use vits14, vitb14 or vitl14")
    if num_heads is None:
        if D % 64:
            raise ModelError(f"cannot infer num_heads for embed_dim {D} (DINOv2 uses 64 per head); pass num_heads")
        num_heads = D // 64
    reg = int(sd["register_tokens"].shape[1]) if "register_tokens" in sd else 0
    interp: dict[str, Any] = dict(interpolate_offset=0.0, interpolate_antialias=True) if reg else {}
    try:
        return ViTOptions(
            embed_dim=D,
            depth=max(blocks) + 1,
            num_heads=num_heads,
            mlp_ratio=sd["blocks.0.mlp.fc1.weight"].shape[0] / D,
            patch_size=p,
            img_size=M * p,
            num_register_tokens=reg,
            init_values=1.0 if "blocks.0.ls1.gamma" in sd else None,
            qkv_bias="blocks.0.attn.qkv.bias" in sd,
            proj_bias="blocks.0.attn.proj.bias" in sd,
            ffn_bias="blocks.0.mlp.fc1.bias" in sd,
            **interp,
        )
    except KeyError as exc:
        raise ModelError(f"not a DINOv2 state dict: missing key {exc.args[0]!r}") from None
    except InputError as exc:
        raise ModelError(f"inconsistent DINOv2 state dict: {exc}") from None


def load_dinov2(
    path: str | os.PathLike[str] | dict[str, torch.Tensor],
    arch: str | ViTOptions | None = None,
    num_heads: int | None = None,
) -> VisionTransformer:
    """Build a :class:`VisionTransformer` from an official DINOv2 ``.pth`` state dict.

    The file is a plain state dict (``dinov2_vitb14_pretrain.pth`` etc., PAPER_NOTES F.1),
    read with ``torch.load(weights_only=True)`` onto the CPU. The architecture is inferred
    from the shapes (embed dim, depth, patch, position grid, registers, LayerScale), the
    head count from DINOv2's 64 channels per head unless given; ``mask_token`` is dropped;
    chunked keys ``blocks.<chunk>.<i>.*`` are flattened. Register models get DINOv2's
    register interpolation (``size=``, antialias), the others the 0.1 offset.

    Args:
        path: the ``.pth`` file, or an already loaded state dict.
        arch: optional preset name or options; the file must then match it exactly.
        num_heads: attention heads, when not ``embed_dim // 64``.

    Returns:
        The model in eval mode, on the CPU, parameters trainable (freeze as needed).

    Raises:
        ModelError: if the file is missing, unreadable, not a DINOv2 state dict, or does
            not match ``arch``.
    """
    if isinstance(path, dict):
        sd = path
        where = "state dict"
    else:
        where = os.fspath(path)
        if not os.path.isfile(where):
            raise ModelError(f"DINOv2 weights not found: {where}")
        try:
            sd = torch.load(where, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises several kinds (UnpicklingError, RuntimeError, EOFError)
            raise ModelError(f"cannot read DINOv2 weights {where}: {exc}") from None
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        keys = sorted(sd)[:5] if isinstance(sd, dict) else type(sd).__name__
        raise ModelError(f"{where} is not a plain DINOv2 state dict of tensors (got {keys})")
    sd = _flatten_chunks({k: v for k, v in sd.items() if k != "mask_token"})
    want = None if arch is None else vit_options(arch)
    # with an arch, the head count comes from it (1 divides any width, so it serves for the comparison)
    inferred = _infer_options(sd, num_heads if want is None or num_heads is not None else 1)
    if want is not None:
        # the head count and the interpolation mode are not stored in the file: they come from arch
        free = {"num_heads", "interpolate_offset", "interpolate_antialias"}
        diff = {
            f.name: (getattr(inferred, f.name), getattr(want, f.name))
            for f in dataclasses.fields(ViTOptions)
            if f.name not in free and getattr(inferred, f.name) != getattr(want, f.name)
        }
        if diff:
            raise ModelError(f"{where} does not match arch {arch!r}: (file, arch) = {diff}")
        inferred = want if num_heads is None else dataclasses.replace(want, num_heads=num_heads)
    model = VisionTransformer(inferred)
    result = model.load_state_dict(sd, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ModelError(
            f"{where} does not fit the inferred ViT: missing {result.missing_keys[:8]}, "
            f"unexpected {result.unexpected_keys[:8]}"
        )
    log.info("loaded DINOv2 %s from %s", options_to_dict(inferred), where)
    return model.eval()


def to_dinov2_state_dict(model: VisionTransformer) -> dict[str, torch.Tensor]:
    """The model's weights in the official DINOv2 key layout (adds a zero ``mask_token``, as DINOv2 initialises it).

    The result loads with ``strict=True`` into DINOv2's own ``DinoVisionTransformer``
    built with the same arguments and ``block_chunks=0``, and back through :func:`load_dinov2`.
    """
    sd = {k: v.detach().clone() for k, v in model.state_dict().items()}
    sd["mask_token"] = torch.zeros(1, model.embed_dim, dtype=model.cls_token.dtype)
    return sd
