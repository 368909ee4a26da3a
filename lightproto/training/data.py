"""Training data: datasets, their mixing and batching, augmentation, and the per-image targets.

:func:`annotate` turns one ground-truth sample into what the losses need: per vertex of
every object, where it lands on the feature map and whether it is visible (the paper's
occlusion rule, PAPER_NOTES C.1); per cell, the union silhouettes and the dense cell
targets. :class:`MixSampler` draws a deterministic, resumable stream of images from several
datasets with a mixing ratio, and :class:`AnnotatedImages` augments and annotates them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from ..errors import InputError
from ..geometry import align_rotation_y
from ..types import SYMMETRIC_CATEGORIES, Camera
from ..validation import check_choice

__all__ = [
    "BRANCHES",
    "parse_dataset_spec",
    "open_datasets",
    "CellTargets",
    "AnnotationBranch",
    "Annotation",
    "canonical_rotations",
    "annotate",
    "MixSampler",
    "AnnotatedImages",
    "collate",
]

#: The two prototype branches of a backend's maps: the mean prototype and the instance prototype.
BRANCHES: tuple[str, ...] = ("mean", "instance")


def parse_dataset_spec(spec: str) -> tuple[str, str | None]:
    """Split ``ROOT::SPLIT`` into root and split (None when absent)."""
    if "::" in spec:
        root, split = spec.rsplit("::", 1)
        return root, (split or None)
    return spec, None


def open_datasets(specs: Sequence[str]) -> list[Any]:
    """The :class:`~lightproto.data.NOCSDataset` of each ``ROOT[::SPLIT]`` spec.

    Raises:
        InputError: if a dataset holds no images.
    """
    from ..data import NOCSDataset

    out = []
    for spec in specs:
        root, split = parse_dataset_spec(spec)
        ds = NOCSDataset(root, split=split)
        if len(ds) == 0:
            raise InputError(f"data {spec!r} holds no images")
        out.append(ds)
    return out


@dataclass(frozen=True, eq=False)
class CellTargets:
    """The dense cell targets of one image and branch: every map cell owned by exactly one object.

    Ownership is the rasterizer's with the paper's occlusion rule (PAPER_NOTES C.1): a cell
    covered by several objects belongs to none. K owned cells, in row-major order.

    Attributes:
        flat_index: (K,) int64 cell index ``i * w + j`` in the (h, w) map.
        object_index: (K,) int64 owning object, an index into ``Annotation.category_ids``.
        vertex_index: (K,) int64 prototype vertex nearest to the cell ray's hit point.
        points: (K, 3) float32 hit point in the unit-diagonal prototype frame.
    """

    flat_index: np.ndarray
    object_index: np.ndarray
    vertex_index: np.ndarray
    points: np.ndarray

    @classmethod
    def empty(cls) -> CellTargets:
        """No owned cell."""
        z = np.zeros(0, np.int64)
        return cls(z, z, z, np.zeros((0, 3), np.float32))

    @classmethod
    def from_rasterization(cls, r: Any) -> CellTargets:
        """The owned cells of a :class:`~lightproto.rasterize.Rasterization`."""
        flat = np.flatnonzero(r.object_index.reshape(-1) >= 0)
        return cls(
            flat_index=flat.astype(np.int64),
            object_index=r.object_index.reshape(-1)[flat].astype(np.int64),
            vertex_index=r.vertex_index.reshape(-1)[flat].astype(np.int64),
            points=r.points_obj.reshape(-1, 3)[flat].astype(np.float32),
        )


class AnnotationBranch(NamedTuple):
    """The annotations of one branch (mean or instance prototype) of an :class:`Annotation`.

    Attributes:
        cells: (M, V, 2) float32 map coordinates (x, y) of every vertex.
        visible: (M, V) bool visibility by the paper's rule.
        foreground: (h, w) float32 union silhouette of the branch's prototype renders.
        targets: the branch's dense cell targets.
    """

    cells: np.ndarray
    visible: np.ndarray
    foreground: np.ndarray
    targets: CellTargets


@dataclass(frozen=True, eq=False)
class Annotation:
    """Prototype annotations of one training image (both branches).

    Attributes:
        image: (H, W, 3) uint8 RGB at the backend's input size.
        category_ids: (M,) int64 0-based categories of the annotated objects.
        mean_cells, instance_cells: (M, V, 2) float32 map coordinates (x, y) of every vertex.
        mean_visible, instance_visible: (M, V) bool visibility by the paper's rule.
        mean_fg, instance_fg: (h, w) float32 union silhouettes of the two prototype renders.
        mean_targets, instance_targets: the dense cell targets of the two branches.
    """

    image: np.ndarray
    category_ids: np.ndarray
    mean_cells: np.ndarray
    mean_visible: np.ndarray
    instance_cells: np.ndarray
    instance_visible: np.ndarray
    mean_fg: np.ndarray
    instance_fg: np.ndarray
    mean_targets: CellTargets
    instance_targets: CellTargets

    def branch(self, name: str) -> AnnotationBranch:
        """The annotations of one branch, ``"mean"`` or ``"instance"`` (:data:`BRANCHES`)."""
        check_choice("branch", name, BRANCHES)
        if name == "mean":
            return AnnotationBranch(self.mean_cells, self.mean_visible, self.mean_fg, self.mean_targets)
        return AnnotationBranch(self.instance_cells, self.instance_visible, self.instance_fg, self.instance_targets)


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
    from ..features.base import resize_to_input
    from ..rasterize import rasterize
    from ..types import CATEGORIES

    H, W = input_size
    img = sample.image if image is None else image
    img = resize_to_input(img, (H, W))  # the backend's resize, as at inference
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
        none = CellTargets.empty()
        return Annotation(img, np.zeros(0, np.int64), z2, zb, z2, zb, zf, zf, none, none)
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
        mean_targets=CellTargets.from_rasterization(mean),
        instance_targets=CellTargets.from_rasterization(inst),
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


def collate(batch: list[Annotation]) -> list[Annotation]:
    """The DataLoader's ``collate_fn``: a batch stays a list of annotations (objects per image vary)."""
    return batch
