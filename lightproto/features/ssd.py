"""MediaPipe's SSD-MobileNetV2 2D detector (Open Images V4), in torch: real-photo evidence per box.

The ``mobilenet`` backend keeps only the trunk of this network (:mod:`.mobilenet`). The
whole SSD also says *what* is in a box, with classifiers trained on real photos: on
scikit-image's ``coffee`` photo its best class is Coffee cup 0.56, where a model trained on
renders calls the cup a bowl. :mod:`lightproto.verification` turns these boxes into evidence
for or against each 3D detection, and :mod:`lightproto.calibration` weighs that evidence.

The network (tensor names of the ``.tflite``, converted by ``tools/convert_mediapipe_ssd.py``
into ``lightproto/models/mobilenet_v2_oidv4_ssd_head.pt``; provenance in the models' NOTICE):

* the trunk with TF "SAME" padding (the shipped ``mobilenet_v2_oidv4_trunk.pt``), read at
  ``expanded_conv_13``'s expansion (576 channels, stride 16) and at ``Conv_1`` (1280, stride 32);
* four extra levels, each a 1x1 conv then a 3x3 stride-2 conv, ReLU6 after both
  (``layer_19_{1,2}_Conv2d_{2..5}_*``: 512, 256, 256, 128 channels);
* on each of the six levels a 1x1 box predictor (4 numbers per anchor) and a 1x1 class
  predictor (24 logits per anchor, index 0 the background), 3 anchors per cell on the first
  level and 6 on the others: 1917 anchors at 300x300.

Pre- and post-processing follow MediaPipe's ``object_detection_oid_v4_cpu.pbtxt``: the image is
stretched to 300x300 (aspect ratio not kept) and scaled to [-1, 1]; anchors come from its
``SsdAnchorsCalculator`` options (:func:`ssd_anchors`); boxes are decoded with scales 10, 10,
5, 5 and exponentiated sizes (:func:`decode_boxes`); class scores are sigmoids.

Shared trunk (:meth:`Oidv4Detector.from_trunk`): the ``mobilenet`` backend runs this trunk on
its own input (384x288 for the default model) and keeps its leading entries frozen, so the
SSD can go on from the backend's activation after them instead of running them again; they
are 80 % of the trunk's time at 300x300. The network is convolutional, and on another input
size it only needs anchors on that grid with the pixel sizes they have at 300x300
(:func:`pixel_anchors`), so that an object of a given size in the network's input meets
anchors of the size it was trained with.
"""

from __future__ import annotations

import functools
import math
import os
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError, ModelError
from ..types import TrunkMap
from ..verification import OIDV4_LABELS
from .mobilenet import MobileNetV2Trunk, _oidv4_trunk, fuse_conv_batchnorm, tf_same_padding

__all__ = [
    "OIDV4_LABELS",
    "SSD_HEAD_FILE",
    "SSD_INPUT_SIZE",
    "SSD_SHARED_ENTRIES_MAX",
    "Boxes2D",
    "Oidv4Detector",
    "SSDHead",
    "decode_boxes",
    "pixel_anchors",
    "ssd_anchors",
]

#: The converted head (extra levels and predictors), shipped with the package.
SSD_HEAD_FILE = Path(__file__).resolve().parent.parent / "models" / "mobilenet_v2_oidv4_ssd_head.pt"
#: The network's input, (H, W) pixels; MediaPipe stretches every image to it.
SSD_INPUT_SIZE = (300, 300)

# SsdAnchorsCalculator options of object_detection_oid_v4_cpu.pbtxt.
_MIN_SCALE, _MAX_SCALE = 0.2, 0.95
_STRIDES = (16, 32, 64, 128, 256, 512)
_ASPECT_RATIOS = (1.0, 2.0, 0.5, 3.0, 0.3333)
# TfLiteTensorsToDetectionsCalculator options: y, x, h, w scales of the box encodings.
_BOX_SCALES = (10.0, 10.0, 5.0, 5.0)
# (input channels of the 1x1, its output, output of the 3x3 stride-2) of the four extra levels.
_EXTRAS = ((1280, 256, 512), (512, 128, 256), (256, 128, 256), (256, 64, 128))
_LEVEL_CHANNELS = (576, 1280, 512, 256, 256, 128)
_ANCHORS_PER_CELL = (3, 6, 6, 6, 6, 6)
_NUM_CLASSES = len(OIDV4_LABELS)
#: ``features`` index of the block whose expansion output feeds the first level (expanded_conv_13).
_FIRST_LEVEL_BLOCK = 14
#: Most leading trunk entries another network can compute for the SSD (:meth:`Oidv4Detector.from_trunk`):
#: the SSD reads inside entry 14, so it must run that one itself.
SSD_SHARED_ENTRIES_MAX = _FIRST_LEVEL_BLOCK


def ssd_anchors(input_size: tuple[int, int] = SSD_INPUT_SIZE) -> np.ndarray:
    """The SSD's anchors, as MediaPipe's ``SsdAnchorsCalculator`` computes them for this model.

    Level ``l`` of 6 has scale ``0.2 + 0.75 l / 5`` and a ``ceil(H / s_l) x ceil(W / s_l)`` grid
    (strides 16 .. 512). The first level has 3 anchors per cell (scale 0.1 at aspect 1, and the
    level's scale at aspects 2 and 0.5); the others have 5 aspects (1, 2, 0.5, 3, 1/3) plus
    one of scale ``sqrt(s_l s_{l+1})`` at aspect 1 (``s_6 = 1``). Anchors are ordered row by row,
    then by column, then by anchor, as the predictors' outputs are reshaped.

    Args:
        input_size: (H, W) of the network input in pixels.

    Returns:
        (A, 4) float64 ``(y_centre, x_centre, h, w)``, normalised to [0, 1] by the input size;
        A = 1917 at 300x300.

    Example:
        >>> a = ssd_anchors()
        >>> a.shape, a[0].round(4).tolist()
        ((1917, 4), [0.0263, 0.0263, 0.1, 0.1])
    """
    levels = len(_STRIDES)
    scale = [_MIN_SCALE + (_MAX_SCALE - _MIN_SCALE) * i / (levels - 1) for i in range(levels)] + [1.0]
    out = []
    for i, stride in enumerate(_STRIDES):
        if i == 0:
            shapes = [(0.1, 1.0), (scale[0], 2.0), (scale[0], 0.5)]
        else:
            shapes = [(scale[i], a) for a in _ASPECT_RATIOS] + [(math.sqrt(scale[i] * scale[i + 1]), 1.0)]
        hw = np.array([(s / math.sqrt(a), s * math.sqrt(a)) for s, a in shapes])
        rows, cols = -(-int(input_size[0]) // stride), -(-int(input_size[1]) // stride)
        yy, xx = np.meshgrid((np.arange(rows) + 0.5) / rows, (np.arange(cols) + 0.5) / cols, indexing="ij")
        centres = np.repeat(np.stack([yy.ravel(), xx.ravel()], axis=1), len(shapes), axis=0)
        out.append(np.hstack([centres, np.tile(hw, (rows * cols, 1))]))
    return np.concatenate(out)


@functools.lru_cache(maxsize=8)
def pixel_anchors(input_size: tuple[int, int]) -> np.ndarray:
    """:func:`ssd_anchors` on an ``input_size`` grid, each anchor as many pixels as at 300x300.

    MediaPipe's anchors are fractions of the input; the network learned its box offsets at
    300x300, so on an (H, W) input an anchor keeps its centre on the (H, W) grid and its
    300x300 pixel size: heights scale by 300 / H, widths by 300 / W. At 300x300 these are
    :func:`ssd_anchors` themselves. Cached (8 sizes); the array is read-only.

    Args:
        input_size: (H, W) of the network input in pixels.

    Returns:
        (A, 4) float64 ``(y_centre, x_centre, h, w)``, normalised by ``input_size``.

    Example:
        >>> a = pixel_anchors((288, 384))
        >>> a.shape, (a[0, 2:] * [288, 384]).round(1).tolist()
        ((2208, 4), [30.0, 30.0])
    """
    H, W = int(input_size[0]), int(input_size[1])
    a = ssd_anchors((H, W))
    a[:, 2] *= SSD_INPUT_SIZE[0] / H
    a[:, 3] *= SSD_INPUT_SIZE[1] / W
    a.setflags(write=False)
    return a


def decode_boxes(encodings: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Boxes from the SSD's encodings ``(ty, tx, th, tw)`` relative to ``anchors`` (TF's faster-RCNN coder).

    ``y = ty / 10 * h_a + y_a``, ``h = exp(th / 5) * h_a`` (x and w alike).

    Args:
        encodings: (A, 4) box encodings.
        anchors: (A, 4) ``(y_centre, x_centre, h, w)`` (:func:`ssd_anchors`).

    Returns:
        (A, 4) float64 ``(x0, y0, x1, y1)``, normalised like the anchors.

    Example:
        >>> decode_boxes(np.zeros((1, 4)), np.array([[0.5, 0.5, 0.2, 0.4]])).round(3).tolist()
        [[0.3, 0.4, 0.7, 0.6]]
    """
    e = np.asarray(encodings, dtype=np.float64)
    a = np.asarray(anchors, dtype=np.float64)
    if e.ndim != 2 or e.shape[1] != 4 or a.shape != e.shape:
        raise InputError(f"encodings and anchors must both be (A, 4), got {e.shape} and {a.shape}")
    yc = e[:, 0] / _BOX_SCALES[0] * a[:, 2] + a[:, 0]
    xc = e[:, 1] / _BOX_SCALES[1] * a[:, 3] + a[:, 1]
    h = np.exp(np.clip(e[:, 2] / _BOX_SCALES[2], -10.0, 10.0)) * a[:, 2]
    w = np.exp(np.clip(e[:, 3] / _BOX_SCALES[3], -10.0, 10.0)) * a[:, 3]
    return np.stack([xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2], axis=1)


class _SameConv(nn.Conv2d):
    """A conv with a bias (BatchNorm folded in) and TF "SAME" padding, ReLU6 after it or not."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, relu6: bool) -> None:
        super().__init__(cin, cout, kernel, stride, 0)
        self.relu6 = relu6

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        if self.kernel_size[0] > 1:
            x = F.pad(x, tf_same_padding(x.shape[-2:], self.kernel_size[0], self.stride[0]))
        y = super().forward(x)
        return F.relu6(y, inplace=True) if self.relu6 else y  # y is this conv's fresh output


class SSDHead(nn.Module):
    """The SSD's extra levels and box / class predictors on two trunk maps.

    State-dict keys: ``extras.{i}.{0,1}.*`` (the 1x1 and the 3x3 stride-2 conv of extra level
    i = 0..3), ``box.{l}.*`` and ``cls.{l}.*`` (the predictors of level l = 0..5).

    Example:
        >>> head = SSDHead().eval()
        >>> enc, logits = head(torch.zeros(1, 576, 19, 19), torch.zeros(1, 1280, 10, 10))
        >>> tuple(enc.shape), tuple(logits.shape)
        ((1, 1917, 4), (1, 1917, 24))
    """

    def __init__(self) -> None:
        super().__init__()
        self.extras = nn.ModuleList(
            nn.Sequential(_SameConv(cin, mid, 1, 1, True), _SameConv(mid, cout, 3, 2, True))
            for cin, mid, cout in _EXTRAS
        )
        self.box = nn.ModuleList(_SameConv(c, 4 * k, 1, 1, False) for c, k in zip(_LEVEL_CHANNELS, _ANCHORS_PER_CELL))
        self.cls = nn.ModuleList(
            _SameConv(c, _NUM_CLASSES * k, 1, 1, False) for c, k in zip(_LEVEL_CHANNELS, _ANCHORS_PER_CELL)
        )

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Box encodings and class logits of every anchor.

        Args:
            first: (B, 576, H16, W16) expansion output of ``expanded_conv_13`` (stride 16).
            second: (B, 1280, H32, W32) output of ``Conv_1`` (stride 32).

        Returns:
            (B, A, 4) encodings ``(ty, tx, th, tw)`` and (B, A, 24) class logits, anchors in
            the order of :func:`ssd_anchors`.
        """
        levels = [first, second]
        for extra in self.extras:
            levels.append(extra(levels[-1]))
        encodings, logits = [], []
        for x, box, cls in zip(levels, self.box, self.cls, strict=True):
            b = x.shape[0]
            encodings.append(box(x).permute(0, 2, 3, 1).reshape(b, -1, 4))
            logits.append(cls(x).permute(0, 2, 3, 1).reshape(b, -1, _NUM_CLASSES))
        return torch.cat(encodings, dim=1), torch.cat(logits, dim=1)


@dataclass(frozen=True, eq=False)
class Boxes2D:
    """The SSD's output on one image: every anchor's box and class probabilities.

    Attributes:
        boxes: (A, 4) float64 ``(u0, v0, u1, v1)`` in the image's pixels, centre convention
            (pixel (0, 0) is centred on (0, 0); the image spans ``[-0.5, W - 0.5]``), as
            :class:`~lightproto.types.Camera` and a detection's projected box.
        probabilities: (A, 24) float32 sigmoid class scores, column j for ``OIDV4_LABELS[j]``
            (column 0, the background, is kept for completeness).
        image_size: (H, W) of the image.
    """

    boxes: np.ndarray
    probabilities: np.ndarray
    image_size: tuple[int, int]


def _load_head_state_dict(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The head's state dict from ``path``, checked against :class:`SSDHead`'s keys and shapes."""
    try:
        sd = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as exc:
        raise ModelError(f"cannot read the SSD head from {os.fspath(path)!r}: {exc}") from None
    reference = SSDHead().state_dict()
    if not isinstance(sd, dict) or set(sd) != set(reference):
        got = sorted(sd)[:3] if isinstance(sd, dict) else type(sd).__name__
        raise ModelError(f"{os.fspath(path)!r} must hold the SSD head's {len(reference)} tensors, got {got}")
    out = {}
    for k, ref in reference.items():
        v = sd[k]
        if not isinstance(v, torch.Tensor) or tuple(v.shape) != tuple(ref.shape):
            raise ModelError(f"{os.fspath(path)!r}: {k} must have shape {tuple(ref.shape)}")
        out[k] = v.to(ref.dtype)
    return out


class Oidv4Detector:
    """The whole SSD (trunk + head), frozen, on uint8 RGB images.

    Args:
        trunk_state_dict: the trunk's weights (torchvision keys); the shipped trunk when None.
        head_state_dict: :class:`SSDHead`'s weights; the shipped head when None.

    Raises:
        ModelError: if a shipped file is missing or a state dict does not fit.

    Example:
        >>> det = Oidv4Detector()  # doctest: +SKIP
        >>> out = det(image)  # doctest: +SKIP
        >>> out.probabilities.shape  # doctest: +SKIP
        (1917, 24)
    """

    def __init__(
        self,
        trunk_state_dict: dict[str, torch.Tensor] | None = None,
        head_state_dict: dict[str, torch.Tensor] | None = None,
    ) -> None:
        self.trunk = MobileNetV2Trunk(tf_same=True).eval()
        self.head = SSDHead().eval()
        if head_state_dict is None and not SSD_HEAD_FILE.is_file():
            raise ModelError(f"the shipped SSD head {SSD_HEAD_FILE} is missing; rebuild it with "
                             "tools/convert_mediapipe_ssd.py")
        try:
            self.trunk.load_state_dict(_oidv4_trunk() if trunk_state_dict is None else trunk_state_dict)
            self.head.load_state_dict(
                _load_head_state_dict(SSD_HEAD_FILE) if head_state_dict is None else head_state_dict
            )
        except RuntimeError as exc:
            raise ModelError(f"the SSD's weights do not fit: {exc}") from None
        for p in (*self.trunk.parameters(), *self.head.parameters()):
            p.requires_grad_(False)
        # channels-last (NHWC) weights: torch's CPU convolutions run faster on them (SSD forward
        # 34 instead of 39 ms on 2 cores, interleaved medians; same values up to float rounding)
        self.trunk.to(memory_format=torch.channels_last)
        self.head.to(memory_format=torch.channels_last)
        # its BatchNorms merged into the convolutions (the SSD only ever infers): 9.3 instead of
        # 10.6 ms for the entries it runs after the mobilenet backend's (interleaved medians)
        self.trunk = fuse_conv_batchnorm(self.trunk)
        self.anchors = ssd_anchors(SSD_INPUT_SIZE)

    def raw(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encodings (B, A, 4) and logits (B, A, 24) of (B, 3, 300, 300) RGB scaled to [-1, 1]."""
        return self._from_entry(x, 0)

    def _from_entry(self, z: torch.Tensor, start: int) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`raw` from the trunk's activation after its first ``start`` entries."""
        first = None
        with torch.no_grad():
            for i, block in enumerate(self.trunk.features):
                if i < start:
                    continue
                if i == _FIRST_LEVEL_BLOCK:
                    first = block.conv[0](z)  # the expansion: the first level's input
                    z = block.conv[1:](first)  # expanded_conv_13 has stride 2: no residual
                else:
                    z = block(z)
            assert first is not None
            return self.head(first, z)

    def __call__(self, image: np.ndarray) -> Boxes2D:
        """Run the SSD on one image.

        Args:
            image: (H, W, 3) uint8 RGB.

        Returns:
            :class:`Boxes2D` in the image's pixels.

        Raises:
            InputError: if the image is not (H, W, 3) uint8.
        """
        import cv2

        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or min(img.shape[:2]) < 1:
            raise InputError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        h, w = img.shape[:2]
        ih, iw = SSD_INPUT_SIZE
        shrink = h > ih and w > iw
        small = cv2.resize(img, (iw, ih), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        x = torch.from_numpy(small).permute(2, 0, 1)[None].float() / 127.5 - 1.0
        enc, logits = self.raw(x)
        boxes = decode_boxes(enc[0].double().numpy(), self.anchors) * np.array([w, h, w, h], dtype=np.float64) - 0.5
        return Boxes2D(boxes, torch.sigmoid(logits[0]).numpy(), (int(h), int(w)))

    def from_trunk(self, trunk: TrunkMap, image_size: tuple[int, int]) -> Boxes2D:
        """Run the SSD on from another network's activation of this trunk (the module docstring).

        Args:
            trunk: a :class:`~lightproto.types.TrunkMap` of one image, computed with the
                ``oidv4`` weights by at most :data:`SSD_SHARED_ENTRIES_MAX` entries, on an
                input that is the whole image resized (as the feature backends resize it).
            image_size: (H, W) of that image, whose pixels the boxes are given in.

        Returns:
            :class:`Boxes2D` in the image's pixels, with the anchors of :func:`pixel_anchors`.

        Raises:
            InputError: for other weights, entries out of range or a batch of more than one.
        """
        if trunk.weights != "oidv4":
            raise InputError(f"trunk must come from the 'oidv4' weights, got {trunk.weights!r}")
        if not 1 <= trunk.entries <= SSD_SHARED_ENTRIES_MAX:
            raise InputError(f"trunk.entries must be in [1, {SSD_SHARED_ENTRIES_MAX}], got {trunk.entries}")
        if trunk.tensor.ndim != 4 or trunk.tensor.shape[0] != 1:
            raise InputError(f"trunk.tensor must be one image's (1, C, h, w) map, got {tuple(trunk.tensor.shape)}")
        h, w = int(image_size[0]), int(image_size[1])
        enc, logits = self._from_entry(trunk.tensor, trunk.entries)
        anchors = pixel_anchors(tuple(trunk.input_size))
        boxes = decode_boxes(enc[0].double().numpy(), anchors) * np.array([w, h, w, h], dtype=np.float64) - 0.5
        return Boxes2D(boxes, torch.sigmoid(logits[0]).numpy(), (h, w))


@functools.lru_cache(maxsize=1)
def shipped_detector() -> Oidv4Detector:
    """The shipped SSD, built once per process (bounded cache of one; it is read-only)."""
    return Oidv4Detector()
