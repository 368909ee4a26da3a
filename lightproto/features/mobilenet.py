"""``mobilenet``: a frozen, real-image-pretrained MobileNetV2 trunk + a trainable FPN decoder.

The trunk is MobileNetV2 1.0 in torchvision's module layout and state-dict key names
(``features.0`` .. ``features.18``), so that three sources of weights load into it:

* ``"oidv4"`` (the default): the trunk of MediaPipe's SSD-MobileNetV2 2D detector, trained on
  Open Images V4 photos (24 classes, among them Mug, Coffee cup, Bottle, Laptop, Camera),
  converted by ``tools/convert_mediapipe_ssd.py`` and shipped as
  ``lightproto/models/mobilenet_v2_oidv4_trunk.pt`` (provenance: ``lightproto/models/NOTICE.md``).
  Input scaled to [-1, 1] (``2 x - 1``), TF "SAME" padding, as the TFLite model computes;
* ``"torchvision"``: a torchvision ``mobilenet_v2`` ``.pth`` (e.g. the ImageNet weights), read by
  :meth:`MobilenetBackend.from_torchvision` (or a path given as ``trunk_weights`` in a config);
  ImageNet mean/std, torch's symmetric padding;
* ``None``: random initialisation (torchvision's), ImageNet normalisation, symmetric padding.

Folded BatchNorm: the TFLite model has BatchNorm folded into its convolutions (a conv with a
bias). In torchvision's layout each such conv is a bias-free conv followed by a BatchNorm with
``running_mean = 0``, ``running_var = 1 - eps``, ``weight = 1`` and ``bias`` = the folded bias, so
the eval-mode BatchNorm is ``x * 1 / sqrt(1 - eps + eps) + bias = x + bias`` (exact up to
float32 rounding of ``1 - eps``). The trunk always runs in eval mode (BatchNorm statistics
frozen), also when some of its blocks are fine-tuned.

Decoder (as in :mod:`lightproto.features.conv`): ``1x1`` laterals to ``fpn_dim`` on the trunk
levels at strides 4 (``features.3``, 24 channels), 8 (``features.6``, 32), 16 (``features.13``,
96) and 32 (``features.18``, 1280), a top-down ``x2`` bilinear path down to ``output_stride``
(4 or 8), and the mean/instance heads with their foreground logits (``conv``'s ``_Head``).

Training: the trunk is frozen (``requires_grad`` off) and runs without autograd, so a training
step costs the trunk's forward and the decoder's forward and backward. ``finetune_blocks``
trains the last k entries of ``features`` (1 = ``Conv_1``, the 1280-channel 1x1; 2 adds the
last inverted-residual block, ...); ``adapter_rank`` > 0 adds a residual bottleneck adapter
``y + up(relu(down(y)))`` (``up`` zero-initialised, so the trunk's output is unchanged at the
start) after each of the last ``adapter_blocks`` entries, which needs backpropagation through
the frozen blocks after the first adapter.

Cell alignment. A stride-2 ``3x3`` conv with TF SAME padding on an even input pads only the
bottom/right: output cell ``i`` is centred on input pixel ``2 i + 1``. Composed over the trunk, a
stride-``s`` level's cell ``i`` is centred on ``s i + (s - 1)`` (the last pixel of the cell)
instead of the convention's ``s i + (s - 1) / 2``: 1.5 px off at stride 4, 15.5 px (half a
cell) at stride 32. Torch's symmetric padding is off the other way (centre ``s i``). With
``align_cells`` (the default) each level is resampled bilinearly at the convention's centres
(:func:`level_centre_offsets` gives the offsets from the actual padding of every stride-2
layer at ``input_size``), so the output follows the cell convention up to the trunk's own
receptive field; ``docs/mobilenet_backbone.md`` has the measured effect.
"""

from __future__ import annotations

import functools
import os
import pickle
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError, ModelError
from ..types import FeatureMaps, TrunkMap
from ..validation import check_bool, check_choice, check_range
from .base import FeatureBackend, normalize_features, seeded
from .conv import _Head, _upsample2, check_decoder_fields

__all__ = [
    "MobilenetOptions",
    "MobilenetBackend",
    "MobileNetV2Trunk",
    "FoldedConv",
    "OIDV4_TRUNK_FILE",
    "TF_LAYER_NAMES",
    "tf_same_padding",
    "fuse_conv_batchnorm",
    "level_centre_offsets",
    "folded_to_state_dict",
    "state_dict_to_folded",
    "load_trunk_state_dict",
]

#: The converted MediaPipe trunk shipped with the package (fp16 convolution weights).
OIDV4_TRUNK_FILE = Path(__file__).resolve().parent.parent / "models" / "mobilenet_v2_oidv4_trunk.pt"

#: MobileNetV2 1.0 inverted-residual settings (expansion t, channels c, repeats n, first stride s).
_SETTINGS: tuple[tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1),
)  # fmt: skip
_N_FEATURES = 19  # features.0 (stem) + 17 inverted residuals + features.18 (Conv_1)
#: (stride, index of the ``features`` entry whose output is that level, channels), fine to coarse.
_LEVELS: tuple[tuple[int, int, int], ...] = ((4, 3, 24), (8, 6, 32), (16, 13, 96), (32, 18, 1280))
_BN_EPS = 1e-5  # torchvision's BatchNorm2d default
_WEIGHTS = ("oidv4", "torchvision", None)
_PADDINGS = ("auto", "tf-same", "symmetric")


# --------------------------------------------------------------------------------------------
# The trunk in torchvision's layout


def tf_same_padding(size: Sequence[int], kernel: int, stride: int) -> tuple[int, int, int, int]:
    """TensorFlow's "SAME" padding of a square conv as ``F.pad`` arguments (left, right, top, bottom).

    TF pads ``max((ceil(n / s) - 1) * s + k - n, 0)`` in total per side pair, the odd pixel at
    the end (bottom/right).

    Args:
        size: (H, W) of the conv's input.
        kernel: kernel size k.
        stride: stride s.

    Example:
        >>> tf_same_padding((288, 384), 3, 2), tf_same_padding((75, 75), 3, 2), tf_same_padding((9, 12), 3, 1)
        ((0, 1, 0, 1), (1, 1, 1, 1), (1, 1, 1, 1))
    """
    pads = []
    for n in (int(size[1]), int(size[0])):  # W first: F.pad's order
        total = max((-(-n // stride) - 1) * stride + kernel - n, 0)
        pads += [total // 2, total - total // 2]
    return (pads[0], pads[1], pads[2], pads[3])


class _Conv2d(nn.Conv2d):
    """A bias-free ``nn.Conv2d`` with torch's symmetric ``k // 2`` padding or TF SAME padding.

    TF SAME equals the symmetric padding for stride 1 (odd kernels); for stride 2 it depends
    on the input size, so it is applied with ``F.pad`` in :meth:`forward`.
    """

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, groups: int, tf_same: bool) -> None:
        dynamic = tf_same and stride > 1
        super().__init__(cin, cout, kernel, stride, 0 if dynamic else kernel // 2, groups=groups, bias=False)
        self.dynamic_same = dynamic

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        if self.dynamic_same:
            x = F.pad(x, tf_same_padding(x.shape[-2:], self.kernel_size[0], self.stride[0]))
        return super().forward(x)


class _ConvBNAct(nn.Sequential):
    """torchvision's ``Conv2dNormActivation``: conv (``.0``) -> BatchNorm (``.1``) -> ReLU6 (``.2``)."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, groups: int, tf_same: bool) -> None:
        super().__init__(
            _Conv2d(cin, cout, kernel, stride, groups, tf_same), nn.BatchNorm2d(cout, eps=_BN_EPS), nn.ReLU6()
        )


class _InvertedResidual(nn.Module):
    """torchvision's ``InvertedResidual``: [1x1 expand] -> 3x3 depthwise -> 1x1 linear project (+ x)."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int, tf_same: bool) -> None:
        super().__init__()
        hidden = cin * expand
        layers: list[nn.Module] = []
        if expand != 1:
            layers.append(_ConvBNAct(cin, hidden, 1, 1, 1, tf_same))
        layers += [
            _ConvBNAct(hidden, hidden, 3, stride, hidden, tf_same),
            _Conv2d(hidden, cout, 1, 1, 1, tf_same),
            nn.BatchNorm2d(cout, eps=_BN_EPS),
        ]
        self.conv = nn.Sequential(*layers)
        self.use_residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        y = self.conv(x)
        return x + y if self.use_residual else y


def _layout(t: torch.Tensor) -> torch.memory_format:
    """The memory format of a 4D tensor: channels-last, or the contiguous default."""
    return torch.channels_last if t.is_contiguous(memory_format=torch.channels_last) else torch.contiguous_format


class _PadFreeSameConv(nn.Module):
    """A TF "SAME" 3x3 stride-2 convolution that never builds a padded copy of its input (inference).

    TF pads such a convolution by (0, 1) along an even dimension and (1, 1) along an odd one.
    Along an even dimension the same sums come from a 4-tap kernel whose first tap is zero,
    with torch's symmetric padding of 1: the extra tap meets the zero row before the input.
    The four (even, odd) combinations are built once; the outputs equal ``F.pad`` followed by
    the 3x3 convolution (0.33 against 0.53 ms for a 96x144x192 depthwise input on 2 cores).
    """

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        self.groups = conv.groups
        self.bias = None if conv.bias is None else conv.bias.detach()
        w = conv.weight.detach()
        self._weights = {
            (even_h, even_w): F.pad(w, (int(even_w), 0, int(even_h), 0)).contiguous(memory_format=_layout(w))
            for even_h in (False, True)
            for even_w in (False, True)
        }  # a zero first tap along each even dimension

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        w = self._weights[(x.shape[-2] % 2 == 0, x.shape[-1] % 2 == 0)]
        return F.conv2d(x, w, self.bias, stride=2, padding=1, groups=self.groups)


def _without_padded_copies(module: nn.Module) -> nn.Module:
    """``module`` (a fused inference copy) with each TF "SAME" 3x3 stride-2 ``_Conv2d`` a :class:`_PadFreeSameConv`."""
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if (isinstance(child, _Conv2d) and child.dynamic_same and child.kernel_size == (3, 3)
                    and child.stride == (2, 2) and child.dilation == (1, 1)):
                parent._modules[name] = _PadFreeSameConv(child)
    return module


def fuse_conv_batchnorm(module: nn.Module) -> nn.Module:
    """A copy of ``module`` with each convolution and the BatchNorm after it merged into one convolution.

    Every ``nn.Conv2d`` directly followed by an ``nn.BatchNorm2d`` in an ``nn.Sequential``
    takes the normalisation's eval-mode affine map into its weights and bias, and the
    BatchNorm becomes ``nn.Identity``: the same function in eval mode, one pass over the
    activations fewer. The copy is for inference (its BatchNorm statistics are frozen into
    it); ``module`` is left as it is. 4D weights keep ``module``'s memory format, its
    ReLU / ReLU6 activations run in place (no fresh output tensor: the clamp of a
    96x144x192 activation took 1.2 ms as a new tensor, 0.1 ms in place, on 2 cores), and
    its TF "SAME" 3x3 stride-2 convolutions pad nothing (:class:`_PadFreeSameConv`).

    Args:
        module: any module, typically a trunk or some of its entries.

    Returns:
        The fused copy, in eval mode, without gradients.

    Example:
        >>> m = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1, bias=False), nn.BatchNorm2d(4)).eval()
        >>> with torch.no_grad():
        ...     _ = m[1].running_mean.uniform_(-1, 1); _ = m[1].running_var.uniform_(0.5, 2)
        >>> f = fuse_conv_batchnorm(m)
        >>> x = torch.rand(1, 3, 8, 8)
        >>> type(f[1]).__name__, bool(torch.allclose(f(x), m(x), atol=1e-5))
        ('Identity', True)
    """
    import copy

    fused = copy.deepcopy(module).eval()
    for seq in [m for m in fused.modules() if isinstance(m, nn.Sequential)]:
        names = list(seq._modules)
        for a, b in zip(names, names[1:], strict=False):
            conv, norm = seq._modules[a], seq._modules[b]
            if not (isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d)):
                continue
            with torch.no_grad():
                scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
                weight = conv.weight * scale.reshape(-1, 1, 1, 1)
                bias = norm.bias - norm.running_mean * scale
                if conv.bias is not None:
                    bias = bias + conv.bias * scale
            conv.weight = nn.Parameter(weight.contiguous(memory_format=_layout(conv.weight)))
            conv.bias = nn.Parameter(bias.contiguous())
            seq._modules[b] = nn.Identity()
    for m in fused.modules():
        if isinstance(m, (nn.ReLU, nn.ReLU6)):
            m.inplace = True
    fused.requires_grad_(False)
    return _without_padded_copies(fused)


class MobileNetV2Trunk(nn.Module):
    """MobileNetV2 1.0 without its classifier; ``state_dict()`` keys are torchvision's ``features.*``.

    Args:
        tf_same: TF "SAME" padding (the MediaPipe / TFLite weights) instead of torch's symmetric one.

    Example:
        >>> t = MobileNetV2Trunk().eval()
        >>> next(iter(t.state_dict())), sum(p.numel() for p in t.parameters())
        ('features.0.0.weight', 2223872)
        >>> tuple(t(torch.zeros(1, 3, 64, 96)).shape)
        (1, 1280, 2, 3)
    """

    def __init__(self, tf_same: bool = False) -> None:
        super().__init__()
        layers: list[nn.Module] = [_ConvBNAct(3, 32, 3, 2, 1, tf_same)]
        cin = 32
        for t, c, n, s in _SETTINGS:
            for k in range(n):
                layers.append(_InvertedResidual(cin, c, s if k == 0 else 1, t, tf_same))
                cin = c
        layers.append(_ConvBNAct(cin, 1280, 1, 1, 1, tf_same))
        self.features = nn.Sequential(*layers)
        self.tf_same = tf_same
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised RGB -> (B, 1280, ceil(H / 32), ceil(W / 32))."""
        return self.features(x)


def level_centre_offsets(input_size: Sequence[int], tf_same: bool) -> dict[int, tuple[float, float]]:
    """Where the trunk's cells are centred, relative to the cell convention, per level stride.

    A stride-2 ``3x3`` conv that pads ``p`` pixels before its input centres output cell ``i`` on
    input cell ``2 i + 1 - p``; composing the five stride-2 layers gives, per level of stride
    ``s``, cell ``i`` centred on input pixel ``s i + b``. Returned is ``b - (s - 1) / 2``, the
    offset from the convention, for (y, x).

    Args:
        input_size: (H, W) pixels of the trunk's input.
        tf_same: TF SAME padding (else torch's symmetric padding 1).

    Returns:
        ``{4: (dy, dx), 8: ..., 16: ..., 32: ...}`` in input pixels.

    Example:
        >>> level_centre_offsets((288, 384), True)[4], level_centre_offsets((288, 384), False)[32]
        ((1.5, 1.5), (-15.5, -15.5))
    """
    out: dict[int, tuple[float, float]] = {}
    per_dim = []
    for n in (int(input_size[0]), int(input_size[1])):
        offsets, b, scale = {}, 0.0, 1
        for _ in range(5):
            pad_before = tf_same_padding((n, n), 3, 2)[0] if tf_same else 1
            b += scale * (1 - pad_before)
            scale *= 2
            n = -(-n // 2)  # ceil(n / 2) cells with either padding
            offsets[scale] = b - (scale - 1) / 2.0
        per_dim.append(offsets)
    for s, _, _ in _LEVELS:
        out[s] = (per_dim[0][s], per_dim[1][s])
    return out


def _align_level(x: torch.Tensor, stride: int, offset: tuple[float, float], size: tuple[int, int]) -> torch.Tensor:
    """Resample a level whose cell ``i`` sits ``offset`` px off the convention onto ``size`` convention cells."""
    h, w = size
    if offset == (0.0, 0.0):
        return x[..., :h, :w]
    coords = []
    for n_dst, n_src, off in ((h, x.shape[-2], offset[0]), (w, x.shape[-1], offset[1])):
        src = torch.arange(n_dst, dtype=torch.float64, device=x.device) - off / stride
        coords.append(((2.0 * src + 1.0) / n_src - 1.0).to(x.dtype))
    grid = torch.stack(torch.meshgrid(coords[1], coords[0], indexing="xy"), dim=-1)
    grid = grid.unsqueeze(0).expand(x.shape[0], h, w, 2)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


# --------------------------------------------------------------------------------------------
# Weights: TFLite's folded layout <-> torchvision's state dict


class FoldedConv(NamedTuple):
    """One convolution with its BatchNorm folded in, in TFLite's layout.

    Attributes:
        weight: float array, OHWI ``(C_out, k, k, C_in)`` for a conv, ``(1, k, k, C)`` for a depthwise conv.
        bias: ``(C_out,)`` float array.
    """

    weight: np.ndarray
    bias: np.ndarray


def _tf_names() -> list[tuple[str, str]]:
    """(TF layer name, torchvision key prefix of its conv) of every trunk conv, in execution order."""
    names = [("Conv", "features.0.0")]
    block = 1
    for t, _, n, _ in _SETTINGS:
        for _ in range(n):
            tf = "expanded_conv" if block == 1 else f"expanded_conv_{block - 1}"
            p = f"features.{block}.conv"
            if t == 1:
                names += [(f"{tf}/depthwise", f"{p}.0.0"), (f"{tf}/project", f"{p}.1")]
            else:
                names += [(f"{tf}/expand", f"{p}.0.0"), (f"{tf}/depthwise", f"{p}.1.0"), (f"{tf}/project", f"{p}.2")]
            block += 1
    names.append(("Conv_1", "features.18.0"))
    return names


#: TF layer names (under ``FeatureExtractor/MobilenetV2/``) of the 52 trunk convs, in order.
TF_LAYER_NAMES: tuple[str, ...] = tuple(n for n, _ in _tf_names())


def _bn_prefix(conv_prefix: str) -> str:
    """The BatchNorm after a conv: ``x.0`` -> ``x.1`` inside a ConvBNAct, ``conv.k`` -> ``conv.k+1`` for a project."""
    head, last = conv_prefix.rsplit(".", 1)
    return f"{head}.{int(last) + 1}"


def folded_to_state_dict(layers: Mapping[str, FoldedConv]) -> dict[str, torch.Tensor]:
    """Map folded TFLite-layout convs to a torchvision ``mobilenet_v2`` ``features.*`` state dict.

    Conv weights OHWI -> OIHW, depthwise ``(1, k, k, C)`` -> ``(C, 1, k, k)``; each folded bias
    becomes the following BatchNorm's ``bias`` with ``weight = 1``, ``running_mean = 0``,
    ``running_var = 1 - eps``, which makes the eval-mode BatchNorm ``x + bias``.

    Args:
        layers: TF layer name (:data:`TF_LAYER_NAMES`) -> :class:`FoldedConv`, all 52 of them.

    Returns:
        float32 tensors under torchvision's keys (``num_batches_tracked`` included).

    Raises:
        ModelError: for a missing layer or a weight of the wrong shape.
    """
    reference = MobileNetV2Trunk().state_dict()
    out: dict[str, torch.Tensor] = {}
    missing = [n for n in TF_LAYER_NAMES if n not in layers]
    if missing:
        raise ModelError(f"the folded weights lack {len(missing)} trunk layer(s), e.g. {missing[:3]}")
    for tf_name, prefix in _tf_names():
        w = np.asarray(layers[tf_name].weight, dtype=np.float32)
        b = np.asarray(layers[tf_name].bias, dtype=np.float32)
        want = tuple(reference[f"{prefix}.weight"].shape)  # (O, I / groups, k, k)
        depthwise = want[1] == 1 and w.ndim == 4 and w.shape[0] == 1 and want[0] > 1
        oihw = w.transpose(3, 0, 1, 2) if depthwise else w.transpose(0, 3, 1, 2)
        if oihw.shape != want or b.shape != (want[0],):
            raise ModelError(
                f"layer {tf_name} must have a {'(1, k, k, C)' if depthwise else 'OHWI'} weight for {want} and a "
                f"({want[0]},) bias, got {w.shape} and {b.shape}"
            )
        bn = _bn_prefix(prefix)
        c = want[0]
        out[f"{prefix}.weight"] = torch.from_numpy(np.ascontiguousarray(oihw))
        out[f"{bn}.weight"] = torch.ones(c)
        out[f"{bn}.bias"] = torch.from_numpy(b.copy())
        out[f"{bn}.running_mean"] = torch.zeros(c)
        out[f"{bn}.running_var"] = torch.full((c,), 1.0 - _BN_EPS)
        out[f"{bn}.num_batches_tracked"] = torch.zeros((), dtype=torch.long)
    return out


def state_dict_to_folded(state_dict: Mapping[str, torch.Tensor]) -> dict[str, FoldedConv]:
    """Fold a torchvision ``features.*`` state dict's BatchNorms into its convs, in TFLite's layout.

    The inverse of :func:`folded_to_state_dict` (up to float rounding): ``w' = w * g``,
    ``b' = beta - mean * g`` with ``g = gamma / sqrt(var + eps)``; OIHW -> OHWI, depthwise
    ``(C, 1, k, k)`` -> ``(1, k, k, C)``.
    """
    out: dict[str, FoldedConv] = {}
    for tf_name, prefix in _tf_names():
        bn = _bn_prefix(prefix)
        w = state_dict[f"{prefix}.weight"].detach().double()
        gamma, beta = state_dict[f"{bn}.weight"].double(), state_dict[f"{bn}.bias"].double()
        mean, var = state_dict[f"{bn}.running_mean"].double(), state_dict[f"{bn}.running_var"].double()
        g = gamma / torch.sqrt(var + _BN_EPS)
        wf = (w * g.view(-1, 1, 1, 1)).numpy()
        depthwise = w.shape[1] == 1 and w.shape[0] > 1
        tfl = wf.transpose(1, 2, 3, 0) if depthwise else wf.transpose(0, 2, 3, 1)
        out[tf_name] = FoldedConv(np.ascontiguousarray(tfl, dtype=np.float32), (beta - mean * g).float().numpy())
    return out


def load_trunk_state_dict(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """Read a MobileNetV2 trunk from a torch file: the shipped file or a torchvision ``mobilenet_v2`` ``.pth``.

    Accepted: a state dict with torchvision's ``features.*`` keys, optionally under a
    ``"state_dict"`` / ``"model"`` entry or with a ``module.`` prefix (DataParallel); the
    ``classifier.*`` entries are dropped. Tensors come back as float32 (``num_batches_tracked``
    as int64).

    Raises:
        ModelError: if the file cannot be read or does not hold a complete MobileNetV2 1.0 trunk.
    """
    try:
        blob = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as exc:
        raise ModelError(f"cannot read a MobileNetV2 state dict from {os.fspath(path)!r}: {exc}") from None
    for key in ("state_dict", "model"):
        if isinstance(blob, dict) and isinstance(blob.get(key), dict):
            blob = blob[key]
    if not isinstance(blob, dict):
        raise ModelError(f"{os.fspath(path)!r} must hold a state dict, got {type(blob).__name__}")
    sd = {(k[len("module.") :] if k.startswith("module.") else k): v for k, v in blob.items()}
    sd = {k: v for k, v in sd.items() if k.startswith("features.")}
    reference = MobileNetV2Trunk().state_dict()
    missing = sorted(set(reference) - set(sd))
    unexpected = sorted(set(sd) - set(reference))
    if missing or unexpected:
        raise ModelError(
            f"{os.fspath(path)!r} must hold torchvision mobilenet_v2 'features.*' keys; "
            f"missing {missing[:3]}{' ...' if len(missing) > 3 else ''}, unexpected {unexpected[:3]}"
        )
    out = {}
    for k, ref in reference.items():
        v = sd[k]
        if not isinstance(v, torch.Tensor) or tuple(v.shape) != tuple(ref.shape):
            got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise ModelError(f"{os.fspath(path)!r}: {k} must have shape {tuple(ref.shape)}, got {got}")
        out[k] = v.to(ref.dtype)
    return out


@functools.lru_cache(maxsize=1)
def _oidv4_trunk() -> dict[str, torch.Tensor]:
    """The shipped trunk, read once per process (callers copy it into their modules)."""
    if not OIDV4_TRUNK_FILE.is_file():
        raise ModelError(
            f"the shipped trunk {OIDV4_TRUNK_FILE} is missing; rebuild it with tools/convert_mediapipe_ssd.py"
        )
    return load_trunk_state_dict(OIDV4_TRUNK_FILE)


# --------------------------------------------------------------------------------------------
# The backend


@dataclass(frozen=True)
class MobilenetOptions:
    """Configuration of the ``mobilenet`` backend (defaults: the ``oidv4`` preset).

    Attributes:
        input_size: (H, W) pixels, at least 32 each; multiples of 32 keep every level exact.
        trunk_weights: "oidv4" (the shipped MediaPipe trunk), "torchvision" (a torchvision
            ``mobilenet_v2`` trunk, loaded by :meth:`MobilenetBackend.from_torchvision` or from a
            model file's state dict) or None (random initialisation). A config given to
            ``build_backend`` may name a ``.pth`` path instead; it is loaded and recorded as
            "torchvision". The input normalisation follows: [-1, 1] for "oidv4", ImageNet
            mean/std otherwise.
        padding: "auto" (TF SAME for "oidv4", else symmetric), "tf-same" or "symmetric".
        align_cells: resample every trunk level at the cell convention's centres.
        finetune_blocks: trailing ``features`` entries trained, 0 .. 19 (0 = frozen trunk).
        adapter_rank: bottleneck width of the residual adapters; 0 = no adapters.
        adapter_blocks: how many trailing ``features`` entries get an adapter (with ``adapter_rank``).
        fpn_dim: channels of the FPN path.
        head_dim: channels of each head's 3x3 conv.
        feature_dim: D of the mean and instance maps.
        output_stride: 4 or 8.
        norm: "group" or "batch", the decoder's norm.
        seed: seed of the parameter initialisation (decoder, adapters, a random trunk).
    """

    input_size: tuple[int, int] = (288, 384)
    trunk_weights: str | None = "oidv4"
    padding: str = "auto"
    align_cells: bool = True
    finetune_blocks: int = 0
    adapter_rank: int = 0
    adapter_blocks: int = 0
    fpn_dim: int = 64
    head_dim: int = 48
    feature_dim: int = 64
    output_stride: int = 4
    norm: str = "group"
    seed: int = 0

    def __post_init__(self) -> None:
        check_decoder_fields(self)
        object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))
        check_choice("trunk_weights", self.trunk_weights, _WEIGHTS)
        check_choice("padding", self.padding, _PADDINGS)
        if self.padding == "auto":
            object.__setattr__(self, "padding", "tf-same" if self.trunk_weights == "oidv4" else "symmetric")
        check_bool("align_cells", self.align_cells)
        check_range("finetune_blocks", self.finetune_blocks, 0, _N_FEATURES, integer=True)
        check_range("adapter_rank", self.adapter_rank, 0, None, integer=True)
        check_range("adapter_blocks", self.adapter_blocks, 0, _N_FEATURES, integer=True)
        if self.adapter_rank > 0 and self.adapter_blocks == 0:
            raise InputError(f"adapter_blocks must be >= 1 with adapter_rank {self.adapter_rank}, got 0")


class _Adapter(nn.Module):
    """``y + up(relu(down(y)))`` with 1x1 convs; ``up`` starts at zero, so the adapter starts as the identity."""

    def __init__(self, c: int, rank: int) -> None:
        super().__init__()
        self.down = nn.Conv2d(c, rank, 1)
        self.up = nn.Conv2d(rank, c, 1)
        nn.init.kaiming_normal_(self.down.weight, mode="fan_out", nonlinearity="relu")
        nn.init.zeros_(self.down.bias)
        nn.init.zeros_(self.up.weight)
        nn.init.zeros_(self.up.bias)

    def forward(self, y: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return y + self.up(F.relu(self.down(y)))


def _feature_channels() -> list[int]:
    """Output channels of each of the 19 ``features`` entries."""
    out = [32]
    for _, c, n, _ in _SETTINGS:
        out += [c] * n
    return [*out, 1280]


class MobilenetBackend(FeatureBackend):
    """A frozen MobileNetV2 trunk (MediaPipe's Open Images weights by default) + FPN + mean/instance/fg heads.

    Presets: ``oidv4`` (the default: the shipped trunk, frozen, 288 x 384, stride 4, D = 64;
    0.7 GFLOPs in the trunk), ``oidv4-s8`` (stride 8), ``oidv4-finetune`` (the last 4
    ``features`` entries trained), ``oidv4-adapters`` (rank-16 adapters after the last 6
    entries) and ``torchvision`` (ImageNet conventions; load the weights with
    :meth:`from_torchvision`).

    Example:
        >>> import numpy as np
        >>> b = MobilenetBackend.from_config({"input_size": [64, 96]}).eval()
        >>> fm = b(np.zeros((2, 64, 96, 3), np.uint8))
        >>> tuple(fm.mean.shape), tuple(fm.fg_instance.shape), fm.stride, b.trainable_parameters()[0].shape
        ((2, 64, 16, 24), (2, 16, 24), 4, torch.Size([64, 24, 1, 1]))
    """

    name = "mobilenet"
    options_class = MobilenetOptions
    default_preset = "oidv4"
    trainable_fields = ("finetune_blocks",)
    presets = {
        "oidv4": {},
        "oidv4-s8": dict(output_stride=8),
        "oidv4-finetune": dict(finetune_blocks=4),
        "oidv4-adapters": dict(adapter_rank=16, adapter_blocks=6),
        "torchvision": dict(trunk_weights="torchvision"),
    }

    def __init__(self, options: MobilenetOptions, preset: str | None = None) -> None:
        super().__init__(options, preset)
        o = options
        with seeded(o.seed):
            self.trunk = MobileNetV2Trunk(tf_same=o.padding == "tf-same")
            levels = [lv for lv in _LEVELS if lv[0] >= o.output_stride]
            self.laterals = nn.ModuleList([nn.Conv2d(c, o.fpn_dim, 1) for _, _, c in levels])
            self.head_mean = _Head(o.fpn_dim, o.head_dim, o.feature_dim, o.norm)
            self.head_instance = _Head(o.fpn_dim, o.head_dim, o.feature_dim, o.norm)
            for m in [*self.laterals, self.head_mean.conv, self.head_instance.conv]:
                for c in m.modules():
                    if isinstance(c, nn.Conv2d):
                        nn.init.kaiming_normal_(c.weight, mode="fan_out", nonlinearity="relu")
                        if c.bias is not None:
                            nn.init.zeros_(c.bias)
            # after the decoder, so that adding adapters leaves the decoder's initial weights as they were
            channels = _feature_channels()
            first_adapter = _N_FEATURES - o.adapter_blocks if o.adapter_rank else _N_FEATURES
            self.adapters = nn.ModuleDict(
                {str(i): _Adapter(channels[i], o.adapter_rank) for i in range(first_adapter, _N_FEATURES)}
            )
        if o.trunk_weights == "oidv4":
            self.trunk.load_state_dict(_oidv4_trunk())
        frozen = _N_FEATURES - o.finetune_blocks
        for i, block in enumerate(self.trunk.features):
            block.requires_grad_(i >= frozen)
        # Entries before this one run without autograd: no trainable weight in or before them and no adapter
        # before them (the first adapter reads its entry's output, which needs no gradient itself).
        self._no_grad_until = min(frozen, first_adapter + 1 if o.adapter_rank else _N_FEATURES)
        self._levels = levels
        self._offsets = level_centre_offsets(o.input_size, o.padding == "tf-same")
        self._register_pixel_stats()
        if o.trunk_weights == "oidv4":  # MediaPipe's input: x / 127.5 - 1 = (x01 - 0.5) / 0.5
            self.pixel_mean.fill_(0.5)
            self.pixel_std.fill_(0.5)
        self.trunk.eval()
        self.stride = o.output_stride
        self.feature_dim = o.feature_dim
        self.has_foreground = True
        self._kept_entries = 0  # keep_trunk_map: hand over the trunk's activation after this many entries
        self._drop_fused()

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None = None, **kwargs: Any) -> MobilenetBackend:
        """Build from a (partial) config; ``trunk_weights`` may be a path to a torchvision ``.pth``."""
        config = dict(config or {})
        weights = config.get("trunk_weights")
        if isinstance(weights, (str, os.PathLike)) and weights not in _WEIGHTS:
            return cls.from_torchvision(weights, {**config, "trunk_weights": "torchvision"})
        options, preset = cls.options_from_config(config)
        return cls(options, preset=preset, **kwargs)

    @classmethod
    def from_torchvision(
        cls, path: str | os.PathLike[str], config: Mapping[str, Any] | None = None
    ) -> MobilenetBackend:
        """The backend with its trunk read from a torchvision ``mobilenet_v2`` state dict file.

        ``config`` sets the rest (default preset ``torchvision``: ImageNet normalisation,
        symmetric padding); its ``trunk_weights`` becomes "torchvision".

        Raises:
            InputError: if ``path`` is not an existing file.
            ModelError: if the file does not hold a torchvision MobileNetV2 1.0 trunk.
        """
        if not Path(path).is_file():
            raise InputError(f"trunk_weights must be 'oidv4', 'torchvision', None or an existing .pth, got {path!r}")
        sd = load_trunk_state_dict(path)
        cfg = {"preset": "torchvision", **dict(config or {}), "trunk_weights": "torchvision"}
        options, preset = cls.options_from_config(cfg)
        backend = cls(options, preset=preset)
        backend.trunk.load_state_dict(sd)
        return backend

    def pretrained_parameters(self) -> list[nn.Parameter]:
        """The fine-tuned trunk entries' parameters (``finetune_blocks``), when the trunk is pretrained."""
        if self.options.trunk_weights is None:  # a randomly initialised trunk is trained like the decoder
            return []
        return [p for p in self.trunk.parameters() if p.requires_grad]

    def train(self, mode: bool = True) -> MobilenetBackend:
        """Set training mode; the trunk stays in eval mode (frozen BatchNorm statistics)."""
        super().train(mode)
        self.trunk.eval()
        return self

    def fuse_frozen_entries(self) -> None:
        """Run the frozen trunk entries, without autograd, as fused copies (:func:`fuse_conv_batchnorm`).

        Inference only: the copies are taken now, outside the module's parameters and state
        dict, and are dropped when weights are loaded or moved (``load_state_dict``,
        ``to``); with autograd on, the entries run as they are. :meth:`lightproto.Detector.load`
        calls it: on 2 cores the default model's forward pass took 38.2 ms instead of 42.0
        (interleaved medians).
        """
        frozen = _N_FEATURES - self.options.finetune_blocks
        self.__dict__["_fused"] = fuse_conv_batchnorm(nn.Sequential(*self.trunk.features[:frozen]))

    def _drop_fused(self) -> None:
        self.__dict__["_fused"] = None  # not a submodule: outside parameters(), state_dict() and to()

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 - nn.Module's, then the fused copies go
        out = super().load_state_dict(*args, **kwargs)
        self._drop_fused()
        return out

    def _apply(self, *args: Any, **kwargs: Any) -> Any:  # to(), float(), ...: the fused copies would not follow
        out = super()._apply(*args, **kwargs)
        self._drop_fused()
        return out

    def shareable_trunk_entries(self) -> int:
        """How many leading trunk entries compute exactly what MediaPipe's Open Images trunk does.

        Those entries can be shared with the shipped 2D box detector, which runs the same
        trunk (:meth:`keep_trunk_map`). They must run the ``oidv4`` weights with TF "SAME"
        padding and MediaPipe's input scaling, be frozen, have no adapter inside, and hold
        the shipped weights unchanged: a model trained in stages may keep frozen an entry
        that an earlier stage fine-tuned, so the weights are compared, not assumed.

        Returns:
            0 .. 19; 0 for any other trunk.
        """
        o = self.options
        if o.trunk_weights != "oidv4" or o.padding != "tf-same":
            return 0
        if not (torch.all(self.pixel_mean == 0.5) and torch.all(self.pixel_std == 0.5)):
            return 0
        shipped = _oidv4_trunk()
        live = self.trunk.state_dict()
        for i in range(self._no_grad_until):
            prefix = f"features.{i}."
            if not all(torch.equal(live[k], v) for k, v in shipped.items() if k.startswith(prefix)):
                return i
        return self._no_grad_until

    def keep_trunk_map(self, entries: int) -> None:
        """Return the trunk's activation after its first ``entries`` entries as ``FeatureMaps.trunk``.

        Args:
            entries: 0 (keep none, the default) up to :meth:`shareable_trunk_entries`.

        Raises:
            InputError: for more entries than can be shared.
        """
        check_range("entries", entries, 0, self.shareable_trunk_entries(), integer=True)
        self._kept_entries = int(entries)

    def trunk_levels(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Trunk maps at the decoder's levels (fine to coarse), aligned to the cell convention.

        Args:
            x: (B, 3, H, W) float RGB in [0, 1] at ``input_size``.

        Returns:
            One (B, C_l, H // s, W // s) map per level stride s (4 or 8 up to 32).
        """
        return self._trunk_pass(x)[0]

    def _trunk_pass(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor | None]:
        """:meth:`trunk_levels` and the activation after the kept entries (None when none are kept)."""
        z = (x - self.pixel_mean) / self.pixel_std
        wanted = {idx: s for s, idx, _ in self._levels}
        out: dict[int, torch.Tensor] = {}
        kept = None
        fused = self.__dict__.get("_fused")
        for i, block in enumerate(self.trunk.features):
            with torch.set_grad_enabled(torch.is_grad_enabled() and i >= self._no_grad_until):
                if fused is not None and i < len(fused) and not torch.is_grad_enabled():
                    block = fused[i]
                z = block(z)
            if i + 1 == self._kept_entries:
                kept = z  # before this entry's adapter, if any (shareable entries have none)
            if str(i) in self.adapters:
                z = self.adapters[str(i)](z)
            if i in wanted:
                s = wanted[i]
                offset = self._offsets[s] if self.options.align_cells else (0.0, 0.0)
                out[i] = _align_level(z, s, offset, (self.input_size[0] // s, self.input_size[1] // s))
        return [out[idx] for _, idx, _ in self._levels], kept

    def forward_preprocessed(self, x: torch.Tensor) -> FeatureMaps:
        """Feature maps of (B, 3, H, W) float RGB in [0, 1] at ``input_size``."""
        self._check_input(x)
        feats, kept = self._trunk_pass(x)
        p = self.laterals[-1](feats[-1])
        s = 32
        for lat, f in zip(reversed(self.laterals[:-1]), reversed(feats[:-1]), strict=True):
            p = lat(f) + _upsample2(p, f.shape[-2:], s)
            s //= 2
        f_m, fg_m = self.head_mean(p)
        f_i, fg_i = self.head_instance(p)
        trunk = None if kept is None else TrunkMap("oidv4", self._kept_entries, kept, tuple(self.input_size))
        return FeatureMaps(normalize_features(f_m), normalize_features(f_i), fg_m, fg_i, self.stride, trunk)
