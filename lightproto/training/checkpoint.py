"""Checkpoints of a training run: write them atomically, and restore one only into a run of the same configuration."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .._io import atomic_path
from ..errors import InputError, ModelError
from .config import RESUMABLE_CHANGES, TrainConfig

__all__ = ["load_checkpoint", "save_checkpoint", "to_host"]


#: The entries of a checkpoint written by :func:`save_checkpoint`.
_CHECKPOINT_KEYS = ("backend", "vertex_features", "optimizer", "iteration", "wall_s", "config")


def to_host(value: Any) -> Any:
    """``value`` with every tensor in it (nested in dicts, lists and tuples) detached and copied to the CPU.

    What a run writes must load on a machine without its accelerator, and ``torch.load``
    restores a tensor onto the device it was saved from unless told otherwise. CPU tensors
    are detached but not copied.

    Example:
        >>> to_host({"w": torch.ones(2, requires_grad=True), "n": [3]})
        {'w': tensor([1., 1.]), 'n': [3]}
    """
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: to_host(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(to_host(v) for v in value)
    return value


def _json_round_trip(value: Any) -> Any:
    """``value`` as JSON reads it back (tuples become lists), to compare with a stored config."""
    return json.loads(json.dumps(value))


def _one_line(exc: BaseException) -> str:
    """An exception as one short line for an error message (torch's messages span many lines)."""
    text = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
    text = text if len(text) <= 160 else text[:157] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _config_differences(stored: Any, config: TrainConfig) -> list[str]:
    """Fields (other than :data:`RESUMABLE_CHANGES`) where a checkpoint's stored config differs from ``config``.

    A field missing from the stored config (a checkpoint written before the field existed)
    counts as its default.
    """
    now = _json_round_trip(config.to_dict())
    defaults = {f.name: f for f in dataclasses.fields(TrainConfig)}
    out = []
    for name, value in now.items():
        if name in RESUMABLE_CHANGES:
            continue
        if name in stored:
            before = stored[name]
        else:
            f = defaults[name]
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            before = _json_round_trip(default)
        if before != value:
            out.append(f"{name} {json.dumps(before)} in the checkpoint, {json.dumps(value)} now")
    return out


def load_checkpoint(
    path: Path, config: TrainConfig, backend: Any, vertex_features: nn.Parameter, optimizer: Any
) -> tuple[int, float]:
    """Restore a run from ``path`` into the given objects; returns (iteration, wall seconds before).

    The checkpoint is read onto the CPU and copied into the objects on their own device, so a
    run may resume on another device than the one that wrote it (the optimiser's state
    follows its parameters).

    Raises:
        InputError: if the checkpoint does not exist or was written by a run of another
            configuration (apart from :data:`RESUMABLE_CHANGES`).
        ModelError: if it is not a readable checkpoint of this model (empty, truncated,
            refused by the weights-only unpickler, or of another architecture or vertex count).
    """
    where = f"checkpoint {str(path)!r}"
    if not path.is_file():
        raise InputError(f"resume needs {str(path)!r}, which does not exist")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch.load's failure types are undocumented (EOF, zip, unpickler, ...)
        raise ModelError(f"{where} cannot be read (empty, truncated or not a lightproto checkpoint): "
                         f"{_one_line(exc)}") from None
    if not isinstance(ck, dict) or any(k not in ck for k in _CHECKPOINT_KEYS):
        found = sorted(map(str, ck)) if isinstance(ck, dict) else type(ck).__name__
        raise ModelError(f"{where} must hold {list(_CHECKPOINT_KEYS)}, got {found}")
    try:
        stored = json.loads(ck["config"])
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where} has an unreadable config: {_one_line(exc)}") from None
    if not isinstance(stored, dict):
        raise ModelError(f"{where} has an unreadable config: {type(stored).__name__}, not a dict")
    diff = _config_differences(stored, config)
    if diff:
        raise InputError(f"resume must use the configuration of {where}, got {'; '.join(diff[:4])}"
                         f"{' (and more)' if len(diff) > 4 else ''}")
    it, wall = ck["iteration"], ck["wall_s"]
    if isinstance(it, bool) or not isinstance(it, int) or not 0 <= it <= config.iterations:
        raise ModelError(f"{where} must be at an iteration in [0, {config.iterations}], got {it!r}")
    if not isinstance(wall, (int, float)) or not math.isfinite(wall):
        raise ModelError(f"{where} must record a finite wall_s, got {wall!r}")
    vf = ck["vertex_features"]
    if not isinstance(vf, torch.Tensor) or vf.shape != vertex_features.shape or not bool(torch.isfinite(vf).all()):
        got = f"shape {tuple(vf.shape)}" if isinstance(vf, torch.Tensor) else type(vf).__name__
        raise ModelError(f"{where} must hold finite vertex features of shape {tuple(vertex_features.shape)}, "
                         f"got {got}")
    try:
        backend.load_state_dict(ck["backend"])
        optimizer.load_state_dict(ck["optimizer"])
    except Exception as exc:  # load_state_dict raises RuntimeError, ValueError, KeyError or TypeError
        raise ModelError(f"{where} does not fit this model: {_one_line(exc)}") from None
    with torch.no_grad():
        vertex_features.copy_(vf)
    return int(it), float(wall)


def save_checkpoint(
    path: Path, backend: Any, vf: nn.Parameter, opt: Any, it: int, wall: float, config: TrainConfig
) -> None:
    """Write the state :func:`load_checkpoint` restores to ``path``, atomically.

    Args:
        path: the checkpoint file.
        backend: the feature backend.
        vf: (C, V, D) learnable vertex features.
        opt: the optimiser.
        it: iterations done.
        wall: wall-clock seconds of training so far (all pieces of the run).
        config: the run's configuration (stored as JSON; :func:`load_checkpoint` compares it).
    """
    payload = {  # CPU tensors, so that a checkpoint written on a GPU resumes on any machine
        "backend": to_host(backend.state_dict()),
        "vertex_features": vf.detach().cpu().clone(),
        "optimizer": to_host(opt.state_dict()),
        "iteration": it,
        "wall_s": wall,
        "config": json.dumps(config.to_dict()),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
