"""Training: ground-truth poses -> prototype annotations -> contrastive + dice losses -> model file.

One iteration (shared/PAPER_NOTES.md C):

1. a batch of images is drawn from one or more NOCS-format datasets with a mixing ratio
   (the paper: 25 % real, 75 % synthetic), photometrically augmented (C.6) and resized
   to the backend's input size;
2. the rasterizer (:mod:`lightproto.rasterize`) projects every annotated object's mean
   prototype (scaled by its metric scale) and instance prototype (stretched to its box)
   with the ground-truth pose, using the paper's occlusion rule (C.1): per vertex, where
   it lands on the feature map and whether it is visible; per cell, the union silhouette;
3. the backend's mean and instance maps are sampled at the visible vertices and pulled
   towards those vertices' features by the vMF contrastive loss (C.2, kappa = 1/0.07,
   negatives: every other vertex of every category); the foreground maps are fitted to the
   silhouettes by the dice loss (C.3); vertex features learn by back-propagation;
4. AdamW (weight decay 0.05 on weights and vertex features), linear warm-up then cosine
   from ``lr`` to ``eta_min`` (C.4).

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
from .geometry import align_rotation_y
from .losses import KAPPA, dice_loss, sample_at_cells, vertex_contrastive_loss
from .types import SYMMETRIC_CATEGORIES, Camera

if TYPE_CHECKING:  # pragma: no cover
    from .features import FeatureBackend

__all__ = [
    "TrainConfig",
    "AnnotatedImages",
    "MixSampler",
    "annotate",
    "Annotation",
    "lr_at",
    "train",
    "build_model_file",
]

log = logging.getLogger(__name__)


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
        max_vertices_per_object: visible vertices sampled per object and branch (bounds
            memory; None = all).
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
    max_vertices_per_object: int | None = 256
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
        if self.max_vertices_per_object is not None:
            check_range("max_vertices_per_object", self.max_vertices_per_object, 1, None, integer=True)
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


def lr_at(iteration: int, lr: float, eta_min: float, warmup: int, total: int) -> float:
    """Learning rate at an iteration: linear warm-up from 0, then cosine to ``eta_min``.

    The official schedule (PAPER_NOTES C.4): ``lr * it / warmup`` for ``it < warmup``, then
    ``eta_min + (lr - eta_min) (1 + cos(pi (it - warmup) / (total - warmup))) / 2``.

    Example:
        >>> lr_at(0, 1e-4, 1e-7, 500, 1000), lr_at(500, 1e-4, 1e-7, 500, 1000)
        (0.0, 0.0001)
        >>> round(lr_at(1000, 1e-4, 1e-7, 500, 1000), 12)
        1e-07
    """
    if iteration < warmup:
        return lr * iteration / warmup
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
class Annotation:
    """Prototype annotations of one training image (both branches).

    Attributes:
        image: (H, W, 3) uint8 RGB at the backend's input size.
        category_ids: (M,) int64 0-based categories of the annotated objects.
        mean_cells, instance_cells: (M, V, 2) float32 map coordinates (x, y) of every vertex.
        mean_visible, instance_visible: (M, V) bool visibility by the paper's rule.
        mean_fg, instance_fg: (h, w) float32 union silhouettes of the two prototype renders.
    """

    image: np.ndarray
    category_ids: np.ndarray
    mean_cells: np.ndarray
    mean_visible: np.ndarray
    instance_cells: np.ndarray
    instance_visible: np.ndarray
    mean_fg: np.ndarray
    instance_fg: np.ndarray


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
        return Annotation(img, np.zeros(0, np.int64), z2, zb, z2, zb, zf, zf)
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
        (decay if p.ndim > 1 else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def _branch_rows(
    feats: torch.Tensor, cells: np.ndarray, visible: np.ndarray, cats: np.ndarray, limit: int | None,
    rng: np.random.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sampled features, categories and vertex ids of one image's visible vertices."""
    rows_f, rows_c, rows_v = [], [], []
    for o in range(len(cats)):
        vid = np.flatnonzero(visible[o])
        if vid.size == 0:
            continue
        if limit is not None and vid.size > limit:
            vid = np.sort(rng.choice(vid, size=limit, replace=False))
        rows_f.append(sample_at_cells(feats, torch.from_numpy(cells[o, vid])))
        rows_c.append(torch.full((vid.size,), int(cats[o]), dtype=torch.int64))
        rows_v.append(torch.from_numpy(vid.astype(np.int64)))
    if not rows_f:
        D = feats.shape[0]
        return feats.new_zeros((0, D)), torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=torch.int64)
    return torch.cat(rows_f), torch.cat(rows_c), torch.cat(rows_v)


def compute_losses(
    backend: Any, vertex_features: nn.Parameter, valid: torch.Tensor, batch: Sequence[Annotation],
    config: TrainConfig, rng: np.random.Generator,
) -> dict[str, torch.Tensor]:
    """Forward a batch and return its losses (``loss`` is the total to minimise)."""
    images = torch.from_numpy(np.stack([a.image for a in batch]))
    fm = backend(images)
    out: dict[str, torch.Tensor] = {}
    for branch, maps in (("mean", fm.mean), ("instance", fm.instance)):
        fs, cs, vs = [], [], []
        for b, a in enumerate(batch):
            cells = a.mean_cells if branch == "mean" else a.instance_cells
            vis = a.mean_visible if branch == "mean" else a.instance_visible
            f, c, v = _branch_rows(maps[b], cells, vis, a.category_ids, config.max_vertices_per_object, rng)
            fs.append(f)
            cs.append(c)
            vs.append(v)
        out[f"contrast_{branch}"] = vertex_contrastive_loss(
            torch.cat(fs), torch.cat(cs), torch.cat(vs), vertex_features, valid, config.kappa
        )
    loss = 0.5 * (out["contrast_mean"] + out["contrast_instance"])
    if fm.fg_mean is not None and fm.fg_instance is not None and config.mask_weight > 0:
        gm = torch.from_numpy(np.stack([a.mean_fg for a in batch]))
        gi = torch.from_numpy(np.stack([a.instance_fg for a in batch]))
        out["dice_mean"] = dice_loss(fm.fg_mean, gm)
        out["dice_instance"] = dice_loss(fm.fg_instance, gi)
        loss = loss + config.mask_weight * 0.5 * (out["dice_mean"] + out["dice_instance"])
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
    from tqdm import tqdm

    from .data.augment import PhotometricAugment
    from .features import build_backend
    from .modelfile import save_model_file
    from .prototypes import PrototypeBank

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    datasets = _open_datasets(config.data)
    if config.init_from is not None:
        backend, bank = _initial_model(config.init_from)
    else:
        backend = build_backend(config.backend, config.backend_config)
        bank = PrototypeBank.default(feature_dim=backend.feature_dim, seed=config.seed, n_vertices=config.n_vertices)
    vertex_features = nn.Parameter(torch.from_numpy(np.asarray(bank.features, dtype=np.float32).copy()))
    valid = torch.from_numpy(np.asarray(bank.valid).copy())
    optimizer = torch.optim.AdamW(_param_groups(backend, vertex_features, config.weight_decay), lr=config.lr)
    start, wall_before = 0, 0.0
    ckpt_path = out / "checkpoint.pt"
    if resume:
        if not ckpt_path.is_file():
            raise InputError(f"resume needs {str(ckpt_path)!r}, which does not exist")
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        backend.load_state_dict(ck["backend"])
        with torch.no_grad():
            vertex_features.copy_(ck["vertex_features"])
        optimizer.load_state_dict(ck["optimizer"])
        start, wall_before = int(ck["iteration"]), float(ck.get("wall_s", 0.0))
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
            lr = lr_at(it, config.lr, config.eta_min, config.warmup, config.iterations)
            for g in optimizer.param_groups:
                g["lr"] = lr
            rng = np.random.default_rng([config.seed, 13, it])
            losses = compute_losses(backend, vertex_features, valid, batch, config, rng)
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
