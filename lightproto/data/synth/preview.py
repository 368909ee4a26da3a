"""Contact sheets of SynthNOCS scenes: image with GT boxes | instance mask | NOCS map."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from ..._io import atomic_path
from ...errors import DataError, InputError
from ...geometry import box_corners, project_camera_points
from ...validation import check_range
from .config import SynthConfig
from .generator import BACKGROUND_ID, SynthScene, render_scene

__all__ = ["contact_sheet", "preview", "colorize_instances", "nocs_to_rgb"]

#: Box edges as pairs of :func:`lightproto.geometry.box_corners` indices.
_BOX_EDGES = ((0, 1), (0, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 7), (6, 7), (0, 4), (1, 5), (2, 6), (3, 7))


def colorize_instances(instance_map: NDArray[np.uint8], labelled_ids: Sequence[int] = ()) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB view of an instance map: a hue per labelled id, grey for others, black background.

    Example:
        >>> m = np.array([[255, 1, 2]], np.uint8)
        >>> colorize_instances(m, [1])[0, 0].tolist(), colorize_instances(m, [1])[0, 2].tolist()
        ([0, 0, 0], [110, 110, 110])
    """
    lut = np.full((256, 3), 110, np.uint8)
    lut[BACKGROUND_ID] = 0
    for i in labelled_ids:
        h = (int(i) * 0.618033988749895) % 1.0
        hsv = np.array([[[int(h * 180), 200, 255]]], np.uint8)
        lut[int(i)] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
    return lut[instance_map]


def nocs_to_rgb(nocs: NDArray[np.floating]) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB of NOCS coordinates (NOCS - 0.5 in, colour = NOCS), black where NaN.

    Example:
        >>> nocs_to_rgb(np.array([[[0.5, 0.0, -0.5], [np.nan, 0, 0]]])).tolist()
        [[[255, 128, 0], [0, 0, 0]]]
    """
    a = np.asarray(nocs, dtype=np.float64)
    bg = np.isnan(a).any(axis=-1)
    out = np.rint(np.clip(np.nan_to_num(a) + 0.5, 0.0, 1.0) * 255.0).astype(np.uint8)
    out[bg] = 0
    return out


def _draw_boxes(image: NDArray[np.uint8], scene: SynthScene) -> NDArray[np.uint8]:
    img = image.copy()
    K = scene.camera.K
    for inst in scene.targets:
        pts = box_corners(inst.size * inst.scale) @ inst.rotation.T + inst.translation
        uv, front = project_camera_points(pts, K)
        if not front.all():  # a box reaching behind the camera is not drawn
            continue
        h = (inst.instance_id * 0.618033988749895) % 1.0
        col = cv2.cvtColor(np.array([[[int(h * 180), 220, 255]]], np.uint8), cv2.COLOR_HSV2RGB)[0, 0]
        q = np.rint(uv * 4).astype(np.int64)
        for a, b in _BOX_EDGES:
            cv2.line(
                img,
                tuple(int(x) for x in q[a]),
                tuple(int(x) for x in q[b]),
                tuple(int(c) for c in col),
                1,
                cv2.LINE_AA,
                2,
            )
    return img


def contact_sheet(scenes: Sequence[SynthScene], thumb_width: int = 320, columns: int = 1) -> NDArray[np.uint8]:
    """A (rows * h, columns * 3 * w, 3) uint8 RGB grid: per scene image + GT boxes | mask | NOCS map.

    Args:
        scenes: the scenes, in row-major order.
        thumb_width: width of each panel in pixels (the height keeps the aspect ratio).
        columns: scenes per row.
    """
    if not scenes:
        raise InputError("scenes must hold at least one SynthScene, got none")
    check_range("thumb_width", thumb_width, 16, 4096, integer=True)
    check_range("columns", columns, 1, 64, integer=True)
    H, W = scenes[0].image.shape[:2]
    tw = int(thumb_width)
    th = max(1, round(tw * H / W))
    rows = -(-len(scenes) // columns)
    sheet = np.full((rows * th, columns * 3 * tw, 3), 255, np.uint8)
    for k, s in enumerate(scenes):
        panels = [
            _draw_boxes(s.image, s),
            colorize_instances(s.instance_map, [i.instance_id for i in s.targets]),
            nocs_to_rgb(s.nocs),
        ]
        r, c = divmod(k, columns)
        for j, p in enumerate(panels):
            interp = cv2.INTER_AREA if j == 0 else cv2.INTER_NEAREST
            thumb = cv2.resize(p, (tw, th), interpolation=interp)
            x0 = (c * 3 + j) * tw
            sheet[r * th : (r + 1) * th, x0 : x0 + tw] = thumb
        sheet[r * th : (r + 1) * th, c * 3 * tw : c * 3 * tw + 1] = 255
    return sheet


def preview(
    path: str | os.PathLike[str],
    config: SynthConfig | None = None,
    split: str = "train",
    seed: int = 0,
    count: int = 8,
    start: int = 0,
    thumb_width: int = 320,
    columns: int = 1,
) -> Path:
    """Render images ``start .. start + count - 1`` of a split and write their contact sheet as PNG.

    The scenes are those :func:`lightproto.data.synth.generate` writes for the same
    arguments (rendering is deterministic).

    Returns:
        The path written.

    Raises:
        InputError: for bad arguments; DataError if the file cannot be written.
    """
    check_range("count", count, 1, 256, integer=True)
    check_range("start", start, 0, None, integer=True)
    cfg = SynthConfig() if config is None else config
    scenes = [render_scene(cfg, split, i, seed) for i in range(int(start), int(start) + int(count))]
    sheet = contact_sheet(scenes, thumb_width, columns)
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise InputError(f"path must end in .png, got {str(out)!r}")
    with atomic_path(out) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(sheet[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            raise DataError(f"{out}: cv2.imwrite failed")
    return out
