"""The SSD-MobileNetV2 2D detector in torch (lightproto.features.ssd) and its evidence (lightproto.verification)."""

from __future__ import annotations

import hashlib
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lightproto.errors import InputError, ModelError
from lightproto.features.ssd import (
    SSD_HEAD_FILE,
    SSD_INPUT_SIZE,
    Oidv4Detector,
    SSDHead,
    _load_head_state_dict,
    decode_boxes,
    pixel_anchors,
    shipped_detector,
    ssd_anchors,
)
from lightproto.solvers import box_iou_2d
from lightproto.verification import OIDV4_LABELS

ROOT = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------- anchors and boxes


def test_anchors_match_mediapipe_counts_and_scales():
    a = ssd_anchors()
    assert a.shape == (1917, 4)  # the model's raw_outputs: 1917 boxes
    # 19x19 cells x 3, then 10x10, 5x5, 3x3, 2x2, 1x1 cells x 6
    sizes = [19 * 19 * 3, 10 * 10 * 6, 5 * 5 * 6, 3 * 3 * 6, 2 * 2 * 6, 6]
    starts = np.cumsum([0] + sizes)
    first = a[: sizes[0]]
    assert np.allclose(first[0], [0.5 / 19, 0.5 / 19, 0.1, 0.1])
    # level 0: scale 0.2 at aspects 2 and 0.5 -> (h, w) = (0.2 / sqrt(2), 0.2 sqrt(2)) and the reverse
    assert np.allclose(first[1, 2:], [0.2 / math.sqrt(2), 0.2 * math.sqrt(2)])
    assert np.allclose(first[2, 2:], [0.2 * math.sqrt(2), 0.2 / math.sqrt(2)])
    last = a[starts[5] :]
    assert np.allclose(last[:, :2], 0.5)
    assert np.allclose(last[0, 2:], [0.95, 0.95]) and np.allclose(last[5, 2:], math.sqrt(0.95))
    # row by row, then column, then anchor: the second cell of level 1 is one column right
    level1 = a[starts[1] : starts[2]]
    assert np.allclose(level1[6, :2], [0.05, 0.15]) and np.allclose(level1[60, :2], [0.15, 0.05])
    assert ssd_anchors((320, 480)).shape[0] == sum(
        k * (-(-320 // s)) * (-(-480 // s)) for k, s in zip((3, 6, 6, 6, 6, 6), (16, 32, 64, 128, 256, 512))
    )


def _encode(boxes: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Inverse of decode_boxes (TF's faster-RCNN box coder, scales 10, 10, 5, 5)."""
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    xc, yc = boxes[:, 0] + w / 2, boxes[:, 1] + h / 2
    return np.stack([
        (yc - anchors[:, 0]) / anchors[:, 2] * 10, (xc - anchors[:, 1]) / anchors[:, 3] * 10,
        np.log(h / anchors[:, 2]) * 5, np.log(w / anchors[:, 3]) * 5,
    ], axis=1)  # fmt: skip


def test_decode_boxes_inverts_the_box_coder():
    rng = np.random.default_rng(0)
    anchors = ssd_anchors()[rng.choice(1917, 50, replace=False)]
    lo = rng.uniform(0, 0.6, (50, 2))
    boxes = np.hstack([lo, lo + rng.uniform(0.05, 0.4, (50, 2))])
    assert np.allclose(decode_boxes(_encode(boxes, anchors), anchors), boxes)
    zero = decode_boxes(np.zeros((1, 4)), anchors[:1])
    assert np.allclose(zero, [[anchors[0, 1] - anchors[0, 3] / 2, anchors[0, 0] - anchors[0, 2] / 2,
                               anchors[0, 1] + anchors[0, 3] / 2, anchors[0, 0] + anchors[0, 2] / 2]])
    with pytest.raises(InputError):
        decode_boxes(np.zeros((3, 4)), np.zeros((2, 4)))


def test_head_outputs_follow_the_anchor_order():
    """Each box predictor's bias says which (level, anchor-in-cell) it is; the concatenated output
    must put anchor k of cell (row, col) of level l where ssd_anchors does."""
    head = SSDHead().eval()
    with torch.no_grad():
        for level, (box, cls) in enumerate(zip(head.box, head.cls, strict=True)):
            box.weight.zero_()
            cls.weight.zero_()
            k = box.bias.numel() // 4
            codes = [100 * level + 10 * a + j for a in range(k) for j in range(4)]
            box.bias.copy_(torch.tensor(codes, dtype=torch.float32))
            cls.bias.copy_(torch.tensor([100 * level + a for a in range(k) for _ in range(24)], dtype=torch.float32))
        enc, logits = head(torch.zeros(1, 576, 19, 19), torch.zeros(1, 1280, 10, 10))
    per_cell = [3, 6, 6, 6, 6, 6]
    cells = [19 * 19, 100, 25, 9, 4, 1]
    want = np.concatenate([[100 * lv + 10 * a + j for _ in range(n) for a in range(k) for j in range(4)]
                           for lv, (k, n) in enumerate(zip(per_cell, cells, strict=True))]).reshape(-1, 4)
    assert enc.shape == (1, 1917, 4) and logits.shape == (1, 1917, 24)
    assert np.array_equal(enc[0].numpy(), want)  # exact: integers from biases alone
    level_of = want[:, 0] // 100
    assert np.array_equal(logits[0, :, 5].numpy(), 100 * level_of + (want[:, 0] - 100 * level_of) // 10)


# ----------------------------------------------------------------------------- loading


def test_head_file_checks(tmp_path):
    sd = SSDHead().state_dict()
    path = tmp_path / "head.pt"
    torch.save({k: v.half() for k, v in sd.items()}, path)
    got = _load_head_state_dict(path)
    assert set(got) == set(sd) and all(v.dtype == torch.float32 for v in got.values())
    torch.save({k: v for k, v in list(sd.items())[:-1]}, path)
    with pytest.raises(ModelError, match="tensors"):
        _load_head_state_dict(path)
    bad = dict(sd)
    bad["box.0.bias"] = torch.zeros(5)
    torch.save(bad, path)
    with pytest.raises(ModelError, match="shape"):
        _load_head_state_dict(path)
    path.write_bytes(b"not a torch file")
    with pytest.raises(ModelError, match="cannot read"):
        _load_head_state_dict(path)


def test_detector_from_given_weights_and_input_checks():
    torch.manual_seed(0)
    from lightproto.features.mobilenet import MobileNetV2Trunk

    det = Oidv4Detector(MobileNetV2Trunk(tf_same=True).state_dict(), SSDHead().state_dict())
    img = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    out = det(img)
    assert out.boxes.shape == (1917, 4) and out.probabilities.shape == (1917, 24)
    assert out.image_size == (48, 64)
    assert np.all((out.probabilities > 0) & (out.probabilities < 1))
    for bad in (img[..., 0], img.astype(np.float32), np.zeros((0, 5, 3), np.uint8)):
        with pytest.raises(InputError):
            det(bad)
    with pytest.raises(ModelError, match="do not fit"):
        Oidv4Detector(head_state_dict={"box.0.weight": torch.zeros(1)})


def test_pixel_anchors_keep_the_300px_sizes_on_another_grid():
    np.testing.assert_array_equal(pixel_anchors(SSD_INPUT_SIZE), ssd_anchors())
    a, ref = pixel_anchors((288, 384)), ssd_anchors()
    assert a.shape == ssd_anchors((288, 384)).shape and not a.flags.writeable
    # the first cell's anchors: centred on its own grid, the same pixel sizes as at 300x300
    np.testing.assert_allclose(a[:3, :2] * [288, 384], [[8.0, 8.0]] * 3)
    np.testing.assert_allclose(a[:3, 2:] * [288, 384], ref[:3, 2:] * 300)
    last = a[-6:, 2:] * [288, 384]  # the 1x1 level spans the input: the sizes stay those of 300 px
    np.testing.assert_allclose(last, ref[-6:, 2:] * 300)


def test_from_trunk_equals_running_the_whole_network():
    """Going on from a trunk activation after k entries gives the whole network's output on that input."""
    from lightproto.features.mobilenet import MobileNetV2Trunk
    from lightproto.types import TrunkMap

    torch.manual_seed(1)
    det = Oidv4Detector(MobileNetV2Trunk(tf_same=True).state_dict(), SSDHead().state_dict())
    img = np.random.default_rng(3).integers(0, 256, (300, 300, 3), dtype=np.uint8)  # no resize at 300x300
    whole = det(img)
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 127.5 - 1.0
    for k in (1, 11, 14):
        z = x
        with torch.no_grad():
            for block in det.trunk.features[:k]:
                z = block(z)
        out = det.from_trunk(TrunkMap("oidv4", k, z, (300, 300)), (300, 300))
        np.testing.assert_allclose(out.boxes, whole.boxes, atol=1e-3)
        np.testing.assert_allclose(out.probabilities, whole.probabilities, atol=1e-5)
    # on a 288x384 input the grid is that of 288x384, and boxes are in the image's pixels
    z = torch.zeros(1, 64, 18, 24)
    out = det.from_trunk(TrunkMap("oidv4", 11, z, (288, 384)), (480, 640))
    assert out.boxes.shape == (len(pixel_anchors((288, 384))), 4) and out.image_size == (480, 640)
    for bad, match in [
        (TrunkMap("imagenet", 11, z, (288, 384)), "oidv4"),
        (TrunkMap("oidv4", 15, z, (288, 384)), "entries"),
        (TrunkMap("oidv4", 11, torch.zeros(2, 64, 18, 24), (288, 384)), "one image"),
    ]:
        with pytest.raises(InputError, match=match):
            det.from_trunk(bad, (480, 640))


@pytest.mark.skipif(not SSD_HEAD_FILE.is_file(), reason="the shipped SSD head is not present")
def test_shipped_ssd_knows_a_cup_when_it_sees_one():
    """Known answer on the one photo of a cup that ships with a package (an evaluation image: nothing is
    fitted to it). LiteRT gives Coffee cup 0.561, Mug 0.239 at 300x300 (tools/convert_mediapipe_ssd.py);
    precondition: float32 CPU kernels, compared with a tolerance, never bit for bit."""
    data = pytest.importorskip("skimage.data")
    det = shipped_detector()
    assert shipped_detector() is det  # built once
    out = det(data.coffee())
    best = out.probabilities[:, 1:].max(axis=0)
    assert OIDV4_LABELS[1 + int(np.argmax(best))] == "Coffee cup"
    assert best[OIDV4_LABELS.index("Coffee cup") - 1] == pytest.approx(0.56, abs=0.03)
    notice = (SSD_HEAD_FILE.parent / "NOTICE.md").read_text()
    assert hashlib.sha256(SSD_HEAD_FILE.read_bytes()).hexdigest() in notice
    i = int(np.argmax(out.probabilities[:, OIDV4_LABELS.index("Coffee cup")]))
    cup = np.array([172.0, 18.0, 412.0, 305.0])  # benchmarks/real_photos.py's hand-annotated box
    assert box_iou_2d(out.boxes[i : i + 1], cup[None])[0, 0] > 0.6


def test_label_tables_agree():
    from lightproto.features import ssd

    assert ssd.OIDV4_LABELS is OIDV4_LABELS and len(OIDV4_LABELS) == 24 and SSD_INPUT_SIZE == (300, 300)


def _convert_tool():
    spec = importlib.util.spec_from_file_location("convert_mediapipe_ssd", ROOT / "tools" / "convert_mediapipe_ssd.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("convert_mediapipe_ssd", module)
    spec.loader.exec_module(module)
    return module


def test_conversion_names_every_head_conv():
    tool = _convert_tool()
    assert tool._head_key("BoxPredictor_3/BoxEncodingPredictor/BiasAdd;x") == "box.3"
    assert tool._head_key("BoxPredictor_0/ClassPredictor/BiasAdd") == "cls.0"
    assert tool._head_key("FeatureExtractor/MobilenetV2/layer_19_1_Conv2d_2_1x1_256/Relu6") == "extras.0.0"
    assert tool._head_key("FeatureExtractor/MobilenetV2/layer_19_2_Conv2d_5_3x3_s2_128/Relu6") == "extras.3.1"
    assert tool._head_key("FeatureExtractor/MobilenetV2/expanded_conv_3/expand/Relu6") is None
    # head_state_dict: OHWI -> OIHW, every key of SSDHead, shapes checked
    ref = SSDHead().state_dict()
    names = [k[: -len(".weight")] for k in ref if k.endswith(".weight")]
    convs = {n: tool.FoldedConv(ref[n + ".weight"].permute(0, 2, 3, 1).numpy(), ref[n + ".bias"].numpy()) for n in names}
    sd = tool.head_state_dict(convs)
    assert all(torch.equal(sd[k], ref[k]) for k in ref)
    convs.pop("box.2")
    with pytest.raises(SystemExit):
        tool.head_state_dict(convs)
