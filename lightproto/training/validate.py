"""Validation during training: detection metrics of the model being trained, on held-out images."""

from __future__ import annotations

import logging
from typing import Any

from torch import nn

from ..types import FeatureMaps
from .config import TrainConfig
from .data import parse_dataset_spec
from .objective import trained_bank

__all__ = ["VAL_THRESHOLDS", "validate"]

log = logging.getLogger(__name__)

#: Similarity thresholds t2 tried by the in-training validation.
VAL_THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


class _HostMaps(nn.Module):
    """A backend whose feature maps come back on the CPU, where the detector matches and solves.

    The backend itself runs where it is (validation during a GPU run computes its features on
    the GPU); the wrapper exposes what :class:`~lightproto.detector.Detector` reads of a backend.
    """

    def __init__(self, backend: Any) -> None:
        super().__init__()
        self.backend = backend
        self.input_size = backend.input_size
        self.feature_dim = backend.feature_dim
        self.stride = backend.stride
        self.has_foreground = backend.has_foreground

    def forward(self, images: Any) -> FeatureMaps:
        """The backend's maps of ``images``, copied to the CPU."""
        fm = self.backend(images)
        return FeatureMaps(fm.mean.cpu(), fm.instance.cpu(), None if fm.fg_mean is None else fm.fg_mean.cpu(),
                           None if fm.fg_instance is None else fm.fg_instance.cpu(), fm.stride)


def validate(backend: Any, bank: Any, vf: nn.Parameter, config: TrainConfig, it: int) -> dict[str, Any]:
    """Quick validation on the first ``val_images`` images (UniDP, scale-agnostic 6-class mean).

    A young model's matches are less similar to their vertices than a converged one's, so
    a fixed t2 (the paper's 0.7) reports 0 for most of a run. This re-matches the same
    features at every threshold of :data:`VAL_THRESHOLDS` and reports the metrics at the best
    one for 10deg0.5d, with that threshold as ``t2`` (what ``lightproto calibrate`` would
    pick on these images), and 10deg0.5d at every threshold as ``by_t2``. The other
    inference options come from ``config.inference`` (except ``threads``: training owns them).

    The backend's forward pass runs on its own device; matching and solving run on the CPU.

    Args:
        backend: the feature backend being trained (its train/eval mode is restored).
        bank: the run's prototype bank (its features are replaced by ``vf``).
        vf: (C, V, D) learnt vertex features.
        config: the run's configuration (``val_data``, ``val_images``, ``inference``).
        it: the iteration, for the log line.

    Returns:
        ``{"t2", "NIoU25", "NIoU50", "10deg0.5d", "by_t2"}``, percentages.
    """
    from ..data import NOCSDataset
    from ..detector import Detector, DetectorOptions
    from ..evaluation import calibrate_similarity

    was_training = backend.training
    backend.eval()
    try:
        trained = trained_bank(bank, vf)
        known = set(DetectorOptions.field_names()) - {"threads"}
        options = DetectorOptions(**{k: v for k, v in config.inference.items() if k in known})
        det = Detector(_HostMaps(backend), trained, options)
        root, split = parse_dataset_spec(config.val_data or "")
        best, table = calibrate_similarity(det, NOCSDataset(root, split=split), VAL_THRESHOLDS,
                                           limit=config.val_images, progress=False)
        metrics = {k: table[best][k] for k in ("NIoU25", "NIoU50", "10deg0.5d")}
        by_t2 = {str(t): row["10deg0.5d"] for t, row in table.items()}
        val: dict[str, Any] = {"t2": best, **metrics, "by_t2": by_t2}
        log.info("validation at %d: %s", it, val)
        return val
    finally:
        backend.train(was_training)
