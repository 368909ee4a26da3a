"""The feature-backend protocol and the helpers every backend shares.

A backend maps a batch of RGB uint8 images to :class:`lightproto.types.FeatureMaps`:
a *mean* and an *instance* feature map ``(B, D, h, w)``, unit-normalised per cell, two
foreground maps ``(B, h, w)`` in [0, 1] (or None) and the ``stride`` of the maps relative
to the backend's input image. It owns its preprocessing: resizing to ``input_size`` and
normalisation.

Cell convention (shared/DESIGN.md, :func:`lightproto.geometry.cell_centers`): for a
map of stride ``s`` computed on an input of ``(H, W)`` pixels, the map has
``(H // s, W // s)`` cells (floor) and cell ``(i, j)`` is centred on input pixel
``(u, v) = (s * j + (s - 1) / 2, s * i + (s - 1) / 2)``. Every resampling in
:mod:`lightproto.features` is built so that this holds exactly:

* resizes of the input image are bilinear with ``align_corners=False``, i.e. pixel
  centres map as ``u' = (u + 0.5) * W' / W - 0.5`` (the rule of
  :meth:`lightproto.types.Camera.resized`);
* strided convolutions have an even kernel centred on the cell (``k = s`` and no
  padding, or ``k = 2 s`` and padding ``s / 2``), stride-1 convolutions have an odd
  kernel and symmetric padding;
* a map is moved from one stride to another by :func:`resample_cells`, which samples
  each target cell centre at its exact position in the source map.

A backend is configured by a JSON-able dict. ``backend.config`` is complete:
``build_backend(backend.name, backend.config)`` rebuilds the same architecture, and the
weights live in ``backend.state_dict()``.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import dataclasses
import math
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar, Self

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError, describe
from ..types import FeatureMaps
from ..validation import check_choice, check_height_width

__all__ = [
    "FeatureBackend",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "as_image_batch",
    "resize_images",
    "resize_to_input",
    "resample_cells",
    "divisible_size",
    "normalize_features",
    "minmax_normalize",
    "options_from_dict",
    "options_to_dict",
    "group_norm",
    "check_choice",
    "check_size",
    "seeded",
]

#: The old name of :func:`lightproto.validation.check_height_width`, kept for the public ``__all__`` here.
check_size = check_height_width

#: ImageNet channel statistics (RGB, values in [0, 1]) used by DINOv2 and lightproto's CNNs.
IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)


def divisible_size(size: tuple[int, int] | list[int], multiple: int) -> tuple[int, int]:
    """Round each side of ``size`` up to the next multiple of ``multiple``.

    A side that is already divisible stays as it is. (The official code computes
    ``s + (14 - s % 14)``, which adds a whole patch to a side that is already a
    multiple of 14: 476 -> 490. PAPER_NOTES B.1.)

    Args:
        size: (H, W) in pixels, positive integers.
        multiple: the required divisor, >= 1.

    Returns:
        (H', W') with ``H' % multiple == 0`` and ``H <= H' < H + multiple``.

    Example:
        >>> divisible_size((480, 640), 14)
        (490, 644)
        >>> divisible_size((476, 644), 14)
        (476, 644)
    """
    if multiple < 1:
        raise InputError(f"multiple must be >= 1, got {multiple}")
    h, w = (int(s) for s in size)
    if h < 1 or w < 1:
        raise InputError(f"size must be two positive integers, got {tuple(size)}")
    return (-(-h // multiple) * multiple, -(-w // multiple) * multiple)


def as_image_batch(images: Any, name: str = "images") -> torch.Tensor:
    """Check a batch of RGB uint8 images and return it as a (B, H, W, 3) uint8 tensor.

    Args:
        images: (B, H, W, 3) or (H, W, 3) uint8, RGB; a torch tensor or a numpy array
            (a single image becomes a batch of one).
        name: the argument's name, used in error messages.

    Returns:
        (B, H, W, 3) uint8 tensor (shares memory with a numpy input where possible).

    Raises:
        InputError: for another type, dtype or shape.

    Example:
        >>> as_image_batch(np.zeros((16, 24, 3), np.uint8)).shape
        torch.Size([1, 16, 24, 3])
    """
    if isinstance(images, np.ndarray):
        if images.dtype != np.uint8:
            raise InputError(f"{name} must be (B, H, W, 3) uint8 RGB, got {describe(images)}")
        t = torch.from_numpy(np.ascontiguousarray(images))
    elif isinstance(images, torch.Tensor):
        if images.dtype != torch.uint8:
            raise InputError(
                f"{name} must be (B, H, W, 3) uint8 RGB, got {images.dtype} tensor of shape {tuple(images.shape)}"
            )
        t = images
    else:
        raise InputError(f"{name} must be a (B, H, W, 3) uint8 RGB tensor or numpy array, got {describe(images)}")
    if t.ndim == 3:
        t = t.unsqueeze(0)
    if t.ndim != 4 or t.shape[-1] != 3:
        raise InputError(f"{name} must be (B, H, W, 3) uint8 RGB, got shape {tuple(t.shape)}")
    if t.shape[0] < 1 or t.shape[1] < 1 or t.shape[2] < 1:
        raise InputError(f"{name} must hold at least one non-empty image, got shape {tuple(t.shape)}")
    return t


def resize_images(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Resize a float image batch with pixel-centre-exact bilinear sampling.

    ``align_corners=False``: pixel centre ``u`` maps to ``(u + 0.5) * W' / W - 0.5``,
    as :meth:`lightproto.types.Camera.resized` assumes. Downscaling is antialiased
    (a triangle filter of the scale's width), which changes no coordinate.

    Args:
        x: (B, C, H, W) float tensor.
        size: (H', W') target size in pixels.

    Returns:
        (B, C, H', W') float tensor (``x`` itself when the size already matches).

    Example:
        >>> resize_images(torch.ones(1, 3, 8, 8), (4, 6)).shape
        torch.Size([1, 3, 4, 6])
    """
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False, antialias=True)


def resize_to_input(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """One uint8 RGB image at a backend's input size: the single resize of inference and training.

    The detector (:meth:`lightproto.detector.Detector.features`) and the training data
    (:func:`lightproto.training.data.annotate`) both call this, so a model sees its
    training images and its inference images resized the same way. Area averaging when the
    image shrinks in both directions (no aliasing), bilinear otherwise; OpenCV maps pixel
    centres as :meth:`lightproto.types.Camera.resized` assumes (``u' = (u + 0.5) s - 0.5``).
    :func:`resize_images` remains the float path of :meth:`FeatureBackend.preprocess` for
    tensor batches of another size.

    Args:
        rgb: (h, w, 3) uint8 RGB image.
        size: (H, W) target size in pixels.

    Returns:
        (H, W, 3) uint8 (``rgb`` itself when the size already matches).

    Example:
        >>> resize_to_input(np.zeros((480, 640, 3), np.uint8), (240, 320)).shape
        (240, 320, 3)
    """
    import cv2

    H, W = (int(v) for v in size)
    h, w = rgb.shape[:2]
    if (h, w) == (H, W):
        return rgb
    interp = cv2.INTER_AREA if (H < h and W < w) else cv2.INTER_LINEAR
    return cv2.resize(rgb, (W, H), interpolation=interp)


def _source_cells(n_dst: int, dst_stride: float, src_stride: float, device: torch.device) -> torch.Tensor:
    """Float64 source-cell coordinates of the target cell centres (exact for integer strides at ties)."""
    centre = dst_stride * torch.arange(n_dst, dtype=torch.float64, device=device) + (dst_stride - 1) / 2.0
    return (centre - (src_stride - 1) / 2.0) / src_stride


def _nearest_index(n_dst: int, dst_stride: float, src_stride: float, n_src: int, device: torch.device) -> torch.Tensor:
    """Index of the nearest source cell centre; a tie goes to the higher index (round half up)."""
    return torch.floor(_source_cells(n_dst, dst_stride, src_stride, device) + 0.5).clamp(0, n_src - 1).long()


def _cell_coords(n_dst: int, dst_stride: float, src_stride: float, n_src: int, device: torch.device) -> torch.Tensor:
    """Normalised (``align_corners=False``) source coordinates of the target cell centres."""
    src_cell = _source_cells(n_dst, dst_stride, src_stride, device)
    return ((2.0 * src_cell + 1.0) / n_src - 1.0).to(torch.float32)


def resample_cells(
    x: torch.Tensor,
    src_stride: float,
    dst_stride: float,
    size: tuple[int, int],
    mode: str = "bilinear",
) -> torch.Tensor:
    """Resample a feature map from one stride to another, exactly at the cell centres.

    Target cell ``(i, j)`` is centred on input pixel ``dst_stride * j + (dst_stride - 1) / 2``;
    it is sampled at that pixel's position in the source map, whose cell ``(a, b)`` is
    centred on ``src_stride * b + (src_stride - 1) / 2``. Outside the source centres the
    border value is repeated. ``mode="nearest"`` takes the nearest source cell centre,
    a tie (a target centre exactly between two source centres, e.g. stride 14 -> 4 at
    u = 13.5) going to the higher index; the official code's ``F.interpolate(mode="nearest")``
    instead takes ``floor(dst * h_src / h_dst)``, which shifts the map by up to half a
    source cell.

    Args:
        x: (B, C, h, w) float tensor of stride ``src_stride``.
        src_stride: input pixels per source cell.
        dst_stride: input pixels per target cell.
        size: (h', w') target size in cells, normally ``(H // dst_stride, W // dst_stride)``.
        mode: "bilinear" or "nearest".

    Returns:
        (B, C, h', w') float tensor.

    Example:
        >>> ramp = (14 * torch.arange(4.0) + 6.5).expand(1, 1, 3, 4)   # u of stride-14 centres
        >>> resample_cells(ramp, 14, 4, (10, 14))[0, 0, 0, 2:5]        # u of stride-4 centres
        tensor([ 9.5000, 13.5000, 17.5000])
    """
    if mode not in ("bilinear", "nearest"):
        raise InputError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")
    h, w = int(size[0]), int(size[1])
    if src_stride == dst_stride and (h, w) == tuple(x.shape[-2:]):
        return x
    if mode == "nearest":
        iy = _nearest_index(h, dst_stride, src_stride, x.shape[-2], x.device)
        ix = _nearest_index(w, dst_stride, src_stride, x.shape[-1], x.device)
        return x.index_select(-2, iy).index_select(-1, ix)
    gy = _cell_coords(h, dst_stride, src_stride, x.shape[-2], x.device)
    gx = _cell_coords(w, dst_stride, src_stride, x.shape[-1], x.device)
    grid = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), dim=-1).to(x.dtype)
    grid = grid.unsqueeze(0).expand(x.shape[0], h, w, 2)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def normalize_features(x: torch.Tensor) -> torch.Tensor:
    """Unit-normalise a (B, D, h, w) map along D (``torch.nn.functional.normalize``).

    An all-zero cell stays zero (the norm is clamped at 1e-12 before dividing).
    """
    return F.normalize(x, p=2.0, dim=1)


def minmax_normalize(x: torch.Tensor) -> torch.Tensor:
    """Min-max normalise each map of a (B, h, w) batch to [0, 1].

    ``(x - min) / (max - min)`` per image, as the official code does with the
    foreground attention (PAPER_NOTES B.4). A constant map has no range and becomes
    all zeros (no eps in the denominator).

    Example:
        >>> minmax_normalize(torch.tensor([[[1.0, 3.0], [2.0, 5.0]], [[4.0, 4.0], [4.0, 4.0]]]))
        tensor([[[0.0000, 0.5000],
                 [0.2500, 1.0000]],
        <BLANKLINE>
                [[0.0000, 0.0000],
                 [0.0000, 0.0000]]])
    """
    flat = x.reshape(x.shape[0], -1)
    lo = flat.min(dim=1, keepdim=True).values
    rng = flat.max(dim=1, keepdim=True).values - lo
    safe = torch.where(rng > 0, rng, torch.ones_like(rng))
    out = torch.where(rng > 0, (flat - lo) / safe, torch.zeros_like(flat))
    return out.reshape(x.shape)


def group_norm(channels: int, max_groups: int = 32) -> nn.GroupNorm:
    """GroupNorm with ``gcd(channels, max_groups)`` groups (32 groups of 256 channels = official)."""
    return nn.GroupNorm(math.gcd(int(channels), int(max_groups)), int(channels))


# --------------------------------------------------------------------------------------------
# Options: frozen dataclasses <-> JSON-able dicts


def _listify(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_listify(e) for e in v]
    if isinstance(v, dict):
        return {k: _listify(e) for k, e in v.items()}
    return v


def options_to_dict(options: Any) -> dict[str, Any]:
    """A frozen options dataclass as a JSON-able dict (tuples become lists, nesting kept).

    Example:
        >>> from lightproto.features.conv import ConvOptions
        >>> options_to_dict(ConvOptions())["input_size"]
        [480, 640]
    """
    return _listify(dataclasses.asdict(options))


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def options_from_dict(cls: type, data: Mapping[str, Any] | None, where: str = "config") -> Any:
    """Build the options dataclass ``cls`` from a (possibly partial) dict.

    Missing keys take the field defaults. A field whose default is a dataclass is
    built recursively from a nested dict; a field whose default is a tuple accepts a
    list (JSON has no tuples). A field listed in ``cls._nested`` (name -> class) takes a
    dict, an instance or None.

    Raises:
        InputError: for an unknown key (naming it and the valid ones), a value of the
            wrong kind, or whatever the dataclass's own checks reject.
    """
    if data is None:
        data = {}
    if dataclasses.is_dataclass(data) and not isinstance(data, type):
        if isinstance(data, cls):
            return data
        raise InputError(f"{where} must be a dict or {cls.__name__}, got {type(data).__name__}")
    if not isinstance(data, Mapping):
        raise InputError(f"{where} must be a dict, got {describe(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise InputError(f"{where} has unknown key(s) {unknown}; valid keys: {sorted(fields)}")
    nested: dict[str, type] = getattr(cls, "_nested", {})
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        default = _field_default(fields[key])
        if key in nested:
            kwargs[key] = None if value is None else options_from_dict(nested[key], value, f"{where}.{key}")
        elif dataclasses.is_dataclass(default) and not isinstance(default, type):
            kwargs[key] = options_from_dict(type(default), value, f"{where}.{key}")
        elif isinstance(default, tuple) or (isinstance(value, list)):
            if not isinstance(value, (list, tuple)):
                raise InputError(f"{where}.{key} must be a list, got {describe(value)}")
            kwargs[key] = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    except TypeError as exc:  # e.g. a comparison of a str with an int inside a check
        raise InputError(f"{where}: {exc}") from None


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


# --------------------------------------------------------------------------------------------
# The protocol


class FeatureBackend(nn.Module, metaclass=abc.ABCMeta):
    """Abstract base of every feature backend (a ``torch.nn.Module``).

    Subclasses set the class attributes ``name`` (registry name), ``options_class``
    (a frozen dataclass with an ``input_size`` field), ``presets`` (name -> partial config
    dict) and ``default_preset``, and implement :meth:`forward_preprocessed`.

    Attributes:
        config: JSON-able dict, complete (``{"preset": ..., **fields}``);
            ``build_backend(name, config)`` rebuilds the same architecture.
        options: the frozen options dataclass the backend was built from.
        trainable_fields: (class) config fields that only choose what trains.
        input_size: (H, W) pixels the backend computes on; other images are resized.
        stride: input pixels per output cell; the maps have ``(H // stride, W // stride)``
            cells and cell (i, j) is centred on input pixel
            ``(stride * j + (stride - 1) / 2, stride * i + (stride - 1) / 2)``.
        feature_dim: D, channels of the mean and instance maps.
        has_foreground: whether ``fg_mean`` / ``fg_instance`` are maps (else None).
    """

    name: ClassVar[str] = ""
    options_class: ClassVar[type]
    pixel_mean: torch.Tensor  # (1, 3, 1, 1) ImageNet mean, a non-persistent buffer (see _register_pixel_stats)
    pixel_std: torch.Tensor
    presets: ClassVar[dict[str, dict[str, Any]]] = {}
    default_preset: ClassVar[str | None] = None
    #: config fields that decide only which parameters train, not the architecture or the
    #: forward pass: a trained model's backend may be rebuilt with other values and keep its
    #: weights (``TrainConfig.init_trainable``).
    trainable_fields: ClassVar[tuple[str, ...]] = ()

    def __init__(self, options: Any, preset: str | None = None) -> None:
        super().__init__()
        self.options = options
        self.preset = preset
        self.input_size: tuple[int, int] = tuple(int(s) for s in options.input_size)  # type: ignore[assignment]
        self.stride: int = 1
        self.feature_dim: int = 1
        self.has_foreground: bool = False

    # ---- construction -----------------------------------------------------------------
    @classmethod
    def options_from_config(cls, config: Mapping[str, Any] | None = None) -> tuple[Any, str | None]:
        """Resolve a partial config (optionally naming a ``preset``) into options.

        Returns:
            (options, preset name or None).

        Raises:
            InputError: for an unknown preset or key, or an invalid value.
        """
        config = dict(config or {})
        preset = config.pop("preset", cls.default_preset)
        if preset is None:
            base: dict[str, Any] = {}
        else:
            if preset not in cls.presets:
                raise InputError(f"preset must be one of {sorted(cls.presets)} for {cls.name!r}, got {preset!r}")
            base = cls.presets[preset]
        options = options_from_dict(cls.options_class, _merge(base, config), f"{cls.name} config")
        return options, preset

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None = None, **kwargs: Any) -> Self:
        """Build the backend from a (partial) config dict; see :meth:`options_from_config`."""
        options, preset = cls.options_from_config(config)
        return cls(options, preset=preset, **kwargs)

    @property
    def config(self) -> dict[str, Any]:
        """The complete JSON-able configuration (a fresh dict)."""
        return {"preset": self.preset, **options_to_dict(self.options)}

    @property
    def output_size(self) -> tuple[int, int]:
        """(h, w) cells of the output maps: ``(H // stride, W // stride)``."""
        return (self.input_size[0] // self.stride, self.input_size[1] // self.stride)

    @property
    def device(self) -> torch.device:
        """The device of the backend's parameters (or buffers); CPU if it has none."""
        for p in self.parameters():
            return p.device
        for b in self.buffers():
            return b.device
        return torch.device("cpu")

    # ---- forward ------------------------------------------------------------------------
    def preprocess(self, images: Any) -> torch.Tensor:
        """RGB uint8 images -> (B, 3, H, W) float32 in [0, 1] at ``input_size`` on the backend's device.

        Args:
            images: (B, H, W, 3) or (H, W, 3) uint8 RGB, tensor or numpy array, any size.

        Raises:
            InputError: if ``images`` is not such a batch.
        """
        t = as_image_batch(images)
        x = t.to(self.device).permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return resize_images(x, self.input_size)

    def forward(self, images: Any) -> FeatureMaps:
        """Compute the feature maps of a batch of images.

        Args:
            images: (B, H, W, 3) uint8 RGB tensor or numpy array ((H, W, 3) = batch of
                one); resized to ``input_size`` when it has another size.

        Returns:
            FeatureMaps: ``mean`` and ``instance`` (B, D, h, w) unit-normalised per cell,
            ``fg_mean`` / ``fg_instance`` (B, h, w) in [0, 1] or None, ``stride``.

        Raises:
            InputError: if ``images`` is not a batch of RGB uint8 images.
        """
        return self.forward_preprocessed(self.preprocess(images))

    @abc.abstractmethod
    def forward_preprocessed(self, x: torch.Tensor) -> FeatureMaps:
        """Feature maps of (B, 3, H, W) float32 RGB in [0, 1] at exactly ``input_size``."""

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters an optimiser should update (frozen parts excluded)."""
        return [p for p in self.parameters() if p.requires_grad]

    def pretrained_parameters(self) -> list[nn.Parameter]:
        """The trainable parameters that start from pretrained weights (a fine-tuned trunk).

        Training scales their learning rate by ``TrainConfig.pretrained_lr_scale``, so that a
        decoder trained from scratch can take large steps while the pretrained weights move
        little. None here: a backend with pretrained weights overrides this.
        """
        return []

    def _register_pixel_stats(self) -> None:
        """ImageNet mean / std as non-persistent buffers (they follow ``.to(device)``, not in the state dict)."""
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def _check_input(self, x: torch.Tensor) -> None:
        if x.ndim != 4 or x.shape[1] != 3 or tuple(x.shape[-2:]) != self.input_size:
            raise InputError(
                f"x must be (B, 3, {self.input_size[0]}, {self.input_size[1]}) float, got shape {tuple(x.shape)}"
            )

    def extra_repr(self) -> str:
        """Name, preset, input size, stride, D and foreground flag (module printing)."""
        return (
            f"name={self.name!r}, preset={self.preset!r}, input_size={self.input_size}, stride={self.stride}, "
            f"feature_dim={self.feature_dim}, has_foreground={self.has_foreground}"
        )


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """A context in which torch's CPU random generator is seeded, and restored afterwards.

    Backends build their modules inside it, so that construction is deterministic and
    leaves the caller's random state as it was.

    Example:
        >>> with seeded(3):
        ...     a = torch.rand(2)
        >>> with seeded(3):
        ...     b = torch.rand(2)
        >>> bool(torch.equal(a, b))
        True
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        yield
