"""Dense matching of image features to prototype vertex features.

For every feature cell the nearest vertex over all categories (cosine similarity of
unit vectors, padded vertex slots masked out) gives a category, a vertex and a score
(shared/PAPER_NOTES.md D.1). Cells pass when their foreground value exceeds ``t1`` (if
the backend has a foreground head) and their best similarity exceeds ``t2``. The mean
branch gives the correspondences for detection and the 6D pose; the instance branch is
matched at the same cells, restricted to the vertices of the category the mean branch
chose, and feeds the 9D refinement.

Departure from the official code: the instance branch there takes its own argmax over
all categories and never checks that it agrees with the detected category (PAPER_NOTES
D.1, a noted quirk); here it is matched within the detected category, which also makes it
cheaper. Matching is chunked over cells so memory stays bounded at any resolution.

:func:`match_category` is the two-stage variant: the cells of a region (a 2D box from another
detector) are matched to one given category's vertices only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from .errors import InputError
from .types import F64, Correspondences
from .validation import check_range

__all__ = ["MatchOptions", "CategoryMatches", "match_features", "match_category", "nearest_vertices"]


@dataclass(frozen=True)
class MatchOptions:
    """Thresholds and chunking of dense matching.

    Attributes:
        fg_threshold: t1, foreground threshold on the [0, 1] foreground map
            (paper 0.5; PAPER_NOTES D.1). Ignored for backends without a foreground head.
        similarity_threshold: t2, minimum cosine similarity of the best vertex
            (REAL275 config 0.7; 0.8 is the paper's optimum without a foreground head).
        instance_similarity_threshold: t2 for the instance branch (same default).
        chunk_cells: cells matched per matrix product; bounds memory to about
            ``chunk_cells * C * V * 4`` bytes (14 MB for 6 categories of 576 slots).
    """

    fg_threshold: float = 0.5
    similarity_threshold: float = 0.7
    instance_similarity_threshold: float = 0.7
    chunk_cells: int = 1024  # 4096 took 25-38 ms for 6.7k cells against 3.5k slots, 1024 18-19 ms, 256 21-24 ms

    def __post_init__(self) -> None:
        check_range("fg_threshold", self.fg_threshold, 0.0, 1.0)
        check_range("similarity_threshold", self.similarity_threshold, -1.0, 1.0)
        check_range("instance_similarity_threshold", self.instance_similarity_threshold, -1.0, 1.0)
        check_range("chunk_cells", self.chunk_cells, 1, None, integer=True)


@dataclass(frozen=True, eq=False)
class CategoryMatches:
    """The matched cells of one category, mean and instance branch row-aligned.

    Attributes:
        category_id: 0-based category.
        points2d: (N, 2) float64 full-image pixels (u, v) of the cells.
        cells: (N, 2) int64 feature-map cells (row, col).
        points3d: (N, 3) float64 mean-branch prototype points (unit-diagonal frame).
        vertex_ids: (N,) int64 mean-branch vertices.
        scores: (N,) float64 mean-branch similarities.
        points3d_instance: (N, 3) float64 instance-branch prototype points.
        scores_instance: (N,) float64 instance-branch similarities.
        instance_valid: (N,) bool, instance foreground and similarity tests passed.
    """

    category_id: int
    points2d: F64
    cells: NDArray[np.int64]
    points3d: F64
    vertex_ids: NDArray[np.int64]
    scores: F64
    points3d_instance: F64
    scores_instance: F64
    instance_valid: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.points2d.shape[0])

    def correspondences(self) -> Correspondences:
        """The mean-branch matches as :class:`~lightproto.types.Correspondences`."""
        return Correspondences(self.points2d, self.points3d, self.scores, self.vertex_ids, self.category_id)

    def instance_correspondences(self) -> Correspondences:
        """The valid instance-branch matches as :class:`~lightproto.types.Correspondences`."""
        v = self.instance_valid
        return Correspondences(
            self.points2d[v], self.points3d_instance[v], self.scores_instance[v], self.vertex_ids[v], self.category_id
        )

    def select(self, keep: NDArray[np.bool_]) -> CategoryMatches:
        """The rows where ``keep`` ((N,) bool) is True, both branches."""
        return CategoryMatches(
            self.category_id, self.points2d[keep], self.cells[keep], self.points3d[keep], self.vertex_ids[keep],
            self.scores[keep], self.points3d_instance[keep], self.scores_instance[keep], self.instance_valid[keep],
        )


@torch.no_grad()
def nearest_vertices(
    features: torch.Tensor,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    chunk_cells: int = 1024,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best vertex over all categories for each feature row.

    A search, not a loss: it runs without autograd, so no gradient flows to the inputs.

    Args:
        features: (P, D) float, unit-normalised rows.
        vertex_features: (C, V, D) float, unit-normalised.
        valid: (C, V) bool, False for padded slots.
        chunk_cells: rows per matrix product.

    Returns:
        ``(score, category, vertex)``: (P,) float similarity, (P,) int64 category and
        (P,) int64 vertex of the best valid slot.

    Example:
        >>> vf = torch.eye(3).reshape(1, 3, 3)
        >>> s, c, v = nearest_vertices(torch.tensor([[0.0, 1.0, 0.0]]), vf, torch.ones(1, 3, dtype=torch.bool))
        >>> float(s[0]), int(c[0]), int(v[0])
        (1.0, 0, 1)
    """
    C, V, D = vertex_features.shape
    flat = vertex_features.reshape(C * V, D).to(features.dtype)
    penalty = torch.where(valid.reshape(-1), 0.0, float("-inf")).to(features.dtype)
    P = features.shape[0]
    best_score = torch.empty(P, dtype=features.dtype)
    best_slot = torch.empty(P, dtype=torch.int64)
    # One similarity buffer for all chunks: a fresh (chunk, C*V) tensor per chunk is a
    # fresh mmap, and its page faults cost more than the product (6.7k cells x 3.5k
    # slots: 90 ms with 4096-cell chunks allocated each time, 19 ms with one buffer).
    buffer = torch.empty(min(chunk_cells, P), C * V, dtype=features.dtype)
    score_np, slot_np = best_score.numpy(), best_slot.numpy()
    for start in range(0, P, chunk_cells):
        stop = min(start + chunk_cells, P)
        sim = buffer[: stop - start]
        torch.mm(features[start:stop], flat.T, out=sim)
        sim += penalty
        # numpy's argmax, not torch.max(dim=1): both return the first maximum, but torch's
        # (values, indices) reduction took 6 ms of CPU for 727 x 3456 where numpy's argmax and
        # gather take 0.8 ms (torch 2.13, one thread); nearest_vertices went from 10.4 to 7.9 ms
        # on the benchmark scenes, a cost that grows with the foreground.
        row = sim.numpy()
        slot = row.argmax(axis=1)
        slot_np[start:stop] = slot
        score_np[start:stop] = np.take_along_axis(row, slot[:, None], axis=1)[:, 0]
    return best_score, best_slot // V, best_slot % V


def _as_chw(x: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor) or x.ndim != 3:
        shape = getattr(x, "shape", None)
        raise InputError(f"{name} must be a (D, h, w) tensor, got {type(x).__name__} of shape {shape}")
    return x


def _check_maps(
    mean: torch.Tensor,
    instance: torch.Tensor,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    pixels: F64,
) -> tuple[int, int, int, F64]:
    """``(D, h, w, pixels)`` of one image's maps and the bank, checked against each other."""
    mean = _as_chw(mean, "mean")
    instance = _as_chw(instance, "instance")
    D, h, w = mean.shape
    if tuple(instance.shape) != (D, h, w):
        raise InputError(f"instance must have shape {(D, h, w)}, got {tuple(instance.shape)}")
    if vertex_features.ndim != 3 or vertex_features.shape[2] != D:
        raise InputError(f"vertex_features must be (C, V, {D}), got {tuple(vertex_features.shape)}")
    C, V, _ = vertex_features.shape
    if tuple(valid.shape) != (C, V) or tuple(vertices.shape) != (C, V, 3):
        raise InputError(
            f"valid must be {(C, V)} and vertices {(C, V, 3)}, got {tuple(valid.shape)}, {tuple(vertices.shape)}"
        )
    pix = np.asarray(pixels, dtype=np.float64)
    if pix.shape != (h, w, 2):
        raise InputError(f"pixels must be {(h, w, 2)}, got {pix.shape}")
    return int(D), int(h), int(w), pix


def match_features(
    mean: torch.Tensor,
    instance: torch.Tensor,
    fg_mean: torch.Tensor | None,
    fg_instance: torch.Tensor | None,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    pixels: F64,
    options: MatchOptions | None = None,
    categories: list[int] | None = None,
) -> list[CategoryMatches]:
    """Match one image's feature maps to the prototype bank.

    Args:
        mean: (D, h, w) unit-normalised mean-branch features.
        instance: (D, h, w) unit-normalised instance-branch features.
        fg_mean: (h, w) foreground in [0, 1], or None (no foreground head: t2 alone).
        fg_instance: (h, w) foreground in [0, 1], or None.
        vertex_features: (C, V, D) unit-normalised vertex features.
        valid: (C, V) bool, False for padded slots.
        vertices: (C, V, 3) prototype vertices, unit-diagonal object frame.
        pixels: (h, w, 2) float64 full-image pixel (u, v) of each cell centre.
        options: thresholds; defaults to :class:`MatchOptions`.
        categories: 0-based categories to report (all when None). Matching still runs
            over all categories, so a cell closest to another category is not forced
            onto one of these.

    Returns:
        One :class:`CategoryMatches` per category with at least one matched cell, in
        category order.
    """
    opts = options or MatchOptions()
    D, h, w, pix = _check_maps(mean, instance, vertex_features, valid, vertices, pixels)
    C = vertex_features.shape[0]
    cand = torch.ones(h * w, dtype=torch.bool)
    if fg_mean is not None:
        cand &= fg_mean.reshape(-1) > opts.fg_threshold
    idx = torch.nonzero(cand).reshape(-1)
    if idx.numel() == 0:
        return []
    feats_m = mean.reshape(D, -1)[:, idx].T.contiguous()
    score, cat, vert = nearest_vertices(feats_m, vertex_features, valid, opts.chunk_cells)
    keep = score > opts.similarity_threshold
    idx, score, cat, vert = idx[keep], score[keep], cat[keep], vert[keep]
    if idx.numel() == 0:
        return []

    feats_i = instance.reshape(D, -1)[:, idx].T.contiguous()
    inst_ok = torch.ones(idx.numel(), dtype=torch.bool)
    if fg_instance is not None:
        inst_ok &= fg_instance.reshape(-1)[idx] > opts.fg_threshold
    wanted = set(range(C)) if categories is None else set(categories)
    out: list[CategoryMatches] = []
    for c in sorted(int(x) for x in torch.unique(cat).tolist()):
        if c not in wanted:
            continue
        sel = torch.nonzero(cat == c).reshape(-1)
        out.append(
            _category_matches(
                c, idx[sel], vert[sel], score[sel], feats_i[sel], inst_ok[sel], vertex_features, valid, vertices,
                pix, w, opts,
            )
        )
    return out


def _category_matches(
    c: int,
    cells: torch.Tensor,
    vert: torch.Tensor,
    score: torch.Tensor,
    feats_i: torch.Tensor,
    inst_ok: torch.Tensor,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    pix: F64,
    w: int,
    opts: MatchOptions,
) -> CategoryMatches:
    """The :class:`CategoryMatches` of category ``c`` at flat ``cells``, the instance branch matched within ``c``."""
    s_i, _, v_i = nearest_vertices(feats_i, vertex_features[c : c + 1], valid[c : c + 1], opts.chunk_cells)
    cells_flat = cells.numpy()
    return CategoryMatches(
        category_id=c,
        points2d=pix.reshape(-1, 2)[cells_flat],
        cells=np.stack([cells_flat // w, cells_flat % w], axis=1).astype(np.int64),
        points3d=vertices[c, vert].double().numpy(),
        vertex_ids=vert.numpy().astype(np.int64),
        scores=score.double().numpy(),
        points3d_instance=vertices[c, v_i].double().numpy(),
        scores_instance=s_i.double().numpy(),
        instance_valid=(inst_ok & (s_i > opts.instance_similarity_threshold)).numpy(),
    )


def match_category(
    mean: torch.Tensor,
    instance: torch.Tensor,
    fg_mean: torch.Tensor | None,
    fg_instance: torch.Tensor | None,
    vertex_features: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    pixels: F64,
    category: int,
    region: NDArray[np.bool_],
    options: MatchOptions | None = None,
) -> CategoryMatches | None:
    """Match the cells of a region to one category's vertices only (a 2D box whose category is known).

    Where another detector already says what the object is (a 2D box with a label), the
    cells inside it are matched within that category, both branches, instead of over all
    categories as :func:`match_features` does: a cell whose best vertex overall belongs to
    another category still gets its nearest vertex of this one. The foreground (t1) and
    similarity (t2) tests are those of :func:`match_features`.

    Args:
        mean, instance, fg_mean, fg_instance, vertex_features, valid, vertices, pixels:
            as for :func:`match_features`.
        category: 0-based category of the region.
        region: (h, w) bool, the cells to match.
        options: thresholds; defaults to :class:`MatchOptions`.

    Returns:
        The region's matches, or None when no cell passes the tests.

    Raises:
        InputError: on badly shaped input or a category out of range.
    """
    opts = options or MatchOptions()
    D, h, w, pix = _check_maps(mean, instance, vertex_features, valid, vertices, pixels)
    check_range("category", category, 0, vertex_features.shape[0] - 1, integer=True)
    inside = np.asarray(region)
    if inside.shape != (h, w) or inside.dtype != np.bool_:
        raise InputError(f"region must be a ({h}, {w}) bool array, got {inside.dtype} of shape {inside.shape}")
    cand = torch.from_numpy(inside.reshape(-1).copy())
    if fg_mean is not None:
        cand &= fg_mean.reshape(-1) > opts.fg_threshold
    idx = torch.nonzero(cand).reshape(-1)
    if idx.numel() == 0:
        return None
    c = int(category)
    feats_m = mean.reshape(D, -1)[:, idx].T.contiguous()
    score, _, vert = nearest_vertices(feats_m, vertex_features[c : c + 1], valid[c : c + 1], opts.chunk_cells)
    keep = score > opts.similarity_threshold
    idx, score, vert = idx[keep], score[keep], vert[keep]
    if idx.numel() == 0:
        return None
    inst_ok = torch.ones(idx.numel(), dtype=torch.bool)
    if fg_instance is not None:
        inst_ok &= fg_instance.reshape(-1)[idx] > opts.fg_threshold
    feats_i = instance.reshape(D, -1)[:, idx].T.contiguous()
    return _category_matches(c, idx, vert, score, feats_i, inst_ok, vertex_features, valid, vertices, pix, w, opts)
