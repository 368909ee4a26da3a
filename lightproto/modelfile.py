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
- ``checksum``: ``"sha256:<hex>"`` of every tensor of ``state_dict`` and ``prototypes``
  (:func:`tensor_checksum`: names, dtypes, shapes and bytes), written by
  :func:`save_model_file` and verified on load; files written before it existed have
  none and load unverified.

Loading checks the structure and the types of every entry, and that every floating-point
tensor is finite. A file that fails any check raises :class:`~lightproto.errors.ModelError`;
no code runs on load (``torch.load(weights_only=True)``), and a file that names any
Python global torch does not admit is refused with a one-line message.

A file of another kind, a truncated file, or one written by a newer format version
raises :class:`~lightproto.errors.ModelError` with the reason.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._io import atomic_path
from .errors import ModelError

__all__ = ["FORMAT_VERSION", "ModelFile", "save_model_file", "load_model_file", "tensor_checksum"]

#: Version written by this release; files with a larger version are refused.
FORMAT_VERSION = 1
_FORMAT = "lightproto-model"


def _to_storable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().contiguous()  # loading refuses views
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, str):
        return str(x)  # plain str: subclasses (e.g. torch's TorchVersion) are refused by weights_only loading
    if isinstance(x, dict):
        return {str(k): _to_storable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_storable(v) for v in x]
    return x


def _named_tensors(x: Any, prefix: str) -> list[tuple[str, torch.Tensor]]:
    """Every tensor (or numpy array) inside nested dicts and lists, with a path-like name."""
    out: list[tuple[str, torch.Tensor]] = []
    stack: list[tuple[str, Any]] = [(prefix, x)]
    while stack:
        name, v = stack.pop()
        if isinstance(v, np.ndarray):
            v = torch.from_numpy(np.ascontiguousarray(v))
        if isinstance(v, torch.Tensor):
            out.append((name, v))
        elif isinstance(v, dict):
            stack.extend((f"{name}.{k}", w) for k, w in v.items())
        elif isinstance(v, (list, tuple)):
            stack.extend((f"{name}[{i}]", w) for i, w in enumerate(v))
    return sorted(out, key=lambda item: item[0])


def tensor_checksum(state_dict: dict[str, Any], prototypes: dict[str, Any]) -> str:
    """``"sha256:<hex>"`` of the weights and prototype arrays of a model file.

    Each tensor contributes its name (``state_dict.<key>``, ``prototypes.<key>[i]``),
    dtype, shape and bytes, in name order: swapped, altered, added or dropped tensors all
    change it.

    Args:
        state_dict: backend weights, name -> tensor.
        prototypes: the prototype-bank state (tensors or numpy arrays, nested).

    Returns:
        The checksum string stored under the model file's ``checksum`` key.
    """
    h = hashlib.sha256()
    for name, t in _named_tensors(state_dict, "state_dict") + _named_tensors(prototypes, "prototypes"):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return "sha256:" + h.hexdigest()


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
    payload["checksum"] = tensor_checksum(payload["state_dict"], payload["prototypes"])
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def _unpickling_message(exc: Exception, name: str) -> str:
    """One line for an UnpicklingError of ``torch.load``; never suggesting ``weights_only=False``."""
    text = str(exc)
    found = re.search(r"GLOBAL ([\w.]+)", text) or re.search(r"global[: ]+'?([\w.]+)", text, re.IGNORECASE)
    if found:
        return (
            f"{name} was refused: it references the Python object {found.group(1)!r}, which a lightproto "
            "model file never contains (nothing in it was run)"
        )
    first = next((line.strip() for line in text.splitlines() if line.strip() and "weights_only" not in line), "")
    return f"{name} is not a readable lightproto model file: {first[:200] or type(exc).__name__}"


def _check_types(payload: dict[str, Any], name: str) -> None:
    """ModelError unless every entry has the type the format gives it."""
    backend = payload["backend"]
    if not isinstance(backend, dict) or not isinstance(backend.get("name"), str):
        raise ModelError(f"{name} has a malformed 'backend' entry (must be a dict with a str 'name')")
    if not isinstance(backend.get("config"), dict):
        raise ModelError(f"{name} has a malformed 'backend' entry (its 'config' must be a dict)")
    sd = payload["state_dict"]
    if not isinstance(sd, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in sd.items()):
        raise ModelError(f"{name}: 'state_dict' must be a dict of name -> tensor, got {type(sd).__name__}")
    cats = payload["categories"]
    if not isinstance(cats, (list, tuple)) or not cats or not all(isinstance(c, str) for c in cats):
        raise ModelError(f"{name}: 'categories' must be a non-empty list of names, got {type(cats).__name__}")
    for key in ("prototypes", "inference", "meta"):
        if key in payload and not isinstance(payload[key], dict):
            raise ModelError(f"{name}: {key!r} must be a dict, got {type(payload[key]).__name__}")


def _all_finite(t: torch.Tensor) -> bool:
    """No NaN or inf in ``t``; through numpy where it has the dtype (200x faster here than torch's op)."""
    try:
        return bool(np.isfinite(t.detach().cpu().numpy()).all())
    except (TypeError, RuntimeError):  # bfloat16 and other dtypes numpy lacks
        return bool(torch.isfinite(t).all())


def _check_content(payload: dict[str, Any], name: str) -> None:
    """ModelError for views, non-finite weights or prototypes, or a checksum that does not match."""
    tensors = _named_tensors(payload["state_dict"], "state_dict") + _named_tensors(payload["prototypes"], "prototypes")
    for tname, t in tensors:
        # save_model_file writes contiguous tensors; a strided view (e.g. a 1-element storage
        # expanded to 10**10 elements with stride 0) would make every later copy a memory bomb
        if not t.is_contiguous() or t.numel() * t.element_size() > t.untyped_storage().nbytes():
            raise ModelError(f"{name} is corrupt: tensor {tname} of shape {tuple(t.shape)} is a view, not stored data")
    for tname, t in tensors:
        if (t.is_floating_point() or t.is_complex()) and not _all_finite(t):
            raise ModelError(f"{name} is corrupt: tensor {tname} holds NaN or inf")
    stored = payload.get("checksum")
    if stored is None:
        return  # written before checksums existed
    if not isinstance(stored, str):
        raise ModelError(f"{name} has a malformed 'checksum' entry ({type(stored).__name__}, must be a str)")
    actual = tensor_checksum(payload["state_dict"], payload["prototypes"])
    if stored != actual:
        raise ModelError(f"{name} is corrupt: its tensors do not match the checksum written with them")


def load_model_file(path: str | os.PathLike[str]) -> ModelFile:
    """Read and check a model file.

    Raises:
        ModelError: if the file is missing, not a torch file, refused by the restricted
            loader, not a lightproto model, from a newer format version, lacks a required
            key, has an entry of the wrong type, non-finite tensors, or tensors that do
            not match its checksum.
    """
    p = Path(path)
    name = repr(str(p))
    if not p.is_file():
        raise ModelError(f"model file {name} does not exist")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ModelError(_unpickling_message(exc, name)) from None
    except (zipfile.BadZipFile, RuntimeError, EOFError, ValueError, OSError, TypeError, AttributeError,
            KeyError, IndexError) as exc:  # KeyError: a corrupt pickle memo reference in torch's restricted unpickler
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise ModelError(f"{name} is not a readable lightproto model file: {first}") from None
    if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
        raise ModelError(f"{name} is not a lightproto model file (no format={_FORMAT!r} key)")
    version = payload.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ModelError(f"{name} has an invalid format version {version!r}")
    if version > FORMAT_VERSION:
        raise ModelError(
            f"{name} was written by a newer lightproto (format version {version}, this release reads "
            f"<= {FORMAT_VERSION}); upgrade lightproto"
        )
    for key in ("backend", "state_dict", "categories", "prototypes"):
        if key not in payload:
            raise ModelError(f"{name} lacks the required key {key!r}")
    _check_types(payload, name)
    backend = payload["backend"]
    try:
        _check_content(payload, name)
        return ModelFile(
            backend_name=backend["name"],
            backend_config=_to_numpy(backend["config"]),
            state_dict=payload["state_dict"],
            categories=list(payload["categories"]),
            prototypes=_to_numpy(payload["prototypes"]),
            inference=_to_numpy(payload.get("inference", {})),
            meta=_to_numpy(payload.get("meta", {})),
            version=version,
        )
    except RecursionError:
        raise ModelError(f"{name} is corrupt: its entries are nested too deeply") from None
