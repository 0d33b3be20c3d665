"""Stateful: speed, heading and direction of every track, in the run's one ground frame.

Positions are already metres: :mod:`operators.telemetry` gives each frame the paper's GSD from
its altitude and intrinsics, :mod:`operators.stabilise` maps the frame into the reference, and
the reference's GSD turns reference pixels into metres. Speed is the paper's: the distance the
filtered track travelled over the last ``speed_window_s`` seconds of log time (the paper uses
the last 25 frames) divided by that time, in km/h; younger tracks use the span they have
(at least ``min_span_s``), else the Kalman velocity.

``direction`` is +1 for vehicles moving towards +x along the road axis (``road_angle_deg``
from the ground frame's x axis), -1 the other way, decided from the track's net displacement
once it exceeds ``direction_min_m`` (stable through stop-and-go); ``dir_class`` is the paper's
left/right/top/bottom class of the image motion.

Lanes are inferred from the trajectories: the lateral positions of moving tracks are
histogrammed per direction (``lane_bin_m`` bins) until ``lane_samples`` have been seen, then the
histogram's peaks at least ``min_lane_gap_m`` apart become the lane centres, frozen for the rest
of the run; a sample within ``max_lane_offset_m`` of a centre gets its lane (1 = the rightmost in
the direction of travel), otherwise 0, as does every sample before the lanes are known.

State: the tracks waiting out the latency, per track its samples inside the widest window; a
track unseen for ``evict_s`` is evicted.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace

import numpy as np

from schemas.messages import Tracks, VehicleSamples

DIR_CLASSES = ("right", "top", "left", "bottom")


@dataclass(frozen=True)
class Config:
    """``speed_window_s``: nominal width of the centred speed window, s; ``max_window_s``: widest
    window (and twice the latency); ``min_travel_m``: distance the window must cover before it
    stops widening; ``road_angle_deg``: the road axis from the ground frame's x axis;
    ``direction_min_m``: net displacement that fixes a track's direction."""

    speed_window_s: float = 1.0
    max_window_s: float = 3.0
    min_travel_m: float = 8.0
    min_span_s: float = 0.3
    road_angle_deg: float = 0.0
    direction_min_m: float = 3.0
    evict_s: float = 5.0
    lane_samples: int = 1500
    lane_bin_m: float = 0.25
    min_lane_gap_m: float = 2.6
    max_lane_offset_m: float = 1.6

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


@dataclass
class State:
    hist: dict[int, list[tuple[int, float, float]]] = field(default_factory=dict)  # id -> [(t_ns, x, y)]
    first: dict[int, tuple[float, float]] = field(default_factory=dict)             # id -> first position
    last_seen: dict[int, int] = field(default_factory=dict)
    pending: list = field(default_factory=list)  # Tracks waiting for the future half of their window
    lane_hist: dict[int, dict[int, int]] = field(default_factory=dict)  # direction -> bin -> count
    lane_n: dict[int, int] = field(default_factory=dict)
    lane_centres: dict[int, list[float]] = field(default_factory=dict)  # direction -> centres, lane 1 first


def along_across(x: np.ndarray, y: np.ndarray, road_angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground (x, y) to (along the road, across it), m."""
    a = np.radians(road_angle_deg)
    return x * np.cos(a) + y * np.sin(a), -x * np.sin(a) + y * np.cos(a)


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st

    def snapshot(self) -> State:
        st = self.st
        return State({k: list(v) for k, v in st.hist.items()}, dict(st.first), dict(st.last_seen), list(st.pending),
                     {d: dict(h) for d, h in st.lane_hist.items()}, dict(st.lane_n),
                     {d: list(c) for d, c in st.lane_centres.items()})

    def _lanes(self, across: np.ndarray, direction: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Lane of each sample (0 while the lanes are not known yet); learns the lanes first."""
        cfg, st = self.cfg, self.st
        for d in (1, -1):
            if d in st.lane_centres:
                continue
            m = (direction == d) & (speed > 5.0)
            h = st.lane_hist.setdefault(d, {})
            for b in np.floor(across[m] / cfg.lane_bin_m).astype(int).tolist():
                h[b] = h.get(b, 0) + 1
            st.lane_n[d] = st.lane_n.get(d, 0) + int(m.sum())
            if st.lane_n[d] >= cfg.lane_samples:
                st.lane_centres[d] = self._peaks(h, d)
        lanes = np.zeros(len(across), np.int8)
        for d, centres in st.lane_centres.items():
            if not centres:
                continue
            c = np.array(centres)
            m = direction == d
            dist = np.abs(across[m, None] - c[None, :])
            k = dist.argmin(1)
            lanes[m] = np.where(dist[np.arange(len(k)), k] <= cfg.max_lane_offset_m, k + 1, 0)
        return lanes

    def _peaks(self, h: dict[int, int], d: int) -> list[float]:
        cfg = self.cfg
        if not h:
            return []
        lo, hi = min(h), max(h)
        counts = np.array([h.get(b, 0) for b in range(lo, hi + 1)], float)
        smooth = np.convolve(counts, np.ones(5) / 5, mode="same")
        order = np.argsort(-smooth, kind="stable")
        gap = cfg.min_lane_gap_m / cfg.lane_bin_m
        peaks: list[int] = []
        for i in order:
            if smooth[i] < 0.1 * smooth[order[0]]:
                break
            if all(abs(i - p) >= gap for p in peaks):
                peaks.append(int(i))
        centres = sorted((lo + p + 0.5) * cfg.lane_bin_m for p in peaks)
        # lane 1 is the rightmost in the direction of travel: lowest y going +x, highest going -x
        return centres if d > 0 else centres[::-1]

    def on_item(self, tr: Tracks) -> list:
        cfg, st = self.cfg, self.st
        t = tr.ctx.t_ns
        for vid, x, y in zip(tr.id.tolist(), tr.x_m.tolist(), tr.y_m.tolist()):
            st.hist.setdefault(vid, []).append((t, x, y))
            st.first.setdefault(vid, (x, y))
            st.last_seen[vid] = t
        st.pending.append(tr)
        lag = int(cfg.max_window_s / 2 * 1e9)
        out = []
        while st.pending and st.pending[0].ctx.t_ns <= t - lag:
            out += self._emit(st.pending.pop(0))
        self._prune(t)
        return out

    def on_eof(self) -> list:
        out = []
        while self.st.pending:
            out += self._emit(self.st.pending.pop(0))
        return out

    def _prune(self, t: int) -> None:
        st, cfg = self.st, self.cfg
        oldest = st.pending[0].ctx.t_ns if st.pending else t
        keep_from = oldest - int(cfg.max_window_s / 2 * 1e9)
        for vid in sorted(st.hist):
            h = st.hist[vid]
            while len(h) > 1 and h[1][0] <= keep_from:
                h.pop(0)
        for vid in sorted(k for k, v in st.last_seen.items() if t - v > cfg.evict_s * 1e9):
            del st.last_seen[vid], st.hist[vid], st.first[vid]

    def _speed(self, h: list, tc: int, vx: float, vy: float) -> float:
        """Centred windowed speed at tc (km/h) from samples h [(t, x, y)], widening for slow vehicles."""
        cfg = self.cfg
        half = cfg.speed_window_s / 2
        best = None
        for _ in range(4):
            lo, hi = tc - int(half * 1e9), tc + int(half * 1e9)
            i0 = bisect.bisect_left(h, (lo,))
            i1 = bisect.bisect_right(h, (hi, math.inf, math.inf)) - 1
            if i1 > i0:
                (t0, x0, y0), (t1, x1, y1) = h[i0], h[i1]
                span = (t1 - t0) / 1e9
                dist = math.hypot(x1 - x0, y1 - y0)
                if span >= cfg.min_span_s:
                    best = dist / span * 3.6
                    if dist >= cfg.min_travel_m:
                        break
            if half >= cfg.max_window_s / 2:
                break
            half = min(cfg.max_window_s / 2, half * 2)
        return best if best is not None else float(np.hypot(vx, vy)) * 3.6

    def _emit(self, tr: Tracks) -> list:
        cfg, st = self.cfg, self.st
        t = tr.ctx.t_ns
        n = len(tr)
        ids = tr.id.tolist()
        vx, vy = tr.vx_mps.tolist(), tr.vy_mps.tolist()
        speed = np.array([self._speed(st.hist.get(vid, []), t, vx[i], vy[i]) for i, vid in enumerate(ids)], float)
        first = np.array([st.first.get(vid, (x, y)) for vid, x, y in zip(ids, tr.x_m.tolist(), tr.y_m.tolist())],
                         float).reshape(-1, 2)
        net, _ = along_across(tr.x_m - first[:, 0], tr.y_m - first[:, 1], cfg.road_angle_deg)
        va, _ = along_across(tr.vx_mps, tr.vy_mps, cfg.road_angle_deg)
        # the net displacement once it is clear (stable through stop-and-go), else the velocity
        direction = np.where(np.abs(net) >= cfg.direction_min_m, np.where(net > 0, 1, -1),
                             np.where(va >= 0, 1, -1)).astype(np.int8)
        heading = np.degrees(np.arctan2(tr.vy_mps, tr.vx_mps)) % 360.0
        along, across = along_across(tr.x_m, tr.y_m, cfg.road_angle_deg)
        lanes = self._lanes(across, direction, speed) if n else np.zeros(0, np.int8)
        out = replace(tr, speed_kmh=speed, heading_deg=heading, direction=direction, lane=lanes)
        ctx = tr.ctx
        info = {"frame": ctx.index, "altitude_m": ctx.altitude_m, "gsd_m_per_px": ctx.gsd_m,
                "reg_scale": float(np.sqrt(abs(np.linalg.det(ctx.A_ref[:, :2])))), "reg_ok": ctx.reg_ok}
        samples = VehicleSamples(t_ns=t, id=tr.id, x_m=along, direction=direction, lane=out.lane, info=info)
        return [out, samples]


def dir_class(heading_deg: np.ndarray) -> list[str]:
    """The paper's direction classes from the heading in the ground frame (x right, y up)."""
    k = (((np.asarray(heading_deg) + 45.0) % 360.0) // 90.0).astype(int)
    return [DIR_CLASSES[i] for i in k]
