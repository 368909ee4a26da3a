"""The configuration of a training run, validated when it is built."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

import torch

from ..errors import InputError
from ..validation import check_choice, check_count, check_range
from .losses import KAPPA
from .schedule import SCHEDULES

__all__ = ["TARGETS", "RESUMABLE_CHANGES", "TrainConfig", "check_device"]

#: Accepted values of ``TrainConfig.targets``.
TARGETS: tuple[str, ...] = ("vertices", "cells-hard", "cells-soft")
#: ``TrainConfig`` fields a resumed run may change: they do not change what is trained. ``device`` and
#: ``amp`` are among them so that a run can continue on another machine (a GPU run on a CPU, or back).
RESUMABLE_CHANGES: frozenset[str] = frozenset(
    {"threads", "workers", "log_every", "checkpoint_every", "val_data", "val_every", "val_images", "inference",
     "device", "amp", "max_wall_s"}
)
#: The device names ``TrainConfig.device`` accepts: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
_DEVICE_FORMAT = re.compile(r"cpu|cuda(:[0-9]+)?")


def check_device(name: str, value: Any) -> torch.device:
    """The torch device named ``value``, checked against what this process can use.

    Args:
        name: the argument's name, used in error messages.
        value: ``"cpu"``, ``"cuda"`` (the current CUDA device) or ``"cuda:N"``.

    Returns:
        The :class:`torch.device`.

    Raises:
        InputError: for another name, for CUDA when ``torch.cuda.is_available()`` is False,
            or for a CUDA index this process does not see.

    Example:
        >>> check_device("device", "cpu")
        device(type='cpu')
    """
    if not isinstance(value, str) or not _DEVICE_FORMAT.fullmatch(value):
        raise InputError(f"{name} must be 'cpu', 'cuda' or 'cuda:N', got {value!r}")
    device = torch.device(value)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(f"{name} must be 'cpu' here: torch.cuda.is_available() is False, got {value!r}")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise InputError(f"{name} must be a CUDA device in [0, {count}), got {value!r}")
    return device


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
        pretrained_lr_scale: factor on the learning rate of the trainable parameters that
            start from pretrained weights (the backend's ``pretrained_parameters``: a
            ``mobilenet`` trunk's ``finetune_blocks``), in (0, 1]; 1 trains them like the rest.
            Discriminative fine-tuning: a decoder trained from scratch wants steps that would
            wash out what the trunk learnt from real photos.
        kappa: logit scale of the contrastive loss.
        mask_weight: weight of the dice loss (paper 1.0).
        fg_bce_weight: weight of a per-cell binary cross-entropy on the foreground maps, beside
            the dice loss (0 = the paper's dice only). Needed when the data holds images without
            objects (``lightproto synth --negatives``): on those the dice gradient vanishes
            (:func:`~lightproto.training.losses.foreground_bce_loss`).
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
        device: where the step runs (:func:`check_device`): ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
            The backend, the vertex features, the batches and the losses live there; checkpoints
            and the model file hold CPU tensors whatever it is, so a run resumes or loads anywhere.
        amp: run the backend's forward pass under bfloat16 autocast (meant for CUDA; bfloat16
            needs no loss scaling). The losses are computed in float32 on its float32-cast maps.
        max_wall_s: stop once the run's training wall time (all pieces) reaches this many
            seconds, writing the checkpoint and the model file as at ``stop_at``; None = no
            limit. The schedule stays planned for ``iterations``, so a run stopped this way
            has not annealed: it is a deadline's safety net, not a way to plan a run.
        init_from: a model file or a shipped model's name (such as "default") whose backend
            weights and vertex features start the training (fine-tuning on your own data); its
            backend configuration and prototypes replace ``backend``, ``backend_config`` and
            ``n_vertices``.
        init_trainable: with ``init_from``, fields of the model's backend configuration to
            change that decide only which of its parameters train, not its architecture: the
            backend's ``trainable_fields`` (``mobilenet``: ``finetune_blocks``), e.g.
            ``{"finetune_blocks": 6}`` to fine-tune the trunk's last six entries of a model
            trained with a frozen trunk. Any other key is an ``InputError``.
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
    pretrained_lr_scale: float = 1.0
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
    init_trainable: dict[str, Any] = field(default_factory=dict)
    device: str = "cpu"
    amp: bool = False
    max_wall_s: float | None = None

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
        check_range("pretrained_lr_scale", self.pretrained_lr_scale, 0.0, 1.0, low_open=True)
        check_range("kappa", self.kappa, 0.0, None, low_open=True)
        check_range("mask_weight", self.mask_weight, 0.0, None)
        check_range("fg_bce_weight", self.fg_bce_weight, 0.0, None)
        check_count("max_vertices_per_object", self.max_vertices_per_object, optional=True)
        check_choice("targets", self.targets, TARGETS)
        check_range("soft_sigma", self.soft_sigma, 0.0, None, low_open=True)
        check_count("max_cells_per_object", self.max_cells_per_object, optional=True)
        check_choice("schedule", self.schedule, SCHEDULES)
        check_range("n_vertices", self.n_vertices, 24, None, integer=True)
        check_range("seed", self.seed, 0, 2**31 - 1, integer=True)
        check_count("threads", self.threads, optional=True)
        check_range("workers", self.workers, 0, None, integer=True)
        check_range("log_every", self.log_every, 1, None, integer=True)
        check_range("checkpoint_every", self.checkpoint_every, 1, None, integer=True)
        check_range("val_every", self.val_every, 0, None, integer=True)
        check_range("val_images", self.val_images, 1, None, integer=True)
        check_device("device", self.device)
        if not isinstance(self.amp, bool):
            raise InputError(f"amp must be True or False, got {self.amp!r}")
        if self.max_wall_s is not None:
            check_range("max_wall_s", self.max_wall_s, 0.0, None, low_open=True)
        if not isinstance(self.init_trainable, dict):
            raise InputError(f"init_trainable must be a dict, got {type(self.init_trainable).__name__}")
        if self.init_trainable and self.init_from is None:
            raise InputError("init_trainable needs init_from: it changes what trains in a model file's backend")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the fields."""
        d = dataclasses.asdict(self)
        d["data"] = list(self.data)
        d["weights"] = None if self.weights is None else list(self.weights)
        return d
