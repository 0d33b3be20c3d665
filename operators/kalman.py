"""Stateful: the tracker. One constant-velocity Kalman filter per track, vectorised over all tracks,
in ground metres; the paper's occlusion handling.

Call once per frame, even with no detections (STYLE.md, after SORT). Per frame:

1. predict every track to the frame's log time (white-noise acceleration ``accel_sigma``);
2. :mod:`operators.associate` matches detections to predictions (IoU, the tracks held first and the
   tentative ones on what they left; then gated distance);
3. matched tracks are corrected with the detection's ground centre (``meas_sigma_m``);
4. unmatched detections start tentative tracks; a track is confirmed after ``min_hits``
   detections; a tentative track that misses is dropped; a confirmed track that loses its
   detections coasts on its prediction for at most ``coast_per_hit_s`` per detection it had, and
   never more than ``max_coast_s`` seconds of log time (a car
   under a tree keeps its id when it reappears) and is dropped after, or as soon as its
   prediction leaves the image.
5. an ended track (it left the image, or was lost after coasting) waits in a pool for ``reid_s``
   (at most ``reid_max`` of them, the oldest go first); a new track that is confirmed where a
   pooled one is predicted to be, of its size and with its velocity, takes that id back (a parked
   car that drifted out of view at the image's edge and comes back, a vehicle hidden longer than
   a coast): a standing vehicle is looked for where it stood, within ``reid_m``; a moving one
   along its velocity, the gate growing by ``reid_spread`` of the distance it went. A new track
   where one stood is confirmed once ``reid_hold_s`` old, when its velocity is known.

**The road frame.** Detections that carry road-frame boxes (``Detections.xyxy_road``: the detector
found them in the frame turned to the road, :mod:`operators.stabilise`) are tracked in that frame
(``ctx.turned()``): every overlap test sees the tight boxes of vehicles along its axes, and the
filters' ground frame turns with it (x along the road). The tracks are given back in the run's
ground frame (positions and velocities turned back by ``ctx.ground_turn()``; frame boxes round the
road-frame boxes). The turn is fixed for the run, so the state never mixes the two frames.

Track ids come from the state's ``next_id``, never from a global counter. The state is plain
arrays; eviction is the dropping rule above, so memory follows the vehicles in view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harpy.schemas.messages import Detections, Tracks
from harpy.streams.errors import BadInput, fmt_time
from harpy.streams.validate import Limit, checked

from .associate import (DENSE_PAIRS, area, assign, associate_distance, associate_iou, footprint_overlap, intersection,
                        overlapping_pairs, unmatched)

_FIELDS = ("id", "X", "P", "wh", "hits", "last_meas_ns", "born_ns", "confirmed", "hd", "cls", "x0")
_POOL = ("pool_id", "pool_X", "pool_wh", "pool_ns", "pool_hits", "pool_life", "pool_went")
HEADING_MPS = 2.0  # a track this fast has a heading (kept while it stands)
FOOTPRINT_MIN = 0.1  # footprints overlapping less than this (IoU, or share) are two vehicles, whatever their boxes say
REID_CHI2 = 9.21  # a new track's velocity against an ended one's: chi-square, 2 degrees of freedom, 99%


@checked({
    "min_iou": Limit(0, 1), "chi2_gate": Limit(0, 1000, lo_open=True), "max_gate_m": Limit(0, 100, lo_open=True, unit="m"),
    "accel_sigma": Limit(0, 50, lo_open=True, unit="m/s2"), "meas_sigma_m": Limit(0, 20, lo_open=True, unit="m"),
    "min_hits": Limit(1, 100, kind="int"), "max_coast_s": Limit(0, 60, unit="s"), "coast_per_hit_s": Limit(0, 60, unit="s"),
    "init_speed_sigma": Limit(0, 100, lo_open=True, unit="m/s"), "dup_overlap": Limit(0, 2, lo_open=True, what="above 1: never"),
    "part_inside": Limit(0, 2, lo_open=True, what="above 1: never"), "established_s": Limit(0, 600, unit="s"),
    "axis_m": Limit(0, 50, unit="m", what="a part or duplicate lies this close to the track's axis; 0: no test"),
    "high_score": Limit(0, 1, what="0: every box is confident"), "low_min_iou": Limit(0, 1, lo_open=True),
    "far_size_ratio": Limit(0, 100, what="0: no size test"),
    "coast_in_image": Limit(0, 1, what="0: only the centre rule"),
    "reid_s": Limit(0, 3600, unit="s", what="0: no re-identification"), "reid_max": Limit(1, 100000, kind="int"),
    "reid_m": Limit(0, 100, lo_open=True, unit="m"), "reid_spread": Limit(0, 10),
    "reid_size": Limit(1, 100, lo_open=True), "reid_dv_mps": Limit(0, 100, lo_open=True, unit="m/s"),
    "reid_hold_s": Limit(0, 60, unit="s"), "reid_drove_m": Limit(0, 1000, unit="m"),
    "reid_queue_s": Limit(0, 3600, unit="s"), "low_starts": Limit(kind="bool"), "confirmed_first": Limit(kind="bool"),
    "low_parts": Limit(kind="bool"),
    "footprint_deg": Limit(0, 90, unit="deg", what="above 45: never"), "footprint_aspect": Limit(0, 1, lo_open=True),
})
@dataclass(frozen=True)
class Config:
    """``min_iou``: least IoU for a stage-1 match (raise: fewer wrong matches, more lost tracks);
    ``chi2_gate``/``max_gate_m``: stage-2 gates; ``accel_sigma``: process noise, m/s^2 (raise: follows
    braking faster, noisier speed); ``meas_sigma_m``: detection centre noise, m; ``min_hits``:
    detections before a track is confirmed; ``max_coast_s``: longest coast through an occlusion;
    ``coast_per_hit_s``: a track may coast for this much per detection it has had, up to
    ``max_coast_s`` (a vehicle followed for a while coasts the full time under a tree; a flickering
    false detection, confirmed on a few hits, does not linger); ``init_speed_sigma``: prior speed
    uncertainty of a new track, m/s; ``dup_overlap``: two tracks whose boxes overlap by more than this
    share of the smaller are one vehicle (the younger is dropped); ``part_inside``: an unmatched
    detection with this share inside a matched track's predicted box is part of that vehicle;
    ``established_s``: a track older than this that a coasting one drifts onto keeps its id (the
    coast goes); a younger one is the coasting vehicle found again, and gives way to it;
    ``axis_m``: a part or a duplicate must also lie within this distance of the track's axis (the
    line through it along its last heading), where it has one: on a road diagonal in the image a
    truck's axis-aligned box covers the cars beside it, which are 3 m or more off its axis;
    ``high_score``: boxes scoring below this are not confident (ByteTrack): they are matched only by
    overlap (IoU >= ``low_min_iou``), only to tracks the confident boxes left, never by distance, and
    start a track unless ``low_starts`` (raise: fewer identity switches on clutter; 0: every box is
    confident); ``low_starts``: a box under ``high_score`` that matched no track starts one (births
    as with ``high_score`` 0: a vehicle the detector scores low is not counted late);
    ``far_size_ratio``: the distance stage matches a box only if its area is within this factor of
    the track's (0: no test); ``coast_in_image``: a coasting track ends once less than this share of
    its predicted box lies inside the image (a vehicle there would be detected; 0: only the centre
    rule below); ``reid_s``: how long an ended track waits to be found again (0: never, and tracks
    are confirmed at ``min_hits``); ``reid_max``: the most ended tracks kept (the oldest go first);
    ``reid_m``: how far from where a standing vehicle was last measured it may come back;
    ``reid_spread``: a moving one's gate grows by this share of the distance its velocity took it
    since; ``reid_size``: the new track's longer box side within this factor of the ended one's;
    ``reid_dv_mps``: its velocity within this of the ended one's (beside the new filter's own
    uncertainty; for a moving one plus ``reid_spread`` of its speed); ``reid_hold_s``: a new track
    that may be a standing ended one is confirmed only this old, when its velocity tells a parked car
    from one driving past it; ``reid_drove_m``, ``reid_queue_s``: a track that went this far and stood
    at its end (traffic in a queue, which drives on) is looked for only this long; ``confirmed_first``:
    in the IoU stage the held tracks (confirmed, or waiting on re-identification) take their boxes
    first and the tentative ones match what they left (ByteTrack's order; off: one joint assignment,
    where a track born the frame before on a second box of a vehicle could take the vehicle's box from
    its own track); ``low_parts``: a box under ``high_score`` that matched no track and lies inside a
    matched track's box is a part of that vehicle (as ``part_inside`` for confident boxes), never a
    new track; ``footprint_deg``: where a track's heading lies at least this far from both image axes
    (a road diagonal in the image), every overlap test (stage 1, low-score boxes, parts, duplicates)
    also reads its box and the other as footprints, rectangles turned to the track's heading and
    ``footprint_aspect`` as wide as they are long, and a pair whose footprints overlap by less than
    ``FOOTPRINT_MIN`` (IoU, or share) is two vehicles whatever their boxes' overlap (on a 35-degree
    road the axis-aligned boxes of trucks side by side overlap by two thirds; their footprints do
    not). Only a veto: where the footprints do overlap the boxes decide as before, so box jitter on
    a queued vehicle does not lose its match (scoring pairs by footprint IoU instead lost IDF1);
    above 45: never."""

    min_iou: float = 0.15
    chi2_gate: float = 16.0
    max_gate_m: float = 8.0
    accel_sigma: float = 2.5
    meas_sigma_m: float = 0.35
    min_hits: int = 3
    max_coast_s: float = 2.5
    coast_per_hit_s: float = 0.1
    init_speed_sigma: float = 15.0
    dup_overlap: float = 0.7
    part_inside: float = 0.7
    established_s: float = 1.0
    axis_m: float = 1.5
    high_score: float = 0.5
    low_min_iou: float = 0.3
    far_size_ratio: float = 0.0
    coast_in_image: float = 0.8
    reid_s: float = 120.0
    reid_max: int = 256
    reid_m: float = 3.0
    reid_spread: float = 0.2
    reid_size: float = 1.5
    reid_dv_mps: float = 1.0
    reid_hold_s: float = 1.0
    reid_drove_m: float = 10.0
    reid_queue_s: float = 5.0
    low_starts: bool = True
    confirmed_first: bool = True
    low_parts: bool = True
    footprint_deg: float = 15.0
    footprint_aspect: float = 0.35

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


@dataclass
class State:
    id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    X: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))        # x, y, vx, vy (m, m/s)
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    wh: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))       # box size, reference px
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_meas_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    born_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # log time of the first detection
    confirmed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    hd: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))       # last heading (unit, ground), 0: none yet
    cls: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))  # class of the last matched detection
    x0: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))       # ground position of the first detection
    next_id: int = 1
    t_ns: int | None = None
    # the pool of ended tracks (re-identification), oldest first: id, position at its last measurement
    # and velocity (m, m/s), box size (reference px), time of that measurement, hits
    pool_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pool_X: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    pool_wh: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    pool_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pool_hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pool_life: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s from its first to its last measurement
    pool_went: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m from its first to its last measured place

    def select(self, mask) -> None:
        for f in _FIELDS:
            setattr(self, f, getattr(self, f)[mask])

    def select_pool(self, mask) -> None:
        for f in _POOL:
            setattr(self, f, getattr(self, f)[mask])


def _inv2(S: np.ndarray) -> np.ndarray:
    """Inverses of (n, 2, 2) matrices in closed form."""
    a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(S)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = d / det, -b / det, -c / det, a / det
    return out


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st

    def snapshot(self) -> State:
        s = self.st
        return State(**{f: getattr(s, f).copy() for f in _FIELDS + _POOL}, next_id=s.next_id, t_ns=s.t_ns)

    def on_eof(self) -> list:
        return []

    def _predict(self, dt: float) -> None:
        """X <- F X, P <- F P F' + Q for F = [[I, dt I], [0, I]], written out by 2x2 blocks (a
        batched 4x4 matmul costs more than the arithmetic)."""
        st, q = self.st, self.cfg.accel_sigma ** 2
        st.X[:, :2] += dt * st.X[:, 2:]
        P = st.P
        A, B, C = P[:, :2, :2], P[:, :2, 2:], P[:, 2:, 2:]
        Bt = P[:, 2:, :2]
        A += dt * (B + Bt) + dt * dt * C  # uses B and C before they change
        B += dt * C
        Bt += dt * C
        # Q (white-noise acceleration) in one broadcast add: its zeros leave P's other entries as they are
        a, b, c = q * dt ** 3 / 3, q * dt ** 2 / 2, q * dt
        P += np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]])

    def _innovation_inv(self) -> np.ndarray:
        return _inv2(self.st.P[:, :2, :2] + self.cfg.meas_sigma_m ** 2 * np.eye(2))

    def _update(self, idx: np.ndarray, z: np.ndarray) -> None:
        st = self.st
        if len(idx) == 0:
            return
        P = st.P[idx]
        K = P[:, :, :2] @ _inv2(P[:, :2, :2] + self.cfg.meas_sigma_m ** 2 * np.eye(2))  # (k, 4, 2)
        nu = z - st.X[idx, :2]
        st.X[idx] += (K @ nu[:, :, None])[:, :, 0]
        st.P[idx] = P - K @ P[:, :2, :]  # (I - K H) P with H = [I 0]

    def _footprint_dirs(self, ctx) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) each track's last heading as a unit vector in reference pixels, and (N,) which tracks
        are compared by footprint (a heading at least ``footprint_deg`` from both image axes)."""
        st, cfg = self.st, self.cfg
        n = len(st.id)
        has = st.hd.any(1) if n else np.zeros(0, bool)
        if not cfg.footprint_deg <= 45 or not has.any():
            return np.zeros((n, 2)), np.zeros(n, bool)
        v = ctx.ground_to_ref(st.X[:, :2] + st.hd) - ctx.ground_to_ref(st.X[:, :2])
        norm = np.hypot(v[:, 0], v[:, 1])
        u = v / np.maximum(norm, 1e-12)[:, None]
        ang = np.degrees(np.arctan2(np.abs(u[:, 1]), np.abs(u[:, 0])))
        return u, has & (norm > 0) & (np.minimum(ang, 90.0 - ang) >= cfg.footprint_deg)

    def _rescorer(self, tb: np.ndarray, db: np.ndarray, u: np.ndarray, fp: np.ndarray):
        """``associate_iou``'s ``rescore`` for track boxes ``tb`` and detection boxes ``db``: the pairs
        of a track compared by footprint get their footprints' IoU (None where there is none)."""
        if not fp.any():
            return None
        aspect = self.cfg.footprint_aspect

        def rescore(ii, jj, iou):
            k = fp[ii]
            if k.any():
                inter, aa, ab = footprint_overlap(tb[ii[k]], db[jj[k]], u[ii[k]], aspect)
                iou = iou.copy()
                iou[k] *= inter / np.maximum(aa + ab - inter, 1e-9) >= FOOTPRINT_MIN
            return iou
        return rescore

    def _overlaps(self, pred_box: np.ndarray, dref: np.ndarray, cand: np.ndarray, u=None, fp=None):
        """Stage 1 (IoU) of the detections ``cand`` (indices into ``dref``). With ``confirmed_first`` the
        tracks that are held (confirmed, or waiting on re-identification) take their boxes first and
        the tentative ones match what they left (ByteTrack's order): a box that a tentative track born
        on one half of a vehicle overlaps more is still the held track's. Returns (matches [track,
        det] by track, unmatched detections, unmatched tracks), indices into ``pred_box`` and ``dref``."""
        st, cfg = self.st, self.cfg
        held = st.confirmed | (st.hits >= cfg.min_hits)
        first = None if not cfg.confirmed_first or held.all() or not held.any() else held
        rescore = None if fp is None else self._rescorer(pred_box, dref[cand], u, fp)
        m, ud, ut = associate_iou(pred_box, dref[cand], cfg.min_iou, first, rescore)
        m[:, 1] = cand[m[:, 1]]
        return m, cand[ud], ut

    def _parts(self, pred_box, m1, meas, dref, ud, dz, u=None, fp=None):
        """Unmatched detections lying inside the predicted box of a track matched this frame are parts of
        its vehicle (a gantry or a bridge cuts a vehicle in two): its measurement becomes the union
        of its detections. Returns (measured boxes, unmatched detections left, detections used)."""
        cfg = self.cfg
        none = np.zeros(0, np.int64)
        if not len(ud) or not len(m1):
            return meas, ud, none
        # matched tracks x unmatched detections (few): the share of each detection inside each box
        bt, bd = pred_box[m1[:, 0]], dref[ud]
        inside = intersection(bt[:, None], bd[None]) / np.maximum(area(bd), 1e-9)
        if fp is not None and fp[m1[:, 0]].any():  # a track on a diagonal road: the share of each footprint
            r = np.nonzero(fp[m1[:, 0]])[0]
            rr, cc = np.repeat(r, len(ud)), np.tile(np.arange(len(ud)), len(r))
            inter, _, ab = footprint_overlap(bt[rr], bd[cc], u[m1[rr, 0]], cfg.footprint_aspect)
            inside[rr, cc] *= inter / np.maximum(ab, 1e-9) >= FOOTPRINT_MIN
        deep = inside > cfg.part_inside
        if not deep.any():
            return meas, ud, none
        if cfg.axis_m > 0:  # only where it could decide: a share at most part_inside makes no part anyway
            r, c = np.nonzero(deep)
            off = ~self._on_axis_pairs(m1[r, 0], dz[ud[c]])  # dz: the detections' ground centres
            inside[r[off], c[off]] = 0.0
        # each part to the one track it lies deepest in (ties: the first match)
        rows = inside.argmax(0)
        jj_s = np.nonzero(inside[rows, np.arange(len(ud))] > cfg.part_inside)[0]
        if not len(jj_s):
            return meas, ud, none
        rows = rows[jj_s]
        meas = meas.copy()
        np.minimum.at(meas[:, 0], rows, bd[jj_s, 0])
        np.minimum.at(meas[:, 1], rows, bd[jj_s, 1])
        np.maximum.at(meas[:, 2], rows, bd[jj_s, 2])
        np.maximum.at(meas[:, 3], rows, bd[jj_s, 3])
        left = np.ones(len(ud), bool)
        left[jj_s] = False
        return meas, ud[left], ud[jj_s]

    def _on_axis_pairs(self, rows: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """(K,): does each point (ground m) lie within ``axis_m`` of the axis of the track of its own row
        (the line through it along its last heading)? True where the track has no heading yet (the box
        test alone decides)."""
        st = self.st
        h = st.hd[rows]
        d = pts - st.X[rows, :2]
        lateral = np.abs(d[:, 0] * h[:, 1] - d[:, 1] * h[:, 0])
        return (lateral <= self.cfg.axis_m) | ~h.any(1)

    def _duplicates(self, c_ref: np.ndarray, measured: np.ndarray, t_ns: int, ctx) -> np.ndarray:
        """Tracks on the same vehicle as another (their boxes overlap by more than ``dup_overlap`` of
        the smaller): a vehicle found twice, or a new track beside the coasting one it should have
        been. The older track (confirmed first, then the lower id) keeps its id, and takes the other's
        state where only the other was measured this frame, unless the other is established (older
        than ``established_s``): then the older is a stale coast over another vehicle, and goes.
        Returns the mask of tracks to drop."""
        st, cfg = self.st, self.cfg
        drop = np.zeros(len(st.id), bool)
        if len(st.id) < 2:
            return drop
        box = np.concatenate([c_ref - st.wh / 2, c_ref + st.wh / 2], 1)
        sizes = st.wh[:, 0] * st.wh[:, 1]
        n = len(box)
        if n * n <= DENSE_PAIRS:
            # every pair at once, in overlapping_pairs' order (by i, then by the other box's left edge)
            order = box[:, 0].argsort(kind="stable")
            bo = box[order]
            over = intersection(box[:, None], bo[None]) / np.maximum(np.minimum(sizes[:, None], sizes[order][None]), 1e-9)
            over[~(np.arange(n)[:, None] < order[None])] = 0.0
            i, k = np.nonzero(over > cfg.dup_overlap)
            j, over = order[k], over[i, k]
        else:
            i, j = overlapping_pairs(box, box)
            i, j = i[i < j], j[i < j]
            over = intersection(box[i], box[j]) / np.maximum(np.minimum(sizes[i], sizes[j]), 1e-9)
        if not len(i):
            return drop
        u, fp = self._footprint_dirs(ctx)
        f = fp[i] | fp[j]
        if f.any():  # either on a diagonal road: the footprints' overlap, turned to the heading of one that has it
            k = np.nonzero(f)[0]
            uk = np.where(fp[i[k], None], u[i[k]], u[j[k]])
            inter, aa, ab = footprint_overlap(box[i[k]], box[j[k]], uk, cfg.footprint_aspect)
            over = over.copy()
            over[k] *= inter / np.maximum(np.minimum(aa, ab), 1e-9) >= FOOTPRINT_MIN
        sel = over > cfg.dup_overlap
        if cfg.axis_m > 0 and sel.any():  # beside each other on a diagonal road: two vehicles
            k = np.nonzero(sel)[0]
            pi, qj = i[k], j[k]
            near = self._on_axis_pairs(pi, st.X[qj, :2]) & self._on_axis_pairs(qj, st.X[pi, :2])
            sel[k[~near]] = False
        for p, q in zip(i[sel].tolist(), j[sel].tolist()):
            if drop[p] or drop[q]:
                continue
            # keeper: confirmed first, then the older id
            keep, other = (p, q) if (not st.confirmed[p], st.id[p]) < (not st.confirmed[q], st.id[q]) else (q, p)
            if measured[other] and not measured[keep]:
                if t_ns - st.born_ns[other] > cfg.established_s * 1e9:
                    # a coasting track drifted onto another vehicle's established track: the coast is stale
                    drop[keep] = True
                    continue
                # a track born on a coasting one: the same vehicle found again, under its old id
                st.X[keep], st.P[keep], st.wh[keep] = st.X[other], st.P[other], st.wh[other]
                st.last_meas_ns[keep] = st.last_meas_ns[other]
                measured[keep] = True
            st.hits[keep] = max(st.hits[keep], st.hits[other])
            drop[other] = True
        return drop

    def _pool(self, ended: np.ndarray, t: int) -> None:
        """Ended tracks (mask ``ended``) into the pool, as they were at their last measurement; the pool's
        entries older than ``reid_s`` go, and the oldest beyond ``reid_max``."""
        st, cfg = self.st, self.cfg
        if ended.any():
            r = np.nonzero(ended)[0]
            X = st.X[r].copy()
            X[:, :2] -= X[:, 2:] * ((t - st.last_meas_ns[r]) / 1e9)[:, None]  # back along the coast it made
            st.pool_id = np.concatenate([st.pool_id, st.id[r]])
            st.pool_X = np.concatenate([st.pool_X, X])
            st.pool_wh = np.concatenate([st.pool_wh, st.wh[r]])
            st.pool_ns = np.concatenate([st.pool_ns, st.last_meas_ns[r]])
            st.pool_hits = np.concatenate([st.pool_hits, st.hits[r]])
            st.pool_life = np.concatenate([st.pool_life, (st.last_meas_ns[r] - st.born_ns[r]) / 1e9])
            st.pool_went = np.concatenate([st.pool_went, np.linalg.norm(X[:, :2] - st.x0[r], axis=1)])
            order = np.lexsort((st.pool_id, st.pool_ns))  # oldest first; ties by id
            st.select_pool(order)
        keep = st.pool_ns >= t - cfg.reid_s * 1e9
        keep[:max(0, len(keep) - cfg.reid_max)] = False
        if not keep.all():
            st.select_pool(keep)

    def _reidentify(self, t: int) -> None:
        """Confirm the tracks measured ``min_hits`` times. One that lies where an ended track of the pool
        is predicted to be and of its size waits until it is ``reid_hold_s`` old (its velocity known
        well enough to tell a standing vehicle from one driving past), then takes that id back if its
        velocity is the ended one's too (one each: the nearest, by assignment)."""
        st, cfg = self.st, self.cfg
        keep = st.pool_ns >= t - cfg.reid_s * 1e9
        if not keep.all():
            st.select_pool(keep)
        new = np.nonzero(~st.confirmed & (st.hits >= cfg.min_hits) & (st.last_meas_ns == t))[0]
        if not len(new):
            return
        if not len(st.pool_id):
            st.confirmed[new] = True
            return
        gap = (t - st.pool_ns) / 1e9
        v = st.pool_X[:, 2:]
        speed = np.hypot(v[:, 0], v[:, 1])
        # moving: by its velocity and by the way it went (a standing car's track that a clutter box or a
        # passing car pulled at the end has a velocity but went nowhere)
        life = np.maximum(st.pool_life, 1e-9)
        moving = (speed >= HEADING_MPS) & (st.pool_went / life >= HEADING_MPS)
        # traffic that stood at its end (a queue) drives on: looked for where it stood only a short while
        queued = ~moving & (st.pool_went >= cfg.reid_drove_m) & (gap > cfg.reid_queue_s)
        v_now = np.where(moving[:, None], v, 0.0)  # a standing vehicle is looked for where it stood
        pred = st.pool_X[:, :2] + v_now * gap[:, None]
        gate = cfg.reid_m + cfg.reid_spread * speed * gap * moving
        d = np.linalg.norm(st.X[new, None, :2] - pred[None], axis=2)
        # size: the longer sides (the image's edge cuts a vehicle that leaves or comes back across it: the
        # other side is what is left in view)
        r = st.wh[new].max(1)[:, None] / np.maximum(st.pool_wh.max(1), 1e-9)[None]
        ok = (d <= gate) & (r <= cfg.reid_size) & (r >= 1 / cfg.reid_size) & ~queued[None]
        # near where a vehicle stood: wait until the velocity tells it from one driving past (the rest decide now)
        wait = (ok & ~moving[None]).any(1) & (t - st.born_ns[new] < cfg.reid_hold_s * 1e9)
        ok[wait] = False
        if ok.any():
            dv = st.X[new, None, 2:] - v_now[None]
            sig2 = (cfg.reid_dv_mps + cfg.reid_spread * speed * moving) ** 2  # (pool,)
            Pv = st.P[new, 2:, 2:]  # (new, 2, 2)
            a, b, c = Pv[:, None, 0, 0] + sig2[None], Pv[:, None, 0, 1], Pv[:, None, 1, 1] + sig2[None]
            det = a * c - b * b
            chi2 = (c * dv[..., 0] ** 2 - 2 * b * dv[..., 0] * dv[..., 1] + a * dv[..., 1] ** 2) / det
            ok &= chi2 <= REID_CHI2
            m = assign(d / gate, ok)
            if len(m):
                rows, k = new[m[:, 0]], m[:, 1]
                st.id[rows] = st.pool_id[k]
                st.hits[rows] = np.maximum(st.hits[rows], st.pool_hits[k])
                left = np.ones(len(st.pool_id), bool)
                left[k] = False
                st.select_pool(left)
        st.confirmed[new[~wait]] = True

    def on_item(self, det: Detections) -> list:
        cfg, st, ctx = self.cfg, self.st, det.ctx
        if ctx.A_ref is None or not ctx.gsd_ref_m > 0:  # NaN fails too: every box would silently be NaN
            raise BadInput(f"kalman: frame {ctx.index} at {fmt_time(ctx.t_ns)}: the frame has no registration (A_ref "
                           f"{'missing' if ctx.A_ref is None else 'given'}, gsd_ref_m {ctx.gsd_ref_m}); the tracker needs "
                           "both (run stabilise first, or use harpy.track.Tracker)")
        Q = None
        if det.xyxy_road is not None and ctx.turn_deg:  # the road frame: the state's ground frame is turned with it
            Q, ctx = ctx.ground_turn(), ctx.turned()
        t = ctx.t_ns
        if st.t_ns is not None and t < st.t_ns:
            raise BadInput(f"kalman: frame {ctx.index} at {fmt_time(t)} is earlier than the last one ({fmt_time(st.t_ns)}); "
                           "frames must come in log-time order")
        dt = 0.0 if st.t_ns is None else (t - st.t_ns) / 1e9
        st.t_ns = t
        if dt > 0 and len(st.id):
            self._predict(dt)
        # predicted boxes in reference pixels
        ref_c = ctx.ground_to_ref(st.X[:, :2]) if len(st.id) else np.zeros((0, 2))
        pred_box = np.concatenate([ref_c - st.wh / 2, ref_c + st.wh / 2], 1) if len(st.id) else np.zeros((0, 4))
        dref = det.xyxy_ref if Q is None else det.xyxy_road
        dc_ref = 0.5 * (dref[:, :2] + dref[:, 2:])
        dz = ctx.ref_to_ground(dc_ref) if len(dref) else np.zeros((0, 2))
        low = det.score < cfg.high_score
        if low.any():  # ByteTrack: the confident boxes first; the others only confirm a track by overlap
            hi, lo = np.nonzero(~low)[0], np.nonzero(low)[0]
        else:
            hi, lo = np.arange(len(dref)), np.zeros(0, np.int64)
        u, fp = self._footprint_dirs(ctx)
        m1, ud, ut = self._overlaps(pred_box, dref, hi, u, fp)
        meas = dref[m1[:, 1]]  # the measured box of each match
        meas, ud, parts = self._parts(pred_box, m1, meas, dref, ud, dz, u, fp)
        lo_left = lo
        if len(lo) and len(ut):
            ml, lo_l, ut_l = associate_iou(pred_box[ut], dref[lo], cfg.low_min_iou, None,
                                           self._rescorer(pred_box[ut], dref[lo], u[ut], fp[ut]))
            if len(ml):
                ml = np.stack([ut[ml[:, 0]], lo[ml[:, 1]]], 1)
                m1, meas, ut, lo_left = np.concatenate([m1, ml]), np.concatenate([meas, dref[ml[:, 1]]]), ut[ut_l], lo[lo_l]
        if cfg.low_parts and len(lo_left):  # a low-score box inside a matched track's box is a part of it too, not a new track
            meas, _, parts_lo = self._parts(pred_box, m1, meas, dref, lo_left, dz, u, fp)
            parts = np.concatenate([parts, parts_lo])
        m2 = np.zeros((0, 2), np.int64)
        if len(ud) and len(ut):
            S_inv = self._innovation_inv()[ut]
            if cfg.far_size_ratio > 0:  # a box of another size is another vehicle or clutter, not this one found again
                r = np.prod(dref[ud, 2:] - dref[ud, :2], 1)[None, :] / np.maximum(np.prod(st.wh[ut], 1), 1e-9)[:, None]
                size_ok = (r <= cfg.far_size_ratio) & (r >= 1 / cfg.far_size_ratio)
            else:
                size_ok = None
            m2, _, _ = associate_distance(st.X[ut, :2], S_inv, dz[ud], cfg.chi2_gate, cfg.max_gate_m, size_ok)
            m2 = np.stack([ut[m2[:, 0]], ud[m2[:, 1]]], 1) if len(m2) else m2
        matches = np.concatenate([m1, m2]) if len(m2) else m1
        meas = np.concatenate([meas, dref[m2[:, 1]]]) if len(m2) else meas
        # a low-score box that matched nothing starts no track (``used``) unless ``low_starts``
        ti, used = matches[:, 0], np.concatenate([matches[:, 1], parts] + ([] if cfg.low_starts else [lo]))
        self._update(ti, ctx.ref_to_ground(0.5 * (meas[:, :2] + meas[:, 2:])))
        speed = np.hypot(st.X[:, 2], st.X[:, 3])
        moving = speed >= HEADING_MPS
        st.hd[moving] = st.X[moving, 2:] / speed[moving, None]
        if len(ti):
            st.wh[ti] = 0.7 * st.wh[ti] + 0.3 * (meas[:, 2:] - meas[:, :2])
            st.hits[ti] += 1
            st.last_meas_ns[ti] = t
            if not cfg.reid_s > 0:  # with re-identification, _reidentify confirms
                st.confirmed[ti] |= st.hits[ti] >= cfg.min_hits
            st.cls[ti] = det.cls[matches[:, 1]]
        measured = np.zeros(len(st.id), bool)
        measured[ti] = True
        cls = np.full(len(st.id), -1, np.int8)  # the detector's class of this frame's measurement
        cls[ti] = det.cls[matches[:, 1]]
        c_ref = ctx.ground_to_ref(st.X[:, :2])
        dup = self._duplicates(c_ref, measured, t, ctx)
        if dup.any():
            c_ref = ctx.ground_to_ref(st.X[:, :2])  # a kept track may have taken its duplicate's state
        # drop: duplicates, tentative tracks that missed, coasts too long, predictions out of the image
        W, H = ctx.width, ctx.height
        if W > 0 and H > 0:
            c_fr = ctx.ref_to_frame(c_ref) if len(st.id) else np.zeros((0, 2))
            inside = (c_fr[:, 0] >= 0) & (c_fr[:, 0] < W) & (c_fr[:, 1] >= 0) & (c_fr[:, 1] < H)
        else:  # the image size is not known (harpy.track.Tracker without image_wh): no edge to leave by
            inside = np.ones(len(st.id), bool)
        allowed_ns = np.minimum(cfg.max_coast_s, cfg.coast_per_hit_s * st.hits) * 1e9
        if cfg.coast_in_image > 0 and W > 0 and H > 0 and not measured.all():
            # a coasting box mostly out of the image is a vehicle that has left (it would be detected if it were there)
            Mi = ctx.ref_inverse()
            cf, hf = c_ref @ Mi[:, :2].T + Mi[:, 2], (st.wh / 2) @ np.abs(Mi[:, :2]).T
            b = np.concatenate([cf - hf, cf + hf], 1)
            share = intersection(b, np.array([0.0, 0.0, W, H])) / np.maximum(area(b), 1e-9)
            inside &= measured | (share >= cfg.coast_in_image)
        held = st.confirmed | (st.hits >= cfg.min_hits)  # confirmed, or waiting on re-identification
        keep = (measured | (held & ((t - st.last_meas_ns) <= allowed_ns))) & (inside | measured) & ~dup
        if cfg.reid_s > 0:
            self._pool(~keep & ~dup & st.confirmed & (st.last_meas_ns - st.born_ns >= cfg.established_s * 1e9), t)
        if not keep.all():
            st.select(keep)
            measured, cls = measured[keep], cls[keep]
        # new tentative tracks
        new = unmatched(len(dref), used)
        if len(new):
            k = len(new)
            X = np.zeros((k, 4))
            X[:, :2] = dz[new]
            P = np.zeros((k, 4, 4))
            P[:, 0, 0] = P[:, 1, 1] = cfg.meas_sigma_m ** 2
            P[:, 2, 2] = P[:, 3, 3] = cfg.init_speed_sigma ** 2
            st.id = np.concatenate([st.id, np.arange(st.next_id, st.next_id + k)])
            st.next_id += k
            st.X = np.concatenate([st.X, X])
            st.P = np.concatenate([st.P, P])
            st.wh = np.concatenate([st.wh, dref[new, 2:] - dref[new, :2]])
            st.hits = np.concatenate([st.hits, np.ones(k, np.int64)])
            st.last_meas_ns = np.concatenate([st.last_meas_ns, np.full(k, t, np.int64)])
            st.born_ns = np.concatenate([st.born_ns, np.full(k, t, np.int64)])
            st.confirmed = np.concatenate([st.confirmed, np.full(k, cfg.min_hits <= 1 and not cfg.reid_s > 0)])
            st.hd = np.concatenate([st.hd, np.zeros((k, 2))])
            st.cls = np.concatenate([st.cls, det.cls[new]])
            st.x0 = np.concatenate([st.x0, dz[new]])
            measured = np.concatenate([measured, np.ones(k, bool)])
            cls = np.concatenate([cls, det.cls[new]])
        if cfg.reid_s > 0:
            self._reidentify(t)
        out = st.confirmed
        c = ctx.ground_to_ref(st.X[out, :2])
        half = st.wh[out] / 2
        # the frame box of the reference box: an affine map takes a box's centre to the centre and
        # its half extents through the absolute linear part
        Mi = ctx.ref_inverse()
        c_fr = c @ Mi[:, :2].T + Mi[:, 2]
        h_fr = half @ np.abs(Mi[:, :2]).T
        xyxy = np.concatenate([c_fr - h_fr, c_fr + h_fr], 1)
        xy, v = st.X[out, :2], st.X[out, 2:]
        if Q is not None:  # back to the run's ground frame
            xy, v = xy @ Q, v @ Q
        tr = Tracks(ctx=det.ctx, id=st.id[out], x_m=xy[:, 0], y_m=xy[:, 1], vx_mps=v[:, 0], vy_mps=v[:, 1], xyxy=xyxy,
                    measured=measured[out], cls=cls[out], road_wh_m=None if Q is None else st.wh[out] * ctx.gsd_ref_m)
        return [det, tr]
