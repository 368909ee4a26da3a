"""Backend protocol helpers: cell-exact resampling, input checks, options <-> dicts, the registry."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lightproto.errors import InputError
from lightproto.features import (
    ConvBackend,
    FeatureBackend,
    available_backends,
    backend_presets,
    build_backend,
    register_backend,
)
from lightproto.features.base import (
    as_image_batch,
    divisible_size,
    minmax_normalize,
    normalize_features,
    options_from_dict,
    resample_cells,
    resize_images,
)
from lightproto.features.conv import ConvOptions
from lightproto.features.decoder import DecoderOptions
from lightproto.geometry import cell_centers


def test_divisible_size_rounds_up_without_the_official_extra_patch():
    assert divisible_size((480, 640), 14) == (490, 644)  # the paper's 35 x 46 tokens
    assert divisible_size((476, 644), 14) == (476, 644)  # official code: 476 -> 490 (+14 on a divisible side)
    assert divisible_size((1, 14), 14) == (14, 14)
    assert divisible_size((15, 29), 14) == (28, 42)
    with pytest.raises(InputError, match="size"):
        divisible_size((0, 5), 14)


def _u_map(n_cells_h: int, n_cells_w: int, stride: float) -> torch.Tensor:
    """A (1, 2, h, w) map holding the (u, v) pixel centre of each cell (geometry.cell_centers)."""
    c = cell_centers(n_cells_h, n_cells_w, stride)
    return torch.from_numpy(c).permute(2, 0, 1).unsqueeze(0).float()


@pytest.mark.parametrize("src, dst", [(14, 4), (14, 3), (16, 8), (8, 4), (12, 6), (14, 7), (3, 12), (4, 14)])
def test_resample_cells_lands_on_cell_centres(src, dst):
    H, W = 14 * 12, 14 * 16  # 168 x 224
    x = _u_map(H // src, W // src, src)
    out_hw = (H // dst, W // dst)
    y = resample_cells(x, src, dst, out_hw)
    want = _u_map(*out_hw, dst)
    # bilinear reproduces a linear function exactly between the first and the last source centres,
    # and repeats the border value outside them
    for axis, n in ((0, W // src), (1, H // src)):
        lo, hi = (src - 1) / 2, src * (n - 1) + (src - 1) / 2
        np.testing.assert_allclose(y[0, axis].numpy(), want[0, axis].clamp(lo, hi).numpy(), atol=1e-4)
    assert y.shape == (1, 2, *out_hw)


def test_resample_cells_against_the_official_misaligned_nearest():
    """Nearest takes the nearest source centre; the official floor(dst * scale) is shifted (pin)."""
    x = _u_map(3, 4, 14)  # u centres 6.5, 20.5, 34.5, 48.5
    y = resample_cells(x, 14, 4, (10, 14), mode="nearest")[0, 0, 0]
    # stride-4 centres 1.5, 5.5, ..., 53.5 take the nearest stride-14 centre; u = 13.5 and 41.5 are ties
    # (exactly between two centres) and go to the higher one
    want = torch.tensor([6.5, 6.5, 6.5, 20.5, 20.5, 20.5, 20.5, 34.5, 34.5, 34.5, 48.5, 48.5, 48.5, 48.5])
    torch.testing.assert_close(y, want)
    official = torch.nn.functional.interpolate(x, size=(10, 14), mode="nearest")[0, 0, 0]
    assert torch.nonzero(official != want).flatten().tolist() == [3, 10]
    # the paper's grid: 46 tokens (644 px) -> stride 3 (214 cells); the official floor rule picks a
    # token that is not the nearest at u = 28, 70, ... (20.5 instead of 34.5 for u = 28)
    row = _u_map(1, 46, 14)
    ours = resample_cells(row, 14, 3, (1, 214), mode="nearest")[0, 0, 0]
    off = torch.nn.functional.interpolate(row, size=(1, 214), mode="nearest")[0, 0, 0]
    assert torch.nonzero(ours != off).flatten().tolist() == [9, 23, 37, 51, 65, 79, 93]
    assert (float(ours[9]), float(off[9])) == (34.5, 20.5)
    u = 3 * torch.arange(214.0) + 1
    assert float((ours - u).abs().max()) == 6.5 and float((off - u).abs().max()) == 7.5  # 7 = half a token
    with pytest.raises(InputError, match="mode"):
        resample_cells(x, 14, 4, (10, 14), mode="bicubic")


def test_resize_images_maps_pixel_centres_like_camera_resized():
    # a linear ramp u -> u' = (u + 0.5) * s - 0.5 under bilinear align_corners=False (no antialias needed: upscale)
    x = torch.arange(8.0).view(1, 1, 1, 8).expand(1, 1, 4, 8)
    y = resize_images(x, (8, 16))[0, 0, 0]
    u_new = torch.arange(16.0)
    u_old = (u_new + 0.5) / 2 - 0.5
    inside = (u_old >= 0) & (u_old <= 7)
    torch.testing.assert_close(y[inside], u_old[inside])
    assert resize_images(x, (4, 8)) is x


def test_as_image_batch_checks_and_accepts():
    img = np.zeros((20, 30, 3), np.uint8)
    assert as_image_batch(img).shape == (1, 20, 30, 3)
    assert as_image_batch(np.stack([img, img])).shape == (2, 20, 30, 3)
    assert as_image_batch(torch.zeros(2, 20, 30, 3, dtype=torch.uint8)).shape == (2, 20, 30, 3)
    for bad, msg in [
        (img.astype(np.float32), "float32"),
        (np.zeros((20, 30), np.uint8), "shape"),
        (np.zeros((1, 20, 30, 4), np.uint8), "shape"),
        (torch.zeros(1, 20, 30, 3), "torch.float32"),
        ([img], "list"),
        (np.zeros((0, 20, 30, 3), np.uint8), "at least one"),
    ]:
        with pytest.raises(InputError, match="images"):
            as_image_batch(bad)
        with pytest.raises(InputError, match=msg):
            as_image_batch(bad)


def test_minmax_and_unit_normalisation():
    x = torch.randn(3, 5, 7, generator=torch.Generator().manual_seed(0))
    m = minmax_normalize(x)
    assert torch.all(m.amin(dim=(1, 2)) == 0) and torch.allclose(m.amax(dim=(1, 2)), torch.ones(3))
    assert torch.equal(minmax_normalize(torch.full((1, 2, 2), 3.0)), torch.zeros(1, 2, 2))
    f = normalize_features(torch.randn(2, 6, 4, 5))
    torch.testing.assert_close(f.norm(dim=1), torch.ones(2, 4, 5))


def test_options_from_dict_rejects_unknown_and_converts_lists():
    o = options_from_dict(ConvOptions, {"input_size": [64, 96], "widths": [8, 16, 32, 64]})
    assert o.input_size == (64, 96) and o.widths == (8, 16, 32, 64)
    with pytest.raises(InputError, match=r"unknown key\(s\) \['widht'\]"):
        options_from_dict(ConvOptions, {"widht": 3})
    with pytest.raises(InputError, match="input_size"):
        options_from_dict(ConvOptions, {"input_size": [16, 96]})
    with pytest.raises(InputError, match="must be a dict"):
        options_from_dict(ConvOptions, [1, 2])
    with pytest.raises(InputError, match="level_strides"):
        DecoderOptions(level_strides=(4, 8, 16))


def test_registry_names_and_errors():
    assert available_backends() == ["conv", "frozen", "mobilenet", "vit-adapter"]
    assert backend_presets("vit-adapter") == ["micro", "paper", "small", "tiny"]
    assert backend_presets("frozen") == ["dinov2-vitb14", "dinov2-vits14", "opencv", "opencv-sift"]
    with pytest.raises(InputError, match=r"\['conv', 'frozen', 'mobilenet', 'vit-adapter'\]"):
        build_backend("dino")
    with pytest.raises(InputError, match="preset"):
        build_backend("conv", {"preset": "huge"})
    with pytest.raises(InputError, match="config"):
        build_backend("conv", "small")  # type: ignore[arg-type]
    assert register_backend(ConvBackend) is ConvBackend  # re-registering the same class is fine

    class Other(ConvBackend):
        name = "conv"

    with pytest.raises(InputError, match="already registered"):
        register_backend(Other)
    with pytest.raises(InputError, match="FeatureBackend"):
        register_backend(int)  # type: ignore[arg-type]

    class Nameless(ConvBackend):
        name = ""

    with pytest.raises(InputError, match="name"):
        register_backend(Nameless)


def test_custom_backend_registers_and_builds():
    class Const(FeatureBackend):
        name = "test-const"
        options_class = ConvOptions
        presets = {"only": {}}
        default_preset = "only"

        def __init__(self, options, preset=None):
            super().__init__(options, preset)
            self.stride, self.feature_dim = 32, 2
            self.w = torch.nn.Parameter(torch.ones(2))

        def forward_preprocessed(self, x):
            from lightproto.types import FeatureMaps

            f = self.w.view(1, 2, 1, 1).expand(x.shape[0], 2, *self.output_size)
            return FeatureMaps(normalize_features(f), normalize_features(f), None, None, self.stride)

    from lightproto.features import _REGISTRY

    try:
        register_backend(Const)
        b = build_backend("test-const", {"input_size": [64, 96]})
        fm = b(np.zeros((64, 96, 3), np.uint8))
        assert fm.mean.shape == (1, 2, 2, 3) and b.trainable_parameters() == [b.w]
    finally:
        _REGISTRY.pop("test-const", None)


@pytest.mark.parametrize(
    "name, preset",
    [("vit-adapter", p) for p in ("paper", "small", "tiny", "micro")]
    + [("frozen", p) for p in ("opencv", "opencv-sift", "dinov2-vits14", "dinov2-vitb14")]
    + [("conv", p) for p in ("tiny", "small", "base")]
    + [("mobilenet", p) for p in ("oidv4", "oidv4-s8", "oidv4-finetune", "oidv4-adapters", "torchvision")],
)
def test_every_preset_resolves_to_a_complete_json_config(name, preset):
    """Config resolution only (no weights built): JSON round trip gives the same options, preset pinned."""
    from lightproto.features import _REGISTRY

    cls = _REGISTRY[name]
    options, p = cls.options_from_config({"preset": preset})
    assert p == preset
    from lightproto.features.base import options_to_dict

    cfg = {"preset": p, **options_to_dict(options)}
    again, _ = cls.options_from_config(json.loads(json.dumps(cfg)))
    assert again == options


def test_paper_preset_is_the_official_configuration():
    from lightproto.features import VitAdapterBackend

    o, _ = VitAdapterBackend.options_from_config(None)
    assert o.input_size == (490, 644)  # 480 x 640 rounded up to 35 x 46 patches
    assert (o.backbone.embed_dim, o.backbone.depth, o.backbone.num_heads, o.backbone.num_register_tokens) == (
        768, 12, 12, 0,
    )  # fmt: skip
    assert not o.train_backbone and (o.adapter.rank, o.adapter.scale, o.adapter.dropout) == (128, 1.0, 0.0)
    d = o.decoder
    assert (d.dim, d.num_heads, d.enc_layers, d.dec_layers, d.ffn_dim, d.dropout) == (256, 4, 6, 6, 512, 0.2)
    assert (d.fg_ffn_dim, d.fg_dropout, d.level_strides, d.gn_groups) == (2048, 0.1, (12, 6, 3), 32)
    assert o.feature_dim == 128
    assert d.upsample == "bilinear"  # the paper; the official code's "nearest" is an option


def test_resize_to_input_is_the_one_resize_of_inference_and_training():
    from lightproto.features.base import resize_to_input

    img = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    assert resize_to_input(img, (4, 6)) is img
    # shrinking by 2 in both directions averages 2x2 blocks (area)
    blocks = np.zeros((4, 4, 3), np.uint8)
    blocks[:2, :2] = 10
    blocks[:2, 2:] = 30
    blocks[2:, :2] = 50
    blocks[2:, 2:] = 70
    small = resize_to_input(blocks, (2, 2))
    np.testing.assert_array_equal(small[..., 0], [[10, 30], [50, 70]])
    # growing is bilinear: a constant image stays constant, and the size is (H, W)
    big = resize_to_input(np.full((3, 5, 3), 77, np.uint8), (7, 9))
    assert big.shape == (7, 9, 3) and (big == 77).all()
