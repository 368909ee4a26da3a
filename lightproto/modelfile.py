"""The lightproto model file: one ``.pt`` file that rebuilds a whole detector.

A model file is a plain dict of tensors, numbers, strings, lists and dicts, so it loads
with ``torch.load(path, weights_only=True)`` (no code runs on load). Keys:

- ``format``: ``"lightproto-model"``; ``version``: int, :data:`FORMAT_VERSION` when written.
- ``backend``: ``{"name": str, "config": dict}``, rebuilt by
  :func:`lightproto.features.build_backend`; ``state_dict``: the backend's weights.
- ``categories``: list of category names, in model order.
- ``prototypes``: the :class:`~lightproto.prototypes.PrototypeBank` state (arrays as tensors).
- ``inference``: default inference options (t1, t2, solver thresholds, ...).
- ``meta``: free-form provenance (training command, data seed, iterations, wall time).

A file of another kind, a truncated file, or one written by a newer format version
raises :class:`~lightproto.errors.ModelError` with the reason.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._io import atomic_path
from .errors import ModelError

__all__ = ["FORMAT_VERSION", "ModelFile", "save_model_file", "load_model_file"]

#: Version written by this release; files with a larger version are refused.
FORMAT_VERSION = 1
_FORMAT = "lightproto-model"


def _to_storable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, str):
        return str(x)  # plain str: subclasses (e.g. torch's TorchVersion) are refused by weights_only loading
    if isinstance(x, dict):
        return {str(k): _to_storable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_storable(v) for v in x]
    return x


def _to_numpy(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        return x.numpy()
    if isinstance(x, dict):
        return {k: _to_numpy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_to_numpy(v) for v in x]
    return x


@dataclass(eq=False)
class ModelFile:
    """The content of a model file.

    Attributes:
        backend_name: registry name of the feature backend.
        backend_config: its complete JSON-able configuration.
        state_dict: backend weights (tensors).
        categories: category names in model order.
        prototypes: prototype-bank state; arrays as numpy after loading.
        inference: default inference options.
        meta: provenance.
        version: format version of the file.
    """

    backend_name: str
    backend_config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    categories: list[str]
    prototypes: dict[str, Any]
    inference: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    version: int = FORMAT_VERSION


def save_model_file(path: str | os.PathLike[str], model: ModelFile) -> None:
    """Write a model file atomically (a crash never leaves a half-written file)."""
    payload = {
        "format": _FORMAT,
        "version": FORMAT_VERSION,
        "backend": {"name": model.backend_name, "config": _to_storable(model.backend_config)},
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict.items()},
        "categories": list(model.categories),
        "prototypes": _to_storable(model.prototypes),
        "inference": _to_storable(model.inference),
        "meta": _to_storable(model.meta),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_model_file(path: str | os.PathLike[str]) -> ModelFile:
    """Read and check a model file.

    Raises:
        ModelError: if the file is missing, not a torch file, not a lightproto model, from
            a newer format version, or lacks a required key.
    """
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"model file {str(p)!r} does not exist")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, RuntimeError, EOFError, ValueError, OSError) as exc:
        raise ModelError(f"{str(p)!r} is not a readable lightproto model file: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
        raise ModelError(f"{str(p)!r} is not a lightproto model file (no format={_FORMAT!r} key)")
    version = payload.get("version")
    if not isinstance(version, int) or version < 1:
        raise ModelError(f"{str(p)!r} has an invalid format version {version!r}")
    if version > FORMAT_VERSION:
        raise ModelError(
            f"{str(p)!r} was written by a newer lightproto (format version {version}, this release reads "
            f"<= {FORMAT_VERSION}); upgrade lightproto"
        )
    for key in ("backend", "state_dict", "categories", "prototypes"):
        if key not in payload:
            raise ModelError(f"{str(p)!r} lacks the required key {key!r}")
    backend = payload["backend"]
    if not isinstance(backend, dict) or "name" not in backend or "config" not in backend:
        raise ModelError(f"{str(p)!r} has a malformed 'backend' entry")
    return ModelFile(
        backend_name=str(backend["name"]),
        backend_config=_to_numpy(backend["config"]),
        state_dict=payload["state_dict"],
        categories=[str(c) for c in payload["categories"]],
        prototypes=_to_numpy(payload["prototypes"]),
        inference=_to_numpy(payload.get("inference", {})),
        meta=_to_numpy(payload.get("meta", {})),
        version=version,
    )
