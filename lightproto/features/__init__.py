"""Feature backends: images -> mean / instance feature maps (+ foreground maps).

Every backend subclasses :class:`FeatureBackend` (``lightproto.features.base``) and is
built by name from a JSON-able config dict, so that a model file can rebuild it::

    from lightproto.features import build_backend
    backend = build_backend("conv", {"preset": "small"})
    maps = backend(images_uint8_bhw3)             # FeatureMaps
    blob = {"backend": backend.name, "config": backend.config, "state_dict": backend.state_dict()}
    again = build_backend(blob["backend"], blob["config"]); again.load_state_dict(blob["state_dict"])

Built-in backends:

* ``vit-adapter``: the paper's extractor, a DINOv2 ViT with AdaptFormer adapters and the
  geometric decoder with foreground tokens (:mod:`lightproto.features.vit_adapter`);
* ``frozen``: frozen descriptors (OpenCV DAISY/SIFT + colour, or a frozen DINOv2 or any
  torch module) with a small trainable projection, no foreground head
  (:mod:`lightproto.features.frozen`);
* ``conv``: a small CNN with FPN, trainable from scratch on a CPU (:mod:`lightproto.features.conv`);
* ``mobilenet``: a frozen MobileNetV2 trunk pretrained on real photos (MediaPipe's Open Images V4
  detector, shipped; or torchvision's ImageNet weights) with a trainable FPN decoder and the
  ``conv`` heads (:mod:`lightproto.features.mobilenet`).

``solvers`` knows nothing of this package.
"""

from __future__ import annotations

from typing import Any

from ..errors import InputError
from .base import FeatureBackend, divisible_size, resample_cells
from .conv import ConvBackend
from .frozen import FrozenBackend, opencv_descriptors
from .mobilenet import MobilenetBackend
from .vit import VIT_PRESETS, VisionTransformer, ViTOptions, load_dinov2, to_dinov2_state_dict
from .vit_adapter import VitAdapterBackend

__all__ = [
    "FeatureBackend",
    "build_backend",
    "register_backend",
    "available_backends",
    "backend_presets",
    "VitAdapterBackend",
    "FrozenBackend",
    "ConvBackend",
    "MobilenetBackend",
    "VisionTransformer",
    "ViTOptions",
    "VIT_PRESETS",
    "load_dinov2",
    "to_dinov2_state_dict",
    "opencv_descriptors",
    "divisible_size",
    "resample_cells",
]

_REGISTRY: dict[str, type[FeatureBackend]] = {}


def register_backend(cls: type[FeatureBackend]) -> type[FeatureBackend]:
    """Register a :class:`FeatureBackend` subclass under ``cls.name`` (usable as a class decorator).

    Re-registering the same class is a no-op.

    Raises:
        InputError: if ``cls`` is not a FeatureBackend subclass with a non-empty ``name``,
            or another class already holds that name.
    """
    if not (isinstance(cls, type) and issubclass(cls, FeatureBackend)):
        raise InputError(f"cls must be a FeatureBackend subclass, got {cls!r}")
    name = getattr(cls, "name", "")
    if not isinstance(name, str) or not name:
        raise InputError(f"cls must define a non-empty class attribute name, got {name!r}")
    held = _REGISTRY.get(name)
    if held is not None and held is not cls:
        raise InputError(f"backend name {name!r} is already registered by {held.__module__}.{held.__qualname__}")
    _REGISTRY[name] = cls
    return cls


def available_backends() -> list[str]:
    """Names accepted by :func:`build_backend`, sorted.

    Example:
        >>> available_backends()
        ['conv', 'frozen', 'mobilenet', 'vit-adapter']
    """
    return sorted(_REGISTRY)


def backend_presets(name: str) -> list[str]:
    """Preset names of a backend.

    Example:
        >>> backend_presets("conv")
        ['base', 'small', 'tiny']
    """
    return sorted(_lookup(name).presets)


def _lookup(name: str) -> type[FeatureBackend]:
    if name not in _REGISTRY:
        raise InputError(f"name must be one of {available_backends()}, got {name!r}")
    return _REGISTRY[name]


def build_backend(name: str, config: dict[str, Any] | None = None, **kwargs: Any) -> FeatureBackend:
    """Build a backend by registry name from a (partial) config dict.

    ``config`` may name a ``preset`` (else the backend's default preset) and override
    any of its fields; the result's ``backend.config`` is complete, so
    ``build_backend(backend.name, backend.config)`` rebuilds the same architecture (load
    the weights with ``load_state_dict``). Construction is deterministic (``seed`` field).

    Args:
        name: one of :func:`available_backends`.
        config: JSON-able dict, or None for the default preset.
        **kwargs: passed to the constructor (``module=`` for ``frozen`` with source "module").

    Raises:
        InputError: for an unknown name (listing the valid ones), preset or key, or an
            invalid value.

    Example:
        >>> b = build_backend("conv", {"preset": "tiny"})
        >>> b.name, b.input_size, b.stride, b.feature_dim, b.has_foreground
        ('conv', (480, 640), 4, 64, True)
        >>> build_backend("resnet")
        Traceback (most recent call last):
        ...
        lightproto.errors.InputError: name must be one of ['conv', 'frozen', 'mobilenet', 'vit-adapter'], got 'resnet'
    """
    cls = _lookup(name)
    if config is not None and not isinstance(config, dict):
        raise InputError(f"config must be a dict or None, got {type(config).__name__}")
    return cls.from_config(config, **kwargs)


for _cls in (VitAdapterBackend, FrozenBackend, ConvBackend, MobilenetBackend):
    register_backend(_cls)
del _cls
