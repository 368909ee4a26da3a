"""One SynthNOCS image in memory: deterministic streams, labelling rules and the scene record."""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...errors import InputError, describe
from ...types import CATEGORIES, F64, Camera
from ...validation import check_range
from .config import SPLIT_KEYS, SynthConfig
from .domain import library_for, photo_backdrop, photo_rng, randomize_layout
from .render import develop, render_layout
from .scene import sample_layout

__all__ = ["SynthInstance", "SynthScene", "scene_rng", "render_scene", "split_key", "BACKGROUND_ID"]

#: Instance-map value of background pixels (NOCS layout).
BACKGROUND_ID = 255
#: Split names: plain folder names, so ``OUT/<split>`` stays inside OUT (no "..", no separators).
_SPLIT_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")
#: A mug handle needs at least this many visible pixels to count as visible.
_HANDLE_MIN_PIXELS = 3


def split_key(split: str) -> int:
    """The integer that keys a split's random stream: fixed for train/val/test, else CRC-32 of the name.

    A split is also a folder under the dataset root, so it must be a plain name: letters,
    digits, ``_``, ``-`` and ``.``, not starting with ``.`` (``..`` would write outside it).

    Example:
        >>> split_key("train"), split_key("val"), split_key("test")
        (1, 2, 3)
    """
    if not isinstance(split, str) or not _SPLIT_NAME.fullmatch(split):
        raise InputError(
            "split must be a plain folder name (1-128 letters, digits, '_', '-' or '.', not starting with '.'), "
            f"got {split!r}"
        )
    if split in SPLIT_KEYS:
        return SPLIT_KEYS[split]
    return 1000 + zlib.crc32(split.encode("utf-8"))


def scene_rng(seed: int, split: str, index: int) -> np.random.Generator:
    """The generator of image ``index`` of ``split`` with ``seed``.

    It is seeded from ``numpy.random.SeedSequence([seed, split_key(split), index])``, so
    each image is an independent stream: it can be rendered alone, on any worker, and
    different splits never share a stream.

    Example:
        >>> int(scene_rng(0, "train", 5).integers(1000)) == int(scene_rng(0, "train", 5).integers(1000))
        True
    """
    check_range("seed", seed, 0, None, integer=True)
    check_range("index", index, 0, None, integer=True)
    return np.random.default_rng(np.random.SeedSequence([int(seed), split_key(split), int(index)]))


@dataclass(frozen=True, eq=False)
class SynthInstance:
    """One object of a scene's instance map: a target or a distractor.

    Attributes:
        instance_id: its value in the instance map (1..254).
        category: a name of ``CATEGORIES``, or None for a distractor.
        kind: the generator that made it (the category, or "box", "ball", ...).
        model_name: a unique name (a ``_meta.txt`` token).
        rotation: (3, 3) float64 object -> camera.
        translation: (3,) float64 metres, camera frame (the box centre).
        scale: metres, the metric box diagonal (NOCS -> metric).
        size: (3,) float64 normalised box extents (norm 1).
        visible_pixels: number of pixels where it is the front surface.
        handle_visible: for mugs, whether enough handle pixels are visible; True otherwise.
        labelled: whether it is a target written to ``_label.pkl``; False for
            distractors and for targets with fewer than ``min_visible_pixels`` pixels.
    """

    instance_id: int
    category: str | None
    kind: str
    model_name: str
    rotation: F64
    translation: F64
    scale: float
    size: F64
    visible_pixels: int
    handle_visible: bool
    labelled: bool

    @property
    def category_id(self) -> int:
        """0-based index into ``CATEGORIES``; -1 for a distractor."""
        return CATEGORIES.index(self.category) if self.category is not None else -1


@dataclass(frozen=True, eq=False)
class SynthScene:
    """A rendered SynthNOCS image with its exact ground truth.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        instance_map: (H, W) uint8: 255 background (and floor clutter), else the
            ``instance_id`` of the front object.
        nocs: (H, W, 3) float32 object coordinates (NOCS - 0.5, centred, unit diagonal)
            on the pixels of labelled targets, NaN elsewhere.
        depth: (H, W) float32 metres, camera-frame Z of every pixel.
        camera: the intrinsics (with width and height).
        instances: every object in the instance map, in instance-id order; targets
            with no visible pixel are left out.
        split, index, seed: where the scene comes from (``render_scene`` arguments).
    """

    image: NDArray[np.uint8]
    instance_map: NDArray[np.uint8]
    nocs: NDArray[np.float32]
    depth: NDArray[np.float32]
    camera: Camera
    instances: tuple[SynthInstance, ...]
    split: str
    index: int
    seed: int

    @property
    def targets(self) -> tuple[SynthInstance, ...]:
        """The labelled instances (the entries of ``_label.pkl``)."""
        return tuple(i for i in self.instances if i.labelled)

    @property
    def unlabelled(self) -> tuple[SynthInstance, ...]:
        """Distractors and too-small targets (class 0 in ``_meta.txt``)."""
        return tuple(i for i in self.instances if not i.labelled)


def _model_name(kind: str, split: str, seed: int, index: int, k: int) -> str:
    return f"synth_{kind}_{split}_s{seed}_i{index}_o{k}"


def _render_negative(cfg: SynthConfig, split: str, index: int, seed: int, rng: np.random.Generator) -> SynthScene:
    """An object-free sample: a photo crop through the sensor model, background only, no depth."""
    cam = cfg.intrinsics
    H, W = cfg.height, cfg.width
    linear = photo_backdrop(library_for(cfg), rng, H, W)
    return SynthScene(
        image=develop(linear, H, W, cfg.sensor_effects, rng),
        instance_map=np.full((H, W), BACKGROUND_ID, np.uint8),
        nocs=np.full((H, W, 3), np.nan, np.float32),
        depth=np.zeros((H, W), np.float32),
        camera=cam,
        instances=(),
        split=split,
        index=index,
        seed=seed,
    )


def render_scene(config: SynthConfig | None = None, split: str = "train", index: int = 0, seed: int = 0) -> SynthScene:
    """Render image ``index`` of ``split`` with ``seed``: a pure function of its arguments.

    Args:
        config: the :class:`SynthConfig` (None = defaults: 640 x 480, REAL275 camera).
        split: the stream name ("train", "val", "test" or any other name).
        index: image index in the split (>= 0).
        seed: dataset seed (>= 0).

    Returns:
        The :class:`SynthScene`. With ``config.negatives`` an object-free sample: a crop of
        a photo of ``config.photo_dirs`` (no instances, background-only instance map,
        NaN NOCS, zero depth = no depth).

    Raises:
        InputError: for a bad config, split, index or seed, or photo folders without images.

    Note:
        Labelling rule: a target whose front surface covers at least
        ``config.min_visible_pixels`` pixels is labelled; one with fewer (but some) pixels
        stays in the instance map as an unlabelled object (class 0, an ignore region for
        training); one with none is left out. A mug's ``handle_visible`` is True when
        its visible handle pixels are at least ``config.handle_min_fraction`` of its
        visible pixels and at least 3.

    Example:
        >>> s = render_scene(SynthConfig(width=64, height=48, objects=(1, 1)), "val", 0, 0)
        >>> s.image.shape, s.instance_map.dtype.name
        ((48, 64, 3), 'uint8')
    """
    cfg = SynthConfig() if config is None else config
    if not isinstance(cfg, SynthConfig):
        raise InputError(f"config must be a SynthConfig or None, got {describe(config)}")
    rng = scene_rng(seed, split, index)
    if cfg.negatives:
        return _render_negative(cfg, split, int(index), int(seed), rng)
    layout = sample_layout(cfg, rng)
    backdrop = None
    if cfg.photo_dirs:  # photo draws come from their own stream: the layout stays the same
        prng = photo_rng(int(seed), split_key(split), int(index))
        layout, backdrop = randomize_layout(layout, cfg, library_for(cfg), prng)
    out = render_layout(layout, cfg.sensor_effects, cfg.shadows, rng, backdrop)
    objs = layout.objects
    n_obj = len(objs)
    obj_idx = out.object_index.reshape(-1)
    fg = obj_idx >= 0
    counts = np.bincount(obj_idx[fg], minlength=n_obj)
    R_cw, t_cw = layout.rotation, layout.translation
    ids = np.full(n_obj + 1, BACKGROUND_ID, np.uint8)  # last entry: the background (-1)
    instances = []
    labelled_objs = np.zeros(n_obj + 1, bool)
    for k, obj in enumerate(objs):
        if obj.role == "clutter" or counts[k] == 0:
            continue
        iid = k + 1
        ids[k] = iid
        model = obj.model
        handle = True
        if model.handle_part is not None:
            hp = int(np.count_nonzero((obj_idx == k) & (out.part.reshape(-1) == model.handle_part)))
            handle = hp >= max(_HANDLE_MIN_PIXELS, cfg.handle_min_fraction * counts[k])
        labelled = obj.role == "target" and counts[k] >= cfg.min_visible_pixels
        labelled_objs[k] = labelled
        instances.append(
            SynthInstance(
                instance_id=iid,
                category=model.category if obj.role == "target" else None,
                kind=model.kind,
                model_name=_model_name(model.kind, split, int(seed), int(index), k),
                rotation=R_cw @ obj.rotation,
                translation=R_cw @ obj.position + t_cw,
                scale=model.scale,
                size=model.size_normalized,
                visible_pixels=int(counts[k]),
                handle_visible=bool(handle),
                labelled=bool(labelled),
            )
        )
    H, W = cfg.height, cfg.width
    instance_map = ids[obj_idx].reshape(H, W)
    nocs = out.nocs
    nocs[~labelled_objs[obj_idx].reshape(H, W)] = np.nan
    return SynthScene(
        image=out.image,
        instance_map=instance_map,
        nocs=nocs,
        depth=out.depth,
        camera=layout.camera,
        instances=tuple(instances),
        split=split,
        index=int(index),
        seed=int(seed),
    )
