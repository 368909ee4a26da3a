"""Inference options of a :class:`~lightproto.detector.Detector`: the stages' own options, nested.

As pycolmap nests ``ransac`` options inside its estimation options, :class:`DetectorOptions`
holds each stage's options dataclass whole, so every field of a stage can be set, and adds
the few options that only the detector can give a meaning to:

* ``match``: :class:`~lightproto.matching.MatchOptions` (dense matching, thresholds t1, t2);
* ``pnp``: :class:`~lightproto.solvers.UsacOptions` or :class:`~lightproto.solvers.ColmapOptions`
  (the single-model PnP solver; its class chooses the solver);
* ``extract``: :class:`~lightproto.solvers.ExtractOptions` (multi-instance extraction);
* ``refine``: :class:`~lightproto.solvers.RefineOptions`, or None for no 9D refinement.

The detector sets a few fields of the stage options itself when it builds a stage for an
image (:data:`SET_BY_DETECTOR`): thresholds are given in feature cells and become pixels of
the image at hand, one ``min_points`` bounds the instance size in every stage that bounds it,
and one ``seed`` seeds them all. Those fields must be left at their defaults in the nested
options.

The flat keywords of earlier versions (``DetectorOptions(similarity_threshold=0.8)``,
``Detector.load(path, max_iters=500)``, model files) keep working: each is a field of
:class:`DetectorOptions` or a key of :data:`FLAT_OPTIONS`, which names the nested field it
sets.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ..errors import InputError, describe
from ..matching import MatchOptions
from ..validation import C_INT_MAX, check_choice, check_range
from ..verification import SSD_MIN_SCORE

if TYPE_CHECKING:
    from ..solvers import ColmapOptions, ExtractOptions, PoseSolver, RefineOptions, UsacOptions

__all__ = [
    "DetectorOptions",
    "FLAT_OPTIONS",
    "SET_BY_DETECTOR",
    "MAX_THREADS",
    "REFINE_POINTS",
    "BOX_DETECTORS",
    "CATEGORY_LISTS",
]

#: The :class:`DetectorOptions` fields that hold category names (validated against a model's categories).
CATEGORY_LISTS: tuple[str, ...] = ("categories", "refine_categories", "refine_fixed_aspect")

#: Values of :attr:`DetectorOptions.refine_points`: the branch whose correspondences the 9D
#: refinement fits.
REFINE_POINTS: tuple[str, ...] = ("instance", "mean")

#: Values of :attr:`DetectorOptions.box_detector` (besides None): the 2D detectors whose boxes
#: can seed detections. ``"oidv4"`` is the shipped SSD-MobileNetV2 trained on Open Images
#: (:class:`lightproto.features.ssd.Oidv4Detector`; bottle, camera, laptop and mug).
BOX_DETECTORS: tuple[str, ...] = ("oidv4",)

#: Most torch threads :attr:`DetectorOptions.threads` accepts: the machine's CPU count
#: (more intra-op threads than cores only adds contention).
MAX_THREADS: int = max(1, os.cpu_count() or 1)

#: Flat keyword -> ``(stage, field)``: the nested field that each flat keyword of the former
#: flat :class:`DetectorOptions` sets (model files store these names). Two more flat
#: keywords choose a stage instead of setting a field: ``solver`` ("usac" or "colmap") the
#: class of ``pnp``, and ``refine`` (True or False) whether ``refine`` is on; the others
#: (``min_points``, ``seed``, ...) are fields of :class:`DetectorOptions` itself.
FLAT_OPTIONS: dict[str, tuple[str, str]] = {
    "fg_threshold": ("match", "fg_threshold"),
    "similarity_threshold": ("match", "similarity_threshold"),
    "instance_similarity_threshold": ("match", "instance_similarity_threshold"),
    "max_iters": ("pnp", "max_iters"),
    "confidence": ("pnp", "confidence"),
}


class FromDetector(NamedTuple):
    """Where the detector takes a stage field from: one of its own fields, optionally in feature cells."""

    field: str
    in_cells: bool = False  # the value is in feature cells: times the cell size in pixels of the image


#: ``(stage, field)`` -> the :class:`DetectorOptions` field it is set from when the stage is
#: built for an image (:meth:`DetectorOptions.stage_options`). ``min_points`` reaches every
#: stage that bounds the size of an instance: the extraction (its ``min_points`` argument),
#: the solver's ``min_inliers`` gate, and the refinement's ``min_points``.
SET_BY_DETECTOR: dict[tuple[str, str], FromDetector] = {
    ("pnp", "threshold"): FromDetector("pnp_threshold_cells", in_cells=True),
    ("pnp", "min_inliers"): FromDetector("min_points"),
    ("pnp", "seed"): FromDetector("seed"),
    ("extract", "seed"): FromDetector("seed"),
    ("refine", "threshold"): FromDetector("refine_threshold_cells", in_cells=True),
    ("refine", "min_points"): FromDetector("min_points"),
    ("refine", "seed"): FromDetector("seed"),
}



class _StageDefault:
    """Field default of a nested solver stage: that stage's default options.

    The solvers import scipy, which ``import lightproto`` must not load (tests/test_imports.py),
    so their option classes are imported when a :class:`DetectorOptions` is first built, and
    this marker stands for their defaults until then.
    """

    def __repr__(self) -> str:
        return "<the stage's default options>"


_STAGE_DEFAULT: Any = _StageDefault()


@dataclass(frozen=True, init=False)
class DetectorOptions:
    """Inference options of a :class:`~lightproto.detector.Detector` (defaults come from the model file).

    Build it with keywords: any attribute below, and any flat keyword of :data:`FLAT_OPTIONS`
    (applied on top of the nested options), e.g.
    ``DetectorOptions(extract=ExtractOptions(max_proposals=12), similarity_threshold=0.8)``.
    A nested stage may also be given as a mapping of its fields (as model files store it).
    The flat keywords also read back as attributes: ``o.similarity_threshold`` is
    ``o.match.similarity_threshold``.

    Attributes:
        match: dense-matching options (t1 ``fg_threshold``, t2 ``similarity_threshold``, ...).
        pnp: options of the single-model PnP solver; a :class:`~lightproto.solvers.UsacOptions`
            runs "usac", a :class:`~lightproto.solvers.ColmapOptions` "colmap". The flat keyword
            ``solver="colmap"`` switches the class, keeping the fields both classes share.
        extract: options of the multi-instance extraction.
        refine: options of the 9D refinement; None keeps the 6D poses with the mean aspect. The
            flat ``refine=False`` gives None and ``refine=True`` the default options.
        pnp_threshold_cells: 6D inlier threshold in feature cells; the pixel threshold is
            this times the cell size in the caller's image (2 cells = 8 px at stride 4,
            SOLVER_NOTES 4.2).
        refine_threshold_cells: 9D inlier threshold in feature cells.
        refine_points: which branch's correspondences the 9D refinement fits. "instance"
            (the paper's design): the instance branch's vertices, at the cells whose
            instance foreground and similarity pass; they lie on the prototype stretched
            to the instance's box, so the fit can find its aspect. "mean": the mean
            branch's vertices, the ones the 6D pose was found with, at all of the
            instance's cells; they lie on the unstretched prototype, so the aspect stays
            near the category's mean and the refinement mostly moves R and t. An
            ablation switch: on ``mobilenet-finetuned`` "mean" helped bowls and hurt cans,
            and the 6-class mean did not change on the SynthNOCS test split
            (``docs/mobilenet_run/inference_options_stage6.txt``).
            ``lightproto calibrate --set refine_points=mean`` stores it in a model file.
        refine_categories: category names whose detections get the 9D refinement (None =
            all); the others keep their 6D pose and the category's mean aspect. Where a
            model's instance branch is poor for a category, its 6D pose is the better one:
            ``lightproto calibrate --choose-refinement`` picks these on validation data.
        refine_fixed_aspect: category names whose refinement keeps the aspect of its first
            stage and refines only R and t in the second (``RefineOptions.joint_aspect``
            False for them; None = none, ``refine.joint_aspect`` decides for all). With
            noisy correspondences the joint fit trades aspect against rotation;
            ``lightproto calibrate --choose-refinement`` picks these too.
        min_points: least inliers of an instance (Progressive-X's 32), >= 6: the extraction's
            label cost, the solver's ``min_inliers`` and the refinement's ``min_points``.
        max_instances: most instances per category.
        categories: category names to look for (None = all of the model's).
        cross_category_iou: drop a detection whose projected box overlaps a better-scoring
            detection of another category by at least this IoU (one object, one
            category; 0.5 by default); None keeps all, as the paper does (it suppresses only within
            a category).
        min_score: drop detections scoring below this. With a model whose scores are
            calibrated (``lightproto calibrate --score-data``, :mod:`lightproto.calibration`)
            the score is the probability that the detection is right, and the model file
            sets 0.5: what is more probably wrong than right is dropped. Without a
            calibration the default is 0 (keep every detection, as the paper's evaluation
            does). ``lightproto evaluate`` always uses 0: average precision ranks them all.
        calibrated_scores: report calibrated scores where the model has a calibration
            (False gives the raw ``coverage * similarity``, which ``lightproto calibrate`` fits).
        box_detector: None, or a 2D detector of :data:`BOX_DETECTORS` whose boxes seed
            detections besides the one-stage ones: ``"oidv4"`` runs the shipped Open Images
            SSD (30-40 ms per image on 2 cores) and poses one instance of its category
            in each of its boxes (:meth:`~lightproto.detector.Detector.detect_in_boxes`);
            such a detection scores the box's score and takes precedence over the
            one-stage detections its projected box overlaps by ``cross_category_iou``.
            A box that a one-stage detection of its own category already overlaps by
            ``cross_category_iou`` takes that detection's pose instead of an extraction
            of its own (the same object, posed from all of the category's matches).
        box_min_score: least score of a box of ``box_detector`` (0.5: MediaPipe
            Objectron's default ``min_detection_confidence`` for the same SSD).
        seed: seeds every random choice of the solvers.
        threads: torch intra-op threads for the backend, at most :data:`MAX_THREADS` (None =
            leave torch's setting). The detector applies it only while its backend runs and
            restores the caller's count after; a model file's ``threads`` default is ignored.

    Fields of the nested options that :data:`SET_BY_DETECTOR` lists (``pnp.threshold``,
    ``pnp.min_inliers``, the seeds, ...) must keep their defaults: the detector sets them.
    Integer options are bounded by the C ``int`` the solvers take (2**31 - 1).

    Raises:
        InputError: for an unknown keyword, a value out of range, or a nested field that
            the detector sets.

    Example:
        >>> o = DetectorOptions(min_points=16, solver="colmap", max_iters=500)
        >>> o.solver, o.pnp.max_iters, o.solver_options(cell_size=4.0).min_inliers
        ('colmap', 500, 16)
    """

    match: MatchOptions = MatchOptions()
    pnp: UsacOptions | ColmapOptions = _STAGE_DEFAULT  # UsacOptions()
    extract: ExtractOptions = _STAGE_DEFAULT  # ExtractOptions()
    refine: RefineOptions | None = _STAGE_DEFAULT  # RefineOptions()
    pnp_threshold_cells: float = 2.0
    refine_threshold_cells: float = 2.0
    refine_points: str = "instance"
    refine_categories: tuple[str, ...] | None = None
    refine_fixed_aspect: tuple[str, ...] | None = None
    min_points: int = 32
    max_instances: int = 10
    categories: tuple[str, ...] | None = None
    cross_category_iou: float | None = 0.5
    min_score: float = 0.0
    calibrated_scores: bool = True
    box_detector: str | None = None
    box_min_score: float = SSD_MIN_SCORE
    seed: int = 0
    threads: int | None = None

    def __init__(self, **options: Any) -> None:
        from ..solvers import ExtractOptions

        values = {f.name: f.default for f in dataclasses.fields(self)}
        unknown = sorted(set(options) - set(self.field_names()))
        if unknown:
            raise InputError(f"options must be among {', '.join(self.field_names())}, got unknown {unknown}")
        flat = {k: options.pop(k) for k in list(options) if k in FLAT_OPTIONS}
        solver = options.pop("solver", None)
        values.update(options)
        values["match"] = _as_stage("match", values["match"], MatchOptions)
        values["extract"] = _as_stage("extract", values["extract"], ExtractOptions)
        values["refine"] = _as_refine(values["refine"])
        values["pnp"] = _as_pnp(values["pnp"], solver)
        for key, value in flat.items():
            stage, name = FLAT_OPTIONS[key]
            values[stage] = dataclasses.replace(values[stage], **{name: value})
        for name, value in values.items():
            object.__setattr__(self, name, value)
        self._validate()

    def _validate(self) -> None:
        check_range("pnp_threshold_cells", self.pnp_threshold_cells, 0.0, None, low_open=True)
        check_range("refine_threshold_cells", self.refine_threshold_cells, 0.0, None, low_open=True)
        check_choice("refine_points", self.refine_points, REFINE_POINTS)
        check_range("min_points", self.min_points, 6, C_INT_MAX, integer=True)
        check_range("max_instances", self.max_instances, 1, C_INT_MAX, integer=True)
        check_range("seed", self.seed, 0, 2**31 - 1, integer=True)
        check_range("min_score", self.min_score, 0.0, 1.0)
        if self.box_detector is not None:
            check_choice("box_detector", self.box_detector, BOX_DETECTORS)
        check_range("box_min_score", self.box_min_score, 0.0, 1.0)
        if not isinstance(self.calibrated_scores, (bool, np.bool_)):
            raise InputError(f"calibrated_scores must be True or False, got {describe(self.calibrated_scores)}")
        if self.cross_category_iou is not None:
            check_range("cross_category_iou", self.cross_category_iou, 0.0, 1.0, low_open=True)
        if self.threads is not None:
            check_range("threads", self.threads, 1, MAX_THREADS, integer=True)
        for name in CATEGORY_LISTS:
            names = getattr(self, name)
            if names is not None:
                if isinstance(names, str) or not isinstance(names, (list, tuple)) or not all(
                    isinstance(c, str) for c in names
                ):
                    raise InputError(f"{name} must be a sequence of names, got {names!r}")
                object.__setattr__(self, name, tuple(names))
        for (stage, name), source in SET_BY_DETECTOR.items():
            nested = getattr(self, stage)
            if nested is None:
                continue
            default = next(f.default for f in dataclasses.fields(nested) if f.name == name)
            if getattr(nested, name) != default:
                raise InputError(
                    f"{stage}.{name} must be left at its default {default!r} (the detector sets it from "
                    f"{source.field}), got {getattr(nested, name)!r}; set {source.field} instead"
                )

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Every keyword the options take: the fields, then ``solver`` and the flat keywords of :data:`FLAT_OPTIONS`.

        These are the valid keyword overrides of :meth:`~lightproto.detector.Detector.load`.
        """
        return (*(f.name for f in dataclasses.fields(cls)), "solver", *FLAT_OPTIONS)

    def __getattr__(self, name: str) -> Any:
        """The flat keywords of :data:`FLAT_OPTIONS` read back as attributes (``o.similarity_threshold``)."""
        if name in FLAT_OPTIONS:
            stage, field = FLAT_OPTIONS[name]
            return getattr(getattr(self, stage), field)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def solver(self) -> str:
        """Name of the PnP solver that ``pnp`` configures: "usac" or "colmap"."""
        from ..solvers import SOLVERS

        return next(name for name, cls in SOLVERS.items() if isinstance(self.pnp, cls.options_class))

    # ------------------------------------------------------------------ the stages for one image
    def stage_options(self, stage: str, cell_size: float) -> Any:
        """A nested stage's options with the fields of :data:`SET_BY_DETECTOR` set for an image.

        Args:
            stage: "pnp", "extract" or "refine".
            cell_size: one feature cell in the image's pixels (thresholds are in cells).

        Returns:
            The stage's options dataclass, or None for ``refine`` when it is off.
        """
        nested = getattr(self, stage)
        if nested is None:
            return None
        changes = {}
        for (s, name), source in SET_BY_DETECTOR.items():
            if s == stage:
                value = getattr(self, source.field)
                changes[name] = value * cell_size if source.in_cells else value
        return dataclasses.replace(nested, **changes)

    def solver_options(self, cell_size: float) -> UsacOptions | ColmapOptions:
        """The PnP solver's options for an image whose feature cells are ``cell_size`` pixels."""
        return self.stage_options("pnp", cell_size)

    def build_solver(self, cell_size: float) -> PoseSolver:
        """The PnP solver for an image whose feature cells are ``cell_size`` pixels."""
        from ..solvers import SOLVERS

        return SOLVERS[self.solver](self.solver_options(cell_size))

    def extract_options(self) -> ExtractOptions:
        """The extraction's options (they hold no threshold: the solver's is used)."""
        return self.stage_options("extract", 1.0)

    def refine_options(self, cell_size: float) -> RefineOptions | None:
        """The 9D refinement's options for an image of ``cell_size``-pixel cells; None when it is off."""
        return self.stage_options("refine", cell_size)


def _check_keys(name: str, value: Mapping[Any, Any], cls: type) -> None:
    known = [f.name for f in dataclasses.fields(cls)]
    bad = sorted(repr(k) for k in value if k not in known)
    if bad:
        raise InputError(f"{name} fields must be among {', '.join(known)}, got unknown {', '.join(bad)}")


def _as_stage(name: str, value: Any, cls: type) -> Any:
    """A stage's options from an instance of ``cls`` or a mapping of its fields (the marker: defaults)."""
    if value is _STAGE_DEFAULT:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        _check_keys(name, value, cls)
        return cls(**value)
    raise InputError(f"{name} must be a {cls.__name__} or a mapping of its fields, got {describe(value)}")


def _as_refine(value: Any) -> RefineOptions | None:
    """``refine`` from RefineOptions, None, a mapping, or the flat True / False of earlier versions."""
    from ..solvers import RefineOptions

    if value is None or value is False or value is np.False_:
        return None
    if value is True or value is np.True_:
        return RefineOptions()
    if isinstance(value, (RefineOptions, Mapping)) or value is _STAGE_DEFAULT:
        return _as_stage("refine", value, RefineOptions)
    raise InputError(f"refine must be True or False, None or a RefineOptions, got {describe(value)}")


def _as_pnp(value: Any, solver: Any) -> UsacOptions | ColmapOptions:
    """``pnp`` from solver options or a mapping of their fields, switched to ``solver``'s class if given."""
    from ..solvers import SOLVERS

    if solver is not None:
        check_choice("solver", solver, SOLVERS)
    if value is _STAGE_DEFAULT:
        value = SOLVERS[solver or "usac"].options_class()
    if isinstance(value, Mapping):
        if solver is None:  # the first class (in SOLVERS: "usac" first) that has every field the mapping names
            names = {n: {f.name for f in dataclasses.fields(c.options_class)} for n, c in SOLVERS.items()}
            solver = next((n for n, fields in names.items() if set(value) <= fields), "usac")
        cls = SOLVERS[solver].options_class
        _check_keys("pnp", value, cls)
        return cls(**value)
    classes = tuple(c.options_class for c in SOLVERS.values())
    if not isinstance(value, classes):
        names = " or ".join(c.__name__ for c in classes)
        raise InputError(f"pnp must be {names} or a mapping of its fields, got {describe(value)}")
    cls = value.__class__ if solver is None else SOLVERS[solver].options_class
    if isinstance(value, cls):
        return value
    shared = {f.name for f in dataclasses.fields(cls)}
    return cls(**{f.name: getattr(value, f.name) for f in dataclasses.fields(value) if f.name in shared})
