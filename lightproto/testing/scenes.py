"""Seeded synthetic multi-instance correspondence scenes (shared/SOLVER_NOTES.md §2.1).

A scene is what dense matching would give for one category in one image: pixels
(u, v) paired with points of a cuboid prototype, for 1-6 instances of the category
that may occlude each other, plus wrong matches. It is built like this:

* the prototype is a grid of cell-centre vertices on the faces of a box with extents
  (1, 0.7, 0.5) normalised to a unit diagonal (:func:`box_prototype`);
* each instance is the box deformed per axis by ``exp(N(0, shape_deviation))``
  (geometric mean renormalised to 1), upright, with yaw 0-360 deg, elevation 15-60 deg,
  roll N(0, 5 deg), depth 1.2-3.5 normalised units and its centre anywhere in the image;
* one ray per cell of the stride-``s`` grid, through pixel ``s * j + (s - 1) / 2``, is cast
  against all instances with a z-buffer; a hit's 3D point is the prototype vertex
  nearest to the *undeformed* surface point, so the correspondence carries both the
  vertex quantisation and the shape deviation a real matcher would give;
* Gaussian pixel noise with sigma in U(1, 3) px; a spatially coherent patch with the
  symmetric flip (x, y, z) -> (-x, y, -z) on half of the instances; 5-15 % random
  vertices per instance; background cells with random vertices up to a total outlier
  ratio in U(0.3, 0.7).

Units: pixels are full-image pixels for the full-resolution K (fx = fy = 577.5,
principal point (319.5, 239.5), 640 x 480); 3D points and translations are in units
of the prototype's box diagonal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..errors import InputError
from ..geometry import apply_intrinsics, cell_centers, rotation_angle_deg
from ..types import F64, Camera
from ..validation import as_K, check_range

__all__ = [
    "SceneOptions",
    "SceneInstance",
    "CorrespondenceScene",
    "MatchResult",
    "box_prototype",
    "make_scene",
    "match_poses",
    "residuals_at_truth",
]

#: Box extents of the benchmark prototype before normalisation (SOLVER_NOTES §2.1).
DEFAULT_EXTENTS: tuple[float, float, float] = (1.0, 0.7, 0.5)


def box_prototype(extents: ArrayLike = DEFAULT_EXTENTS, spacing: float = 0.029) -> F64:
    """Cell-centre vertices on the six faces of a centred box with a unit diagonal.

    Each face is divided into ``round(extent / spacing)`` cells per side and one vertex
    is put at the centre of every cell, so vertices never lie on edges and the set is
    symmetric under the flips x -> -x, y -> -y, z -> -z.

    Args:
        extents: (3,) box extents along x, y, z (any unit; normalised to diagonal 1).
        spacing: approximate vertex spacing in units of the diagonal, > 0.

    Returns:
        (V, 3) float64 vertices in the normalised object frame.

    Raises:
        InputError: if extents are not three positive numbers or spacing <= 0.

    Example:
        >>> v = box_prototype()
        >>> v.shape
        (2080, 3)
        >>> bool(np.allclose(v.mean(axis=0), 0.0))
        True
    """
    e = np.asarray(extents, dtype=np.float64).reshape(-1)
    if e.shape != (3,) or not np.all(np.isfinite(e)) or not np.all(e > 0):
        raise InputError(f"extents must be three positive numbers, got {np.asarray(extents).tolist()}")
    check_range("spacing", spacing, 0.0, None, low_open=True)
    e = e / np.linalg.norm(e)
    n = np.maximum(1, np.round(e / spacing)).astype(int)
    centres = [(np.arange(k) + 0.5) / k * ei - ei / 2.0 for k, ei in zip(n, e, strict=True)]
    faces = []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        ga, gb = np.meshgrid(centres[a], centres[b], indexing="ij")
        for sign in (1.0, -1.0):
            f = np.empty((ga.size, 3))
            f[:, axis] = sign * e[axis] / 2.0
            f[:, a] = ga.ravel()
            f[:, b] = gb.ravel()
            faces.append(f)
    return np.concatenate(faces, axis=0)


@dataclass(frozen=True)
class SceneOptions:
    """How a synthetic correspondence scene is drawn (defaults: SOLVER_NOTES §2.1).

    Ranges are (low, high) pairs drawn uniformly per scene or per instance.
    """

    num_instances: tuple[int, int] = (1, 6)  # inclusive range of instances per image
    shape_deviation: float = 0.1  # sigma of the per-axis log scale; 0 = rigid
    stride: int = 4  # image pixels per grid cell; 4 = the paper's 1/4 resolution
    max_points: int = 20000  # cap on correspondences (random subsample), full res in §2.1
    noise_px: tuple[float, float] = (1.0, 3.0)  # px, full image; sigma of the pixel noise per scene
    flip_probability: float = 0.5  # chance that an instance gets a symmetric-flip patch
    flip_fraction: tuple[float, float] = (0.0, 0.25)  # share of an instance's cells in its flip patch
    wrong_fraction: tuple[float, float] = (0.05, 0.15)  # share of an instance's cells with random vertices
    outlier_ratio: tuple[float, float] = (0.3, 0.7)  # total share of wrong correspondences per scene
    depth: tuple[float, float] = (1.2, 3.5)  # normalised units (box diagonals)
    elevation_deg: tuple[float, float] = (15.0, 60.0)  # camera elevation above the object's horizon
    roll_std_deg: float = 5.0  # deg
    min_center_distance: float = 0.45  # normalised units, between instance centres
    width: int = 640  # px
    height: int = 480  # px
    focal: float = 577.5  # px; principal point at the image centre ((W-1)/2, (H-1)/2)
    quantize: bool = True  # 3D point = nearest prototype vertex; False = the exact undeformed surface point

    def __post_init__(self) -> None:
        lo, hi = self.num_instances
        check_range("num_instances[0]", lo, 1, None, integer=True)
        check_range("num_instances[1]", hi, lo, None, integer=True)
        check_range("shape_deviation", self.shape_deviation, 0.0, 1.0)
        check_range("stride", self.stride, 1, 64, integer=True)
        check_range("max_points", self.max_points, 1, None, integer=True)
        check_range("flip_probability", self.flip_probability, 0.0, 1.0)
        check_range("roll_std_deg", self.roll_std_deg, 0.0, 90.0)
        check_range("min_center_distance", self.min_center_distance, 0.0, 2.0)
        check_range("width", self.width, 8, None, integer=True)
        check_range("height", self.height, 8, None, integer=True)
        check_range("focal", self.focal, 0.0, None, low_open=True)
        for name, bounds in (
            ("noise_px", (0.0, 50.0)),
            ("flip_fraction", (0.0, 1.0)),
            ("wrong_fraction", (0.0, 1.0)),
            ("outlier_ratio", (0.0, 0.95)),
            ("depth", (0.5, 100.0)),
            ("elevation_deg", (-89.0, 89.0)),
        ):
            a, b = getattr(self, name)
            check_range(f"{name}[0]", a, *bounds)
            check_range(f"{name}[1]", b, a, bounds[1])

    @property
    def camera(self) -> Camera:
        """The full-resolution camera of the scenes."""
        return Camera(self.focal, self.focal, (self.width - 1) / 2.0, (self.height - 1) / 2.0, self.width, self.height)


@dataclass(frozen=True, eq=False)
class SceneInstance:
    """Ground truth of one instance.

    Attributes:
        rotation: (3, 3) float64, object -> camera.
        translation: (3,) float64, camera frame, normalised units.
        deformation: (3,) float64 per-axis factors applied to the prototype (geometric mean 1).
        num_correct: correspondences of this instance that carry its true vertex.
        num_visible: grid cells that see this instance.
    """

    rotation: F64
    translation: F64
    deformation: F64
    num_correct: int
    num_visible: int


@dataclass(frozen=True, eq=False)
class CorrespondenceScene:
    """One synthetic image's correspondences for one category, with their ground truth.

    Attributes:
        points2d: (N, 2) float64 full-image pixels (u, v), noisy.
        points3d: (N, 3) float64 prototype vertices, normalised object frame.
        K: (3, 3) float64 full-resolution intrinsics.
        instances: the ground-truth instances.
        labels: (N,) int64, index of the instance whose true vertex the row carries, -1 otherwise.
        owner: (N,) int64, index of the instance seen at the row's pixel, -1 for background.
        flipped: (N,) bool, rows in a symmetric-flip patch.
        vertices: (V, 3) float64 the prototype.
        options: the options the scene was drawn with.
        seed: the seed it was drawn with.
    """

    points2d: F64
    points3d: F64
    K: F64
    instances: tuple[SceneInstance, ...]
    labels: NDArray[np.int64]
    owner: NDArray[np.int64]
    flipped: NDArray[np.bool_]
    vertices: F64
    options: SceneOptions = field(default_factory=SceneOptions)
    seed: int = 0

    def __len__(self) -> int:
        return int(self.points2d.shape[0])

    @property
    def outlier_ratio(self) -> float:
        """Share of rows that do not carry their instance's true vertex."""
        return float(np.mean(self.labels < 0)) if len(self) else 0.0

    def targets(self, min_correct: int = 64) -> list[int]:
        """Indices of the instances with at least ``min_correct`` true correspondences."""
        return [i for i, inst in enumerate(self.instances) if inst.num_correct >= min_correct]


def _rot_x(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _upright_rotation(yaw: float, elevation: float, roll: float) -> F64:
    """Object -> camera rotation of an upright object seen from ``elevation`` (radians).

    Object y (up) maps to image up (camera -y) tilted towards the camera, so the top
    face is visible for a positive elevation.
    """
    facing = np.diag([1.0, -1.0, -1.0])  # object +z towards the camera, object +y up in the image
    return _rot_z(roll) @ _rot_x(elevation) @ facing @ _rot_y(yaw)


def _ray_box(origin: F64, dirs: F64, half: F64) -> F64:
    """Ray parameter of the first hit of rays ``origin + s * dirs`` with a centred box; inf = miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1 = (-half - origin) * inv
        t2 = (half - origin) * inv
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (near <= far) & (near > 0)
    return np.where(hit, near, np.inf)


def _sample_poses(rng: np.random.Generator, n: int, opts: SceneOptions, K: F64) -> list[tuple[F64, F64]]:
    poses: list[tuple[F64, F64]] = []
    for _ in range(200 * n):
        if len(poses) == n:
            break
        u = rng.uniform(0.0, opts.width - 1.0)
        v = rng.uniform(0.0, opts.height - 1.0)
        z = rng.uniform(*opts.depth)
        t = z * np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        if any(np.linalg.norm(t - q) < opts.min_center_distance for _, q in poses):
            continue
        R = _upright_rotation(
            rng.uniform(0.0, 2.0 * math.pi),
            math.radians(rng.uniform(*opts.elevation_deg)),
            math.radians(rng.normal(0.0, opts.roll_std_deg)),
        )
        poses.append((R, t))
    return poses


def make_scene(
    seed: int, options: SceneOptions | None = None, vertices: ArrayLike | None = None
) -> CorrespondenceScene:
    """Draw one synthetic multi-instance correspondence scene.

    Args:
        seed: seed of the scene (same seed and options, same scene).
        options: how to draw it; :class:`SceneOptions` defaults when None.
        vertices: (V, 3) prototype vertices; :func:`box_prototype` when None. It must
            be a box's face grid for the ray casting to be meaningful.

    Returns:
        The scene; rows are shuffled, so their order carries no information.

    Example:
        >>> s = make_scene(0, SceneOptions(num_instances=(2, 2), outlier_ratio=(0.5, 0.5)))
        >>> len(s.instances), s.points2d.shape[1], s.points3d.shape[1]
        (2, 2, 3)
        >>> round(s.outlier_ratio, 1)
        0.5
    """
    opts = options or SceneOptions()
    check_range("seed", seed, 0, None, integer=True)
    rng = np.random.default_rng(int(seed))
    verts = box_prototype() if vertices is None else np.asarray(vertices, dtype=np.float64)
    half_proto = np.abs(verts).max(axis=0)  # half extents of the undeformed box
    K = opts.camera.K
    tree = cKDTree(verts)

    n_inst = int(rng.integers(opts.num_instances[0], opts.num_instances[1] + 1))
    poses = _sample_poses(rng, n_inst, opts, K)
    deforms = []
    for _ in poses:
        d = np.exp(rng.normal(0.0, opts.shape_deviation, 3)) if opts.shape_deviation > 0 else np.ones(3)
        deforms.append(d / np.exp(np.mean(np.log(d))))

    # one ray per grid cell, through the cell centre in full-image pixels
    h, w = -(-opts.height // opts.stride), -(-opts.width // opts.stride)
    uv = cell_centers(h, w, opts.stride).reshape(-1, 2)
    dirs = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])
    depth = np.full((len(poses), len(uv)), np.inf)
    for k, ((R, t), d) in enumerate(zip(poses, deforms, strict=True)):
        depth[k] = _ray_box(-R.T @ t, dirs @ R, half_proto * d)
    owner_all = np.where(np.isfinite(depth).any(axis=0), np.argmin(depth, axis=0), -1)

    obj_rows, obj_owner, obj_xyz = [], [], []
    for k, ((R, t), d) in enumerate(zip(poses, deforms, strict=True)):
        rows = np.flatnonzero(owner_all == k)
        surface = (-R.T @ t) + depth[k, rows, None] * (dirs[rows] @ R)
        undeformed = surface / d
        obj_rows.append(rows)
        obj_owner.append(np.full(len(rows), k))
        obj_xyz.append(verts[tree.query(undeformed)[1]] if opts.quantize else undeformed)
    rows_in = np.concatenate(obj_rows) if obj_rows else np.zeros(0, int)
    owner = np.concatenate(obj_owner) if obj_owner else np.zeros(0, int)
    xyz = np.concatenate(obj_xyz, axis=0) if obj_xyz else np.zeros((0, 3))
    pix = uv[rows_in].copy()
    labels = owner.copy()
    flipped = np.zeros(len(rows_in), bool)

    for k in range(len(poses)):
        idx = np.flatnonzero(owner == k)
        if len(idx) == 0:
            continue
        if rng.random() < opts.flip_probability:
            n_flip = int(round(rng.uniform(*opts.flip_fraction) * len(idx)))
            if n_flip > 0:
                seed_px = pix[idx[rng.integers(len(idx))]]
                near = idx[np.argsort(np.linalg.norm(pix[idx] - seed_px, axis=1), kind="stable")[:n_flip]]
                xyz[near] = xyz[near] * np.array([-1.0, 1.0, -1.0])
                flipped[near] = True
                labels[near] = -1
        n_wrong = int(round(rng.uniform(*opts.wrong_fraction) * len(idx)))
        wrong = rng.choice(idx, size=min(n_wrong, len(idx)), replace=False)
        xyz[wrong] = verts[rng.integers(len(verts), size=len(wrong))]
        labels[wrong] = -1
        flipped[wrong] = False

    # background cells with random vertices, up to the drawn outlier ratio
    ratio = rng.uniform(*opts.outlier_ratio)
    n_bad = int(np.count_nonzero(labels < 0))
    n_bg_want = int(round((ratio * len(labels) - n_bad) / (1.0 - ratio))) if ratio < 1 else 0
    bg_cells = np.flatnonzero(owner_all < 0)
    n_bg = int(np.clip(n_bg_want, 0, len(bg_cells)))
    bg = rng.choice(bg_cells, size=n_bg, replace=False) if n_bg else np.zeros(0, int)

    points2d = np.concatenate([pix, uv[bg]], axis=0)
    points3d = np.concatenate([xyz, verts[rng.integers(len(verts), size=n_bg)]], axis=0)
    labels = np.concatenate([labels, np.full(n_bg, -1)]).astype(np.int64)
    owner = np.concatenate([owner, np.full(n_bg, -1)]).astype(np.int64)
    flipped = np.concatenate([flipped, np.zeros(n_bg, bool)])

    sigma = rng.uniform(*opts.noise_px)
    points2d = points2d + rng.normal(0.0, sigma, points2d.shape)
    order = rng.permutation(len(points2d))[: opts.max_points]
    points2d, points3d = points2d[order], points3d[order]
    labels, owner, flipped = labels[order], owner[order], flipped[order]

    instances = tuple(
        SceneInstance(
            rotation=R,
            translation=t,
            deformation=d,
            num_correct=int(np.count_nonzero(labels == k)),
            num_visible=int(np.count_nonzero(owner == k)),
        )
        for k, ((R, t), d) in enumerate(zip(poses, deforms, strict=True))
    )
    return CorrespondenceScene(
        points2d=np.ascontiguousarray(points2d),
        points3d=np.ascontiguousarray(points3d),
        K=K,
        instances=instances,
        labels=labels,
        owner=owner,
        flipped=flipped,
        vertices=verts,
        options=opts,
        seed=int(seed),
    )


@dataclass(frozen=True, eq=False)
class MatchResult:
    """Greedy one-to-one matching of predicted poses to ground-truth targets.

    Attributes:
        pairs: (prediction index, instance index) for every recovered target.
        rotation_errors: degrees, one per pair.
        translation_errors: fraction of the target's distance, one per pair.
        num_targets: number of targets.
        num_false_positives: predictions not matched to a target.
    """

    pairs: list[tuple[int, int]]
    rotation_errors: list[float]
    translation_errors: list[float]
    num_targets: int
    num_false_positives: int

    @property
    def recall(self) -> float:
        """Recovered targets / targets (1.0 when there is no target)."""
        return len(self.pairs) / self.num_targets if self.num_targets else 1.0


def match_poses(
    rotations: list[F64] | F64,
    translations: list[F64] | F64,
    scene: CorrespondenceScene,
    max_rotation_deg: float = 10.0,
    max_translation_frac: float = 0.1,
    min_correct: int = 64,
) -> MatchResult:
    """Match predicted poses (best first) to the scene's targets, greedily one-to-one.

    A prediction recovers a target when the rotation error is below
    ``max_rotation_deg`` and the translation error below ``max_translation_frac`` of
    the target's distance; each prediction in turn takes the unmatched target with the
    smallest rotation error. Every prediction that recovers no target is a false
    positive (SOLVER_NOTES §2.1), including one that fits an instance with fewer than
    ``min_correct`` true correspondences.

    Args:
        rotations: M (3, 3) object -> camera rotations, best first.
        translations: M (3,) translations, normalised units.
        scene: the ground truth.
        max_rotation_deg: degrees.
        max_translation_frac: fraction of the distance ||t_gt||.
        min_correct: true correspondences an instance needs to be a target.

    Returns:
        The matching.

    Example:
        >>> s = make_scene(1, SceneOptions(num_instances=(1, 1)))
        >>> g = s.instances[0]
        >>> m = match_poses([g.rotation, g.rotation], [g.translation, g.translation], s)
        >>> m.recall, m.num_false_positives
        (1.0, 1)
    """
    Rs = [np.asarray(R, dtype=np.float64) for R in rotations]
    ts = [np.asarray(t, dtype=np.float64).reshape(3) for t in translations]
    if len(Rs) != len(ts):
        raise InputError(f"translations must have {len(Rs)} entries like rotations, got {len(ts)}")
    targets = scene.targets(min_correct)
    free = set(targets)
    pairs, rot_err, trans_err = [], [], []
    for p, (R, t) in enumerate(zip(Rs, ts, strict=True)):
        best, best_rot, best_tr = -1, math.inf, math.inf
        for g in sorted(free):
            inst = scene.instances[g]
            re = rotation_angle_deg(R, inst.rotation)
            te = float(np.linalg.norm(t - inst.translation) / np.linalg.norm(inst.translation))
            if re < max_rotation_deg and te < max_translation_frac and re < best_rot:
                best, best_rot, best_tr = g, re, te
        if best >= 0:
            free.discard(best)
            pairs.append((p, best))
            rot_err.append(best_rot)
            trans_err.append(best_tr)
    return MatchResult(pairs, rot_err, trans_err, len(targets), len(Rs) - len(pairs))


def residuals_at_truth(scene: CorrespondenceScene, K: ArrayLike | None = None) -> F64:
    """Pixel distance of each true correspondence to the projection of its vertex at the true pose.

    Each row with ``labels >= 0`` is compared with ``K (R (d * X) + t)`` of its instance
    (deformation included); other rows give NaN. Used to pin the pixel convention.

    Args:
        scene: the scene.
        K: (3, 3) intrinsics to project with; the scene's K when None.

    Returns:
        (N,) float64 px.
    """
    k = scene.K if K is None else as_K(K)
    out = np.full(len(scene), np.nan)
    for i, inst in enumerate(scene.instances):
        rows = np.flatnonzero(scene.labels == i)
        if len(rows) == 0:
            continue
        pc = (scene.points3d[rows] * inst.deformation) @ inst.rotation.T + inst.translation
        out[rows] = np.linalg.norm(apply_intrinsics(pc, k) - scene.points2d[rows], axis=1)
    return out
