"""Geometric decoder: sine encoding, foreground attention, level geometry, input projection order."""

from __future__ import annotations

import math

import pytest
import torch

from lightproto.errors import InputError
from lightproto.features.base import resample_cells
from lightproto.features.decoder import (
    DECODER_PRESETS,
    DecoderOptions,
    GeometricDecoder,
    TokenCrossAttention,
    _InConv,
    sine_position_encoding,
)


def _detr_sine(h: int, w: int, num_pos_feats: int, temperature: float = 10000.0) -> torch.Tensor:
    """DETR's PositionEmbeddingSine(normalize=True, scale=2 pi) as a per-element Python loop (eps 1e-6 kept)."""
    out = torch.zeros(1, 2 * num_pos_feats, h, w, dtype=torch.float64)
    for i in range(h):
        for j in range(w):
            y = (i + 1) / (h + 1e-6) * 2 * math.pi
            x = (j + 1) / (w + 1e-6) * 2 * math.pi
            for c in range(num_pos_feats):
                f = temperature ** (2 * (c // 2) / num_pos_feats)
                out[0, c, i, j] = math.sin(y / f) if c % 2 == 0 else math.cos(y / f)
                out[0, num_pos_feats + c, i, j] = math.sin(x / f) if c % 2 == 0 else math.cos(x / f)
    return out


def test_sine_position_encoding_matches_detr():
    pe = sine_position_encoding(3, 5, 16)
    torch.testing.assert_close(pe.double(), _detr_sine(3, 5, 8), atol=2e-5, rtol=0)
    with pytest.raises(InputError, match="divisible by 4"):
        sine_position_encoding(2, 2, 6)


def test_foreground_attention_weights_equal_pytorch_mha():
    torch.manual_seed(0)
    layer = TokenCrossAttention(16, 4, 32, dropout=0.1).eval()
    tok, kv = torch.randn(2, 1, 16), torch.randn(2, 30, 16)
    _, ref = layer.attn(tok, kv, kv, need_weights=True, average_attn_weights=True)
    got = layer.attention_weights(tok, kv)
    torch.testing.assert_close(got, ref[:, 0], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(got.sum(dim=1), torch.ones(2))
    # in training PyTorch's returned weights carry attention dropout (the official quirk); ours do not
    layer.train()
    torch.manual_seed(1)
    _, dropped = layer.attn(tok, kv, kv, need_weights=True, average_attn_weights=True)
    torch.testing.assert_close(layer.attention_weights(tok, kv), got)
    assert not torch.allclose(dropped[:, 0], got)


@pytest.mark.parametrize("level, mode", [(0, "bilinear"), (1, "bilinear"), (2, "nearest")])
def test_input_projection_before_resampling_equals_official_order(level, mode):
    torch.manual_seed(level)
    m = _InConv(24, 16, level, 32).eval()
    tokens = torch.randn(2, 24, 5, 7)
    got = m(tokens, 14, 4, (17, 24), mode)
    official = m.norm(m.conv(resample_cells(tokens, 14, 4, (17, 24), mode)))
    torch.testing.assert_close(got, official, atol=1e-5, rtol=1e-5)


def test_level_geometry_of_the_paper_configuration():
    o = DecoderOptions()
    dec = GeometricDecoder.__new__(GeometricDecoder)  # level_sizes needs only the options
    torch.nn.Module.__init__(dec)
    dec.options = o
    assert dec.level_sizes((490, 644)) == [(40, 53), (81, 107), (163, 214)]
    assert dec.stride == 3


@pytest.mark.parametrize(
    "opts",
    [
        dict(DECODER_PRESETS["tiny"]),
        dict(DECODER_PRESETS["tiny"], enc_layers=0, dec_layers=0, level_strides=(8,)),
        dict(DECODER_PRESETS["tiny"], level_strides=(28, 14, 7, 2), upsample="nearest"),
    ],
)
def test_decoder_shapes_and_foreground_range(opts):
    torch.manual_seed(0)
    o = DecoderOptions(**opts)
    dec = GeometricDecoder(20, 12, o).eval()
    tokens, cls = torch.randn(2, 20, 4, 6), torch.randn(2, 20)
    with torch.no_grad():
        out = dec(tokens, cls, (56, 84), 14)
    r = o.level_strides[-1]
    assert out.stride == r
    assert out.mean.shape == out.instance.shape == (2, 12, 56 // r, 84 // r)
    assert out.fg_mean.shape == (2, 56 // r, 84 // r)
    for fg in (out.fg_mean, out.fg_instance):
        assert float(fg.min()) == 0.0 and float(fg.max()) == pytest.approx(1.0)
    assert not torch.allclose(out.mean, out.instance)  # two branches with separate weights


def test_decoder_rejects_too_small_images():
    dec = GeometricDecoder(20, 12, DecoderOptions(**DECODER_PRESETS["tiny"]))
    with pytest.raises(InputError, match="image_size"):
        dec(torch.randn(1, 20, 1, 1), torch.randn(1, 20), (14, 14), 14)


def test_decoder_options_are_validated():
    for bad, field in [
        (dict(dim=30), "dim"),
        (dict(dim=64, num_heads=3), "num_heads"),
        (dict(level_strides=()), "level_strides"),
        (dict(level_strides=(8, 8)), "decreasing"),
        (dict(upsample="cubic"), "upsample"),
        (dict(dropout=1.0), "dropout"),
    ]:
        with pytest.raises(InputError, match=field):
            DecoderOptions(**bad)
