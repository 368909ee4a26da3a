"""One conformance suite over every feature backend (small configurations), plus per-backend pins."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from feature_testing import official_state_dict

from lightproto.errors import InputError, ModelError
from lightproto.features import FeatureBackend, FrozenBackend, VitAdapterBackend, build_backend, resample_cells
from lightproto.types import FeatureMaps


class TinyModule(torch.nn.Module):
    """A stand-in frozen descriptor module: (B, 3, H, W) -> (B, 5, H / 8, W / 8), cell-aligned."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 5, 8, stride=8)
        g = torch.Generator().manual_seed(7)
        with torch.no_grad():
            self.conv.weight.copy_(torch.randn(self.conv.weight.shape, generator=g) * 0.05)
            self.conv.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


CASES = {
    "conv-tiny": ("conv", {"preset": "tiny", "input_size": [64, 96]}),
    "conv-odd-size": ("conv", {"preset": "tiny", "input_size": [60, 84]}),
    "conv-batchnorm-s8": ("conv", {"preset": "tiny", "input_size": [64, 96], "norm": "batch", "output_stride": 8}),
    "frozen-opencv": ("frozen", {"input_size": [64, 96]}),
    "frozen-sift-s4": (
        "frozen", {"preset": "opencv-sift", "input_size": [64, 96], "output_stride": 4, "head_kernel": 1},
    ),
    "frozen-dinov2": ("frozen", {"source": "dinov2", "vit": "vit-micro14", "input_size": [56, 84], "output_stride": 7}),
    "frozen-module": ("frozen", {"source": "module", "module_stride": 8, "module_channels": 5, "input_size": [64, 96]}),
    "mobilenet-oidv4": ("mobilenet", {"input_size": [64, 96]}),
    "mobilenet-adapters-s8": ("mobilenet", {"input_size": [64, 96], "output_stride": 8, "adapter_rank": 4,
                                            "adapter_blocks": 2, "finetune_blocks": 1, "norm": "batch"}),
    "vit-micro": ("vit-adapter", {"preset": "micro", "input_size": [56, 84]}),
    "vit-frozen-adapters": (
        "vit-adapter",
        {"preset": "micro", "input_size": [56, 70], "train_backbone": False, "adapter": {"rank": 8},
         "decoder": {"level_strides": [14, 7], "upsample": "nearest", "token_resample": "nearest"}},
    ),
}  # fmt: skip


def _build(case: str) -> FeatureBackend:
    name, cfg = CASES[case]
    kwargs = {"module": TinyModule()} if case == "frozen-module" else {}
    return build_backend(name, cfg, **kwargs)


def _images(b: FeatureBackend, n: int = 2, seed: int = 0) -> np.ndarray:
    H, W = b.input_size
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, size=(n, H // 4, W // 4, 3), dtype=np.uint8)
    return np.repeat(np.repeat(base, 4, axis=1), 4, axis=2)  # some structure for the descriptors


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    b = _build(request.param).eval()
    return request.param, b


def test_backend_output_contract(case):
    key, b = case
    imgs = _images(b)
    with torch.no_grad():
        fm = b(imgs)
    assert isinstance(fm, FeatureMaps)
    h, w = b.input_size[0] // b.stride, b.input_size[1] // b.stride
    assert b.output_size == (h, w) and fm.stride == b.stride
    assert fm.mean.shape == fm.instance.shape == (2, b.feature_dim, h, w)
    assert fm.mean.dtype == torch.float32
    torch.testing.assert_close(fm.mean.norm(dim=1), torch.ones(2, h, w), atol=1e-5, rtol=0)
    torch.testing.assert_close(fm.instance.norm(dim=1), torch.ones(2, h, w), atol=1e-5, rtol=0)
    if b.has_foreground:
        for fg in (fm.fg_mean, fm.fg_instance):
            assert fg.shape == (2, h, w) and float(fg.min()) >= 0.0 and float(fg.max()) <= 1.0
    else:
        assert fm.fg_mean is None and fm.fg_instance is None
    assert json.loads(json.dumps(b.config)) == b.config


def test_backend_is_deterministic_and_rebuilds_from_config(case):
    key, b = case
    imgs = _images(b, seed=1)
    with torch.no_grad():
        a1, a2 = b(imgs), b(imgs)
        torch.testing.assert_close(a1.mean, a2.mean, atol=0, rtol=0)
        # same config -> same architecture and same seeded initial weights
        again = _build(key).eval()
        assert again.config == b.config
        torch.testing.assert_close(again(imgs).mean, a1.mean, atol=0, rtol=0)
        # the model-file path: build from the stored config, load the stored state dict
        with torch.no_grad():
            for p in b.trainable_parameters():
                p.add_(0.01 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
        moved = b(imgs)
        kwargs = {"module": TinyModule()} if key == "frozen-module" else {}
        blob = json.loads(json.dumps({"backend": b.name, "config": b.config}))
        rebuilt = build_backend(blob["backend"], blob["config"], **kwargs)
        rebuilt.load_state_dict(b.state_dict())
        rebuilt.eval()
        torch.testing.assert_close(rebuilt(imgs).mean, moved.mean, atol=1e-6, rtol=0)
        torch.testing.assert_close(rebuilt(imgs).instance, moved.instance, atol=1e-6, rtol=0)


def test_backend_inputs_numpy_tensor_single_and_resized(case):
    key, b = case
    imgs = _images(b, n=2, seed=2)
    with torch.no_grad():
        ref = b(imgs)
        torch.testing.assert_close(b(torch.from_numpy(imgs)).mean, ref.mean, atol=0, rtol=0)
        single = b(imgs[1])  # (H, W, 3): a batch of one
        assert single.mean.shape[0] == 1
        torch.testing.assert_close(single.mean[0], ref.mean[1], atol=1e-5, rtol=0)  # batch items independent
        H, W = b.input_size
        other = np.zeros((H * 2 - 6, W + 10, 3), np.uint8)  # any size is resized to input_size
        assert b(other).mean.shape == ref.mean[:1].shape
    for bad in (imgs.astype(np.float32), imgs[..., 0], imgs[..., :2]):
        with pytest.raises(InputError, match="images"):
            b(bad)
    with pytest.raises(InputError, match="x must be"):
        b.forward_preprocessed(torch.zeros(1, 3, H + 1, W))


def test_backend_trains_only_trainable_parameters(case):
    key, b = case
    b.train()
    params = b.trainable_parameters()
    assert params and all(p.requires_grad for p in params)
    frozen = [p for p in b.parameters() if not p.requires_grad]
    fm = b(_images(b, n=1, seed=3))
    loss = fm.mean.sum() * 0.1 + fm.instance[:, :3].square().sum()
    if fm.fg_mean is not None:
        loss = loss + fm.fg_mean.mean() + fm.fg_instance.mean()
    loss.backward()
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in params)
    assert all(p.grad is None for p in frozen)
    for p in params:
        p.grad = None
    b.eval()


def test_frozen_parts_stay_in_eval_mode():
    vb = build_backend("vit-adapter", CASES["vit-frozen-adapters"][1]).train()
    assert vb.training and not vb.backbone.training and vb.decoder.training
    assert {id(p) for p in vb.trainable_parameters()}.isdisjoint({id(p) for p in vb.backbone.parameters()})
    fb = build_backend("frozen", CASES["frozen-dinov2"][1]).train()
    assert not fb.source.training and fb.head_mean.training
    scratch = build_backend("vit-adapter", CASES["vit-micro"][1]).train()
    assert scratch.backbone.training and scratch.adapters is None  # trained from scratch, no adapters
    n_backbone = sum(p.numel() for p in scratch.backbone.parameters())
    assert sum(p.numel() for p in scratch.trainable_parameters()) > n_backbone


def test_vit_adapter_from_dinov2_is_the_paper_setup(tmp_path):
    sd = official_state_dict(D=64, depth=3, M=4, seed=5)
    path = tmp_path / "dinov2_vit64_pretrain.pth"
    torch.save(sd, path)
    b = VitAdapterBackend.from_dinov2(path, {"preset": "tiny", "input_size": [56, 84], "train_backbone": False,
                                             "adapter": {"rank": 16}})  # fmt: skip
    assert b.config["backbone"]["embed_dim"] == 64 and b.config["backbone"]["depth"] == 3
    torch.testing.assert_close(b.backbone.pos_embed, sd["pos_embed"])
    assert len(b.adapters) == 3 and all(not p.requires_grad for p in b.backbone.parameters())
    assert b.decoder.bg_input_proj.in_features == 64  # the decoder follows the backbone width
    f = FrozenBackend.from_dinov2(path, {"input_size": [56, 84], "output_stride": 14})
    torch.testing.assert_close(f.source.vit.blocks[2].mlp.fc1.weight, sd["blocks.2.mlp.fc1.weight"])
    assert f(np.zeros((56, 84, 3), np.uint8)).mean.shape == (1, 64, 4, 6)


def test_vit_adapter_input_size_rounds_to_patches():
    b = build_backend("vit-adapter", {"preset": "micro", "input_size": [50, 84]})
    assert b.input_size == (56, 84) and b.config["input_size"] == [56, 84]
    assert build_backend("vit-adapter", b.config).input_size == (56, 84)


def test_vit_adapter_foreground_is_minmax_normalised():
    b = build_backend("vit-adapter", CASES["vit-micro"][1]).eval()
    with torch.no_grad():
        fm = b(_images(b, n=2, seed=4))
    for fg in (fm.fg_mean, fm.fg_instance):
        torch.testing.assert_close(fg.amin(dim=(1, 2)), torch.zeros(2))
        torch.testing.assert_close(fg.amax(dim=(1, 2)), torch.ones(2))


def test_frozen_module_source_checks():
    cfg = CASES["frozen-module"][1]
    with pytest.raises(InputError, match="module"):
        build_backend("frozen", cfg)
    with pytest.raises(InputError, match="module must be None"):
        build_backend("frozen", {"input_size": [64, 96]}, module=TinyModule())
    wrong = build_backend("frozen", {**cfg, "module_channels": 6}, module=TinyModule())
    with pytest.raises(ModelError, match="descriptor module must return"):
        wrong(np.zeros((64, 96, 3), np.uint8))
    with pytest.raises(InputError, match="module_channels"):
        build_backend("frozen", {"source": "module", "module_channels": 0})
    with pytest.raises(InputError, match="output_stride"):
        build_backend("frozen", {"output_stride": 3})
    with pytest.raises(InputError, match="descriptors"):
        build_backend("frozen", {"descriptors": ["hog"]})


def test_conv_options_errors():
    with pytest.raises(InputError, match="at least 32"):
        build_backend("conv", {"input_size": [24, 600]})
    with pytest.raises(InputError, match="norm"):
        build_backend("conv", {"norm": "layer"})
    with pytest.raises(InputError, match="widths"):
        build_backend("conv", {"widths": [8, 16, 32]})
    with pytest.raises(InputError, match="output_stride"):
        build_backend("conv", {"output_stride": 2})


def _symmetrise_horizontally(module: torch.nn.Module) -> None:
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, torch.nn.Conv2d):
                m.weight.copy_(0.5 * (m.weight + m.weight.flip(-1)))


def test_conv_cells_are_centred_flip_equivariance():
    """Pin of the cell convention: with left-right symmetric kernels the network commutes with a flip.

    That holds only if cell j is centred on pixel s*j + (s-1)/2: a flip maps that centre to
    W - 1 - (s*j + (s-1)/2) = s*(w-1-j) + (s-1)/2, another cell centre. A misaligned stride-2
    conv (3x3, padding 1: centre 2j) breaks it; the test then fails.
    """
    b = build_backend("conv", {"preset": "tiny", "input_size": [64, 96]}).eval()
    _symmetrise_horizontally(b)
    x = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        a = b.forward_preprocessed(x)
        f = b.forward_preprocessed(x.flip(-1))
    torch.testing.assert_close(f.mean, a.mean.flip(-1), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(f.fg_mean, a.fg_mean.flip(-1), atol=1e-4, rtol=1e-4)
    # the wrong reading: a 3x3/2 conv with padding 1 in the stem breaks the equivariance
    bad = torch.nn.Conv2d(3, 4, 3, stride=2, padding=1)
    _symmetrise_horizontally(bad)
    with torch.no_grad():
        assert not torch.allclose(bad(x.flip(-1)), bad(x).flip(-1), atol=1e-3)


def test_conv_shift_by_stride_shifts_one_cell():
    """Shifting the image by the deepest stride (32 px) shifts interior cells by exactly 32 / 4 = 8.

    BatchNorm in eval mode is a per-channel affine map, so the network is shift-equivariant away
    from the left and right borders (the rows are identical in both crops).
    """
    b = build_backend("conv", {"preset": "tiny", "input_size": [32, 640], "norm": "batch"}).eval()
    x = torch.rand(1, 3, 32, 672, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        a = b.forward_preprocessed(x[..., :640]).mean
        c = b.forward_preprocessed(x[..., 32:672]).mean
    torch.testing.assert_close(c[..., 64:88], a[..., 72:96], atol=1e-4, rtol=1e-4)
    assert not torch.allclose(c[..., 64:88], a[..., 64:88], atol=1e-2)


def test_conv_levels_not_divisible_by_32_match_the_exact_upsampling():
    """240 x 320 (half of 480 x 640): stride-32 level of 7 x 10 cells, resampled at exact centres."""
    from lightproto.features.conv import _upsample2

    b = build_backend("conv", {"preset": "tiny", "input_size": [240, 320]}).eval()
    assert b.output_size == (60, 80)
    with torch.no_grad():
        assert b(np.zeros((240, 320, 3), np.uint8)).mean.shape == (1, 64, 60, 80)
    # exact doubles take F.interpolate; the general path gives the same values there
    x = torch.randn(1, 3, 5, 6)
    torch.testing.assert_close(_upsample2(x, torch.Size([10, 12]), 32), resample_cells(x, 32, 16, (10, 12)))


def test_construction_leaves_the_global_random_state_alone():
    torch.manual_seed(123)
    state = torch.get_rng_state()
    build_backend("conv", {"preset": "tiny", "input_size": [64, 96]})
    build_backend("vit-adapter", CASES["vit-micro"][1])
    assert torch.equal(torch.get_rng_state(), state)
