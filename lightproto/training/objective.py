"""What one training step minimises: a batch's annotations -> loss rows -> contrastive and foreground losses."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import InputError
from ..types import FeatureMaps
from .config import TrainConfig
from .data import BRANCHES, Annotation, AnnotationBranch
from .losses import (
    dice_loss,
    foreground_bce_loss,
    gather_bilinear,
    gather_cells,
    soft_contrastive_loss,
    soft_vertex_targets,
    vertex_contrastive_loss,
)

__all__ = ["compute_losses", "trained_bank"]


@dataclass(frozen=True, eq=False)
class _Rows:
    """The contrastive-loss rows of one branch of a batch (N rows).

    Attributes:
        category_ids: (N,) int64 category of each row.
        vertex_ids: (N,) int64 target vertex slot within the category.
        batch_index: (N,) int64 image of each row (vertex rows).
        cells: (N, 2) float32 map coordinates (x, y) to sample bilinearly (vertex rows).
        flat_index: (N,) int64 cell index into the batch, ``(b * h + i) * w + j`` (cell rows).
        points: (N, 3) float32 hit points in the prototype frame (cell rows).
    """

    category_ids: torch.Tensor
    vertex_ids: torch.Tensor
    batch_index: torch.Tensor | None = None
    cells: torch.Tensor | None = None
    flat_index: torch.Tensor | None = None
    points: torch.Tensor | None = None


def _cat(parts: list[np.ndarray], dtype: Any, device: torch.device, width: int | None = None) -> torch.Tensor:
    """The parts concatenated into one tensor of ``dtype`` on ``device``; (0,) or (0, width) when there are none."""
    if not parts:
        return torch.zeros((0,) if width is None else (0, width), dtype=dtype, device=device)
    return torch.from_numpy(np.concatenate(parts)).to(device=device, dtype=dtype)


def _object_selections(
    batch: Sequence[Annotation], branch: str, select: Callable[[AnnotationBranch, int], np.ndarray],
    limit: int | None, rng: np.random.Generator,
) -> Iterator[tuple[int, AnnotationBranch, int, int, np.ndarray]]:
    """``(b, annots, o, category, sel)`` for every object with rows: its ``select``-ed indices, capped.

    Objects are visited image by image, in order; where an object has more than ``limit``
    indices, ``limit`` of them are drawn by ``rng`` without replacement (kept sorted).
    """
    for b, a in enumerate(batch):
        annots = a.branch(branch)
        for o in range(len(a.category_ids)):
            sel = select(annots, o)
            if sel.size == 0:
                continue
            if limit is not None and sel.size > limit:
                sel = np.sort(rng.choice(sel, size=limit, replace=False))
            yield b, annots, o, int(a.category_ids[o]), sel


def _visible_vertices(annots: AnnotationBranch, o: int) -> np.ndarray:
    """(n,) int64 vertex slots visible on object ``o``."""
    return np.flatnonzero(annots.visible[o])


def _owned_cells(annots: AnnotationBranch, o: int) -> np.ndarray:
    """(n,) int64 indices into the cell targets of the cells that object ``o`` owns."""
    return np.flatnonzero(annots.targets.object_index == o)


def _vertex_rows(
    batch: Sequence[Annotation], branch: str, limit: int | None, rng: np.random.Generator, device: torch.device
) -> _Rows:
    """Rows at the projections of every object's visible vertices (at most ``limit`` per object, drawn by ``rng``).

    The rows' tensors are on ``device`` (the maps' device).
    """
    bi, cells, cats, verts = [], [], [], []
    for b, annots, o, category, vid in _object_selections(batch, branch, _visible_vertices, limit, rng):
        bi.append(np.full(vid.size, b, np.int64))
        cells.append(annots.cells[o, vid])
        cats.append(np.full(vid.size, category, np.int64))
        verts.append(vid.astype(np.int64))
    return _Rows(category_ids=_cat(cats, torch.int64, device), vertex_ids=_cat(verts, torch.int64, device),
                 batch_index=_cat(bi, torch.int64, device), cells=_cat(cells, torch.float32, device, 2))


def _owned_cell_rows(
    batch: Sequence[Annotation], branch: str, limit: int | None, rng: np.random.Generator, map_size: tuple[int, int],
    device: torch.device,
) -> _Rows:
    """Rows at every object's owned cells (at most ``limit`` per object, drawn by ``rng``), on ``device``."""
    h, w = map_size
    flat, cats, verts, points = [], [], [], []
    for b, annots, _, category, sel in _object_selections(batch, branch, _owned_cells, limit, rng):
        t = annots.targets
        flat.append(b * h * w + t.flat_index[sel])
        cats.append(np.full(sel.size, category, np.int64))
        verts.append(t.vertex_index[sel])
        points.append(t.points[sel])
    return _Rows(category_ids=_cat(cats, torch.int64, device), vertex_ids=_cat(verts, torch.int64, device),
                 flat_index=_cat(flat, torch.int64, device), points=_cat(points, torch.float32, device, 3))


def _contrastive_term(
    maps: torch.Tensor, batch: Sequence[Annotation], branch: str, vertex_features: nn.Parameter, valid: torch.Tensor,
    config: TrainConfig, rng: np.random.Generator, prototype_vertices: torch.Tensor | None,
) -> torch.Tensor:
    """The contrastive loss of one branch under ``config.targets``."""
    if config.targets == "vertices":
        rows = _vertex_rows(batch, branch, config.max_vertices_per_object, rng, maps.device)
        assert rows.batch_index is not None and rows.cells is not None
        feats = gather_bilinear(maps, rows.batch_index, rows.cells)
    else:
        rows = _owned_cell_rows(batch, branch, config.max_cells_per_object, rng, (maps.shape[-2], maps.shape[-1]),
                                maps.device)
        assert rows.flat_index is not None
        feats = gather_cells(maps, rows.flat_index)
    if config.targets == "cells-soft":
        if prototype_vertices is None:
            raise InputError("prototype_vertices must be the (C, V, 3) prototype vertices for cells-soft, got None")
        assert rows.points is not None
        q = soft_vertex_targets(rows.points, rows.category_ids, prototype_vertices, valid, config.soft_sigma)
        return soft_contrastive_loss(feats, rows.category_ids, q, vertex_features, valid, config.kappa)
    return vertex_contrastive_loss(feats, rows.category_ids, rows.vertex_ids, vertex_features, valid, config.kappa)


def _forward(backend: Any, images: torch.Tensor, amp: bool) -> FeatureMaps:
    """The backend's maps of ``images``; with ``amp``, computed under bfloat16 autocast and cast back to float32.

    Only the forward pass is autocast: the losses (a log-sum-exp over thousands of vertex slots)
    run in float32 on the float32 maps, so mixed precision changes the backbone's arithmetic only.
    """
    if not amp:
        return backend(images)
    with torch.autocast(backend.device.type, dtype=torch.bfloat16):
        fm = backend(images)
    return FeatureMaps(fm.mean.float(), fm.instance.float(), _float_or_none(fm.fg_mean),
                       _float_or_none(fm.fg_instance), fm.stride)


def _float_or_none(t: torch.Tensor | None) -> torch.Tensor | None:
    """``t`` as float32 (None stays None)."""
    return None if t is None else t.float()


def compute_losses(
    backend: Any, vertex_features: nn.Parameter, valid: torch.Tensor, batch: Sequence[Annotation],
    config: TrainConfig, rng: np.random.Generator, prototype_vertices: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Forward a batch and return its losses (``loss`` is the total to minimise).

    Args:
        backend: the feature backend (training mode).
        vertex_features: (C, V, D) learnable vertex features.
        valid: (C, V) bool, False for padded slots.
        batch: the batch's annotations.
        config: the run's configuration (``targets``, caps, ``kappa``, ``mask_weight``, ``amp``).
        rng: draws the rows kept under the per-object caps.
        prototype_vertices: (C, V, 3) float32 prototype vertices (unit diagonal); needed by
            ``targets="cells-soft"``.

    Returns:
        ``contrast_mean``, ``contrast_instance``, ``dice_mean`` and ``dice_instance`` (when the
        backend has foreground maps and ``mask_weight > 0``), ``bce_mean`` and ``bce_instance``
        (foreground maps and ``fg_bce_weight > 0``) and their total ``loss``.
    """
    images = torch.from_numpy(np.stack([a.image for a in batch]))  # the backend moves them to its device
    fm = _forward(backend, images, config.amp)
    out: dict[str, torch.Tensor] = {}
    for branch, maps in zip(BRANCHES, (fm.mean, fm.instance), strict=True):
        out[f"contrast_{branch}"] = _contrastive_term(
            maps, batch, branch, vertex_features, valid, config, rng, prototype_vertices
        )
    loss = 0.5 * (out["contrast_mean"] + out["contrast_instance"])
    if fm.fg_mean is not None and fm.fg_instance is not None and (config.mask_weight > 0 or config.fg_bce_weight > 0):
        gm, gi = (torch.from_numpy(np.stack([a.branch(branch).foreground for a in batch])).to(fm.fg_mean.device)
                  for branch in BRANCHES)
        for name, fg_loss, weight in (("dice", dice_loss, config.mask_weight),
                                      ("bce", foreground_bce_loss, config.fg_bce_weight)):
            if weight > 0:
                out[f"{name}_mean"] = fg_loss(fm.fg_mean, gm)
                out[f"{name}_instance"] = fg_loss(fm.fg_instance, gi)
                loss = loss + weight * 0.5 * (out[f"{name}_mean"] + out[f"{name}_instance"])
    out["loss"] = loss
    return out


def trained_bank(bank: Any, vertex_features: torch.Tensor) -> Any:
    """``bank`` with the learnt vertex features, normalised to unit length as the detector matches them.

    Args:
        bank: the run's :class:`~lightproto.prototypes.PrototypeBank`.
        vertex_features: (C, V, D) float32 learnt vertex features (any norm).
    """
    return bank.with_features(torch.nn.functional.normalize(vertex_features.detach(), dim=-1).cpu().numpy())
