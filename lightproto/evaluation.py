"""Running a detector over a NOCS-format dataset: result records, oracle and RoI modes.

:func:`predict_records` runs a :class:`~lightproto.detector.Detector` over a
:class:`~lightproto.data.NOCSDataset` and returns one result record per image in the
field's result-pickle layout (ground truth from the dataset, predictions from the
detector), ready for :func:`lightproto.metrics.evaluate` or
:func:`lightproto.data.results.write_result`.

Correspondence sources:

- ``"model"``: the detector's own features and matching.
- ``"oracle"``: ground-truth prototype correspondences: every annotated object's mean
  prototype (scaled by its metric scale) and instance prototype are rasterised with the
  ground-truth pose (z-buffer), and each covered feature cell corresponds to the hit
  prototype point. The same solvers then run on them: the upper bound of the paper's
  Table 5.

RoI restriction (Table 5: at most one instance per RoI): ``roi="gt-mask"`` keeps, per
annotated object, the correspondences inside its ground-truth mask; ``"gt-prototype"``
inside its ground-truth prototype silhouette; a path to a pickle of boxes
(``{image_path: {"rois": (n, 4) y1, x1, y2, x2, "class_ids": (n,) 1-based}}``, the
layout of the NOCS Mask R-CNN results) inside each box, with that box's category. Each RoI
is solved with ``max_instances=1``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Protocol

import numpy as np

from .errors import InputError
from .geometry import cell_centers
from .matching import CategoryMatches
from .types import CATEGORIES, Detection

__all__ = [
    "detections_to_record",
    "oracle_matches",
    "predict_records",
    "evaluate_detector",
    "restrict_matches",
    "calibrate_similarity",
    "calibrate_refinement",
    "REFINEMENT_MODES",
    "ScoreEvidence",
    "collect_score_evidence",
]

log = logging.getLogger(__name__)


class IndexedSamples(Protocol):
    """A sized, int-indexed collection of samples (e.g. a :class:`~lightproto.data.NOCSDataset` or a list)."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int, /) -> Any: ...


def detections_to_record(detections: Sequence[Detection], categories: Sequence[str] = CATEGORIES) -> dict[str, Any]:
    """The ``pred_*`` half of a result record (NOCS layout, 1-based class ids).

    ``pred_RTs`` are ``[scale * R | t]`` with the metric translation, ``pred_scales`` the
    normalised sizes, so the scale-agnostic metrics see the normalised pose exactly.
    """
    n = len(detections)
    rts = np.zeros((n, 4, 4))
    for i, d in enumerate(detections):
        rts[i, :3, :3] = d.scale * np.asarray(d.rotation)
        rts[i, :3, 3] = d.translation
        rts[i, 3, 3] = 1.0
    return {
        "pred_class_ids": np.array([list(categories).index(d.category) + 1 for d in detections], dtype=np.int32),
        "pred_RTs": rts,
        "pred_scales": np.array([d.size_normalized for d in detections], dtype=np.float64).reshape(n, 3),
        "pred_scores": np.array([d.score for d in detections], dtype=np.float64),
        "pred_bboxes": np.ones((n, 4), dtype=np.int32),
    }


def oracle_matches(sample: Any, bank: Any, stride: float, cell_grid: tuple[int, int]) -> list[CategoryMatches]:
    """Ground-truth prototype correspondences of a sample on a feature-cell grid.

    Args:
        sample: a :class:`~lightproto.data.NOCSSample`.
        bank: the prototype bank (categories matched by name).
        stride: cell size in the sample's pixels (integer strides are exact).
        cell_grid: (h, w) cells.

    Returns:
        Per-category matches with score 1, in the sample's pixels.
    """
    from .rasterize import rasterize

    h, w = cell_grid
    names = [CATEGORIES[int(c)] for c in sample.category_ids]
    keep = [i for i, n in enumerate(names) if n in bank.categories]
    if not keep:
        return []
    cats = np.array([bank.index(names[i]) for i in keep], dtype=np.int64)
    s = int(round(stride))
    K = sample.camera.K
    R = np.asarray(sample.rotations)[keep]
    t = np.asarray(sample.translations)[keep]
    sc = np.asarray(sample.scales)[keep]
    deform = np.asarray(sample.sizes)[keep] / np.asarray(bank.extents)[cats]
    mean = rasterize(bank, cats, R, t, K, h, w, s, scales=sc, occlusion="zbuffer")
    inst = rasterize(bank, cats, R, t, K, h, w, s, scales=sc, deformations=deform, occlusion="zbuffer")
    pixels = cell_centers(h, w, s)
    out = []
    for c in sorted(set(cats.tolist())):
        objs = np.flatnonzero(cats == c)
        sel = np.isin(mean.object_index, objs)
        if not sel.any():
            continue
        r, col = np.nonzero(sel)
        same = inst.object_index[r, col] == mean.object_index[r, col]
        n = r.size
        out.append(
            CategoryMatches(
                category_id=int(c),
                points2d=pixels[r, col],
                cells=np.stack([r, col], 1).astype(np.int64),
                points3d=mean.points_obj[r, col],
                vertex_ids=mean.vertex_index[r, col].astype(np.int64),
                scores=np.ones(n),
                points3d_instance=np.where(same[:, None], inst.points_obj[r, col], mean.points_obj[r, col]),
                scores_instance=np.ones(n),
                instance_valid=same,
            )
        )
    return out


def restrict_matches(
    matches: Sequence[CategoryMatches], inside: np.ndarray, category_id: int | None
) -> list[CategoryMatches]:
    """The matches whose cell lies where ``inside`` (h, w) is True (and of one category)."""
    out = []
    for m in matches:
        if category_id is not None and m.category_id != category_id:
            continue
        keep = inside[m.cells[:, 0], m.cells[:, 1]]
        if keep.any():
            out.append(m.select(keep))
    return out


def _cell_mask_from_pixels(mask: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(h, w) bool: the image mask (H, W) read at each cell's centre pixel."""
    H, W = mask.shape
    u = np.clip(np.rint(pixels[..., 0]).astype(int), 0, W - 1)
    v = np.clip(np.rint(pixels[..., 1]).astype(int), 0, H - 1)
    return mask[v, u]


def _rois(sample: Any, roi: str, bank: Any, boxes: dict[str, Any] | None) -> list[tuple[np.ndarray, int | None]]:
    """Image-resolution RoI masks with their category id (bank index)."""
    H, W = sample.image.shape[:2]
    out: list[tuple[np.ndarray, int | None]] = []
    if roi == "gt-mask":
        for i, c in enumerate(sample.category_ids):
            name = CATEGORIES[int(c)]
            if name in bank.categories and sample.masks[i].any():
                out.append((sample.masks[i], bank.index(name)))
    elif roi == "gt-prototype":
        from .rasterize import rasterize

        for i, c in enumerate(sample.category_ids):
            name = CATEGORIES[int(c)]
            if name not in bank.categories:
                continue
            k = bank.index(name)
            r = rasterize(bank, [k], sample.rotations[i : i + 1], sample.translations[i : i + 1], sample.camera.K,
                          H, W, 1, scales=sample.scales[i : i + 1], occlusion="zbuffer")
            if r.silhouettes[0].any():
                out.append((r.silhouettes[0], k))
    else:
        entry = (boxes or {}).get(str(sample.path))
        if entry is None:
            return []
        rois, class_ids = np.asarray(entry["rois"]).reshape(-1, 4), np.asarray(entry["class_ids"]).reshape(-1)
        for (y1, x1, y2, x2), cid in zip(rois, class_ids, strict=False):
            name = CATEGORIES[int(cid) - 1]
            if name not in bank.categories:
                continue
            m = np.zeros((H, W), bool)
            m[max(int(y1), 0) : int(y2), max(int(x1), 0) : int(x2)] = True
            out.append((m, bank.index(name)))
    return out


def predict_records(
    detector: Any,
    dataset: Iterable[Any],
    source: str = "model",
    roi: str | None = None,
    boxes: dict[str, Any] | None = None,
    transform: Callable[[np.ndarray, int], np.ndarray] | None = None,
    limit: int | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run a detector over a dataset and return one result record per image.

    Args:
        detector: a :class:`~lightproto.detector.Detector`.
        dataset: samples (e.g. a :class:`~lightproto.data.NOCSDataset`).
        source: "model" or "oracle" (see the module docstring).
        roi: None, "gt-mask", "gt-prototype" or "boxes" (with ``boxes``).
        boxes: per-image RoIs for ``roi="boxes"``.
        transform: ``(image, index) -> image`` applied before detection (e.g. a corruption).
        limit: at most this many images.
        progress: show a progress bar.
    """
    from tqdm import tqdm

    from .data.results import record_from_sample

    if source not in ("model", "oracle"):
        raise InputError(f"source must be 'model' or 'oracle', got {source!r}")
    if roi not in (None, "gt-mask", "gt-prototype", "boxes"):
        raise InputError(f"roi must be None, 'gt-mask', 'gt-prototype' or 'boxes', got {roi!r}")
    n_total = len(dataset) if hasattr(dataset, "__len__") else None  # type: ignore[arg-type]
    if limit is not None and n_total is not None:
        n_total = min(n_total, limit)
    records = []
    # Average precision ranks every detection: a score threshold would cut the curve short.
    detector = detector.with_options(min_score=0.0)
    if source == "oracle":
        # A model's refinement choice (refine_categories, refine_fixed_aspect) says where its
        # instance branch is too poor or noisy for the full 9D refinement; ground-truth
        # correspondences are exact everywhere, so every category gets it.
        detector = detector.with_options(refine_categories=None, refine_fixed_aspect=None)
    solo = detector.with_options(max_instances=1) if roi is not None else None
    bar = tqdm(total=n_total, disable=not progress, desc="evaluate", unit="img")
    for k, sample in enumerate(dataset):
        if limit is not None and k >= limit:
            break
        image = sample.image if transform is None else transform(sample.image, k)
        cam = sample.camera
        if source == "model":
            matches, fm, cell = detector.match(image)
            hc, wc = fm.mean.shape[-2:]
        else:
            h, w = image.shape[:2]
            cell = detector.cell_size((h, w))
            s_int = max(int(round(cell)), 1)
            hc, wc = h // s_int, w // s_int
            matches = oracle_matches(sample, detector.bank, s_int, (hc, wc))
            cell = float(s_int)
        if roi is None:  # the feature maps let a box_detector seed detections (DetectorOptions.box_detector)
            dets = detector.solve(matches, cam, cell, image, feature_maps=fm if source == "model" else None)
        else:
            pixels = _cell_pixels_of(matches, hc, wc, cell, image.shape[:2], source == "oracle", detector)
            assert solo is not None  # set above whenever roi is not None
            dets = []
            for mask, cid in _rois(sample, roi, detector.bank, boxes):
                inside = _cell_mask_from_pixels(mask, pixels)
                dets.extend(solo.solve(restrict_matches(matches, inside, cid), cam, cell, image))
            dets.sort(key=lambda d: -d.score)
        rec = record_from_sample(sample, image_id=k)
        rec.update(detections_to_record(dets, CATEGORIES))
        records.append(rec)
        bar.update(1)
    bar.close()
    return records


def _cell_pixels_of(matches: Sequence[CategoryMatches], hc: int, wc: int, cell: float, image_hw: tuple[int, int],
                    oracle: bool, detector: Any) -> np.ndarray:
    """(hc, wc, 2) pixel centres of the cell grid used by ``matches``."""
    if oracle:
        return cell_centers(hc, wc, int(round(cell)))
    return detector.cell_pixels(image_hw, (hc, wc))


def evaluate_detector(detector: Any, root: str, split: str | None, limit: int | None = None, protocol: str = "unidp",
                      source: str = "model", progress: bool = True) -> Any:
    """Records of a dataset split and their :func:`lightproto.metrics.evaluate` report."""
    from .data import NOCSDataset
    from .metrics import evaluate

    ds = NOCSDataset(root, split=split)
    records = predict_records(detector, ds, source=source, limit=limit, progress=progress)
    return evaluate(records, protocol=protocol)


def calibrate_similarity(
    detector: Any,
    dataset: IndexedSamples,
    thresholds: Sequence[float] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8),
    metric: str = "10deg0.5d",
    limit: int | None = 50,
    progress: bool = True,
) -> tuple[float, dict[float, dict[str, float]]]:
    """Pick the similarity threshold t2 that maximises a metric on a validation split.

    The paper's t2 (0.7) suits its fully trained features; a model trained briefly, or on
    other data, has lower similarities for the same quality of match. Features are
    computed once per image and re-matched at every threshold.

    Args:
        detector: the detector to calibrate (its other options are kept).
        dataset: validation samples (never the test split).
        thresholds: candidate t2 values.
        metric: scale-agnostic metric to maximise (UniDP protocol, 6-class mean).
        limit: images used.
        progress: show a progress bar.

    Returns:
        ``(best_threshold, {threshold: {metric name: percent}})``; ties go to the higher
        NIoU50, then to the earlier candidate.

    Raises:
        InputError: for no candidates or no images.
    """
    from tqdm import tqdm

    from .data.results import record_from_sample
    from .metrics import evaluate

    ts = [float(t) for t in thresholds]
    if not ts:
        raise InputError("thresholds must hold at least one value, got none")
    records: dict[float, list[dict[str, Any]]] = {t: [] for t in ts}
    n = len(dataset) if limit is None else min(len(dataset), int(limit))
    if n < 1:
        raise InputError(f"dataset must hold at least one image to calibrate on, got {len(dataset)} (limit {limit})")
    # Average precision ranks every candidate: a calibrated file's min_score must not filter them here.
    solos = {t: detector.with_options(similarity_threshold=t, instance_similarity_threshold=t, min_score=0.0)
             for t in ts}
    for k in tqdm(range(n), disable=not progress, desc="calibrate", unit="img"):
        sample = dataset[k]
        fm = detector.features(sample.image)
        truth = record_from_sample(sample, image_id=k)
        for t, solo in solos.items():
            matches, _, cell = solo.match_maps(fm, sample.image.shape[:2])
            dets = solo.solve(matches, sample.camera, cell, sample.image)
            records[t].append({**truth, **detections_to_record(dets, CATEGORIES)})
    table = {}
    for t in ts:
        mean = evaluate(records[t]).to_dict()["scale_agnostic"]["mean"]
        table[t] = {k: mean[k] for k in ("NIoU25", "NIoU50", "5deg0.2d", "10deg0.5d")}
    best = max(ts, key=lambda t: (table[t][metric], table[t]["NIoU50"]))
    return best, table


#: The ways :func:`calibrate_refinement` tries to finish a category's poses, in the order that
#: breaks ties: the 9D refinement as the options give it (joint second stage by default), the
#: refinement with the aspect of its first stage kept (R, t only after it), and the 6D pose.
REFINEMENT_MODES: tuple[str, ...] = ("9d", "9d-rt", "6d")


def calibrate_refinement(
    detector: Any,
    dataset: IndexedSamples,
    metric: str = "10deg0.5d",
    limit: int | None = 50,
    progress: bool = True,
) -> tuple[dict[str, str], dict[str, dict[str, float]]]:
    """Choose, per category, how its poses are finished: 9D refinement, 9D with the aspect fixed, or 6D.

    The refinement fits the instance branch's correspondences (PAPER_NOTES D.3). Where a
    model's instance branch is poor for a category, the 6D pose with the category's mean
    aspect scores higher (:attr:`~lightproto.detector.DetectorOptions.refine_categories`);
    where it is noisy, keeping the aspect of the first stage and refining only R and t can
    beat the joint second stage (:attr:`~lightproto.detector.DetectorOptions.refine_fixed_aspect`).
    Each image is matched once and solved in each mode of :data:`REFINEMENT_MODES`, for every
    category at once.

    Args:
        detector: the detector to calibrate (its other options are kept).
        dataset: validation samples (never the test split).
        metric: scale-agnostic metric compared per category (UniDP protocol).
        limit: images used.
        progress: show a progress bar.

    Returns:
        ``(choice, table)``: ``choice`` maps each of the detector's categories to its best mode
        by ``metric`` (ties go to the earlier mode of :data:`REFINEMENT_MODES`; categories absent
        from the data keep "9d", as the paper does); ``table`` maps each category present
        to ``{mode: percent}``.

    Raises:
        InputError: for no images.
    """
    from tqdm import tqdm

    from .data.results import record_from_sample
    from .metrics import evaluate

    n = len(dataset) if limit is None else min(len(dataset), int(limit))
    if n < 1:
        raise InputError(f"dataset must hold at least one image to calibrate on, got {len(dataset)} (limit {limit})")
    refine = True if detector.options.refine is None else detector.options.refine
    common = {"min_score": 0.0, "refine_categories": None}  # AP ranks every candidate
    solvers = {
        "9d": detector.with_options(refine=refine, refine_fixed_aspect=None, **common),
        "9d-rt": detector.with_options(refine=refine, refine_fixed_aspect=tuple(detector.categories), **common),
        "6d": detector.with_options(refine=False, **common),
    }
    records: dict[str, list[dict[str, Any]]] = {mode: [] for mode in REFINEMENT_MODES}
    for k in tqdm(range(n), disable=not progress, desc="calibrate 9D", unit="img"):
        sample = dataset[k]
        matches, _, cell = solvers["9d"].match(sample.image)
        truth = record_from_sample(sample, image_id=k)
        for mode in REFINEMENT_MODES:
            dets = solvers[mode].solve(matches, sample.camera, cell, sample.image)
            records[mode].append({**truth, **detections_to_record(dets, CATEGORIES)})
    present = {CATEGORIES[int(c) - 1] for r in records["9d"] for c in r["gt_class_ids"]}
    per_class = {mode: evaluate(recs).to_dict()["scale_agnostic"]["per_class"] for mode, recs in records.items()}
    table = {c: {mode: per_class[mode][c][metric] for mode in REFINEMENT_MODES}
             for c in detector.categories if c in present}
    choice = {c: max(REFINEMENT_MODES, key=lambda m: (table[c][m], -REFINEMENT_MODES.index(m))) if c in table else "9d"
              for c in detector.categories}
    return choice, table


@dataclasses.dataclass(frozen=True)
class ScoreEvidence:
    """Raw evidence of every detection on a set of validation images (for score calibration).

    Attributes:
        raw_scores: (N,) uncalibrated scores.
        num_inliers: (N,) inlier counts.
        categories: N category names.
        right: (N,) bool, category right and NIoU >= 0.25 (:func:`~lightproto.calibration.label_detections`).
        image_ids: (N,) index of the image each detection came from (for folds).
        object_free: (images,) bool, whether each image holds no ground-truth object.
        evidence: (N, 3) what a 2D verifier says about each detection's box
            (:func:`~lightproto.verification.box_evidence`), or None when none ran.
    """

    raw_scores: np.ndarray
    num_inliers: np.ndarray
    categories: tuple[str, ...]
    right: np.ndarray
    image_ids: np.ndarray
    object_free: np.ndarray
    evidence: np.ndarray | None = None

    @property
    def num_images(self) -> int:
        """Images run."""
        return len(self.object_free)

    @property
    def num_object_free(self) -> int:
        """Images without any ground-truth object."""
        return int(self.object_free.sum())


def collect_score_evidence(
    detector: Any,
    datasets: Sequence[Iterable[Any]],
    limit: int | None = None,
    progress: bool = True,
    verifier: Any = None,
) -> ScoreEvidence:
    """Run a detector with raw scores and no score threshold over validation datasets.

    Args:
        detector: a :class:`~lightproto.detector.Detector` (its calibration and ``min_score``
            are switched off here; its other options are kept).
        datasets: datasets of samples with ground truth; object-free images (SynthNOCS
            ``--negatives``) make every detection on them wrong, which is what teaches the
            calibration that a confident match on a non-object is still wrong.
        limit: at most this many images per dataset.
        progress: show a progress bar.
        verifier: a 2D verifier, ``image -> Boxes2D`` (:class:`~lightproto.features.ssd.Oidv4Detector`);
            when given, each detection's :func:`~lightproto.verification.box_evidence` is collected too.
    """
    from tqdm import tqdm

    from .calibration import label_detections
    from .data.results import record_from_sample
    from .detector.core import detection_boxes_2d
    from .verification import box_evidence

    raw = detector.with_options(calibrated_scores=False, min_score=0.0)
    scores, inliers, cats, right, ids, evidence = [], [], [], [], [], []
    k = 0
    free: list[bool] = []
    for ds in datasets:
        n = len(ds) if limit is None else min(len(ds), limit)  # type: ignore[arg-type]
        for i in tqdm(range(n), disable=not progress, desc="score evidence", unit="img"):
            sample = ds[i]  # type: ignore[index]
            dets = raw(sample.image, sample.camera)
            rec = record_from_sample(sample, image_id=k)
            rec.update(detections_to_record(dets, CATEGORIES))
            right.extend(label_detections(rec, CATEGORIES).tolist())
            scores.extend(d.score for d in dets)
            inliers.extend(d.num_inliers for d in dets)
            cats.extend(d.category for d in dets)
            ids.extend([k] * len(dets))
            if verifier is not None:
                seen = verifier(sample.image)
                evidence.append(box_evidence(detection_boxes_2d(dets, sample.camera), seen.boxes,
                                             seen.probabilities, [d.category for d in dets]))
            free.append(len(rec["gt_class_ids"]) == 0)
            k += 1
    return ScoreEvidence(np.asarray(scores, float), np.asarray(inliers, np.int64), tuple(cats),
                         np.asarray(right, bool), np.asarray(ids, np.int64), np.asarray(free, bool),
                         None if verifier is None else np.concatenate([np.zeros((0, 3)), *evidence]))
