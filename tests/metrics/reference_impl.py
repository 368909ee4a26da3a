"""A slow, scalar, loop-per-image re-implementation of both protocols, written from the specs.

shared/METRICS.md §4-5 (UniDP) and shared/METRICS_LAPOSE.md §5-7 (LaPose), followed line by line with
Python loops and the corner-based box IoU, and the "equivalent" AP formula (1/n_gt times the sum over TPs
of the max precision from there on). It serves as the brute-force reference of the vectorised
implementation on random records. It assumes inputs without exact copies (no NaN rotation errors) and
without tied scores, so it does not replicate quirks Q6/Q7/L1.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

CATS = ("bottle", "bowl", "camera", "can", "laptop", "mug")
Y_SYM = ("bottle", "bowl", "can")


def _norm(RT):
    s = np.cbrt(np.linalg.det(RT[:3, :3]))
    out = RT.copy()
    out[:3, :] /= s
    return out


def _box(RT, size):
    c = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]) * size
    pts = (RT[:3, :3] @ c.T).T + RT[:3, 3]
    return pts.min(0), pts.max(0)


def _iou(RT_p, size_p, RT_g, size_g, sym):
    def one(RT):
        lo1, hi1 = _box(RT, size_p)
        lo2, hi2 = _box(RT_g, size_g)
        d = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
        inter = 0.0 if (d < 0).any() else float(np.prod(d))
        return inter / (np.prod(hi1 - lo1) + np.prod(hi2 - lo2) - inter)

    if not sym:
        return one(RT_p)
    best = 0.0
    for k in range(20):
        a = 2 * math.pi * k / 20
        spin = np.eye(4)
        spin[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
        best = max(best, one(RT_p @ spin))
    return best


def _errors(RT_p, RT_g, ysym):
    R1 = RT_p[:3, :3] / np.cbrt(np.linalg.det(RT_p[:3, :3]))
    R2 = RT_g[:3, :3] / np.cbrt(np.linalg.det(RT_g[:3, :3]))
    if ysym:
        c = R1[:, 1] @ R2[:, 1] / (np.linalg.norm(R1[:, 1]) * np.linalg.norm(R2[:, 1]))
    else:
        c = (np.trace(R1 @ R2.T) - 1) / 2
    theta = math.degrees(math.acos(min(1.0, max(-1.0, c))))
    return theta, 100 * float(np.linalg.norm(RT_p[:3, 3] - RT_g[:3, 3]))


def _ap(flags, n_gt):
    flags = np.asarray(flags, dtype=bool)
    if len(flags) == 0:
        return 0.0
    if n_gt == 0:
        return math.nan
    prec = np.cumsum(flags) / np.arange(1, len(flags) + 1)
    return float(sum(prec[k:].max() for k in np.flatnonzero(flags)) / n_gt)


def _split(rec, c, family):
    gi = [j for j, v in enumerate(rec["gt_class_ids"]) if v == c + 1]
    pi = [i for i, v in enumerate(rec["pred_class_ids"]) if v == c + 1]
    f = _norm if family == "scale_agnostic" else (lambda x: x)
    g = [(f(rec["gt_RTs"][j]), rec["gt_scales"][j], rec["gt_handle_visibility"][j]) for j in gi]
    p = [(f(rec["pred_RTs"][i]), rec["pred_scales"][i], rec["pred_scores"][i]) for i in pi]
    return g, p


def _sym(c, hv):
    return CATS[c] in Y_SYM or (CATS[c] == "mug" and hv == 0)


def unidp(records, family, tau, deg, sh):
    """(iou_ap (6, T), pose_ap (6, D, S)) of the UniDP protocol (METRICS.md §4)."""
    iou_flags = [[] for _ in CATS]
    pose_flags = [[] for _ in CATS]
    n_gt = [0] * len(CATS)
    for rec in records:
        for c in range(len(CATS)):
            g, p = _split(rec, c, family)
            n_gt[c] += len(g)
            if not p:
                continue
            if not g:
                iou_flags[c] += [[False] * len(tau) for _ in p]
                continue
            mn = np.array([[_iou(_norm(a), sa, _norm(b), sb, _sym(c, hv)) for b, sb, hv in g] for a, sa, _ in p])
            m = np.array([[_iou(a, sa, b, sb, _sym(c, hv)) for b, sb, hv in g] for a, sa, _ in p])
            mn, m = mn.astype(np.float32), m.astype(np.float32)
            r, cc = linear_sum_assignment(-mn)
            partner = dict(zip(r, cc, strict=True))
            for i in range(len(p)):
                iou_flags[c].append([i in partner and float(m[i, partner[i]]) > t for t in tau])
            kept = [i for i in range(len(p)) if i in partner and mn[i, partner[i]] > 0.1]
            if not kept:
                continue
            err = [[_errors(p[i][0], b, _sym(c, hv)) for b, _, hv in g] for i in kept]
            th = np.array([[e[0] for e in row] for row in err], dtype=np.float32)
            dt = np.array([[e[1] for e in row] for row in err], dtype=np.float32)
            r2, c2 = linear_sum_assignment(dt + th)
            partner2 = dict(zip(r2, c2, strict=True))
            for a in range(len(kept)):
                j = partner2.get(a)
                pose_flags[c].append(
                    [[j is not None and float(th[a, j]) < d and float(dt[a, j]) < s for s in sh] for d in deg]
                )
    return _finish(iou_flags, pose_flags, n_gt, tau, deg, sh)


def lapose(records, family, tau, deg, sh):
    """(iou_ap, pose_ap) of the LaPose protocol (METRICS_LAPOSE.md §5-7)."""
    iou_flags = [[] for _ in CATS]
    pose_flags = [[] for _ in CATS]
    n_gt = [0] * len(CATS)
    for rec in records:
        for c in range(len(CATS)):
            g, p = _split(rec, c, family)
            n_gt[c] += len(g)
            p = sorted(p, key=lambda x: -x[2])
            m = np.array([[_iou(a, sa, b, sb, _sym(c, hv)) for b, sb, hv in g] for a, sa, _ in p]).reshape(
                len(p), len(g)
            )
            m = m.astype(np.float32)
            matched_at = {}
            for t in [*tau, 0.1]:
                used = set()
                for i in range(len(p)):
                    for j in np.argsort(-m[i], kind="stable"):
                        if j in used:
                            continue
                        if float(m[i, j]) > t:
                            used.add(j)
                            matched_at[(i, t)] = True
                        break
            for i in range(len(p)):
                iou_flags[c].append(([matched_at.get((i, t), False) for t in tau], p[i][2]))
            kept = [i for i in range(len(p)) if matched_at.get((i, 0.1), False)]
            err = [[_errors(p[i][0], b, _sym(c, hv)) for b, _, hv in g] for i in kept]
            tp = np.zeros((len(kept), len(deg), len(sh)), dtype=bool)
            for di, d in enumerate(deg):
                for si, s in enumerate(sh):
                    used = set()
                    for a in range(len(kept)):
                        for j in sorted(range(len(g)), key=lambda j: err[a][j][0] + err[a][j][1]):
                            if j in used or err[a][j][0] > d or err[a][j][1] > s:
                                continue
                            used.add(j)
                            tp[a, di, si] = True
                            break
            for a, i in enumerate(kept):
                pose_flags[c].append((tp[a].tolist(), p[i][2]))
    for c in range(len(CATS)):  # the AP ranks a whole category by score
        iou_flags[c] = [f for f, _ in sorted(iou_flags[c], key=lambda x: -x[1])]
        pose_flags[c] = [f for f, _ in sorted(pose_flags[c], key=lambda x: -x[1])]
    return _finish(iou_flags, pose_flags, n_gt, tau, deg, sh)


def _finish(iou_flags, pose_flags, n_gt, tau, deg, sh):
    iou_ap = np.zeros((len(CATS), len(tau)))
    pose_ap = np.zeros((len(CATS), len(deg), len(sh)))
    for c in range(len(CATS)):
        f = np.array(iou_flags[c], dtype=bool).reshape(-1, len(tau))
        iou_ap[c] = [_ap(f[:, k], n_gt[c]) for k in range(len(tau))]
        q = np.array(pose_flags[c], dtype=bool).reshape(-1, len(deg), len(sh))
        pose_ap[c] = [[_ap(q[:, d, s], n_gt[c]) for s in range(len(sh))] for d in range(len(deg))]
    return iou_ap, pose_ap
