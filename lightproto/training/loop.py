"""The training loop: :func:`train` runs one planned schedule, with checkpoints, resume and a JSON-lines log.

Outputs in ``out_dir``: ``train.jsonl`` (one JSON line per logged iteration and
validation), ``checkpoint.pt`` (model, optimiser, schedule, iteration; for ``resume``)
every ``checkpoint_every`` iterations, and ``model.pt`` (a model file) at the end.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from .._scoped import SharedSetting
from ..errors import InputError
from ..features.base import seeded
from .checkpoint import load_checkpoint, save_checkpoint, to_host
from .config import TrainConfig
from .data import AnnotatedImages, MixSampler, collate, open_datasets
from .objective import compute_losses, trained_bank
from .schedule import lr_at
from .validate import validate

if TYPE_CHECKING:  # pragma: no cover
    from ..features import FeatureBackend

__all__ = ["train", "build_model_file", "param_groups", "torch_threads"]

log = logging.getLogger(__name__)

#: The thread count the calling thread asks :data:`_TORCH_THREADS` for (read when it applies the setting).
_requested_threads = threading.local()


def _apply_torch_threads() -> Callable[[], None]:
    """Set torch's intra-op thread count to the calling thread's request; returns what restores the found count."""
    found = torch.get_num_threads()
    torch.set_num_threads(_requested_threads.n)
    return lambda: torch.set_num_threads(found)


_TORCH_THREADS = SharedSetting(_apply_torch_threads)


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """A context in which torch runs on ``n`` intra-op threads, restoring the caller's count afterwards.

    torch's thread count is process-wide, so the change is a
    :class:`~lightproto._scoped.SharedSetting`: the first run to enter sets it and restores
    the host's count when it leaves, even when several runs overlap in threads of one
    process. A run that enters while another run's count is in force keeps that count (it
    changes speed, and the order of parallel float reductions, never what is trained); it
    logs a warning when the counts differ.

    Args:
        n: intra-op threads, >= 1; None leaves torch's setting alone.

    Example:
        >>> before = torch.get_num_threads()
        >>> with torch_threads(1):
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == before
        True
    """
    if n is None:
        yield
        return
    _requested_threads.n = int(n)
    with _TORCH_THREADS:
        if torch.get_num_threads() != n:
            log.warning("threads=%d asked, but another run in this process holds torch at %d threads",
                        n, torch.get_num_threads())
        yield


def _write_record(logf: IO[str], record: dict[str, Any]) -> None:
    """Append one JSON line to the run's log and flush it (the log is read while the run goes on)."""
    logf.write(json.dumps(record) + "\n")
    logf.flush()


def _log_validation(logf: IO[str], backend: Any, bank: Any, vf: nn.Parameter, config: TrainConfig, it: int) -> None:
    """Validate the model at iteration ``it`` (:func:`~lightproto.training.validate.validate`) and log its line."""
    _write_record(logf, {"iteration": it, "val": validate(backend, bank, vf, config, it)})


def param_groups(
    backend: FeatureBackend, vertex_features: nn.Parameter, weight_decay: float, pretrained_lr_scale: float = 1.0
) -> list[dict[str, Any]]:
    """AdamW groups: decay on conv / linear / attention weights and vertex features only (C.4).

    With ``pretrained_lr_scale`` other than 1, the backend's :meth:`pretrained_parameters` get
    groups of their own whose ``"lr_scale"`` multiplies the schedule's learning rate; every
    group carries an ``"lr_scale"`` (1 for the others).
    """
    pretrained = {id(p) for p in backend.pretrained_parameters()} if pretrained_lr_scale != 1.0 else set()
    decay: list[nn.Parameter] = [vertex_features]
    no_decay: list[nn.Parameter] = []
    decay_pre: list[nn.Parameter] = []
    no_decay_pre: list[nn.Parameter] = []
    for p in backend.trainable_parameters():
        if p.requires_grad:  # a frozen trunk gets no optimiser state, whatever the backend lists
            if id(p) in pretrained:
                (decay_pre if p.ndim > 1 else no_decay_pre).append(p)
            else:
                (decay if p.ndim > 1 else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay, "lr_scale": 1.0}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0, "lr_scale": 1.0})
    if decay_pre:
        groups.append({"params": decay_pre, "weight_decay": weight_decay, "lr_scale": pretrained_lr_scale})
    if no_decay_pre:
        groups.append({"params": no_decay_pre, "weight_decay": 0.0, "lr_scale": pretrained_lr_scale})
    return groups


def build_model_file(backend: Any, bank: Any, config: TrainConfig, meta: dict[str, Any]) -> Any:
    """The :class:`~lightproto.modelfile.ModelFile` of a trained backend and bank."""
    from ..detector import DetectorOptions
    from ..modelfile import ModelFile

    defaults = dataclasses.asdict(DetectorOptions())
    inference = dict(defaults)
    if not backend.has_foreground:
        inference["similarity_threshold"] = 0.8  # the paper's optimum without a foreground head
    inference.update(config.inference)
    # None is stored only where it differs from the option's default (cross_category_iou=None: off).
    inference = {k: v for k, v in inference.items() if v is not None or defaults.get(k) is not None}
    return ModelFile(
        backend_name=backend.name,
        backend_config=backend.config,
        state_dict=to_host(backend.state_dict()),  # a model trained on a GPU loads on any machine
        categories=list(bank.categories),
        prototypes=bank.to_state(),
        inference=inference,
        meta={"train_config": config.to_dict(), **meta},
    )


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

    The step runs on ``config.device``; the checkpoint and the model file hold CPU tensors
    whatever the device, and ``resume`` works across devices.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # A library call must not change process-wide state: the run is seeded inside a fork of
    # torch's random generator (and the CUDA device's, on CUDA), and its thread count holds only while it runs.
    device = torch.device(config.device)  # checked by TrainConfig
    fork_device = torch.random.fork_rng(devices=[device]) if device.type == "cuda" else contextlib.nullcontext()
    with fork_device, seeded(config.seed), torch_threads(config.threads):
        return _train(config, out, resume, progress, stop_at)


def _train(config: TrainConfig, out: Path, resume: bool, progress: bool, stop_at: int | None) -> Path:
    """The work of :func:`train`, inside its seeded, thread-scoped context."""
    from tqdm import tqdm

    from ..data.augment import PhotometricAugment
    from ..features import build_backend
    from ..modelfile import save_model_file
    from ..prototypes import PrototypeBank

    datasets = open_datasets(config.data)
    if config.init_from is not None:
        backend, bank = _initial_model(config.init_from, config.init_trainable)
    else:
        backend = build_backend(config.backend, config.backend_config)
        bank = PrototypeBank.default(feature_dim=backend.feature_dim, seed=config.seed, n_vertices=config.n_vertices)
    device = torch.device(config.device)
    backend.to(device)  # the whole backend, its frozen trunk and buffers included
    vertex_features = nn.Parameter(torch.from_numpy(np.asarray(bank.features, dtype=np.float32).copy()).to(device))
    valid = torch.from_numpy(np.asarray(bank.valid).copy()).to(device)
    prototype_vertices = torch.from_numpy(np.asarray(bank.vertices_padded, dtype=np.float32).copy()).to(device)
    optimizer = torch.optim.AdamW(
        param_groups(backend, vertex_features, config.weight_decay, config.pretrained_lr_scale), lr=config.lr
    )
    start, wall_before = 0, 0.0
    ckpt_path = out / "checkpoint.pt"
    if resume:
        start, wall_before = load_checkpoint(ckpt_path, config, backend, vertex_features, optimizer)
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
        data, batch_size=config.batch_size, sampler=sampler, num_workers=config.workers, collate_fn=collate,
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
                g["lr"] = lr * g.get("lr_scale", 1.0)  # checkpoints of earlier runs have no "lr_scale"
            rng = np.random.default_rng([config.seed, 13, it])
            losses = compute_losses(backend, vertex_features, valid, batch, config, rng, prototype_vertices)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            optimizer.step()
            it += 1
            elapsed = time.perf_counter() - t0
            out_of_time = config.max_wall_s is not None and wall_before + elapsed >= config.max_wall_s and it < end
            if it % config.log_every == 0 or it == end or out_of_time:
                rec = {"iteration": it, "lr": lr, "wall_s": round(wall_before + elapsed, 2),
                       **{k: round(float(v.detach()), 5) for k, v in losses.items()}}
                _write_record(logf, rec)
                bar.set_postfix(loss=f"{float(losses['loss'].detach()):.3f}", lr=f"{lr:.1e}")
            bar.update(1)
            if out_of_time:
                log.warning("max_wall_s=%g reached at iteration %d of %d: stopping before the schedule has annealed",
                            config.max_wall_s, it, config.iterations)
                _write_record(logf, {"iteration": it, "stopped": "max_wall_s"})
            if it % config.checkpoint_every == 0 or it == end or out_of_time:
                save_checkpoint(ckpt_path, backend, vertex_features, optimizer, it, wall_before + elapsed, config)
            if out_of_time:
                break
            if config.val_data and config.val_every and it % config.val_every == 0 and it < config.iterations:
                _log_validation(logf, backend, bank, vertex_features, config, it)
    bar.close()
    wall = wall_before + (time.perf_counter() - t0)
    trained = trained_bank(bank, vertex_features)
    backend.eval()
    if config.val_data:
        with open(log_path, "a", encoding="utf-8") as logf:
            _log_validation(logf, backend, bank, vertex_features, config, it)
    meta = {"iterations": it, "wall_s": round(wall, 1), "torch": str(torch.__version__)}
    model_path = out / "model.pt"
    save_model_file(model_path, build_model_file(backend, trained, config, meta))
    return model_path


def _initial_model(path: str, trainable: dict[str, Any] | None = None) -> tuple[Any, Any]:
    """Backend and prototype bank of a model file, to start training from (fine-tuning).

    The model's own backend configuration and prototypes are used (``config.backend``,
    ``backend_config`` and ``n_vertices`` are ignored); the optimiser starts afresh.
    ``trainable`` changes the backend's ``trainable_fields`` (which parameters train): the
    backend is rebuilt with them and given the model's weights, all of them (strict).

    Raises:
        InputError: if ``trainable`` names a field outside the backend's ``trainable_fields``.
    """
    from ..detector import Detector
    from ..features import build_backend

    detector = Detector.load(path)  # the one place that rebuilds a model file's backend and bank
    backend = detector.backend
    if trainable:
        allowed = tuple(type(backend).trainable_fields)
        extra = sorted(set(trainable) - set(allowed))
        if extra:
            raise InputError(
                f"init_trainable may only set {list(allowed)} for the {backend.name!r} backend "
                f"(fields that change what trains, not the architecture), got {extra}"
            )
        rebuilt = build_backend(backend.name, {**backend.config, **trainable})
        rebuilt.load_state_dict(backend.state_dict())
        backend = rebuilt
    return backend, detector.bank
