"""Training: ground-truth poses -> prototype annotations -> contrastive + dice losses -> model file.

One iteration (shared/PAPER_NOTES.md C):

1. a batch of images is drawn from one or more NOCS-format datasets with a mixing ratio
   (the paper: 25 % real, 75 % synthetic), photometrically augmented (C.6) and resized
   to the backend's input size (:mod:`~lightproto.training.data`);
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
   the silhouettes by the dice loss (C.3); vertex features learn by back-propagation
   (:mod:`~lightproto.training.objective`, :mod:`~lightproto.training.losses`);
4. AdamW (weight decay 0.05 on weights and vertex features; frozen parameters get no
   optimiser state), one planned schedule (:func:`lr_at`: a warm-up, then cosine from
   ``lr`` to ``eta_min`` at ``iterations``; C.4) that ``resume`` continues
   (:mod:`~lightproto.training.loop`, :mod:`~lightproto.training.schedule`,
   :mod:`~lightproto.training.checkpoint`).

Ground-truth rotations of y-symmetric categories are canonicalised with
:func:`~lightproto.geometry.align_rotation_y` (C.7) so that a symmetric object always
shows the same vertices from the same viewpoint.

Modules, one job each: ``config`` (:class:`TrainConfig`), ``schedule`` (:func:`lr_at`),
``data`` (datasets, mixing, batching, augmentation, per-image targets), ``losses`` (the
contrastive, dice and BCE losses), ``objective`` (a batch's total loss), ``checkpoint``
(save, and resume only into the same configuration), ``validate`` (metrics during
training) and ``loop`` (:func:`train`, the model file).
"""

from __future__ import annotations

from .config import RESUMABLE_CHANGES, TARGETS, TrainConfig
from .data import (
    AnnotatedImages,
    Annotation,
    CellTargets,
    MixSampler,
    annotate,
    canonical_rotations,
    parse_dataset_spec,
)
from .loop import build_model_file, train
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
from .objective import compute_losses
from .schedule import ONE_CYCLE_START, SCHEDULES, lr_at
from .validate import VAL_THRESHOLDS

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
    "canonical_rotations",
    "parse_dataset_spec",
    "TARGETS",
    "SCHEDULES",
    "RESUMABLE_CHANGES",
    "ONE_CYCLE_START",
    "VAL_THRESHOLDS",
    "KAPPA",
    "dice_loss",
    "foreground_bce_loss",
    "gather_bilinear",
    "gather_cells",
    "soft_contrastive_loss",
    "soft_vertex_targets",
    "vertex_contrastive_loss",
]
