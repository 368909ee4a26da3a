"""Shared test code for the feature backends: official-layout DINOv2 state dicts and an independent reference.

The reference forward and the positional-embedding interpolation are written from
shared/PAPER_NOTES.md F.2/F.3 and DINOv2's ``vision_transformer.py`` (its naming kept:
``w`` is the image *height*), with plain functional torch, independent of
``lightproto.features.vit``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def official_state_dict(
    D: int = 32, depth: int = 2, patch: int = 14, M: int = 4, mlp: int = 4, reg: int = 0, seed: int = 0
) -> dict[str, torch.Tensor]:
    """A random state dict with exactly the key names and shapes of a DINOv2 hub checkpoint (F.2 table)."""
    g = torch.Generator().manual_seed(seed)

    def r(*shape: int, std: float = 0.2) -> torch.Tensor:
        return torch.randn(*shape, generator=g) * std

    sd: dict[str, torch.Tensor] = {
        "cls_token": r(1, 1, D),
        "pos_embed": r(1, 1 + M * M, D),
        "mask_token": r(1, D),
        "patch_embed.proj.weight": r(D, 3, patch, patch, std=0.05),
        "patch_embed.proj.bias": r(D),
    }
    if reg:
        sd["register_tokens"] = r(1, reg, D)
    for n in range(depth):
        b = f"blocks.{n}."
        sd[b + "norm1.weight"] = 1 + r(D)
        sd[b + "norm1.bias"] = r(D)
        sd[b + "attn.qkv.weight"] = r(3 * D, D)
        sd[b + "attn.qkv.bias"] = r(3 * D)
        sd[b + "attn.proj.weight"] = r(D, D)
        sd[b + "attn.proj.bias"] = r(D)
        sd[b + "ls1.gamma"] = 1 + r(D)
        sd[b + "norm2.weight"] = 1 + r(D)
        sd[b + "norm2.bias"] = r(D)
        sd[b + "mlp.fc1.weight"] = r(mlp * D, D)
        sd[b + "mlp.fc1.bias"] = r(mlp * D)
        sd[b + "mlp.fc2.weight"] = r(D, mlp * D)
        sd[b + "mlp.fc2.bias"] = r(D)
        sd[b + "ls2.gamma"] = 1 + r(D)
    sd["norm.weight"] = 1 + r(D)
    sd["norm.bias"] = r(D)
    return sd


def dinov2_interpolate_pos_encoding(pos_embed, x, w, h, patch_size, interpolate_offset, interpolate_antialias):
    """DINOv2's ``interpolate_pos_encoding(x, w, h)`` re-typed from the source (w = image height)."""
    previous_dtype = x.dtype
    npatch = x.shape[1] - 1
    N = pos_embed.shape[1] - 1
    if npatch == N and w == h:
        return pos_embed
    pos_embed = pos_embed.float()
    class_pos_embed = pos_embed[:, 0]
    patch_pos_embed = pos_embed[:, 1:]
    dim = x.shape[-1]
    w0 = w // patch_size
    h0 = h // patch_size
    M = int(math.sqrt(N))
    assert N == M * M
    kwargs = {}
    if interpolate_offset:
        sx = float(w0 + interpolate_offset) / M
        sy = float(h0 + interpolate_offset) / M
        kwargs["scale_factor"] = (sx, sy)
    else:
        kwargs["size"] = (w0, h0)
    patch_pos_embed = F.interpolate(
        patch_pos_embed.reshape(1, M, M, dim).permute(0, 3, 1, 2),
        mode="bicubic",
        antialias=interpolate_antialias,
        **kwargs,
    )
    assert (w0, h0) == patch_pos_embed.shape[-2:]
    patch_pos_embed = patch_pos_embed.permute(0, 2, 3, 1).view(1, -1, dim)
    return torch.cat((class_pos_embed.unsqueeze(0), patch_pos_embed), dim=1).to(previous_dtype)


def reference_forward(sd, x, num_heads, interpolate_offset=0.1, interpolate_antialias=False, patch=14):
    """DINOv2 ``forward_features`` from the state dict alone: (cls (B, D), patch tokens (B, N, D), prenorm)."""
    B, _, w, h = x.shape
    D = sd["cls_token"].shape[-1]
    t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=patch)
    t = t.flatten(2).transpose(1, 2)
    t = torch.cat((sd["cls_token"].expand(B, -1, -1), t), dim=1)
    t = t + dinov2_interpolate_pos_encoding(sd["pos_embed"], t, w, h, patch, interpolate_offset, interpolate_antialias)
    R = 0
    if "register_tokens" in sd:
        R = sd["register_tokens"].shape[1]
        t = torch.cat((t[:, :1], sd["register_tokens"].expand(B, -1, -1), t[:, 1:]), dim=1)
    depth = 1 + max(int(k.split(".")[1]) for k in sd if k.startswith("blocks."))
    hd = D // num_heads
    for n in range(depth):
        p = lambda s, n=n: sd[f"blocks.{n}.{s}"]  # noqa: E731
        y = F.layer_norm(t, (D,), p("norm1.weight"), p("norm1.bias"), 1e-6)
        N = y.shape[1]
        qkv = (y @ p("attn.qkv.weight").T + p("attn.qkv.bias")).reshape(B, N, 3, num_heads, hd).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0] * hd**-0.5, qkv[1], qkv[2]
        a = (q @ k.transpose(-2, -1)).softmax(dim=-1)
        o = (a @ v).transpose(1, 2).reshape(B, N, D)
        o = o @ p("attn.proj.weight").T + p("attn.proj.bias")
        t = t + p("ls1.gamma") * o
        y = F.layer_norm(t, (D,), p("norm2.weight"), p("norm2.bias"), 1e-6)
        y = F.gelu(y @ p("mlp.fc1.weight").T + p("mlp.fc1.bias")) @ p("mlp.fc2.weight").T + p("mlp.fc2.bias")
        t = t + p("ls2.gamma") * y
    tn = F.layer_norm(t, (D,), sd["norm.weight"], sd["norm.bias"], 1e-6)
    return tn[:, 0], tn[:, 1 + R :], t
