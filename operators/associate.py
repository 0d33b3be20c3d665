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
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def _solve(cost: np.ndarray, allowed: np.ndarray):
    """Minimum-cost assignment restricted to allowed pairs: (pairs (K, 2) as [row, col])."""
    if cost.size == 0 or not allowed.any():
        return np.zeros((0, 2), np.int64)
    big = 1e6
    c = np.where(allowed, cost, big)
    r, k = linear_sum_assignment(c)
    ok = allowed[r, k]
    return np.stack([r[ok], k[ok]], 1).astype(np.int64)


def unmatched(n: int, matched: np.ndarray) -> np.ndarray:
    """Indices in range(n) not in ``matched``, ascending (a mask: cheaper than a set difference)."""
    free = np.ones(n, bool)
    free[matched] = False
    return np.nonzero(free)[0]


def associate_iou(tracks_xyxy: np.ndarray, dets_xyxy: np.ndarray, min_iou: float):
    """Stage 1. Returns (matches (K, 2) [track, det], unmatched dets, unmatched tracks)."""
    iou = iou_batch(tracks_xyxy, dets_xyxy)
    m = _solve(1.0 - iou, iou >= min_iou)
    ud = unmatched(len(dets_xyxy), m[:, 1])
    ut = unmatched(len(tracks_xyxy), m[:, 0])
    return m, ud, ut


def associate_distance(pred_xy: np.ndarray, S_inv: np.ndarray, det_xy: np.ndarray, chi2_gate: float, max_gate_m: float):
    """Stage 2 on ground centres: pred (N, 2), innovation inverse covariances (N, 2, 2), dets (M, 2).

    Returns (matches (K, 2) [track, det], unmatched dets, unmatched tracks).
    """
    if len(pred_xy) == 0 or len(det_xy) == 0:
        return np.zeros((0, 2), np.int64), np.arange(len(det_xy)), np.arange(len(pred_xy))
    nu = det_xy[None, :, :] - pred_xy[:, None, :]
    d2 = np.einsum("nmi,nij,nmj->nm", nu, S_inv, nu)
    dist = np.linalg.norm(nu, axis=2)
    m = _solve(d2, (d2 <= chi2_gate) & (dist <= max_gate_m))
    ud = unmatched(len(det_xy), m[:, 1])
    ut = unmatched(len(pred_xy), m[:, 0])
    return m, ud, ut
