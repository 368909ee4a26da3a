"""Shared test and benchmark helpers: seeded synthetic scenes with known answers.

Nothing here is needed at run time; the module exists so that tests, benchmarks and
examples build their data the same way (numpy and scipy only, no torch).
"""

from __future__ import annotations

from .scenes import (
    CorrespondenceScene,
    MatchResult,
    SceneInstance,
    SceneOptions,
    box_prototype,
    make_scene,
    match_poses,
    residuals_at_truth,
)

__all__ = [
    "CorrespondenceScene",
    "MatchResult",
    "SceneInstance",
    "SceneOptions",
    "box_prototype",
    "make_scene",
    "match_poses",
    "residuals_at_truth",
]
