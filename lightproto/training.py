"""Training: ground-truth poses -> prototype annotations -> contrastive + dice losses -> model file.

One iteration (shared/PAPER_NOTES.md C):

1. a batch of images is drawn from one or more NOCS-format datasets with a mixing ratio
   (the paper: 25 % real, 75 % synthetic), photometrically augmented (C.6) and resized
   to the backend's input size;
2. the rasterizer (:mod:`lightproto.rasterize`) projects every annotated object's mean
   prototype (scaled by its metric scale) and instance prototype (stretched to its box)
   with the ground-truth pose, using the paper's occlusion rule (C.1): per vertex, where
   it lands on the feature map and whether it is visible; per cell, the union silhouette;
3. the backend's mean and instance maps are sampled at the visible vertices (one batched
   bilinear gather) and pulled towards those vertices' features by the vMF contrastive
   loss (C.2, kappa = 1/0.07, negatives: every other vertex of every category), or, with
   ``targets="cells-hard"`` / ``"cells-soft"``, read at every cell owned by exactly one
   object and pulled towards the vertex nearest to the cell's prototype point or a
   Gaussian over vertices around it (docs/training.md); the foreground maps are fitted to
   the silhouettes by the dice loss (C.3); vertex features learn by back-propagation;
4. AdamW (weight decay 0.05 on weights and vertex features; frozen parameters get no
   optimiser state), one planned schedule (:func:`lr_at`: a warm-up, then cosine from
   ``lr`` to ``eta_min`` at ``iterations``; C.4) that ``resume`` continues.

Ground-truth rotations of y-symmetric categories are canonicalised with
:func:`~lightproto.geometry.align_rotation_y` (C.7) so that a symmetric object always
shows the same vertices from the same viewpoint.

Outputs in ``out_dir``: ``train.jsonl`` (one JSON line per logged iteration and
validation), ``checkpoint.pt`` (model, optimiser, schedule, iteration; for ``resume``)
every ``checkpoint_every`` iterations, and ``model.pt`` (a model file) at the end.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import torch
from torch import nn

from ._io import atomic_path
from .errors import InputError, check_range
from .features.base import seeded
from .geometry import align_rotation_y
from .losses import (
    KAPPA,
    dice_loss,
    foreground_bce_loss,
    gather_bilinear,
    gather_cells,
    soft_contrastive_loss,
    soft_vertex_targets,
    vertex_contrastive_loss,
)
from .types import SYMMETRIC_CATEGORIES, Camera

if TYPE_CHECKING:  # pragma: no cover
    from .features import FeatureBackend

__all__ = [
    "TrainConfig",
    "AnnotatedImages",
    "MixSampler",
    "annotate",
    "Annotation",
    "CellTargets",
    "compute_losses",
    "lr_at",
    "train",
    "build_model_file",
]

log = logging.getLogger(__name__)

#: Accepted values of ``TrainConfig.targets``.
TARGETS: tuple[str, ...] = ("vertices", "cells-hard", "cells-soft")
#: Accepted values of ``TrainConfig.schedule``.
SCHEDULES: tuple[str, ...] = ("cosine", "one-cycle")
#: ``TrainConfig`` fields a resumed run may change: they do not change what is trained.
RESUMABLE_CHANGES: frozenset[str] = frozenset(
    {"threads", "workers", "log_every", "checkpoint_every", "val_data", "val_every", "val_images", "inference"}
)
#: Initial learning rate of the one-cycle ramp, as a fraction of the peak (PyTorch's OneCycleLR div_factor).
ONE_CYCLE_START = 1.0 / 25.0


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; stored in the model file's ``meta``.

    Attributes:
        data: dataset roots, each optionally ``ROOT::SPLIT`` (e.g. ``synth::train``).
        weights: sampling weight per dataset (None = proportional to size). The paper's
            REAL275 recipe is 1 real : 3 synthetic.
        backend: registry name of the feature backend.
        backend_config: its configuration (e.g. ``{"preset": "small"}``).
        iterations: optimiser steps.
        batch_size: images per step.
        lr: peak learning rate (paper 1e-4).
        eta_min: final learning rate of the cosine (paper 1e-7).
        warmup: linear warm-up iterations from 0 (official code 500).
        weight_decay: AdamW weight decay on weights and vertex features (paper 0.05).
        kappa: logit scale of the contrastive loss.
        mask_weight: weight of the dice loss (paper 1.0).
        fg_bce_weight: weight of a per-cell binary cross-entropy on the foreground maps, beside
            the dice loss (0 = the paper's dice only). Needed when the data holds images without
            objects (``lightproto synth --negatives``): on those the dice gradient vanishes
            (:func:`~lightproto.losses.foreground_bce_loss`).
        max_vertices_per_object: visible vertices sampled per object and branch (bounds
            memory; None = all); ``targets="vertices"`` only.
        targets: what the contrastive loss is trained on (:data:`TARGETS`): ``"vertices"``,
            the paper's loss at the projections of the visible vertices; ``"cells-hard"``,
            every map cell owned by exactly one object (the paper's occlusion rule) towards
            the prototype vertex nearest to its ray's hit point; ``"cells-soft"``, the same
            cells towards a Gaussian over their category's vertices by 3D distance from the
            hit point (``soft_sigma``).
        soft_sigma: standard deviation of the ``cells-soft`` Gaussian, as a fraction of the
            prototype's diagonal.
        max_cells_per_object: owned cells sampled per object and branch for the cell targets
            (bounds memory and time; None = all).
        schedule: :data:`SCHEDULES`: ``"cosine"``, linear warm-up from 0 over ``warmup``
            iterations then cosine to ``eta_min`` (the official code); ``"one-cycle"``, a
            cosine ramp from ``lr / 25`` to ``lr`` over ``warmup`` iterations then cosine to
            ``eta_min``. Both reach ``eta_min`` at ``iterations``; see :func:`lr_at`.
        n_vertices: prototype vertices per category (paper 1000).
        augment: photometric augmentation on/off.
        seed: seeds initialisation, sampling and augmentation.
        threads: torch intra-op threads (None = torch's default).
        workers: data-loading worker processes (0 = in the main process).
        log_every, checkpoint_every: iterations between log lines and checkpoints.
        val_data: a dataset ``ROOT::SPLIT`` for validation, or None.
        val_every: iterations between validations (0 = only at the end when val_data is set).
        val_images: images per validation.
        inference: inference defaults written into the model file.
        init_from: a model file (or "default") whose backend weights and vertex features
            start the training (fine-tuning on your own data); its backend configuration and
            prototypes replace ``backend``, ``backend_config`` and ``n_vertices``.
    """

    data: tuple[str, ...]
    weights: tuple[float, ...] | None = None
    backend: str = "conv"
    backend_config: dict[str, Any] = field(default_factory=lambda: {"preset": "small"})
    iterations: int = 10000
    batch_size: int = 8
    lr: float = 1e-4
    eta_min: float = 1e-7
    warmup: int = 500
    weight_decay: float = 0.05
    kappa: float = KAPPA
    mask_weight: float = 1.0
    fg_bce_weight: float = 0.0
    max_vertices_per_object: int | None = 256
    targets: str = "vertices"
    soft_sigma: float = 0.05
    max_cells_per_object: int | None = 256
    schedule: str = "cosine"
    n_vertices: int = 1000
    augment: bool = True
    seed: int = 0
    threads: int | None = None
    workers: int = 1
    log_every: int = 20
    checkpoint_every: int = 1000
    val_data: str | None = None
    val_every: int = 0
    val_images: int = 50
    inference: dict[str, Any] = field(default_factory=dict)
    init_from: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.data, str) or not self.data:
            raise InputError(f"data must be a non-empty sequence of dataset roots, got {self.data!r}")
        object.__setattr__(self, "data", tuple(str(d) for d in self.data))
        if self.weights is not None:
            if len(self.weights) != len(self.data) or any(not (w >= 0) for w in self.weights) or sum(self.weights) <= 0:
                raise InputError(
                    f"weights must be {len(self.data)} non-negative numbers with a positive sum, got {self.weights!r}"
                )
            object.__setattr__(self, "weights", tuple(float(w) for w in self.weights))
        check_range("iterations", self.iterations, 1, None, integer=True)
        check_range("batch_size", self.batch_size, 1, None, integer=True)
        check_range("lr", self.lr, 0.0, None, low_open=True)
        check_range("eta_min", self.eta_min, 0.0, self.lr)
        check_range("warmup", self.warmup, 0, None, integer=True)
        check_range("weight_decay", self.weight_decay, 0.0, None)
        check_range("kappa", self.kappa, 0.0, None, low_open=True)
        check_range("mask_weight", self.mask_weight, 0.0, None)
        check_range("fg_bce_weight", self.fg_bce_weight, 0.0, None)
        if self.max_vertices_per_object is not None:
            check_range("max_vertices_per_object", self.max_vertices_per_object, 1, None, integer=True)
        if self.targets not in TARGETS:
            raise InputError(f"targets must be one of {list(TARGETS)}, got {self.targets!r}")
        check_range("soft_sigma", self.soft_sigma, 0.0, None, low_open=True)
        if self.max_cells_per_object is not None:
            check_range("max_cells_per_object", self.max_cells_per_object, 1, None, integer=True)
        if self.schedule not in SCHEDULES:
            raise InputError(f"schedule must be one of {list(SCHEDULES)}, got {self.schedule!r}")
        check_range("n_vertices", self.n_vertices, 24, None, integer=True)
        check_range("seed", self.seed, 0, 2**31 - 1, integer=True)
        if self.threads is not None:
            check_range("threads", self.threads, 1, None, integer=True)
        check_range("workers", self.workers, 0, None, integer=True)
        check_range("log_every", self.log_every, 1, None, integer=True)
        check_range("checkpoint_every", self.checkpoint_every, 1, None, integer=True)
        check_range("val_every", self.val_every, 0, None, integer=True)
        check_range("val_images", self.val_images, 1, None, integer=True)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the fields."""
        d = dataclasses.asdict(self)
        d["data"] = list(self.data)
        d["weights"] = None if self.weights is None else list(self.weights)
        return d


#: Similarity thresholds t2 tried by the in-training validation.
VAL_THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


def lr_at(
    iteration: int, lr: float, eta_min: float, warmup: int, total: int, schedule: str = "cosine"
) -> float:
    """Learning rate of one planned schedule at an iteration: a warm-up, then cosine to ``eta_min``.

    A function of the iteration and the plan only, so that a run stopped anywhere and
    resumed continues the same curve (no re-heating). ``"cosine"`` is the official schedule
    (PAPER_NOTES C.4): ``lr * it / warmup`` for ``it < warmup``, then
    ``eta_min + (lr - eta_min) (1 + cos(pi (it - warmup) / (total - warmup))) / 2``.
    ``"one-cycle"`` replaces the linear warm-up by a cosine ramp from ``lr / 25`` to ``lr``
    (the first half of PyTorch's ``OneCycleLR`` with ``pct_start = warmup / total``). Both
    reach ``eta_min`` at ``total`` and stay there.

    Args:
        iteration: the optimiser step about to be taken, >= 0.
        lr: the peak learning rate.
        eta_min: the final learning rate.
        warmup: warm-up iterations.
        total: the planned number of iterations.
        schedule: one of :data:`SCHEDULES`.

    Example:
        >>> lr_at(0, 1e-4, 1e-7, 500, 1000), lr_at(500, 1e-4, 1e-7, 500, 1000)
        (0.0, 0.0001)
        >>> round(lr_at(1000, 1e-4, 1e-7, 500, 1000), 12)
        1e-07
        >>> round(lr_at(0, 1e-3, 0.0, 10, 100, "one-cycle"), 12), lr_at(10, 1e-3, 0.0, 10, 100, "one-cycle")
        (4e-05, 0.001)
    """
    if schedule not in SCHEDULES:
        raise InputError(f"schedule must be one of {list(SCHEDULES)}, got {schedule!r}")
    if iteration < warmup:
        if schedule == "cosine":
            return lr * iteration / warmup
        start = lr * ONE_CYCLE_START
        return start + (lr - start) * 0.5 * (1.0 - math.cos(math.pi * iteration / warmup))
    span = max(total - warmup, 1)
    p = min(max(iteration - warmup, 0), span) / span
    return eta_min + (lr - eta_min) * 0.5 * (1.0 + math.cos(math.pi * p))


def parse_dataset_spec(spec: str) -> tuple[str, str | None]:
    """Split ``ROOT::SPLIT`` into root and split (None when absent)."""
    if "::" in spec:
        root, split = spec.rsplit("::", 1)
        return root, (split or None)
    return spec, None


@dataclass(frozen=True, eq=False)
class CellTargets:
    """The dense cell targets of one image and branch: every map cell owned by exactly one object.

    Ownership is the rasterizer's with the paper's occlusion rule (PAPER_NOTES C.1): a cell
    covered by several objects belongs to none. K owned cells, in row-major order.

    Attributes:
        flat_index: (K,) int64 cell index ``i * w + j`` in the (h, w) map.
        object_index: (K,) int64 owning object, an index into ``Annotation.category_ids``.
        vertex_index: (K,) int64 prototype vertex nearest to the cell ray's hit point.
        points: (K, 3) float32 hit point in the unit-diagonal prototype frame.
    """

    flat_index: np.ndarray
    object_index: np.ndarray
    vertex_index: np.ndarray
    points: np.ndarray

    @classmethod
    def empty(cls) -> CellTargets:
        """No owned cell."""
        z = np.zeros(0, np.int64)
        return cls(z, z, z, np.zeros((0, 3), np.float32))

    @classmethod
    def from_rasterization(cls, r: Any) -> CellTargets:
        """The owned cells of a :class:`~lightproto.rasterize.Rasterization`."""
        flat = np.flatnonzero(r.object_index.reshape(-1) >= 0)
        return cls(
            flat_index=flat.astype(np.int64),
            object_index=r.object_index.reshape(-1)[flat].astype(np.int64),
            vertex_index=r.vertex_index.reshape(-1)[flat].astype(np.int64),
            points=r.points_obj.reshape(-1, 3)[flat].astype(np.float32),
        )


@dataclass(frozen=True, eq=False)
class Annotation:
    """Prototype annotations of one training image (both branches).

    Attributes:
        image: (H, W, 3) uint8 RGB at the backend's input size.
        category_ids: (M,) int64 0-based categories of the annotated objects.
        mean_cells, instance_cells: (M, V, 2) float32 map coordinates (x, y) of every vertex.
        mean_visible, instance_visible: (M, V) bool visibility by the paper's rule.
        mean_fg, instance_fg: (h, w) float32 union silhouettes of the two prototype renders.
        mean_targets, instance_targets: the dense cell targets of the two branches.
    """

    image: np.ndarray
    category_ids: np.ndarray
    mean_cells: np.ndarray
    mean_visible: np.ndarray
    instance_cells: np.ndarray
    instance_visible: np.ndarray
    mean_fg: np.ndarray
    instance_fg: np.ndarray
    mean_targets: CellTargets
    instance_targets: CellTargets


def canonical_rotations(rotations: np.ndarray, categories: Sequence[str]) -> np.ndarray:
    """Ground-truth rotations with the yaw of y-symmetric categories removed (C.7)."""
    out = np.array(rotations, dtype=np.float64, copy=True)
    for i, name in enumerate(categories):
        if name in SYMMETRIC_CATEGORIES:
            out[i] = align_rotation_y(out[i])
    return out


def annotate(
    sample: Any, bank: Any, input_size: tuple[int, int], stride: int, image: np.ndarray | None = None
) -> Annotation:
    """Annotations of one :class:`~lightproto.data.NOCSSample` for a backend.

    Args:
        sample: the sample (image, camera, per-instance GT).
        bank: the :class:`~lightproto.prototypes.PrototypeBank`; its category names are
            matched to the sample's by name (objects of other categories are skipped).
        input_size: (H, W) backend input size; the image and camera are resized to it.
        stride: backend stride; the maps are ``(H // stride, W // stride)``.
        image: an augmented version of ``sample.image`` to use instead of it.
    """
    from .rasterize import rasterize
    from .types import CATEGORIES

    H, W = input_size
    img = sample.image if image is None else image
    h0, w0 = img.shape[:2]
    if (h0, w0) != (H, W):
        img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA if H < h0 else cv2.INTER_LINEAR)
    cam: Camera = (
        sample.camera if (sample.camera.width, sample.camera.height) == (W, H) else sample.camera.resized(W, H)
    )
    names = [CATEGORIES[int(c)] for c in sample.category_ids]
    keep = [i for i, n in enumerate(names) if n in bank.categories]
    hm, wm = H // stride, W // stride
    V = bank.max_vertices
    if not keep:
        z2 = np.zeros((0, V, 2), np.float32)
        zb = np.zeros((0, V), bool)
        zf = np.zeros((hm, wm), np.float32)
        none = CellTargets.empty()
        return Annotation(img, np.zeros(0, np.int64), z2, zb, z2, zb, zf, zf, none, none)
    cats = np.array([bank.index(names[i]) for i in keep], dtype=np.int64)
    R = canonical_rotations(sample.rotations[keep], [names[i] for i in keep])
    t = np.asarray(sample.translations[keep], dtype=np.float64)
    s = np.asarray(sample.scales[keep], dtype=np.float64)
    deform = np.asarray(sample.sizes[keep], dtype=np.float64) / np.asarray(bank.extents)[cats]
    mean = rasterize(bank, cats, R, t, cam.K, hm, wm, stride, scales=s, occlusion="paper")
    inst = rasterize(bank, cats, R, t, cam.K, hm, wm, stride, scales=s, deformations=deform, occlusion="paper")
    return Annotation(
        image=np.ascontiguousarray(img),
        category_ids=cats,
        mean_cells=mean.vertex_cells.astype(np.float32),
        mean_visible=mean.vertex_visible.copy(),
        instance_cells=inst.vertex_cells.astype(np.float32),
        instance_visible=inst.vertex_visible.copy(),
        mean_fg=mean.foreground.astype(np.float32),
        instance_fg=inst.foreground.astype(np.float32),
        mean_targets=CellTargets.from_rasterization(mean),
        instance_targets=CellTargets.from_rasterization(inst),
    )


class MixSampler(torch.utils.data.Sampler):
    """A deterministic, resumable stream of ``(dataset, index)`` draws with a mixing ratio.

    Draw ``k`` depends only on ``(seed, k)``: datasets are picked by ``weights`` and images
    uniformly within them, so a run resumed at iteration ``i`` sees the same images.
    """

    def __init__(self, sizes: Sequence[int], weights: Sequence[float] | None, seed: int, start: int, count: int):
        self.sizes = [int(s) for s in sizes]
        w = np.asarray(self.sizes if weights is None else weights, dtype=np.float64)
        self.p = w / w.sum()
        self.seed, self.start, self.count = int(seed), int(start), int(count)

    def __len__(self) -> int:
        return self.count

    def __iter__(self):  # type: ignore[override]
        for k in range(self.start, self.start + self.count):
            rng = np.random.default_rng([self.seed, 7, k])
            d = int(rng.choice(len(self.sizes), p=self.p))
            yield (d, int(rng.integers(self.sizes[d])), k)


class AnnotatedImages(torch.utils.data.Dataset):
    """Map-style dataset of annotations, indexed by ``(dataset, index, draw)`` tuples."""

    def __init__(self, datasets: Sequence[Any], bank: Any, input_size: tuple[int, int], stride: int,
                 augment: Any | None, seed: int):
        self.datasets = list(datasets)
        self.bank = bank
        self.input_size: tuple[int, int] = (*input_size,)  # tuple(input_size), keeping its (H, W) type
        self.stride = int(stride)
        self.augment = augment
        self.seed = int(seed)

    def __len__(self) -> int:
        return sum(len(d) for d in self.datasets)

    def __getitem__(self, key: tuple[int, int, int]) -> Annotation:
        d, i, k = key
        sample = self.datasets[d][i]
        image = None
        if self.augment is not None:
            image = self.augment(sample.image, np.random.default_rng([self.seed, 11, k]))
        return annotate(sample, self.bank, self.input_size, self.stride, image)


def _collate(batch: list[Annotation]) -> list[Annotation]:
    return batch


def _param_groups(backend: FeatureBackend, vertex_features: nn.Parameter, weight_decay: float) -> list[dict[str, Any]]:
    """AdamW groups: decay on conv / linear / attention weights and vertex features only (C.4)."""
    decay: list[nn.Parameter] = [vertex_features]
    no_decay: list[nn.Parameter] = []
    for p in backend.trainable_parameters():
        if p.requires_grad:  # a frozen trunk gets no optimiser state, whatever the backend lists
            (decay if p.ndim > 1 else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    return groups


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


def _cat(parts: list[np.ndarray], dtype: Any, width: int | None = None) -> torch.Tensor:
    if not parts:
        return torch.zeros((0,) if width is None else (0, width), dtype=dtype)
    return torch.from_numpy(np.concatenate(parts)).to(dtype)


def _vertex_rows(batch: Sequence[Annotation], branch: str, limit: int | None, rng: np.random.Generator) -> _Rows:
    """Rows at the projections of every object's visible vertices (at most ``limit`` per object, drawn by ``rng``)."""
    bi, cells, cats, verts = [], [], [], []
    for b, a in enumerate(batch):
        xy = a.mean_cells if branch == "mean" else a.instance_cells
        visible = a.mean_visible if branch == "mean" else a.instance_visible
        for o in range(len(a.category_ids)):
            vid = np.flatnonzero(visible[o])
            if vid.size == 0:
                continue
            if limit is not None and vid.size > limit:
                vid = np.sort(rng.choice(vid, size=limit, replace=False))
            bi.append(np.full(vid.size, b, np.int64))
            cells.append(xy[o, vid])
            cats.append(np.full(vid.size, int(a.category_ids[o]), np.int64))
            verts.append(vid.astype(np.int64))
    return _Rows(category_ids=_cat(cats, torch.int64), vertex_ids=_cat(verts, torch.int64),
                 batch_index=_cat(bi, torch.int64), cells=_cat(cells, torch.float32, 2))


def _owned_cell_rows(
    batch: Sequence[Annotation], branch: str, limit: int | None, rng: np.random.Generator, map_size: tuple[int, int]
) -> _Rows:
    """Rows at every object's owned cells (at most ``limit`` per object, drawn by ``rng``)."""
    h, w = map_size
    flat, cats, verts, points = [], [], [], []
    for b, a in enumerate(batch):
        t = a.mean_targets if branch == "mean" else a.instance_targets
        for o in range(len(a.category_ids)):
            sel = np.flatnonzero(t.object_index == o)
            if sel.size == 0:
                continue
            if limit is not None and sel.size > limit:
                sel = np.sort(rng.choice(sel, size=limit, replace=False))
            flat.append(b * h * w + t.flat_index[sel])
            cats.append(np.full(sel.size, int(a.category_ids[o]), np.int64))
            verts.append(t.vertex_index[sel])
            points.append(t.points[sel])
    return _Rows(category_ids=_cat(cats, torch.int64), vertex_ids=_cat(verts, torch.int64),
                 flat_index=_cat(flat, torch.int64), points=_cat(points, torch.float32, 3))


def _contrastive_term(
    maps: torch.Tensor, batch: Sequence[Annotation], branch: str, vertex_features: nn.Parameter, valid: torch.Tensor,
    config: TrainConfig, rng: np.random.Generator, prototype_vertices: torch.Tensor | None,
) -> torch.Tensor:
    """The contrastive loss of one branch under ``config.targets``."""
    if config.targets == "vertices":
        rows = _vertex_rows(batch, branch, config.max_vertices_per_object, rng)
        assert rows.batch_index is not None and rows.cells is not None
        feats = gather_bilinear(maps, rows.batch_index, rows.cells)
    else:
        rows = _owned_cell_rows(batch, branch, config.max_cells_per_object, rng, (maps.shape[-2], maps.shape[-1]))
        assert rows.flat_index is not None
        feats = gather_cells(maps, rows.flat_index)
    if config.targets == "cells-soft":
        if prototype_vertices is None:
            raise InputError("prototype_vertices must be the (C, V, 3) prototype vertices for cells-soft, got None")
        assert rows.points is not None
        q = soft_vertex_targets(rows.points, rows.category_ids, prototype_vertices, valid, config.soft_sigma)
        return soft_contrastive_loss(feats, rows.category_ids, q, vertex_features, valid, config.kappa)
    return vertex_contrastive_loss(feats, rows.category_ids, rows.vertex_ids, vertex_features, valid, config.kappa)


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
        config: the run's configuration (``targets``, caps, ``kappa``, ``mask_weight``).
        rng: draws the rows kept under the per-object caps.
        prototype_vertices: (C, V, 3) float32 prototype vertices (unit diagonal); needed by
            ``targets="cells-soft"``.

    Returns:
        ``contrast_mean``, ``contrast_instance``, ``dice_mean`` and ``dice_instance`` (when the
        backend has foreground maps and ``mask_weight > 0``), ``bce_mean`` and ``bce_instance``
        (foreground maps and ``fg_bce_weight > 0``) and their total ``loss``.
    """
    images = torch.from_numpy(np.stack([a.image for a in batch]))
    fm = backend(images)
    out: dict[str, torch.Tensor] = {}
    for branch, maps in (("mean", fm.mean), ("instance", fm.instance)):
        out[f"contrast_{branch}"] = _contrastive_term(
            maps, batch, branch, vertex_features, valid, config, rng, prototype_vertices
        )
    loss = 0.5 * (out["contrast_mean"] + out["contrast_instance"])
    if fm.fg_mean is not None and fm.fg_instance is not None and (config.mask_weight > 0 or config.fg_bce_weight > 0):
        gm = torch.from_numpy(np.stack([a.mean_fg for a in batch]))
        gi = torch.from_numpy(np.stack([a.instance_fg for a in batch]))
        for name, fg_loss, weight in (("dice", dice_loss, config.mask_weight),
                                      ("bce", foreground_bce_loss, config.fg_bce_weight)):
            if weight > 0:
                out[f"{name}_mean"] = fg_loss(fm.fg_mean, gm)
                out[f"{name}_instance"] = fg_loss(fm.fg_instance, gi)
                loss = loss + weight * 0.5 * (out[f"{name}_mean"] + out[f"{name}_instance"])
    out["loss"] = loss
    return out


def build_model_file(backend: Any, bank: Any, config: TrainConfig, meta: dict[str, Any]) -> Any:
    """The :class:`~lightproto.modelfile.ModelFile` of a trained backend and bank."""
    from .detector import DetectorOptions
    from .modelfile import ModelFile

    inference = dataclasses.asdict(DetectorOptions())
    if not backend.has_foreground:
        inference["similarity_threshold"] = 0.8  # the paper's optimum without a foreground head
    inference.update(config.inference)
    # None is stored only where it differs from the option's default (cross_category_iou=None: off).
    defaults = dataclasses.asdict(DetectorOptions())
    inference = {k: v for k, v in inference.items() if v is not None or defaults.get(k) is not None}
    return ModelFile(
        backend_name=backend.name,
        backend_config=backend.config,
        state_dict=backend.state_dict(),
        categories=list(bank.categories),
        prototypes=bank.to_state(),
        inference=inference,
        meta={"train_config": config.to_dict(), **meta},
    )


def _open_datasets(specs: Sequence[str]) -> list[Any]:
    from .data import NOCSDataset

    out = []
    for spec in specs:
        root, split = parse_dataset_spec(spec)
        ds = NOCSDataset(root, split=split)
        if len(ds) == 0:
            raise InputError(f"data {spec!r} holds no images")
        out.append(ds)
    return out


def train(
    config: TrainConfig,
    out_dir: str | os.PathLike[str],
    resume: bool = False,
    progress: bool = True,
    stop_at: int | None = None,
) -> Path:
    """Train a model; returns the path of the written model file (``out_dir/model.pt``).

    Args:
        config: the run's configuration.
        out_dir: output folder (created).
        resume: continue from ``out_dir/checkpoint.pt`` (written by a run of the same
            configuration; the schedule is that of ``config.iterations``).
        progress: show a progress bar.
        stop_at: stop after this iteration (checkpoint and model file written), so that a
            long schedule can run in pieces with ``resume``; None = run to the end.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    threads_before = torch.get_num_threads()
    try:
        # The caller's random state and thread count are restored afterwards (a library
        # call must not change process-wide state); the run itself is seeded.
        with seeded(config.seed):
            if config.threads is not None:
                torch.set_num_threads(config.threads)
            return _train(config, out, resume, progress, stop_at)
    finally:
        if torch.get_num_threads() != threads_before:
            torch.set_num_threads(threads_before)


def _train(config: TrainConfig, out: Path, resume: bool, progress: bool, stop_at: int | None) -> Path:
    """The work of :func:`train`, inside its seeded context."""
    from tqdm import tqdm

    from .data.augment import PhotometricAugment
    from .features import build_backend
    from .modelfile import save_model_file
    from .prototypes import PrototypeBank

    datasets = _open_datasets(config.data)
    if config.init_from is not None:
        backend, bank = _initial_model(config.init_from)
    else:
        backend = build_backend(config.backend, config.backend_config)
        bank = PrototypeBank.default(feature_dim=backend.feature_dim, seed=config.seed, n_vertices=config.n_vertices)
    vertex_features = nn.Parameter(torch.from_numpy(np.asarray(bank.features, dtype=np.float32).copy()))
    valid = torch.from_numpy(np.asarray(bank.valid).copy())
    prototype_vertices = torch.from_numpy(np.asarray(bank.vertices_padded, dtype=np.float32).copy())
    optimizer = torch.optim.AdamW(_param_groups(backend, vertex_features, config.weight_decay), lr=config.lr)
    start, wall_before = 0, 0.0
    ckpt_path = out / "checkpoint.pt"
    if resume:
        start, wall_before = _load_checkpoint(ckpt_path, config, backend, vertex_features, optimizer)
        log.info("resumed at iteration %d", start)
    backend.train()
    augment = PhotometricAugment() if config.augment else None
    data = AnnotatedImages(datasets, bank, backend.input_size, backend.stride, augment, config.seed)
    end = config.iterations if stop_at is None else min(int(stop_at), config.iterations)
    remaining = end - start
    if remaining <= 0:
        log.info("nothing to do: checkpoint is at iteration %d of %d", start, config.iterations)
    sampler = MixSampler([len(d) for d in datasets], config.weights, config.seed, start * config.batch_size,
                         max(remaining, 0) * config.batch_size)
    loader = torch.utils.data.DataLoader(
        data, batch_size=config.batch_size, sampler=sampler, num_workers=config.workers, collate_fn=_collate,
        persistent_workers=False, prefetch_factor=4 if config.workers > 0 else None,
    )
    log_path = out / "train.jsonl"
    t0 = time.perf_counter()
    it = start
    bar = tqdm(total=config.iterations, initial=start, disable=not progress, desc="train", unit="it")
    with open(log_path, "a", encoding="utf-8") as logf:
        for batch in loader:
            lr = lr_at(it, config.lr, config.eta_min, config.warmup, config.iterations, config.schedule)
            for g in optimizer.param_groups:
                g["lr"] = lr
            rng = np.random.default_rng([config.seed, 13, it])
            losses = compute_losses(backend, vertex_features, valid, batch, config, rng, prototype_vertices)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            optimizer.step()
            it += 1
            elapsed = time.perf_counter() - t0
            if it % config.log_every == 0 or it == end:
                rec = {"iteration": it, "lr": lr, "wall_s": round(wall_before + elapsed, 2),
                       **{k: round(float(v.detach()), 5) for k, v in losses.items()}}
                logf.write(json.dumps(rec) + "\n")
                logf.flush()
                bar.set_postfix(loss=f"{float(losses['loss'].detach()):.3f}", lr=f"{lr:.1e}")
            bar.update(1)
            if it % config.checkpoint_every == 0 or it == end:
                _save_checkpoint(ckpt_path, backend, vertex_features, optimizer, it, wall_before + elapsed, config)
            if config.val_data and config.val_every and it % config.val_every == 0 and it < config.iterations:
                _validate(backend, bank, vertex_features, config, it, logf)
    bar.close()
    wall = wall_before + (time.perf_counter() - t0)
    trained = bank.with_features(torch.nn.functional.normalize(vertex_features.detach(), dim=-1).numpy())
    backend.eval()
    if config.val_data:
        with open(log_path, "a", encoding="utf-8") as logf:
            _validate(backend, bank, vertex_features, config, it, logf)
    meta = {"iterations": it, "wall_s": round(wall, 1), "torch": str(torch.__version__)}
    model_path = out / "model.pt"
    save_model_file(model_path, build_model_file(backend, trained, config, meta))
    return model_path


def _initial_model(path: str) -> tuple[Any, Any]:
    """Backend and prototype bank of a model file, to start training from (fine-tuning).

    The model's own backend configuration and prototypes are used (``config.backend``,
    ``backend_config`` and ``n_vertices`` are ignored); the optimiser starts afresh.
    """
    from .detector import Detector

    detector = Detector.load(path)  # the one place that rebuilds a model file's backend and bank
    return detector.backend, detector.bank


#: The entries of a checkpoint written by :func:`_save_checkpoint`.
_CHECKPOINT_KEYS = ("backend", "vertex_features", "optimizer", "iteration", "wall_s", "config")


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
    now = json.loads(json.dumps(config.to_dict()))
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
            before = json.loads(json.dumps(default))
        if before != value:
            out.append(f"{name} {json.dumps(before)} in the checkpoint, {json.dumps(value)} now")
    return out


def _load_checkpoint(
    path: Path, config: TrainConfig, backend: Any, vertex_features: nn.Parameter, optimizer: Any
) -> tuple[int, float]:
    """Restore a run from ``path`` into the given objects; returns (iteration, wall seconds before).

    Raises:
        InputError: if the checkpoint does not exist or was written by a run of another
            configuration (apart from :data:`RESUMABLE_CHANGES`).
        ModelError: if it is not a readable checkpoint of this model (empty, truncated,
            refused by the weights-only unpickler, or of another architecture or vertex count).
    """
    from .errors import ModelError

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


def _save_checkpoint(
    path: Path, backend: Any, vf: nn.Parameter, opt: Any, it: int, wall: float, config: TrainConfig
) -> None:
    payload = {
        "backend": backend.state_dict(),
        "vertex_features": vf.detach().clone(),
        "optimizer": opt.state_dict(),
        "iteration": it,
        "wall_s": wall,
        "config": json.dumps(config.to_dict()),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def _validate(backend: Any, bank: Any, vf: nn.Parameter, config: TrainConfig, it: int, logf: Any) -> dict[str, Any]:
    """Quick validation on the first ``val_images`` images (UniDP, scale-agnostic 6-class mean).

    A young model's matches are less similar to their vertices than a converged one's, so
    a fixed t2 (the paper's 0.7) reports 0 for most of a run. This re-matches the same
    features at every threshold of :data:`VAL_THRESHOLDS` and logs the metrics at the best
    one for 10deg0.5d, with that threshold as ``t2`` (what ``lightproto calibrate`` would
    pick on these images), and 10deg0.5d at every threshold as ``by_t2``. The other
    inference options come from ``config.inference`` (except ``threads``: training owns them).
    """
    from .data import NOCSDataset
    from .detector import Detector, DetectorOptions
    from .evaluation import calibrate_similarity

    was_training = backend.training
    backend.eval()
    try:
        trained = bank.with_features(torch.nn.functional.normalize(vf.detach(), dim=-1).numpy())
        known = set(DetectorOptions.field_names()) - {"threads"}
        det = Detector(backend, trained, DetectorOptions(**{k: v for k, v in config.inference.items() if k in known}))
        root, split = parse_dataset_spec(config.val_data or "")
        best, table = calibrate_similarity(det, NOCSDataset(root, split=split), VAL_THRESHOLDS,
                                           limit=config.val_images, progress=False)
        metrics = {k: table[best][k] for k in ("NIoU25", "NIoU50", "10deg0.5d")}
        by_t2 = {str(t): row["10deg0.5d"] for t, row in table.items()}
        rec: dict[str, Any] = {"iteration": it, "val": {"t2": best, **metrics, "by_t2": by_t2}}
        logf.write(json.dumps(rec) + "\n")
        logf.flush()
        log.info("validation at %d: %s", it, rec["val"])
        return rec["val"]
    finally:
        backend.train(was_training)
