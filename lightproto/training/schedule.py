"""The learning-rate schedule of a training run: one planned curve, a function of the iteration only."""

from __future__ import annotations

import math

from ..validation import check_choice

__all__ = ["SCHEDULES", "ONE_CYCLE_START", "lr_at"]

#: Accepted values of ``TrainConfig.schedule``.
SCHEDULES: tuple[str, ...] = ("cosine", "one-cycle")
#: Initial learning rate of the one-cycle ramp, as a fraction of the peak (PyTorch's OneCycleLR div_factor).
ONE_CYCLE_START = 1.0 / 25.0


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
    check_choice("schedule", schedule, SCHEDULES)
    if iteration < warmup:
        if schedule == "cosine":
            return lr * iteration / warmup
        start = lr * ONE_CYCLE_START
        return start + (lr - start) * 0.5 * (1.0 - math.cos(math.pi * iteration / warmup))
    span = max(total - warmup, 1)
    p = min(max(iteration - warmup, 0), span) / span
    return eta_min + (lr - eta_min) * 0.5 * (1.0 + math.cos(math.pi * p))
