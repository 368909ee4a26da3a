"""Multi-instance PnP for one category: sequential proposals with spatial coherence.

This is the "spatial" strategy of shared/SOLVER_NOTES.md §3-§4, an approximation of
Progressive-X (Barath & Matas, ICCV 2019; the paper's multi-model solver) built from a
single-model robust solver:

1. **Proposal**: a robust fit (any :class:`~lightproto.solvers.PoseSolver`) on points not
   yet claimed. Proposals are *local*: a disc of ``local_radius`` x eps around the densest
   remaining region of *coherent* points, i.e. points whose pixel neighbours carry nearby
   object points (true matches of an instance nearly always do, random ones almost never;
   the per-point form of Progressive-X's 5-D (u, v, X, Y, Z) neighbourhood). The fit uses
   the coherent points there (at most ``proposal_cap``) and is verified on all points.
   Global proposals over all remaining points are the fallback when coherence says nothing
   (sparse or unstructured input). Progressive-X instead runs every proposal on all points
   with a score that penalises already explained points; hard removal plus the final
   re-assignment has the same fixed point when instances do not share points.
2. **Spatial coherence** instead of graph-cut local optimisation: the inliers are split
   into image-connected components (DBSCAN, ``eps`` = ``eps_factor`` x the median 5-NN
   pixel spacing) and only the largest is kept; the model is re-estimated in a disc
   around it, where this instance's inlier ratio is high, and the better of the two
   models by support wins. A component that is mostly not coherent (a model fitted to
   random matches) or collinear is a failed proposal.
3. **Validation** (duplicates): a candidate is rejected if more than ``dup_fraction`` of
   its component lies on claimed grid cells (accepted components with their holes filled),
   if more than ``dup_silhouette`` of it lies inside an accepted model's projected box
   without being in front of it (flips and remnants of that instance; an occluder in
   front is allowed), if its centre is closer than ``dup_distance`` to an accepted
   centre, or if the Tanimoto similarity of its truncated-quadratic preferences to the
   accepted models' compound preference exceeds ``max_tanimoto`` (Progressive-X's test;
   alone it misses flips and shape remnants, whose points are disjoint from the accepted
   ones, SOLVER_NOTES §3). After an acceptance the footprint is cleared: every point
   within ``eps`` of the component, and points near it with residual below
   ``clear_factor`` x threshold. After a remnant (the silhouette test) is rejected, the
   points of its proposal disc inside that instance's projected box are withdrawn too
   (``clear_remnants``): they seeded the remnant and would seed the next one.
4. **Optimisation**: a simplified PEARL without the pairwise term: every point goes to
   the model with the lowest residual below the threshold, models with fewer than
   ``min_points`` points are dropped (Progressive-X's label cost), the rest are re-fitted
   by Levenberg-Marquardt; ``reassign_rounds`` times.
5. **Termination**: ``max_failures`` failed proposals (no model, no component of
   ``min_points``, incoherent or degenerate), no dense coherent region left,
   ``max_instances`` models or ``max_proposals`` proposals.

After :func:`~lightproto.solvers.refine_9d`, two models of one instance can converge to one
pose: :func:`~lightproto.solvers.suppress.suppress_duplicate_translations` removes them.

Units: pixels are full-image pixels. 3D distances (``coherence_radius``, ``dup_distance``,
``front_margin``) are in "object diagonals": multiples of the diagonal of the bounding
box of ``points3d``, so any unit of the object points works (lightproto's prototypes have
a unit diagonal, so there they are plain prototype units).

References:
    D. Barath, J. Matas. Progressive-X: Efficient, Anytime, Multi-Model Fitting Algorithm.
    ICCV 2019 (read at danini/progressive-x f97364a, shared/SOLVER_NOTES.md §3).
"""

from __future__ import annotations

import importlib
import logging
import threading
from dataclasses import dataclass, field
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..geometry import project_camera_points
from ..types import F64, PoseHypothesis
from ..validation import as_options, check_range
from ._options import C_INT_MAX, Interval, validate_options
from .pose import PoseSolver, UsacSolver, _check_pair, _errors, _lm, _solver_K, _spread_ok, one_blas_thread
from .suppress import suppress_duplicate_translations

#: The old name of :func:`~lightproto.solvers.suppress.suppress_duplicate_translations`.
suppress_duplicates = suppress_duplicate_translations

__all__ = [
    "ExtractOptions",
    "ExtractionStats",
    "ExtractionResult",
    "extract_instances",
    "extract_instances_with_stats",
    "dbscan_labels",
    "tanimoto",
    "truncated_preferences",
    "suppress_duplicates",
    "SCIPY_MODULES",
    "import_scipy_in_background",
]

log = logging.getLogger(__name__)

#: The scipy modules the extraction uses (k-d trees, sparse connected components). They are
#: imported on first use, not with this module: together they take 0.3-0.4 s to import,
#: most of the detector's start-up after torch (issue 14), and
#: :func:`import_scipy_in_background` can overlap that with the model load and the first
#: image's features.
SCIPY_MODULES = ("scipy.spatial", "scipy.sparse.csgraph")


def import_scipy_in_background() -> threading.Thread:
    """Start importing :data:`SCIPY_MODULES` in a daemon thread and return the thread.

    The extraction's first use of scipy then finds the modules loaded, or waits on
    Python's import lock until they are, so calling this is always safe and never
    needed for correctness. :meth:`lightproto.Detector.load` calls it: torch releases
    the GIL in its kernels, so on two cores most of the import hides behind the model load
    and the first image's forward pass. An import error is left for the first use to raise.
    """

    def work() -> None:
        for name in SCIPY_MODULES:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - the extraction's own import raises it, with its traceback
                return

    thread = threading.Thread(target=work, name="lightproto-import-scipy", daemon=True)
    thread.start()
    return thread


def _kdtree(points: F64) -> Any:
    """``scipy.spatial.cKDTree(points)``, scipy imported on first use (:data:`SCIPY_MODULES`)."""
    from scipy.spatial import cKDTree

    return cKDTree(points)


@dataclass(frozen=True)
class ExtractOptions:
    """Options of the multi-instance extraction (defaults: SOLVER_NOTES §4.2 unless noted)."""

    eps_factor: float = 2.5  # x median 5-NN pixel spacing = DBSCAN eps (about 10-20 px on a stride-4 grid)
    min_samples: int = 4  # DBSCAN core-point neighbourhood size, the point itself included
    local_refit: bool = True  # re-fit in a disc around the component; SOLVER_NOTES ablation E: +3 recall
    #   points, -40 % FP; here it beat the proposal 64 % of the time, and skipping it cost 5 recall points
    disc_factor: float = 1.5  # disc radius = disc_factor x component radius + 2 eps
    clear_factor: float = 3.0  # after acceptance also clear points near it with residual < 3 x threshold (+5 recall)
    dup_fraction: float = 0.3  # reject a candidate with > 30 % of its component on claimed grid cells (cells
    #   of size eps holding accepted components, their holes filled: a flip patch inside an instance)
    dup_silhouette: float = 0.5  # reject a candidate with > 50 % of its component inside an accepted model's
    #   projected box, unless it is in front of that model by more than front_margin (an occluder)
    front_margin: float = 0.3  # object diagonals; flips came out up to 0.27 in front of their host (benchmark)
    dup_distance: float = 0.2  # object diagonals: reject a candidate whose centre is closer than this to one
    max_tanimoto: float = 0.5  # Tanimoto of preferences above which a candidate duplicates the compound model;
    #   Progressive-X's 0.999 only rejects exact copies (SOLVER_NOTES §3). On the benchmark the tests above
    #   always decide first (0.5 and 0.999 gave identical results on 100 images): a last guard
    max_failures: int = 1  # failed proposals (of each kind, local then global) that end the search; 2 gave
    #   identical results on 100 benchmark images, 4 % slower
    local_proposals: bool = True  # propose in discs around the densest unclaimed coherent regions; global
    #   proposals then run only as the fallback (coherence unusable); +5 recall points on the benchmark
    local_radius: float = 8.0  # x eps: radius of a local proposal disc (SOLVER_NOTES §2.2 "local": 8 eps)
    coherence_neighbors: int = 8  # pixel neighbours checked for local consistency (seeds of local proposals)
    coherence_radius: float = 0.1  # object diagonals: a neighbour is consistent within this 3D distance
    min_coherent: int = 2  # consistent neighbours that make a point "coherent"
    fit_coherent: bool = True  # fit proposals on coherent points only (verified on all points)
    min_coherent_fraction: float = 0.3  # least coherent share of a model's component: true instances are ~99 %
    #   coherent, models fitted to random background matches 2-5 % (benchmark scenes)
    min_coherent_share: float = 0.2  # fewer coherent points than this share of the input (sparse or random
    #   matches, where neighbours say nothing): coherence is not used at all
    max_proposals: int = 24  # proposals in all, accepted or rejected; never reached on 100 benchmark images
    #   (at most 11); Progressive-X stops after 10
    proposal_cap: int | None = 3000  # fit each proposal on at most this many points (None = all); §4.2
    reassign_rounds: int = 2  # final re-assignment + LM rounds (simplified PEARL)
    min_spread: float = 0.05  # least sigma2/sigma1 of a model's 3D points and pixels; collinear gate (§4.3.5)
    clear_remnants: bool = True  # after a silhouette rejection, withdraw its disc's points inside the host's box.
    #   Session 15: proposals 280 -> 260 (remnants 43 -> 29) on the default model's recorded calls; solvers.py
    #   9D recall / FP 0.915 / 0.33 -> 0.915 / 0.32, 10 % faster; SynthNOCS test the same within 0.3 points
    seed: int | None = 0  # seeds the subsets and each proposal's solver seed; None = nondeterministic

    BOUNDS: ClassVar[dict[str, Interval]] = {
        "eps_factor": Interval(0.0, None, low_open=True),
        "min_samples": Interval(1, None, integer=True),
        "disc_factor": Interval(0.0, None, low_open=True),
        "clear_factor": Interval(0.0, None),
        "dup_fraction": Interval(0.0, 1.0),
        "dup_distance": Interval(0.0, None),
        "dup_silhouette": Interval(0.0, 1.0),
        "front_margin": Interval(0.0, None),
        "max_tanimoto": Interval(0.0, 1.0),
        "max_failures": Interval(1, None, integer=True),
        "local_radius": Interval(0.0, None, low_open=True),
        "coherence_neighbors": Interval(1, 64, integer=True),
        "coherence_radius": Interval(0.0, None, low_open=True),
        "min_coherent": Interval(0, 64, integer=True),
        "min_coherent_fraction": Interval(0.0, 1.0),
        "min_coherent_share": Interval(0.0, 1.0),
        "max_proposals": Interval(1, None, integer=True),
        "proposal_cap": Interval(32, None, integer=True, optional=True),
        "reassign_rounds": Interval(0, 10, integer=True),
        "min_spread": Interval(0.0, 1.0),
        "seed": Interval(0, 2**31 - 1, integer=True, optional=True),
    }
    FLAGS: ClassVar[tuple[str, ...]] = ("local_refit", "local_proposals", "fit_coherent", "clear_remnants")

    def __post_init__(self) -> None:
        validate_options(self, self.BOUNDS, flags=self.FLAGS)


@dataclass
class ExtractionStats:
    """What the extraction did, for benchmarks and debugging.

    Attributes:
        num_points: points given.
        eps: DBSCAN radius used, px.
        coherent: points with locally consistent neighbours (seeds of local proposals).
        proposals: robust fits attempted (local re-fits not counted).
        local_refits: local re-fits attempted, and ``local_wins`` how many beat the global fit.
        accepted: models accepted before the final re-assignment.
        rejected: rejections by reason: ``no_model``, ``small_component``, ``incoherent``,
            ``degenerate`` (failed proposals), ``footprint``, ``silhouette``, ``centre``,
            ``tanimoto`` (duplicates).
        dropped: models removed by the final re-assignment (fewer than ``min_points`` points).
    """

    num_points: int = 0
    eps: float = 0.0
    coherent: int = 0
    proposals: int = 0
    local_refits: int = 0
    local_wins: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    dropped: int = 0

    def reject(self, reason: str) -> None:
        """Count one rejection."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


@dataclass(frozen=True, eq=False)
class ExtractionResult:
    """Hypotheses (best first) and the statistics of one extraction."""

    hypotheses: list[PoseHypothesis]
    stats: ExtractionStats


# ----------------------------------------------------------------------------- building blocks


def dbscan_labels(points: ArrayLike, eps: float, min_samples: int = 4) -> NDArray[np.int64]:
    """DBSCAN cluster labels of 2D points (scikit-learn's definition, scipy only).

    A point is a core point when at least ``min_samples`` points (itself included) lie
    within ``eps``; clusters are the connected components of core points linked within
    ``eps``, plus the non-core points within ``eps`` of one of their core points.

    Args:
        points: (N, 2) float64.
        eps: neighbourhood radius (inclusive), > 0.
        min_samples: core-point threshold, >= 1.

    Returns:
        (N,) int64 labels 0..C-1 numbered by first occurrence; -1 for noise. A border point
        near several clusters takes the one of its lowest-index core neighbour.

    Example:
        >>> dbscan_labels([[0., 0.], [1., 0.], [0., 1.], [10., 10.], [11., 10.], [10., 11.], [50., 50.]], 1.5, 3)
        array([ 0,  0,  0,  1,  1,  1, -1])
    """
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise InputError(f"points must be (N, 2) float, got shape {x.shape}")
    check_range("eps", eps, 0.0, None, low_open=True)
    check_range("min_samples", min_samples, 1, None, integer=True)
    return _dbscan(x, float(eps), int(min_samples))


def _dbscan(x: F64, eps: float, min_samples: int) -> NDArray[np.int64]:
    n = len(x)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pairs = _kdtree(x).query_pairs(eps, output_type="ndarray")
    degree = np.bincount(pairs.ravel(), minlength=n) + 1
    core = degree >= min_samples
    if not core.any():
        return labels
    cc = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    cidx = np.flatnonzero(core)
    pos = np.full(n, -1)
    pos[cidx] = np.arange(len(cidx))
    g = coo_matrix((np.ones(len(cc)), (pos[cc[:, 0]], pos[cc[:, 1]])), shape=(len(cidx), len(cidx)))
    _, comp = connected_components(g, directed=False)
    labels[cidx] = comp
    # border points: non-core with a core neighbour take that neighbour's cluster (lowest core index)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    border = both[~core[both[:, 0]] & core[both[:, 1]]]
    if len(border):
        order = np.lexsort((border[:, 1], border[:, 0]))
        border = border[order]
        first = np.concatenate([[True], border[1:, 0] != border[:-1, 0]])
        labels[border[first, 0]] = labels[border[first, 1]]
    # renumber by first occurrence so labels do not depend on the graph's component order
    seen = labels[labels >= 0]
    _, first_pos = np.unique(seen, return_index=True)
    remap = np.full(labels.max() + 1, -1)
    remap[seen[np.sort(first_pos)]] = np.arange(len(first_pos))
    labels[labels >= 0] = remap[labels[labels >= 0]]
    return labels


def truncated_preferences(residuals: ArrayLike, threshold: float) -> F64:
    """Progressive-X point preferences ``max(0, 1 - r^2 / (9/4 threshold^2))``.

    Args:
        residuals: (N,) reprojection errors, px (inf allowed).
        threshold: inlier threshold, px; preferences vanish at 1.5 x threshold.

    Returns:
        (N,) float64 in [0, 1].

    Example:
        >>> truncated_preferences([0.0, 3.0, 12.0, np.inf], 4.0)
        array([1. , 0.75, 0. , 0. ])
    """
    r = np.asarray(residuals, dtype=np.float64)
    check_range("threshold", threshold, 0.0, None, low_open=True)
    with np.errstate(invalid="ignore"):
        return np.clip(1.0 - r * r / (2.25 * threshold * threshold), 0.0, 1.0)


def tanimoto(a: ArrayLike, b: ArrayLike) -> float:
    """Tanimoto similarity ``a.b / (|a|^2 + |b|^2 - a.b)`` of two preference vectors (0 if both vanish).

    Example:
        >>> tanimoto([1.0, 1.0, 0.0], [1.0, 0.0, 0.0])
        0.5
    """
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise InputError(f"b must have the shape of a {x.shape}, got {y.shape}")
    ab = float(x @ y)
    den = float(x @ x + y @ y - ab)
    return ab / den if den > 0 else 0.0


def _neighbourhood(p2: F64, p3: F64, o: ExtractOptions) -> tuple[float, NDArray[np.bool_]]:
    """Median 5-NN pixel spacing and the coherent points, from one k-NN query.

    A point is coherent when at least ``min_coherent`` of its ``coherence_neighbors``
    nearest pixels carry an object point within ``coherence_radius`` of its own: a true
    correspondence has such neighbours on its instance, a random one almost never (the
    5-D (u, v, X, Y, Z) neighbourhood of Progressive-X, as a per-point test).
    """
    k = min(max(5, o.coherence_neighbors) + 1, len(p2))
    d, nb = _kdtree(p2).query(p2, k=k)
    d = np.asarray(d).reshape(len(p2), -1)
    nb = np.asarray(nb).reshape(len(p2), -1)
    spacing = float(np.median(d[:, min(5, k - 1)]))
    m = min(o.coherence_neighbors, k - 1)
    d3 = np.linalg.norm(p3[nb[:, 1 : m + 1]] - p3[:, None, :], axis=2)
    return spacing, np.count_nonzero(d3 < o.coherence_radius * _diagonal(p3), axis=1) >= o.min_coherent


def _largest_component(p2: F64, rows: NDArray[np.int64], eps: float, min_samples: int) -> NDArray[np.int64]:
    if len(rows) == 0:
        return rows
    lab = _dbscan(p2[rows], eps, min_samples)
    if not (lab >= 0).any():
        return rows[:0]
    counts = np.bincount(lab[lab >= 0])
    return rows[lab == int(np.argmax(counts))]


def _within(tree_pts: F64, query: F64, radius: float) -> NDArray[np.bool_]:
    """For each query point: is a tree point within ``radius``?"""
    if len(tree_pts) == 0 or len(query) == 0:
        return np.zeros(len(query), bool)
    d, _ = _kdtree(tree_pts).query(query, k=1, distance_upper_bound=radius)
    return np.isfinite(d)


def _fill_holes(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``mask`` with its enclosed holes filled: ``scipy.ndimage.binary_fill_holes`` with its default structure.

    The background 4-connected to the outside is flood-filled from a one-pixel border;
    what it does not reach is a hole. OpenCV's flood fill instead of scipy.ndimage keeps
    that module (0.3-0.7 s to import) out of the detector's cold start.
    """
    h, w = mask.shape
    canvas = np.zeros((h + 2, w + 2), np.uint8)
    canvas[1:-1, 1:-1] = mask
    cv2.floodFill(canvas, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2, flags=4)
    return canvas[1:-1, 1:-1] != 2


class _DensityGrid:
    """Counts of points on an image grid of cell size eps, for picking dense proposal discs."""

    def __init__(self, p2: F64, eps: float) -> None:
        self.p2 = p2
        self.eps = eps
        self.lo = p2.min(axis=0)
        self.shape = (np.floor((p2.max(axis=0) - self.lo) / eps).astype(int) + 1)[::-1]  # rows (v), cols (u)
        ij = np.floor((p2 - self.lo) / eps).astype(int)
        self.flat = ij[:, 1] * self.shape[1] + ij[:, 0]
        self.blocked = np.zeros(self.shape, bool)
        self.claimed = np.zeros(self.shape, bool)

    def claim(self, rows: NDArray[np.int64]) -> None:
        """Add the cells of ``rows`` with their enclosed holes (e.g. a flip patch) to the claimed footprint."""
        occ = np.zeros(self.shape[0] * self.shape[1], bool)
        occ[self.flat[rows]] = True
        self.claimed |= _fill_holes(occ.reshape(self.shape))

    def claimed_fraction(self, rows: NDArray[np.int64]) -> float:
        """Share of ``rows`` that fall on claimed cells."""
        return float(self.claimed.ravel()[self.flat[rows]].mean()) if len(rows) else 0.0

    def peak(self, rows: NDArray[np.int64]) -> F64 | None:
        """Centre (u, v) of the 3x3-cell window with most of ``rows``, outside blocked cells; None if empty."""
        counts = np.bincount(self.flat[rows], minlength=self.shape[0] * self.shape[1]).reshape(self.shape)
        padded = np.pad(counts, 1)
        window = np.zeros(self.shape, dtype=np.int64)
        for i in range(3):
            for j in range(3):
                window += padded[i : i + self.shape[0], j : j + self.shape[1]]
        window[self.blocked] = 0
        best = int(np.argmax(window))
        if window.flat[best] == 0:
            return None
        i, j = divmod(best, self.shape[1])
        return self.lo + (np.array([j, i]) + 0.5) * self.eps

    def exclude(self, centre: F64, radius: float) -> None:
        """Block the cells whose centres lie within ``radius`` of ``centre``."""
        ii, jj = np.indices(self.shape)
        cu = self.lo[0] + (jj + 0.5) * self.eps
        cv = self.lo[1] + (ii + 0.5) * self.eps
        self.blocked |= np.hypot(cu - centre[0], cv - centre[1]) <= radius


def _inside_convex(points: F64, corners: F64) -> NDArray[np.bool_]:
    """Which 2D points lie inside the convex hull of ``corners`` (8, 2)."""
    hull = cv2.convexHull(corners.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if len(hull) < 3:
        return np.zeros(len(points), bool)
    e = np.roll(hull, -1, axis=0) - hull
    rel = points[:, None, :] - hull[None, :, :]
    cross = e[None, :, 0] * rel[:, :, 1] - e[None, :, 1] * rel[:, :, 0]
    return np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)


def _inside_box(p2: F64, corners3d: F64, K: F64, R: F64, t: F64) -> NDArray[np.bool_]:
    """Which pixels lie inside the projected box of a model (none if the box reaches behind the camera)."""
    uv, front = project_camera_points(corners3d @ R.T + t, K)
    if not front.all():
        return np.zeros(len(p2), bool)
    return _inside_convex(p2, uv)


def _box_silhouette_fraction(p2: F64, corners3d: F64, K: F64, R: F64, t: F64) -> float:
    """Share of pixels inside the projected box of a model (0 if the box reaches behind the camera)."""
    return float(_inside_box(p2, corners3d, K, R, t).mean())


def _diagonal(p3: F64) -> float:
    """Diagonal of the axis-aligned bounding box of the object points: the unit of distances in 3D."""
    return float(np.linalg.norm(p3.max(axis=0) - p3.min(axis=0))) if len(p3) else 0.0


def _box_corners(p3: F64) -> F64:
    """(8, 3) corners of the axis-aligned bounding box of the object points."""
    lo, hi = p3.min(axis=0), p3.max(axis=0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


@dataclass
class _Model:
    R: F64
    t: F64
    component: NDArray[np.int64]


# ----------------------------------------------------------------------------- the extraction


def _check_extract_args(solver: Any, min_points: Any, max_instances: Any, options: Any) -> ExtractOptions:
    if not isinstance(solver, PoseSolver):
        raise InputError(
            f"solver must implement PoseSolver (threshold, estimate, residuals, with_seed), got {type(solver).__name__}"
        )
    check_range("min_points", min_points, 4, C_INT_MAX, integer=True)
    check_range("max_instances", max_instances, 1, C_INT_MAX, integer=True)
    return as_options(options, ExtractOptions)


@dataclass
class _Scene:
    """Everything one extraction reads and updates (private; one per call)."""

    p2: F64
    p3: F64
    K: F64
    thr: float
    eps: float
    min_points: int
    o: ExtractOptions
    coherent: NDArray[np.bool_]
    global_fallback: bool
    grid: _DensityGrid
    corners3d: F64
    diagonal: float
    rng: np.random.Generator
    solver: PoseSolver
    stats: ExtractionStats
    available: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    compound: F64 = field(default_factory=lambda: np.zeros(0))
    models: list[_Model] = field(default_factory=list)

    def fit(self, rows: NDArray[np.int64]) -> tuple[F64, F64] | None:
        """Robust fit on ``rows`` (coherent ones only when enough, capped), with a fresh seed."""
        o = self.o
        if o.fit_coherent and np.count_nonzero(self.coherent[rows]) >= self.min_points:
            rows = rows[self.coherent[rows]]
        if o.proposal_cap is not None and len(rows) > o.proposal_cap:
            rows = np.sort(self.rng.choice(rows, size=o.proposal_cap, replace=False))
        solver = self.solver.with_seed(int(self.rng.integers(2**31 - 1)))
        if len(rows) < self.min_points:
            return None
        hyp = solver.estimate(self.p2[rows], self.p3[rows], self.K)
        return None if hyp is None else (np.asarray(hyp.rotation, float), np.asarray(hyp.translation, float))

    def support(self, rows: NDArray[np.int64], R: F64, t: F64) -> tuple[F64, NDArray[np.int64]]:
        """Residuals of ``rows`` under (R, t) and the largest image-connected component of its inliers."""
        res = _errors(self.p2[rows], self.p3[rows], self.K, R, t)
        return res, _largest_component(self.p2, rows[res < self.thr], self.eps, self.o.min_samples)

    def disc(self, comp: NDArray[np.int64]) -> tuple[F64, float]:
        """Centre and radius of the disc around a component (local re-fit and loose clearing)."""
        centre = self.p2[comp].mean(axis=0)
        radius = self.o.disc_factor * float(np.linalg.norm(self.p2[comp] - centre, axis=1).max())
        return centre, radius + 2.0 * self.eps


def _proposal_rows(sc: _Scene, rows: NDArray[np.int64], mode: str) -> tuple[NDArray[np.int64], F64 | None]:
    """Points to fit a proposal on: all available ones, or a disc at the densest coherent region."""
    if mode == "global":
        return rows, None
    centre = sc.grid.peak(rows[sc.coherent[rows]])
    if centre is None:
        return rows[:0], None
    return rows[np.linalg.norm(sc.p2[rows] - centre, axis=1) < sc.o.local_radius * sc.eps], centre


def _regrow(sc: _Scene, rows: NDArray[np.int64], R: F64, t: F64, res: F64, comp: NDArray[np.int64]) -> tuple:
    """Re-fit in a disc around the component; keep the model with more support among ``rows``."""
    centre, radius = sc.disc(comp)
    sc.stats.local_refits += 1
    pose = sc.fit(rows[np.linalg.norm(sc.p2[rows] - centre, axis=1) < radius])
    if pose is None:
        return R, t, res, comp
    res_l, comp_l = sc.support(rows, *pose)
    if np.count_nonzero(res_l < sc.thr) <= np.count_nonzero(res < sc.thr):
        return R, t, res, comp
    sc.stats.local_wins += 1
    return pose[0], pose[1], res_l, comp_l


def _failure(sc: _Scene, comp: NDArray[np.int64]) -> str:
    """Why a fitted model cannot be an instance ("" if it can); marks unusable points."""
    o = sc.o
    if len(comp) < sc.min_points:
        return "small_component"
    if np.mean(sc.coherent[comp]) < o.min_coherent_fraction:
        sc.available[comp] = False
        return "incoherent"
    if not (_spread_ok(sc.p3[comp], o.min_spread) and _spread_ok(sc.p2[comp], o.min_spread)):
        sc.available[comp] = False
        return "degenerate"
    return ""


def _duplicate(sc: _Scene, R: F64, t: F64, comp: NDArray[np.int64]) -> tuple[str, _Model | None]:
    """Why a candidate duplicates an accepted model ("" if it does not), and that model for "silhouette"."""
    if not sc.models:
        return "", None
    o = sc.o
    if sc.grid.claimed_fraction(comp) > o.dup_fraction:
        return "footprint", None
    sil = [_box_silhouette_fraction(sc.p2[comp], sc.corners3d, sc.K, m.R, m.t) for m in sc.models]
    host = sc.models[int(np.argmax(sil))]
    if max(sil) > o.dup_silhouette and t[2] > host.t[2] - o.front_margin * sc.diagonal:
        return "silhouette", host
    if min(float(np.linalg.norm(t - m.t)) for m in sc.models) < o.dup_distance * sc.diagonal:
        return "centre", None
    if tanimoto(truncated_preferences(_errors(sc.p2, sc.p3, sc.K, R, t), sc.thr), sc.compound) > o.max_tanimoto:
        return "tanimoto", None
    return "", None


def _withdraw_remnant_seeds(sc: _Scene, disc: NDArray[np.int64], host: _Model) -> None:
    """Withdraw the points of a remnant's proposal ``disc`` that lie inside its ``host``'s projected box.

    The host is the accepted model whose box holds most of the remnant's component (the one
    the silhouette test found). Those points are the coherent wrong matches on that instance
    that seeded the remnant; left available, they seed the next proposal at the same place.
    """
    sc.available[disc[_inside_box(sc.p2[disc], sc.corners3d, sc.K, host.R, host.t)]] = False


def _accept(sc: _Scene, rows: NDArray[np.int64], R: F64, t: F64, res: F64, comp: NDArray[np.int64]) -> None:
    """Store the model and clear its footprint from the available points."""
    sc.models.append(_Model(R, t, comp))
    sc.stats.accepted += 1
    sc.grid.claim(comp)
    sc.compound = np.maximum(sc.compound, truncated_preferences(_errors(sc.p2, sc.p3, sc.K, R, t), sc.thr))
    near = _within(sc.p2[comp], sc.p2[rows], sc.eps)
    centre, radius = sc.disc(comp)
    loose = (res < sc.o.clear_factor * sc.thr) & (np.linalg.norm(sc.p2[rows] - centre, axis=1) < radius)
    sc.available[rows[near | loose]] = False
    sc.available[comp] = False


def _search(sc: _Scene, max_instances: int) -> None:
    """The proposal loop: local proposals at dense coherent regions, then (fallback) global ones.

    Global proposals run only when local ones are off or coherence is unusable: after a
    local proposal failed at the densest remaining coherent region, a global fit on the
    (coherent) remainder found nothing more on the benchmark and cost 10 % of the time.
    """
    o = sc.o
    local_first = o.local_proposals
    fresh = {"local": 0 if local_first else o.max_failures, "global": 0 if sc.global_fallback else o.max_failures}
    fails = dict(fresh)
    while len(sc.models) < max_instances and sc.stats.proposals < o.max_proposals:
        rows = np.flatnonzero(sc.available)
        mode = "local" if fails["local"] < o.max_failures else "global"
        if len(rows) < sc.min_points or (mode == "global" and fails["global"] >= o.max_failures):
            break
        sub, centre = _proposal_rows(sc, rows, mode)
        if mode == "local" and (centre is None or np.count_nonzero(sc.coherent[sub]) < sc.min_points):
            fails["local"] = o.max_failures  # no dense coherent region is left
            continue
        sc.stats.proposals += 1
        pose = sc.fit(sub)
        reason, dup, host = "no_model", "", None
        if pose is not None:
            R, t = pose
            res, comp = sc.support(rows, R, t)
            reason = _failure(sc, comp)
            dup, host = ("", None) if reason else _duplicate(sc, R, t, comp)
            if not reason and not dup and o.local_refit:
                R, t, res, comp = _regrow(sc, rows, R, t, res, comp)
                reason = _failure(sc, comp)
                dup, host = ("", None) if reason else _duplicate(sc, R, t, comp)
        if reason:
            sc.stats.reject(reason)
            fails[mode] += 1
            if centre is not None:
                sc.grid.exclude(centre, o.local_radius * sc.eps / 2.0)
            log.debug("proposal %d (%s): %s", sc.stats.proposals, mode, reason)
            continue
        log.debug(
            "proposal %d (%s): component of %d px at (%.0f, %.0f), t=%s: %s",
            sc.stats.proposals,
            mode,
            len(comp),
            *sc.p2[comp].mean(axis=0),
            np.round(t, 2).tolist(),
            dup or "accepted",
        )
        if dup:
            sc.stats.reject(dup)
            sc.available[comp] = False  # a remnant or flip of an accepted instance: do not propose it again
            if host is not None and o.clear_remnants and centre is not None:  # a remnant of a local proposal
                _withdraw_remnant_seeds(sc, sub, host)
            continue
        _accept(sc, rows, R, t, res, comp)
        fails = dict(fresh)


def extract_instances_with_stats(
    points2d: ArrayLike,
    points3d: ArrayLike,
    K: Any,
    solver: PoseSolver | None = None,
    min_points: int = 32,
    max_instances: int = 10,
    options: ExtractOptions | None = None,
) -> ExtractionResult:
    """:func:`extract_instances`, also returning what happened (:class:`ExtractionStats`).

    Arguments and the hypotheses are those of :func:`extract_instances`.

    Returns:
        The hypotheses (best first) and the statistics: proposals, re-fits, rejections
        by reason.

    Example:
        >>> from lightproto.testing import SceneOptions, make_scene
        >>> s = make_scene(1, SceneOptions(num_instances=(2, 2), shape_deviation=0.0))
        >>> out = extract_instances_with_stats(s.points2d, s.points3d, s.K)
        >>> len(out.hypotheses), out.stats.accepted
        (2, 2)
    """
    p2, p3 = _check_pair(points2d, points3d)
    k = _solver_K(K)
    solver = UsacSolver() if solver is None else solver
    o = _check_extract_args(solver, min_points, max_instances, options)
    n = len(p2)
    stats = ExtractionStats(num_points=n)
    if n < int(min_points):
        return ExtractionResult([], stats)
    spacing, coherent = _neighbourhood(p2, p3, o)
    stats.eps = o.eps_factor * spacing
    stats.coherent = int(np.count_nonzero(coherent))
    if not stats.eps > 0:  # all pixels identical: no spatial structure, no pose
        return ExtractionResult([], stats)
    use_coherence = stats.coherent >= max(int(min_points), o.min_coherent_share * n)
    if not use_coherence:
        coherent = np.ones(n, bool)  # sparse or unstructured input: local consistency cannot steer anything
    sc = _Scene(
        p2,
        p3,
        k,
        float(solver.threshold),
        stats.eps,
        int(min_points),
        o,
        coherent,
        not (use_coherence and o.local_proposals),
        _DensityGrid(p2, stats.eps),
        _box_corners(p3),
        _diagonal(p3),
        np.random.default_rng(o.seed),
        solver,
        stats,
        np.ones(n, bool),
        np.zeros(n),
    )
    with one_blas_thread():
        _search(sc, int(max_instances))
        hyps = _reassign(p2, p3, k, sc.models, sc.thr, sc.min_points, o, stats)
    return ExtractionResult(hyps, stats)


def _reassign(
    p2: F64,
    p3: F64,
    K: F64,
    models: list[_Model],
    thr: float,
    min_points: int,
    o: ExtractOptions,
    stats: ExtractionStats,
) -> list[PoseHypothesis]:
    """Simplified PEARL: nearest-model assignment under thr, label cost min_points, LM refit."""
    poses = [(m.R, m.t) for m in models]
    rounds = o.reassign_rounds
    assign = np.full(len(p2), -1)
    for it in range(rounds + 1):
        res = np.stack([_errors(p2, p3, K, R, t) for R, t in poses]) if poses else np.zeros((0, len(p2)))
        while poses:  # assign, drop models below the label cost, re-assign until none is dropped
            best = np.argmin(res, axis=0)
            assign = np.where(res[best, np.arange(len(p2))] < thr, best, -1)
            counts = np.bincount(assign[assign >= 0], minlength=len(poses))
            keep = [i for i in range(len(poses)) if counts[i] >= min_points]
            if len(keep) == len(poses):
                break
            stats.dropped += len(poses) - len(keep)
            poses = [poses[i] for i in keep]
            res = res[keep]  # the kept poses did not move: their residuals stand
        if not poses or it == rounds:
            break
        refit = []
        for i, (R, t) in enumerate(poses):
            sel = assign == i
            out = _lm(p2[sel], p3[sel], K, R, t)
            refit.append(out if out is not None else (R, t))
        poses = refit
    hyps = []
    for i, (R, t) in enumerate(poses):
        inl = assign == i
        if np.count_nonzero(inl) < min_points or not (
            _spread_ok(p3[inl], o.min_spread) and _spread_ok(p2[inl], o.min_spread)
        ):
            stats.dropped += 1
            continue
        hyps.append(PoseHypothesis(R, t, inl, float(np.count_nonzero(inl))))
    hyps.sort(key=lambda h: -h.score)
    return hyps


def extract_instances(
    points2d: ArrayLike,
    points3d: ArrayLike,
    K: Any,
    solver: PoseSolver | None = None,
    min_points: int = 32,
    max_instances: int = 10,
    options: ExtractOptions | None = None,
) -> list[PoseHypothesis]:
    """Find every instance of one category in its 2D/3D correspondences.

    Sequential multi-instance PnP with spatial coherence, duplicate suppression and a
    final re-assignment (module docstring; SOLVER_NOTES §3). Deterministic for a given
    ``options.seed`` (and solver seed).

    Args:
        points2d: (N, 2) float64, full-image pixels (u, v).
        points3d: (N, 3) float64, prototype points (normalised object frame).
        K: (3, 3) full-image intrinsics or a Camera.
        solver: any :class:`PoseSolver`; ``get_solver("usac")`` when None. Its
            ``threshold`` (px) is the inlier threshold throughout.
        min_points: least inliers of an instance (Progressive-X's label cost), >= 4.
        max_instances: most instances returned, >= 1.
        options: :class:`ExtractOptions`; defaults when None.

    Returns:
        Hypotheses, most inliers first; each ``inliers`` mask is over all N points and
        the masks are disjoint. ``[]`` when nothing is found or N < min_points.

    Raises:
        InputError: on badly shaped input or out-of-range arguments.

    Example:
        >>> from lightproto.testing import SceneOptions, make_scene
        >>> scene = make_scene(1, SceneOptions(num_instances=(2, 2), shape_deviation=0.0))
        >>> hyps = extract_instances(scene.points2d, scene.points3d, scene.K)
        >>> len(hyps)
        2
        >>> extract_instances(np.zeros((10, 2)), np.zeros((10, 3)), scene.K)
        []
    """
    return extract_instances_with_stats(points2d, points3d, K, solver, min_points, max_instances, options).hypotheses
