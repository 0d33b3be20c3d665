"""Stateless: match detections to predicted tracks, the paper's Hungarian matching on IoU.

Two stages, both solved with SciPy's ``linear_sum_assignment`` (the one assignment solver):

1. IoU between predicted track boxes and detection boxes (reference pixels); a pair is kept
   only with IoU >= ``min_iou``.
2. What is left (typically a track that coasted through an occlusion and reappears displaced)
   is matched on the Mahalanobis distance of the detection's ground centre from the track's
   prediction, gated at ``chi2_gate`` and ``max_gate_m``: far-apart boxes never match.

>>> a = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float)
>>> b = np.array([[21, 0, 31, 10], [1, 0, 11, 10]], float)
>>> matches, ud, ut = associate_iou(a, b, min_iou=0.3)
>>> matches.tolist(), ud.tolist(), ut.tolist()
([[0, 1], [1, 0]], [], [])
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def iou_batch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``a`` (N, 4) with every box in ``b`` (M, 4), xyxy: (N, M)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    ax0, ay0, ax1, ay1 = (np.ascontiguousarray(a[:, i], float)[:, None] for i in range(4))
    bx0, by0, bx1, by1 = (np.ascontiguousarray(b[:, i], float) for i in range(4))
    inter = np.minimum(ax1, bx1)
    inter -= np.maximum(ax0, bx0)
    np.maximum(inter, 0.0, out=inter)
    h = np.minimum(ay1, by1)
    h -= np.maximum(ay0, by0)
    np.maximum(h, 0.0, out=h)
    inter *= h
    union = (ax1 - ax0) * (ay1 - ay0) + (bx1 - bx0) * (by1 - by0)
    union -= inter
    np.maximum(union, 1e-9, out=union)
    inter /= union
    return inter


def assign(cost: np.ndarray, allowed: np.ndarray):
    """Minimum-cost assignment restricted to allowed pairs: (pairs (K, 2) as [row, col])."""
    if cost.size == 0 or not allowed.any():
        return np.zeros((0, 2), np.int64)
    big = 1e6
    c = np.where(allowed, cost, big)
    r, k = linear_sum_assignment(c)
    ok = allowed[r, k]
    return np.stack([r[ok], k[ok]], 1).astype(np.int64)


def overlapping_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of boxes of ``a`` and ``b`` whose x intervals may overlap: ``b`` sorted by
    its left edge, each box of ``a`` is given the run of ``b`` that starts within its reach. About
    linear in the boxes where a full IoU matrix is quadratic."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.argsort(b[:, 0], kind="stable")
    bx0 = b[order, 0]
    wmax = float((b[:, 2] - b[:, 0]).max())
    lo = np.searchsorted(bx0, a[:, 0] - wmax, "left")
    hi = np.searchsorted(bx0, a[:, 2], "left")
    n = np.maximum(hi - lo, 0)
    ii = np.repeat(np.arange(len(a)), n)
    start = np.cumsum(n) - n
    jj = order[np.arange(int(n.sum())) - np.repeat(start - lo, n)]
    return ii, jj


#: below this many track x detection pairs the full IoU matrix is cheaper than finding the overlapping pairs
#: (the same pairs and the same IoUs: every pair outside :func:`overlapping_pairs` has IoU 0)
DENSE_PAIRS = 4096


def candidate_pairs(a: np.ndarray, b: np.ndarray, min_iou: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, IoU) of the pairs of boxes of ``a`` and ``b`` with IoU >= ``min_iou`` > 0, by i then j."""
    if len(a) * len(b) <= DENSE_PAIRS:
        iou = iou_batch(a, b)
        ii, jj = np.nonzero(iou >= min_iou)
        return ii, jj, iou[ii, jj]
    ii, jj = overlapping_pairs(a, b)
    iou = _iou_pairs(a[ii], b[jj])
    ok = iou >= min_iou
    return ii[ok], jj[ok], iou[ok]


def area(a: np.ndarray) -> np.ndarray:
    """Area of xyxy boxes (..., 4)."""
    return (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])


def intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection area of xyxy boxes (..., 4), broadcast: paired boxes (K, 4) with (K, 4), or every
    box with every other through ``a[:, None]`` and ``b[None]``."""
    w = np.minimum(a[..., 2], b[..., 2])
    w -= np.maximum(a[..., 0], b[..., 0])
    h = np.minimum(a[..., 3], b[..., 3])
    h -= np.maximum(a[..., 1], b[..., 1])
    np.maximum(w, 0.0, out=w)  # np.clip's dispatch costs more than the arithmetic on a few boxes
    np.maximum(h, 0.0, out=h)
    w *= h
    return w


def _iou_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of a[k] with b[k] for every k (both (K, 4))."""
    inter = intersection(a, b)
    return inter / np.maximum(area(a) + area(b) - inter, 1e-9)


def _solve_sparse(ii: np.ndarray, jj: np.ndarray, cost: np.ndarray, n: int, m: int) -> np.ndarray:
    """The assignment of :func:`assign` over the allowed pairs (ii, jj) only, by row.

    A row and a column that allow only each other are a pair of every optimal assignment (the
    solver first maximises the allowed pairs, and this one never competes); the solver sees only
    the rest: in free flow, nearly every box has one candidate."""
    if len(ii) == 0:
        return np.zeros((0, 2), np.int64)
    rc, cc = np.bincount(ii, minlength=n), np.bincount(jj, minlength=m)
    lone = (rc[ii] == 1) & (cc[jj] == 1)
    r1, k1 = ii[lone], jj[lone]
    rest = ~lone
    if rest.any():
        rows, ri = np.unique(ii[rest], return_inverse=True)
        cols, ci = np.unique(jj[rest], return_inverse=True)
        sub = np.full((len(rows), len(cols)), 1e6)
        ok = np.zeros(sub.shape, bool)
        sub[ri, ci], ok[ri, ci] = cost[rest], True
        r, k = linear_sum_assignment(sub)
        keep = ok[r, k]
        r1, k1 = np.concatenate([r1, rows[r[keep]]]), np.concatenate([k1, cols[k[keep]]])
    o = r1.argsort(kind="stable")
    out = np.empty((len(o), 2), np.int64)
    out[:, 0], out[:, 1] = r1[o], k1[o]
    return out


def unmatched(n: int, matched: np.ndarray) -> np.ndarray:
    """Indices in range(n) not in ``matched``, ascending (a mask: cheaper than a set difference)."""
    free = np.ones(n, bool)
    free[matched] = False
    return np.nonzero(free)[0]


def footprints(box: np.ndarray, u: np.ndarray, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """(length, width) in pixels of vehicles of heading ``u`` (K, 2 unit vectors, pixel frame) whose
    axis-aligned boxes are ``box`` (K, 4): a rectangle L x w turned to u has the box
    W = L|ux| + w|uy|, H = L|uy| + w|ux|; with w = ``aspect`` L (the two equations are ill-conditioned
    near 45 degrees on their own), L is their least-squares solution."""
    c, s = np.abs(u[:, 0]), np.abs(u[:, 1])
    p, q = c + aspect * s, s + aspect * c
    L = ((box[:, 2] - box[:, 0]) * p + (box[:, 3] - box[:, 1]) * q) / np.maximum(p * p + q * q, 1e-12)
    return L, aspect * L


def footprint_overlap(a: np.ndarray, b: np.ndarray, u: np.ndarray, aspect: float):
    """Paired boxes ``a``, ``b`` (K, 4) read as vehicles of one heading ``u`` each pair (K, 2, pixel
    frame; :func:`footprints`): (intersection, area of a, area of b) of the turned rectangles. On a
    road diagonal in the image the axis-aligned boxes of vehicles side by side or nose to tail
    overlap by half; their footprints do not."""
    La, wa = footprints(a, u, aspect)
    Lb, wb = footprints(b, u, aspect)
    d = 0.5 * (b[:, :2] + b[:, 2:]) - 0.5 * (a[:, :2] + a[:, 2:])
    along = d[:, 0] * u[:, 0] + d[:, 1] * u[:, 1]
    across = d[:, 1] * u[:, 0] - d[:, 0] * u[:, 1]
    oa = np.minimum(along + Lb / 2, La / 2) - np.maximum(along - Lb / 2, -La / 2)
    oc = np.minimum(across + wb / 2, wa / 2) - np.maximum(across - wb / 2, -wa / 2)
    return np.maximum(oa, 0.0) * np.maximum(oc, 0.0), La * wa, Lb * wb


def _solve_first(ii: np.ndarray, jj: np.ndarray, cost: np.ndarray, first: np.ndarray, n: int, k: int) -> np.ndarray:
    """:func:`_solve_sparse` in two rounds: the rows ``first`` (N,) bool over the allowed pairs, then the
    other rows over the columns the first left; matches by row."""
    f = first[ii]
    m1 = _solve_sparse(ii[f], jj[f], cost[f], n, k)
    taken = np.zeros(k, bool)
    taken[m1[:, 1]] = True
    g = ~f & ~taken[jj]
    m = np.concatenate([m1, _solve_sparse(ii[g], jj[g], cost[g], n, k)])
    return m[np.argsort(m[:, 0], kind="stable")]


def associate_iou(tracks_xyxy: np.ndarray, dets_xyxy: np.ndarray, min_iou: float, first: np.ndarray | None = None,
                  rescore=None):
    """Stage 1. Returns (matches (K, 2) [track, det] by track, unmatched dets, unmatched tracks).

    With ``min_iou`` > 0 only boxes whose x intervals overlap are scored (:func:`overlapping_pairs`):
    the same assignment as over the full IoU matrix, at a fraction of its cost with many boxes.
    ``first`` (N,) bool: those tracks are matched first, the others on the detections they left
    (the IoUs are computed once for both). ``rescore(i, j, iou) -> iou``: the pairs' overlap scored
    anew (the tracker's footprints on diagonal roads), then held to ``min_iou`` again."""
    n, k = len(tracks_xyxy), len(dets_xyxy)
    if rescore is not None:
        if min_iou > 0:
            ii, jj, iou = candidate_pairs(tracks_xyxy, dets_xyxy, min_iou)
        else:
            ii, jj = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(k), indexing="ij"))
            iou = iou_batch(tracks_xyxy, dets_xyxy).ravel()
        iou = rescore(ii, jj, iou)
        ok = iou >= min_iou
        ii, jj, cost = ii[ok], jj[ok], 1.0 - iou[ok]
        m = _solve_sparse(ii, jj, cost, n, k) if first is None else _solve_first(ii, jj, cost, first, n, k)
    elif first is not None and min_iou > 0:
        ii, jj, iou = candidate_pairs(tracks_xyxy, dets_xyxy, min_iou)
        m = _solve_first(ii, jj, 1.0 - iou, first, n, k)
    elif first is not None:
        a, b = np.nonzero(first)[0], np.nonzero(~first)[0]
        ma, uda, _ = associate_iou(tracks_xyxy[a], dets_xyxy, min_iou)
        mb, _, _ = associate_iou(tracks_xyxy[b], dets_xyxy[uda], min_iou)
        m = np.concatenate([np.stack([a[ma[:, 0]], ma[:, 1]], 1), np.stack([b[mb[:, 0]], uda[mb[:, 1]]], 1)])
        m = m[np.argsort(m[:, 0], kind="stable")]
    elif min_iou > 0:
        ii, jj, iou = candidate_pairs(tracks_xyxy, dets_xyxy, min_iou)
        m = _solve_sparse(ii, jj, 1.0 - iou, n, k)
    else:
        iou = iou_batch(tracks_xyxy, dets_xyxy)
        m = assign(1.0 - iou, iou >= min_iou)
    ud = unmatched(len(dets_xyxy), m[:, 1])
    ut = unmatched(len(tracks_xyxy), m[:, 0])
    return m, ud, ut


def associate_distance(pred_xy: np.ndarray, S_inv: np.ndarray, det_xy: np.ndarray, chi2_gate: float, max_gate_m: float,
                       allowed: np.ndarray | None = None):
    """Stage 2 on ground centres: pred (N, 2), innovation inverse covariances (N, 2, 2), dets (M, 2);
    ``allowed`` (N, M): pairs that may match at all (None: every pair within the gates).

    Returns (matches (K, 2) [track, det], unmatched dets, unmatched tracks).
    """
    if len(pred_xy) == 0 or len(det_xy) == 0:
        return np.zeros((0, 2), np.int64), np.arange(len(det_xy)), np.arange(len(pred_xy))
    nu = det_xy[None, :, :] - pred_xy[:, None, :]
    d2 = np.einsum("nmi,nij,nmj->nm", nu, S_inv, nu)
    dist = np.linalg.norm(nu, axis=2)
    ok = (d2 <= chi2_gate) & (dist <= max_gate_m)
    m = assign(d2, ok if allowed is None else ok & allowed)
    ud = unmatched(len(det_xy), m[:, 1])
    ut = unmatched(len(pred_xy), m[:, 0])
    return m, ud, ut
