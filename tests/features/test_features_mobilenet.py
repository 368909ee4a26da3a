"""The ``mobilenet`` backend: TFLite -> torchvision weight mapping, TF SAME padding, freezing, cell alignment, files.

No npm, no network: the TFLite-layout weights here are random, and the reference forward is an
independent NHWC re-implementation of TFLite's CONV_2D / DEPTHWISE_CONV_2D semantics.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from lightproto.errors import InputError, ModelError
from lightproto.features import build_backend
from lightproto.features.base import IMAGENET_MEAN
from lightproto.features.mobilenet import (
    OIDV4_TRUNK_FILE,
    TF_LAYER_NAMES,
    FoldedConv,
    MobilenetBackend,
    MobileNetV2Trunk,
    _Conv2d,
    folded_to_state_dict,
    level_centre_offsets,
    load_trunk_state_dict,
    state_dict_to_folded,
    tf_same_padding,
)

SMALL = {"input_size": [64, 96]}


# --------------------------------------------------------------------------------------------
# An independent TFLite reference (NHWC, OHWI / 1HWC weights, SAME padding found by search)


def _same_pad_by_search(n: int, k: int, s: int) -> tuple[int, int]:
    """TF SAME: ceil(n / s) outputs with the least total padding, the odd pixel at the end."""
    want = -(-n // s)
    total = next(p for p in range(k + s) if (n + p - k) // s + 1 == want)
    return total // 2, total - total // 2


def _tfl_conv(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int, depthwise: bool) -> np.ndarray:
    """(H, W, C_in) float64 -> (H', W', C_out): a brute-force sum over the kernel taps."""
    k = w.shape[1]
    (t, bo), (le, r) = _same_pad_by_search(x.shape[0], k, stride), _same_pad_by_search(x.shape[1], k, stride)
    xp = np.pad(x, ((t, bo), (le, r), (0, 0)))
    ho, wo = -(-x.shape[0] // stride), -(-x.shape[1] // stride)
    out = np.zeros((ho, wo, w.shape[-1] if depthwise else w.shape[0]))
    for dy in range(k):
        for dx in range(k):
            patch = xp[dy : dy + stride * ho : stride, dx : dx + stride * wo : stride]
            out += patch * w[0, dy, dx] if depthwise else patch @ w[:, dy, dx, :].T
    return out + b


def _tfl_trunk(x: np.ndarray, layers: dict[str, FoldedConv]) -> np.ndarray:
    """The SSD trunk as the TFLite graph computes it: ReLU6 fused into expand/depthwise, adds where shapes match."""
    stride2 = {"Conv", "expanded_conv_1", "expanded_conv_3", "expanded_conv_6", "expanded_conv_13"}

    def conv(z: np.ndarray, name: str, stride: int = 1, relu6: bool = True) -> np.ndarray:
        f = layers[name]
        y = _tfl_conv(z, f.weight.astype(np.float64), f.bias.astype(np.float64), stride, name.endswith("depthwise"))
        return np.clip(y, 0.0, 6.0) if relu6 else y

    z = conv(x, "Conv", 2)
    blocks = sorted({n.split("/")[0] for n in TF_LAYER_NAMES if "/" in n}, key=lambda n: int(n[14:] or 0))
    for blk in blocks:
        inp = z
        if f"{blk}/expand" in layers:
            z = conv(z, f"{blk}/expand")
        z = conv(z, f"{blk}/depthwise", 2 if blk in stride2 else 1)
        z = conv(z, f"{blk}/project", relu6=False)
        if z.shape == inp.shape and blk not in stride2:
            z = z + inp
    return conv(z, "Conv_1")


def _random_tflite_layers(seed: int) -> dict[str, FoldedConv]:
    """Random folded weights in TFLite's layouts, He-scaled so the activations stay O(1) through 52 layers."""
    rng = np.random.default_rng(seed)
    ref = MobileNetV2Trunk().state_dict()
    out = {}
    for name, folded in state_dict_to_folded(ref).items():
        shape = folded.weight.shape
        fan_in = shape[1] * shape[2] * (1 if name.endswith("depthwise") else shape[3])
        w = rng.normal(0.0, np.sqrt(2.0 / fan_in), size=shape).astype(np.float32)
        out[name] = FoldedConv(w, rng.normal(0.0, 0.1, size=folded.bias.shape).astype(np.float32))
    return out


def _random_torchvision_state_dict(seed: int) -> dict[str, torch.Tensor]:
    """A torchvision-layout state dict with non-trivial BatchNorm statistics."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for k, v in MobileNetV2Trunk().state_dict().items():
        if k.endswith("num_batches_tracked"):
            sd[k] = v
        elif k.endswith("running_var") or (k.endswith("weight") and v.ndim == 1):
            sd[k] = 0.5 + torch.rand(v.shape, generator=g)
        elif v.ndim == 1:
            sd[k] = 0.2 * torch.randn(v.shape, generator=g)
        else:
            fan_in = v.shape[1] * v.shape[2] * v.shape[3]
            sd[k] = torch.randn(v.shape, generator=g) * (2.0 / fan_in) ** 0.5
    return sd


# --------------------------------------------------------------------------------------------
# Padding and the weight mapping


def test_tf_same_padding_matches_the_search_definition():
    for n in range(3, 20):
        for k, s in ((3, 2), (3, 1), (1, 1), (5, 2)):
            left, right, top, bottom = tf_same_padding((n, n + 1), k, s)
            assert (top, bottom) == _same_pad_by_search(n, k, s) and (left, right) == _same_pad_by_search(n + 1, k, s)


@pytest.mark.parametrize("size", [(9, 12), (10, 7), (16, 16)])
def test_tf_same_conv_equals_the_brute_force_reference(size):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(*size, 4))
    for depthwise, stride in ((False, 2), (True, 2), (True, 1), (False, 1)):
        w = rng.normal(size=(1, 3, 3, 4) if depthwise else (5, 3, 3, 4))
        ref = _tfl_conv(x, w, np.zeros(w.shape[-1] if depthwise else 5), stride, depthwise)
        conv = _Conv2d(4, 4 if depthwise else 5, 3, stride, 4 if depthwise else 1, tf_same=True).double()
        with torch.no_grad():
            conv.weight.copy_(torch.from_numpy(w.transpose(3, 0, 1, 2) if depthwise else w.transpose(0, 3, 1, 2)))
            got = conv(torch.from_numpy(x.transpose(2, 0, 1))[None])[0].numpy().transpose(1, 2, 0)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
    # the symmetric padding differs on even sizes with stride 2 (that is why the option exists)
    sym = _Conv2d(4, 5, 3, 2, 1, tf_same=False).double()
    with torch.no_grad():
        sym.weight.copy_(torch.from_numpy(w.transpose(0, 3, 1, 2)))
    if size[0] % 2 == 0:
        ref2 = _tfl_conv(x, w, np.zeros(5), 2, False)
        got2 = sym(torch.from_numpy(x.transpose(2, 0, 1))[None])[0].detach().numpy().transpose(1, 2, 0)
        assert np.abs(got2 - ref2).max() > 1e-3


def test_folded_tflite_weights_map_to_an_equivalent_torch_trunk():
    layers = _random_tflite_layers(seed=1)
    trunk = MobileNetV2Trunk(tf_same=True).eval()
    trunk.load_state_dict(folded_to_state_dict(layers))
    x = np.random.default_rng(2).uniform(-1, 1, size=(40, 72, 3))
    ref = _tfl_trunk(x, layers)
    with torch.no_grad():
        got = trunk(torch.from_numpy(x.transpose(2, 0, 1)).float()[None])[0].numpy().transpose(1, 2, 0)
    assert got.shape == ref.shape == (2, 3, 1280)
    assert np.abs(ref).max() > 0.1  # not a trivially zero output
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


def test_folding_round_trip_keeps_the_function_and_the_weights():
    sd = _random_torchvision_state_dict(seed=3)
    trunk = MobileNetV2Trunk().eval()
    trunk.load_state_dict(sd)
    folded = MobileNetV2Trunk().eval()
    folded.load_state_dict(folded_to_state_dict(state_dict_to_folded(sd)))
    x = torch.randn(1, 3, 64, 96, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        a, b = trunk(x), folded(x)
    torch.testing.assert_close(b, a, atol=1e-4 * float(a.abs().max()), rtol=1e-4)
    # identity-BN state dicts (the converted form) are a fixed point of the round trip
    once = folded_to_state_dict(_random_tflite_layers(seed=5))
    twice = folded_to_state_dict(state_dict_to_folded(once))
    for k, v in once.items():
        torch.testing.assert_close(twice[k], v, atol=1e-5, rtol=1e-5)


def test_folded_to_state_dict_rejects_missing_layers_and_bad_shapes():
    layers = _random_tflite_layers(seed=6)
    with pytest.raises(ModelError, match="lack"):
        folded_to_state_dict({k: v for k, v in layers.items() if k != "expanded_conv_7/project"})
    bad = dict(layers)
    name = "expanded_conv_1/expand"
    bad[name] = FoldedConv(layers[name].weight.transpose(0, 3, 1, 2), layers[name].bias)  # OIHW given
    with pytest.raises(ModelError, match="expanded_conv_1/expand must have"):
        folded_to_state_dict(bad)


# --------------------------------------------------------------------------------------------
# Loading trunks


def test_torchvision_file_loads_with_classifier_and_prefix(tmp_path):
    sd = _random_torchvision_state_dict(seed=7)
    blob = {f"module.{k}": v for k, v in sd.items()}
    blob["module.classifier.1.weight"] = torch.zeros(1000, 1280)
    blob["module.classifier.1.bias"] = torch.zeros(1000)
    path = tmp_path / "mobilenet_v2-b0353104.pth"
    torch.save({"state_dict": blob}, path)
    loaded = load_trunk_state_dict(path)
    assert set(loaded) == set(sd)
    b = MobilenetBackend.from_torchvision(path, SMALL)
    torch.testing.assert_close(b.trunk.features[5].conv[1][0].weight, sd["features.5.conv.1.0.weight"])
    assert b.config["trunk_weights"] == "torchvision" and b.config["padding"] == "symmetric"
    torch.testing.assert_close(b.pixel_mean.flatten(), torch.tensor(IMAGENET_MEAN))
    # a path in a config takes the same route and is recorded as "torchvision"
    c = build_backend("mobilenet", {**SMALL, "trunk_weights": str(path)})
    assert c.config == b.config
    torch.testing.assert_close(c.trunk.features[18][0].weight, sd["features.18.0.weight"])


def test_trunk_loading_errors(tmp_path):
    with pytest.raises(InputError, match="existing"):
        build_backend("mobilenet", {**SMALL, "trunk_weights": str(tmp_path / "none.pth")})
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not torch")
    with pytest.raises(ModelError, match="cannot read"):
        load_trunk_state_dict(junk)
    partial = tmp_path / "partial.pth"
    sd = MobileNetV2Trunk().state_dict()
    torch.save({k: v for k, v in sd.items() if not k.startswith("features.18")}, partial)
    with pytest.raises(ModelError, match="missing"):
        load_trunk_state_dict(partial)
    wrong = tmp_path / "wrong.pth"
    torch.save({**sd, "features.0.0.weight": torch.zeros(16, 3, 3, 3)}, wrong)
    with pytest.raises(ModelError, match="shape"):
        load_trunk_state_dict(wrong)


def test_shipped_trunk_loads_is_finite_and_matches_its_notice():
    raw = torch.load(OIDV4_TRUNK_FILE, weights_only=True)
    assert raw["features.0.0.weight"].dtype == torch.float16  # the model's own precision
    sd = load_trunk_state_dict(OIDV4_TRUNK_FILE)
    assert all(bool(torch.isfinite(v.float()).all()) for v in sd.values())
    torch.testing.assert_close(sd["features.3.conv.0.1.running_mean"], torch.zeros(144))  # folded: identity BN
    torch.testing.assert_close(sd["features.3.conv.0.1.weight"], torch.ones(144))
    notice = (OIDV4_TRUNK_FILE.parent / "NOTICE.md").read_text()
    assert hashlib.sha256(OIDV4_TRUNK_FILE.read_bytes()).hexdigest() in notice
    b = build_backend("mobilenet", SMALL).eval()
    assert b.options.padding == "tf-same"
    torch.testing.assert_close(b.pixel_mean.flatten(), torch.full((3,), 0.5))  # x / 127.5 - 1
    img = np.random.default_rng(8).integers(0, 256, size=(64, 96, 3), dtype=np.uint8)
    with torch.no_grad():
        levels = b.trunk_levels(b.preprocess(img))
    assert [tuple(f.shape[1:]) for f in levels] == [(24, 16, 24), (32, 8, 12), (96, 4, 6), (1280, 2, 3)]
    assert all(bool(torch.isfinite(f).all()) and float(f.std()) > 0 for f in levels)


# --------------------------------------------------------------------------------------------
# Freezing, fine-tuning, adapters


def _loss(b: MobilenetBackend, seed: int) -> torch.Tensor:
    img = np.random.default_rng(seed).integers(0, 256, size=(1, *b.input_size, 3), dtype=np.uint8)
    fm = b(img)
    return fm.mean[:, :3].square().sum() + fm.fg_mean.mean() + fm.instance[:, 5].sum()


def test_frozen_trunk_has_no_grad_and_stays_in_eval_mode():
    b = build_backend("mobilenet", SMALL).train()
    assert b.training and not b.trunk.training and all(not m.training for m in b.trunk.modules())
    assert b.head_mean.training
    trunk_ids = {id(p) for p in b.trunk.parameters()}
    assert trunk_ids.isdisjoint(id(p) for p in b.trainable_parameters())
    before = {k: v.clone() for k, v in b.trunk.state_dict().items()}
    img = torch.rand(2, 3, *b.input_size, generator=torch.Generator().manual_seed(9))
    levels = b.trunk_levels(img)
    assert all(not f.requires_grad for f in levels)  # computed without autograd
    _loss(b, 10).backward()
    assert all(p.grad is None for p in b.trunk.parameters())
    assert all(torch.equal(v, before[k]) for k, v in b.trunk.state_dict().items())  # BN statistics untouched


def test_finetune_blocks_train_only_the_last_entries():
    b = build_backend("mobilenet", {**SMALL, "finetune_blocks": 2}).train()
    assert not b.trunk.training
    _loss(b, 11).backward()
    for i, block in enumerate(b.trunk.features):
        grads = [p.grad for p in block.parameters()]
        if i >= 17:
            assert all(p.requires_grad for p in block.parameters()) and all(g is not None for g in grads)
        else:
            assert all(g is None for g in grads) and not any(p.requires_grad for p in block.parameters())
    n_train = sum(p.numel() for p in b.trainable_parameters())
    n_frozen = sum(p.numel() for p in build_backend("mobilenet", SMALL).trainable_parameters())
    assert n_train == n_frozen + sum(p.numel() for p in b.trunk.features[17:].parameters())


def test_shareable_trunk_entries_are_the_unchanged_frozen_shipped_ones():
    """The entries shared with the SSD: frozen, before any adapter, and equal to the shipped weights."""
    assert build_backend("mobilenet", SMALL).shareable_trunk_entries() == 19  # all frozen
    assert build_backend("mobilenet", {**SMALL, "finetune_blocks": 8}).shareable_trunk_entries() == 11
    assert build_backend("mobilenet", {**SMALL, "adapter_rank": 4, "adapter_blocks": 3}).shareable_trunk_entries() == 17
    assert build_backend("mobilenet", {**SMALL, "trunk_weights": None}).shareable_trunk_entries() == 0
    assert build_backend("mobilenet", {**SMALL, "preset": "torchvision"}).shareable_trunk_entries() == 0
    b = build_backend("mobilenet", {**SMALL, "finetune_blocks": 8})
    with torch.no_grad():  # a frozen entry that an earlier training stage changed is not the shipped one
        b.trunk.features[5].conv[0][0].weight.mul_(1.01)
    assert b.shareable_trunk_entries() == 5


def test_kept_trunk_map_is_the_activation_after_those_entries():
    b = build_backend("mobilenet", {**SMALL, "finetune_blocks": 8}).eval()
    x = torch.rand(1, 3, *b.input_size, generator=torch.Generator().manual_seed(21))
    with torch.no_grad():
        assert b.forward_preprocessed(x).trunk is None  # nothing kept by default
        b.keep_trunk_map(11)
        fm = b.forward_preprocessed(x)
        z = (x - 0.5) / 0.5  # MediaPipe's x / 127.5 - 1
        for block in b.trunk.features[:11]:
            z = block(z)
    assert fm.trunk.weights == "oidv4" and fm.trunk.entries == 11 and fm.trunk.input_size == tuple(b.input_size)
    torch.testing.assert_close(fm.trunk.tensor, z)
    for bad in (12, -1, 1.5):
        with pytest.raises(InputError, match="entries"):
            b.keep_trunk_map(bad)
    b.keep_trunk_map(0)
    with torch.no_grad():
        assert b.forward_preprocessed(x).trunk is None


@pytest.mark.parametrize("groups", [1, 4])
def test_pad_free_same_conv_equals_tf_same_padding(groups):
    """Brute-force reference: F.pad by TF's SAME amounts, then the 3x3 stride-2 convolution, on every parity."""
    from lightproto.features.mobilenet import _Conv2d, _PadFreeSameConv

    torch.manual_seed(2)
    conv = _Conv2d(4, 8 if groups == 1 else 4, 3, 2, groups, tf_same=True).eval()
    conv.bias = torch.nn.Parameter(torch.randn(conv.out_channels))
    fast = _PadFreeSameConv(conv)
    for h, w in [(8, 12), (9, 12), (8, 13), (9, 13), (1, 2)]:
        x = torch.randn(2, 4, h, w)
        with torch.no_grad():
            ref = conv(x)  # F.pad(tf_same_padding) + conv
            torch.testing.assert_close(fast(x), ref, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(fast(x.contiguous(memory_format=torch.channels_last)), ref, atol=1e-5, rtol=1e-5)


def test_fused_frozen_entries_compute_the_same_and_never_train():
    b = build_backend("mobilenet", {**SMALL, "finetune_blocks": 4}).eval()
    x = torch.rand(1, 3, *b.input_size, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        plain = b.forward_preprocessed(x)
    keys = set(b.state_dict())
    b.fuse_frozen_entries()
    assert set(b.state_dict()) == keys  # the fused copies are no part of the model's weights
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in b.__dict__["_fused"].modules())
    with torch.no_grad():
        torch.testing.assert_close(b.forward_preprocessed(x).mean, plain.mean, atol=1e-5, rtol=1e-4)
    # with autograd on, the fine-tuned entries get their gradients through the real modules
    b.train()
    _loss(b, 6).backward()
    assert all(p.grad is not None for p in b.trunk.features[15:].parameters())
    assert b.__dict__["_fused"] is not None
    # new weights or a move drop the copies, which would be stale
    b.load_state_dict(b.state_dict())
    assert b.__dict__["_fused"] is None
    b.fuse_frozen_entries()
    b.to(torch.float64)
    assert b.__dict__["_fused"] is None


def test_adapters_start_as_the_identity_and_get_gradients():
    plain = build_backend("mobilenet", SMALL).eval()
    b = build_backend("mobilenet", {**SMALL, "adapter_rank": 8, "adapter_blocks": 3}).eval()
    assert sorted(b.adapters.keys(), key=int) == ["16", "17", "18"]
    x = torch.rand(1, 3, *b.input_size, generator=torch.Generator().manual_seed(12))
    with torch.no_grad():
        torch.testing.assert_close(b.forward_preprocessed(x).mean, plain.forward_preprocessed(x).mean)
    b.train()
    _loss(b, 13).backward()
    assert all(p.grad is not None for p in b.adapters.parameters())
    assert all(p.grad is None for p in b.trunk.parameters())
    with pytest.raises(InputError, match="adapter_blocks"):
        build_backend("mobilenet", {"adapter_rank": 4})


# --------------------------------------------------------------------------------------------
# Cell alignment


def _positive_symmetric_trunk(tf_same: bool) -> MobileNetV2Trunk:
    """A trunk that is linear on small positive inputs (positive kernels, symmetric up-down and left-right,
    each output's weights summing to 1, no bias): its receptive field is centred exactly where the
    padding puts each cell."""
    t = MobileNetV2Trunk(tf_same=tf_same).eval()
    with torch.no_grad():
        for m in t.modules():
            if isinstance(m, torch.nn.Conv2d):
                w = torch.rand(m.weight.shape, generator=torch.Generator().manual_seed(m.weight.numel()))
                w = w + w.flip(-1) + w.flip(-2) + w.flip(-1).flip(-2)
                m.weight.copy_(w / w.sum(dim=(1, 2, 3), keepdim=True))
            elif isinstance(m, torch.nn.BatchNorm2d):
                m.running_var.fill_(1.0 - m.eps)
    return t


def _centroid(level: torch.Tensor, x: torch.Tensor, i: int, j: int) -> tuple[float, float]:
    """(y, x) pixel centroid of the gradient of cell (i, j) with respect to the input."""
    (g,) = torch.autograd.grad(level[0, :, i, j].sum(), x, retain_graph=True)
    g = g[0].sum(0).double()
    cy = (g.sum(1) * torch.arange(g.shape[0], dtype=g.dtype)).sum() / g.sum()
    cx = (g.sum(0) * torch.arange(g.shape[1], dtype=g.dtype)).sum() / g.sum()
    return float(cy), float(cx)


# 320 x 320: the receptive field of a central stride-16 cell (267 px) stays inside the image.
_SIZE = 320


@pytest.mark.parametrize("tf_same", [True, False])
def test_level_centre_offsets_match_the_receptive_field_centroid(tf_same):
    """Gradient centroid of a central cell = s * i + (s - 1) / 2 + offset (pixels), per level."""
    t = _positive_symmetric_trunk(tf_same)
    x = torch.full((1, 3, _SIZE, _SIZE), 1e-3, requires_grad=True)
    offsets = level_centre_offsets((_SIZE, _SIZE), tf_same)
    for stride, last in ((4, 3), (8, 6), (16, 13)):
        y = t.features[: last + 1](x)
        i = j = y.shape[-1] // 2
        cy, cx = _centroid(y, x, i, j)
        want = stride * j + (stride - 1) / 2 + offsets[stride][1]
        assert cy == pytest.approx(want, abs=1e-2) and cx == pytest.approx(want, abs=1e-2)
    assert offsets[16] == ((7.5, 7.5) if tf_same else (-7.5, -7.5))


def test_aligned_levels_are_centred_on_the_convention():
    b = build_backend("mobilenet", {"input_size": [_SIZE, _SIZE]}).eval()
    b.trunk = _positive_symmetric_trunk(True)
    b._no_grad_until = 0  # autograd through the trunk, to read its receptive field
    x = torch.full((1, 3, _SIZE, _SIZE), 0.5 + 1e-4, requires_grad=True)  # (x - 0.5) / 0.5 = 2e-4
    for level, stride in zip(b.trunk_levels(x)[:3], (4, 8, 16), strict=True):
        i = j = level.shape[-1] // 2
        cy, cx = _centroid(level, x, i, j)
        assert cy == pytest.approx(stride * i + (stride - 1) / 2, abs=1e-2)
        assert cx == pytest.approx(stride * j + (stride - 1) / 2, abs=1e-2)


# --------------------------------------------------------------------------------------------
# Config and files


def test_config_round_trip_and_presets():
    cfg = {**SMALL, "output_stride": 8, "fpn_dim": 32, "head_dim": 16, "feature_dim": 24, "finetune_blocks": 1}
    b = build_backend("mobilenet", cfg).eval()
    again = build_backend("mobilenet", json.loads(json.dumps(b.config))).eval()
    assert again.config == b.config and b.config["padding"] == "tf-same" and b.stride == 8
    x = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(14))
    with torch.no_grad():
        torch.testing.assert_close(again.forward_preprocessed(x).mean, b.forward_preprocessed(x).mean, atol=0, rtol=0)
    assert b.forward_preprocessed(x).mean.shape == (1, 24, 8, 12)
    for preset in MobilenetBackend.presets:
        options, p = MobilenetBackend.options_from_config({"preset": preset})
        assert p == preset and options.input_size == (288, 384)
    assert MobilenetBackend.options_from_config({"preset": "torchvision"})[0].padding == "symmetric"
    for bad in ({"trunk_weights": "imagenet"}, {"padding": "valid"}, {"finetune_blocks": 20}, {"input_size": [16, 64]}):
        with pytest.raises(InputError):
            build_backend("mobilenet", bad)


def test_model_file_round_trip_through_the_detector(tmp_path):
    from lightproto.detector import Detector
    from lightproto.modelfile import ModelFile, save_model_file
    from lightproto.prototypes import PrototypeBank

    b = build_backend("mobilenet", {**SMALL, "finetune_blocks": 1}).eval()
    with torch.no_grad():  # moved weights, so that the file's state dict (not the construction) decides
        for p in b.trainable_parameters():
            p.add_(0.01 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    bank = PrototypeBank.default(feature_dim=b.feature_dim, n_vertices=100)
    path = tmp_path / "mobilenet.pt"
    save_model_file(path, ModelFile(b.name, b.config, b.state_dict(), list(bank.categories), bank.to_state()))
    det = Detector.load(path)
    assert det.backend.name == "mobilenet" and det.backend.config == b.config
    x = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(15))
    with torch.no_grad():
        torch.testing.assert_close(det.backend.forward_preprocessed(x).mean, b.forward_preprocessed(x).mean)
