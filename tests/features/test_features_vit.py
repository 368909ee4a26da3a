"""DINOv2 ViT: official key layout, load_dinov2 round trip, positional-embedding interpolation, adapters."""

from __future__ import annotations

import pytest
import torch
from feature_testing import dinov2_interpolate_pos_encoding, official_state_dict, reference_forward

from lightproto.errors import InputError, ModelError
from lightproto.features import VIT_PRESETS, VisionTransformer, load_dinov2, to_dinov2_state_dict
from lightproto.features.adapters import Adapter, AdapterOptions, make_adapters
from lightproto.features.vit import ViTOptions, interpolate_pos_embed, vit_options


def _image(h: int, w: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(1, 3, h, w, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("reg", [0, 4])
def test_load_dinov2_round_trips_official_layout(tmp_path, reg):
    sd = official_state_dict(D=32, depth=2, M=4, reg=reg, seed=reg)
    path = tmp_path / "dinov2_tiny_pretrain.pth"
    torch.save(sd, path)
    vit = load_dinov2(path, num_heads=2)
    o = vit.options
    assert (o.embed_dim, o.depth, o.num_heads, o.patch_size, o.img_size, o.num_register_tokens) == (
        32,
        2,
        2,
        14,
        56,
        reg,
    )
    assert o.init_values == 1.0 and o.mlp_ratio == 4.0
    # register models interpolate with size + antialias, the others with the 0.1 offset (hub settings)
    assert (o.interpolate_offset, o.interpolate_antialias) == ((0.0, True) if reg else (0.1, False))
    # keys and shapes: everything but mask_token, which the official layout export puts back
    assert set(vit.state_dict()) == set(sd) - {"mask_token"}
    back = to_dinov2_state_dict(vit)
    assert {k: tuple(v.shape) for k, v in back.items()} == {k: tuple(v.shape) for k, v in sd.items()}
    for k in sd:
        if k != "mask_token":
            assert torch.equal(back[k], sd[k]), k
    assert torch.count_nonzero(back["mask_token"]) == 0
    # outputs: identical to an independent functional forward from the state dict
    for h, w in [(56, 56), (42, 70), (28, 112)]:
        x = _image(h, w, seed=h + w)
        with torch.no_grad():
            out = vit.forward_features(x)
            cls, patches, prenorm = reference_forward(sd, x, 2, o.interpolate_offset, o.interpolate_antialias)
        assert out.grid_size == (h // 14, w // 14)
        torch.testing.assert_close(out.cls_token, cls, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.patch_tokens, patches, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.prenorm, prenorm, atol=1e-5, rtol=1e-5)
        assert out.register_tokens.shape == (1, reg, 32)
        assert out.patch_map().shape == (1, 32, h // 14, w // 14)
        # patch_map is row-major: token (a, b) is patch_tokens[a * w0 + b]
        torch.testing.assert_close(out.patch_map()[0, :, 1, 0], patches[0, w // 14])


def test_load_dinov2_accepts_state_dict_and_chunked_keys():
    sd = official_state_dict(D=64, depth=4, M=3, seed=3)
    # block_chunks=2 layout: blocks.<chunk>.<global index>.*
    chunked = {
        (f"blocks.{int(k.split('.')[1]) // 2}.{k.split('.', 1)[1]}" if k.startswith("blocks.") else k): v
        for k, v in sd.items()
    }
    assert "blocks.1.3.norm1.weight" in chunked
    a, b = load_dinov2(sd), load_dinov2(chunked)
    assert a.options.num_heads == 1  # inferred: DINOv2 uses 64 channels per head
    x = _image(42, 42)
    with torch.no_grad():
        torch.testing.assert_close(a(x), b(x))


def test_load_dinov2_errors(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_dinov2(tmp_path / "missing.pth")
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(ModelError, match="cannot read"):
        load_dinov2(bad)
    wrapped = tmp_path / "wrapped.pth"
    torch.save({"model": official_state_dict()}, wrapped)
    with pytest.raises(ModelError, match="plain DINOv2 state dict"):
        load_dinov2(wrapped)
    sd = official_state_dict(D=32)
    with pytest.raises(ModelError, match="num_heads"):
        load_dinov2(sd)  # 32 is not a multiple of 64: the head count must be given
    swiglu = {k: v for k, v in official_state_dict(D=64).items() if ".mlp." not in k}
    swiglu["blocks.0.mlp.w12.weight"] = torch.zeros(8, 64)
    with pytest.raises(ModelError, match="SwiGLU"):
        load_dinov2(swiglu)
    with pytest.raises(ModelError, match="does not match arch"):
        load_dinov2(official_state_dict(D=64), arch="vits14")
    incomplete = official_state_dict(D=64)
    del incomplete["blocks.1.attn.proj.weight"]
    with pytest.raises(ModelError, match="missing"):
        load_dinov2(incomplete)


def test_vit_presets_match_dinov2_definitions():
    # DINOv2 vision_transformer.py: vit_small 384/12/6, vit_base 768/12/12, vit_large 1024/24/16, mlp_ratio 4;
    # hub: img_size 518, patch 14, init_values 1.0; _reg: 4 registers, offset 0, antialias
    expect = {"vits14": (384, 12, 6), "vitb14": (768, 12, 12), "vitl14": (1024, 24, 16)}
    for name, (d, depth, heads) in expect.items():
        for full in (name, name + "_reg4"):
            o = vit_options(full)
            assert (o.embed_dim, o.depth, o.num_heads, o.mlp_ratio, o.img_size, o.patch_size) == (
                d,
                depth,
                heads,
                4.0,
                518,
                14,
            )
            assert o.init_values == 1.0
            reg = full.endswith("_reg4")
            assert (o.num_register_tokens, o.interpolate_offset, o.interpolate_antialias) == (
                (4, 0.0, True) if reg else (0, 0.1, False)
            )
    vit = VisionTransformer("vits14")  # shapes of F.2's table
    sd = vit.state_dict()
    assert sd["pos_embed"].shape == (1, 1370, 384)
    assert sd["patch_embed.proj.weight"].shape == (384, 3, 14, 14)
    assert sd["blocks.11.attn.qkv.weight"].shape == (1152, 384)
    assert sd["blocks.11.mlp.fc1.weight"].shape == (1536, 384)
    assert sd["blocks.11.ls2.gamma"].shape == (384,)
    assert "mask_token" not in sd and "register_tokens" not in sd
    assert set(VIT_PRESETS) >= {"vits14", "vitb14", "vitl14", "vits14_reg4", "vit-tiny14", "vit-micro14"}


@pytest.mark.parametrize(
    "offset, antialias, hw",
    [(0.1, False, (35 * 14, 46 * 14)), (0.1, False, (24 * 14, 32 * 14)), (0.0, True, (35 * 14, 46 * 14)),
     (0.0, True, (20 * 14, 20 * 14)), (0.1, False, (37 * 14, 37 * 14)), (0.1, False, (74 * 14, 18 * 14))],
)  # fmt: skip
def test_interpolate_pos_embed_matches_dinov2_formula(offset, antialias, hw):
    g = torch.Generator().manual_seed(1)
    pe = torch.randn(1, 1 + 37 * 37, 16, generator=g)
    h0, w0 = hw[0] // 14, hw[1] // 14
    x = torch.zeros(1, 1 + h0 * w0, 16)
    ref = dinov2_interpolate_pos_encoding(pe, x, hw[0], hw[1], 14, offset, antialias)
    got = interpolate_pos_embed(pe, hw[0], hw[1], 14, offset, antialias)
    assert got.shape == (1, 1 + h0 * w0, 16)
    torch.testing.assert_close(got, ref, atol=0, rtol=0)
    torch.testing.assert_close(got[:, 0], pe[:, 0])  # CLS entry untouched


def test_interpolate_pos_embed_offset_is_not_size():
    """The 0.1 offset must be passed as a scale factor: resizing with size= gives other values (pin)."""
    pe = torch.randn(1, 1 + 37 * 37, 8, generator=torch.Generator().manual_seed(2))
    with_offset = interpolate_pos_embed(pe, 490, 644, 14, 0.1, False)
    with_size = interpolate_pos_embed(pe, 490, 644, 14, 0.0, False)
    assert with_offset.shape == with_size.shape == (1, 1 + 35 * 46, 8)
    assert (with_offset - with_size).abs().max() > 1e-3
    # 37 x 37 patches on a square image: no resampling at all; 16 patches on a non-square image: resampled
    assert interpolate_pos_embed(pe, 518, 518, 14, 0.1, False) is pe
    pe4 = torch.randn(1, 17, 8, generator=torch.Generator().manual_seed(3))
    assert interpolate_pos_embed(pe4, 28, 112, 14, 0.1, False) is not pe4


def test_vit_rejects_bad_input_and_options():
    vit = VisionTransformer("vit-micro14")
    with pytest.raises(InputError, match="multiples of patch_size"):
        vit.forward_features(torch.zeros(1, 3, 30, 42))
    with pytest.raises(InputError, match=r"\(B, 3, H, W\)"):
        vit.forward_features(torch.zeros(3, 28, 28))
    with pytest.raises(InputError, match="num_heads"):
        ViTOptions(embed_dim=30, num_heads=4)
    with pytest.raises(InputError, match="arch"):
        vit_options("vitg14")
    with pytest.raises(InputError, match="adapters"):
        vit.forward_features(torch.zeros(1, 3, 28, 28), make_adapters(96, 2, AdapterOptions(rank=4)))


def test_adapters_start_as_identity_and_train():
    torch.manual_seed(0)
    vit = VisionTransformer("vit-micro14").eval()
    vit.requires_grad_(False)
    adapters = make_adapters(96, 4, AdapterOptions(rank=8, scale=1.0))
    x = _image(28, 42)
    plain = vit.forward_features(x).prenorm
    adapted = vit.forward_features(x, adapters).prenorm
    assert torch.equal(plain, adapted)  # zero-initialised up-projection: exactly the frozen output
    # the up-projection gets a gradient (the down-projection not yet: up is zero), the frozen ViT none
    vit.forward_features(x, adapters).patch_tokens.square().sum().backward()
    assert all(a.up.weight.grad is not None and a.up.weight.grad.abs().sum() > 0 for a in adapters)
    assert all(p.grad is None for p in vit.parameters())
    with torch.no_grad():
        adapters[0].up.weight.normal_(0, 0.1)
    assert not torch.allclose(vit.forward_features(x, adapters).prenorm, plain)


def test_adapter_matches_adaptformer_formula():
    a = Adapter(12, 4, scale=0.5)
    with torch.no_grad():
        a.up.weight.normal_()
        a.up.bias.normal_()
    x = torch.randn(3, 5, 12)
    ref = 0.5 * a.up(
        torch.nn.functional.gelu(a.down(torch.nn.functional.layer_norm(x, (12,), a.norm.weight, a.norm.bias, 1e-6)))
    )
    torch.testing.assert_close(a(x), ref)
    assert a.norm.eps == 1e-6 and torch.count_nonzero(a.down.bias) == 0
    assert make_adapters(12, 3, AdapterOptions(rank=0)) is None
    with pytest.raises(InputError, match="rank"):
        AdapterOptions(rank=-1)
    d = AdapterOptions()
    assert (d.rank, d.scale, d.dropout) == (128, 1.0, 0.0)  # the official code's values (PAPER_NOTES B.2)
