"""Tiny untrained model files for tests and benchmarks of the loading and detection plumbing.

The weights are random (seeded), so the detections are meaningless; what the files pin is
everything around them: the file format, the option handling, the input sizes, the CLI.
Torch is imported (by the backend) only when a model is written, so ``lightproto.testing`` stays
importable without it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..validation import check_range

__all__ = ["write_tiny_model", "tiny_train_config", "TINY_TRAIN_BACKEND"]

#: The tiny ``conv`` backend that the training tests train (a few milliseconds per step).
TINY_TRAIN_BACKEND: dict[str, Any] = {"preset": "tiny", "input_size": [128, 160]}


def write_tiny_model(
    path: str | os.PathLike[str],
    input_size: tuple[int, int] = (96, 128),
    n_vertices: int = 300,
    seed: int = 0,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write an untrained ``conv`` ``tiny`` model with the default six-category prototype bank.

    The backend draws its weights from its own ``seed`` option (torch's global random
    state is left as it was) and the bank its vertex features from ``seed``, so the file
    is the same for the same arguments.

    Args:
        path: the ``.pt`` file to write (its folder must exist).
        input_size: (height, width) the backend resizes images to, pixels.
        n_vertices: approximate prototype vertices per category (see ``PrototypeBank.from_sizes``).
        seed: seed of the backend weights and the prototype features.
        meta: extra entries of the file's ``meta`` block.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        InputError: on a non-positive size, vertex count or a negative seed.

    Example:
        >>> import tempfile
        >>> from lightproto.detector import Detector
        >>> p = write_tiny_model(Path(tempfile.mkdtemp()) / "m.pt", input_size=(64, 80), n_vertices=120)
        >>> Detector.load(p).categories[:2]
        ('bottle', 'bowl')
    """
    from ..features import build_backend
    from ..modelfile import save_model_file
    from ..prototypes import PrototypeBank
    from ..training import TrainConfig, build_model_file

    h, w = input_size
    check_range("input_size[0]", h, 1, None, integer=True)
    check_range("input_size[1]", w, 1, None, integer=True)
    check_range("n_vertices", n_vertices, 1, None, integer=True)
    check_range("seed", seed, 0, None, integer=True)
    backend = build_backend("conv", {"preset": "tiny", "input_size": [int(h), int(w)], "seed": int(seed)})
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, seed=int(seed), n_vertices=int(n_vertices))
    out = Path(path)
    save_model_file(out, build_model_file(backend, bank, TrainConfig(data=("unused",)), dict(meta or {})))
    return out


def tiny_train_config(root: str | os.PathLike[str], **overrides: Any) -> Any:
    """A 3-iteration :class:`~lightproto.training.TrainConfig` on ``root`` with the tiny backend.

    Batch 2, 200 vertices per prototype, no data workers, a log line every iteration and a
    checkpoint every 2, seed 3; ``overrides`` replace any field.

    Args:
        root: a NOCS-format training folder (e.g. one written by
            :func:`lightproto.testing.datasets.write_cuboid_dataset`).
        **overrides: :class:`~lightproto.training.TrainConfig` fields.

    Returns:
        The :class:`~lightproto.training.TrainConfig`.
    """
    from ..training import TrainConfig

    base: dict[str, Any] = dict(
        data=(str(root),), backend="conv", backend_config=dict(TINY_TRAIN_BACKEND), iterations=3, batch_size=2,
        lr=1e-3, warmup=1, n_vertices=200, workers=0, log_every=1, checkpoint_every=2, seed=3,
    )
    base.update(overrides)
    return TrainConfig(**base)
