"""Loading a model file (or ``"default"``) into the parts of a detector: backend, prototypes, defaults.

A model file (:mod:`lightproto.modelfile`) stores the backend's name, configuration and
weights, the prototype bank, and inference defaults (``inference``: keywords of
:class:`~lightproto.detector.DetectorOptions`, flat ones of earlier versions included).
Anything wrong with the file is the file's fault and raises :class:`~lightproto.errors.ModelError`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError, ModelError
from .options import DetectorOptions

__all__ = ["DEFAULT_MODEL", "MAX_INPUT_SIDE", "SHIPPED_MODELS", "ModelParts", "load_model", "model_path"]

log = logging.getLogger(__name__)

#: Path of the shipped default model file.
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "default.pt"

#: The model files that ship with lightproto, by name (README, "The default model"): ``default``
#: (the ``mobilenet`` backend, its Open Images trunk's last 8 entries fine-tuned from the start in
#: one 8,000-iteration schedule, with the shipped SSD's boxes seeding detections:
#: ``box_detector="oidv4"``), ``conv`` (the previous default: a small CNN trained from scratch,
#: the fastest and the least accurate), ``mobilenet`` (the frozen trunk: the fewest false
#: detections on real photos) and ``mobilenet-finetuned`` (the trunk fine-tuned over six stages:
#: a little more accurate on SynthNOCS than ``default``, without the SSD's boxes).
SHIPPED_MODELS: dict[str, Path] = {
    "default": DEFAULT_MODEL,
    "conv": DEFAULT_MODEL.with_name("conv.pt"),
    "mobilenet": DEFAULT_MODEL.with_name("mobilenet.pt"),
    "mobilenet-finetuned": DEFAULT_MODEL.with_name("mobilenet_finetuned.pt"),
}

#: Longest side in pixels of a model file's backend input size (``input_size``); a
#: 4096 x 4096 input already needs gigabytes of activations.
MAX_INPUT_SIDE: int = 4096


@dataclass(frozen=True, eq=False)
class ModelParts:
    """What a model file holds, rebuilt and checked.

    Attributes:
        backend: the feature backend with its weights loaded (a ``torch.nn.Module``).
        bank: the :class:`~lightproto.prototypes.PrototypeBank`.
        options: the file's inference defaults (``threads`` never comes from a file).
        path: the file read.
        meta: the file's metadata.
    """

    backend: Any
    bank: Any
    options: DetectorOptions
    path: Path
    meta: dict[str, Any]


def model_path(model: str | os.PathLike[str]) -> Path:
    """The file of a shipped model's name (:data:`SHIPPED_MODELS`), or ``model`` itself as a path.

    Example:
        >>> model_path("mobilenet").name, model_path("runs/mine.pt").name
        ('mobilenet.pt', 'mine.pt')
    """
    return SHIPPED_MODELS.get(str(model), Path(model))


def load_model(model: str | os.PathLike[str] = "default") -> ModelParts:
    """Read a model file and rebuild its backend, prototype bank and inference defaults.

    Args:
        model: a shipped model's name (a key of :data:`SHIPPED_MODELS`, such as
            ``"default"``) or a path to a ``.pt`` model file.

    Raises:
        ModelError: if the file is missing, not a lightproto model, or holds a backend,
            weights, prototypes or inference defaults that do not fit together.
    """
    from ..features import build_backend
    from ..modelfile import load_model_file
    from ..prototypes import PrototypeBank

    path = model_path(model)
    mf = load_model_file(path)
    _check_input_size(mf.backend_config.get("input_size"), path)
    try:
        backend = build_backend(mf.backend_name, mf.backend_config)
        _check_input_size(backend.input_size, path)
        backend.load_state_dict(mf.state_dict, strict=True)  # strict: a missing or extra key raises
    except (InputError, TypeError, ValueError, KeyError) as exc:
        raise ModelError(f"{str(path)!r}: cannot rebuild backend {mf.backend_name!r}: {exc}") from None
    except RuntimeError as exc:
        raise ModelError(f"{str(path)!r}: weights do not fit backend {mf.backend_name!r}: {exc}") from None
    try:
        bank = PrototypeBank.from_state(mf.prototypes)
    except (InputError, ModelError, KeyError, ValueError, TypeError, AttributeError, IndexError) as exc:
        raise ModelError(f"{str(path)!r}: bad prototype bank: {exc}") from None
    return ModelParts(backend, bank, model_defaults(mf.inference, path), path, dict(mf.meta))


def _check_input_size(size: Any, path: Path) -> None:
    """Refuse a model file whose backend input is not (H, W) with sides in [1, MAX_INPUT_SIDE]."""
    if size is None:
        return
    try:
        h, w = (int(v) for v in size)  # type: ignore[union-attr]
        ok = 1 <= h <= MAX_INPUT_SIDE and 1 <= w <= MAX_INPUT_SIDE and all(float(v) == int(v) for v in size)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ModelError(
            f"{str(path)!r}: backend input_size must be (H, W) with sides in [1, {MAX_INPUT_SIDE}], got {size!r}"
        )


def model_defaults(inference: dict[str, Any], path: Path) -> DetectorOptions:
    """The options that a model file's inference defaults give, checked on their own.

    Keys that are not :class:`DetectorOptions` keywords are ignored. ``threads`` is dropped:
    the torch thread count belongs to the host application, never to a file. Bad defaults
    are the file's fault (ModelError), not the caller's.
    """
    known = set(DetectorOptions.field_names()) - {"threads"}
    if "threads" in inference:
        note = "%s: ignoring the model file's threads=%r (only the caller sets torch threads)"
        log.info(note, path, inference["threads"])
    defaults = {k: v for k, v in inference.items() if k in known}
    try:
        return DetectorOptions(**defaults)
    except (InputError, TypeError, ValueError) as exc:
        raise ModelError(f"{str(path)!r}: bad inference defaults: {exc}") from None
