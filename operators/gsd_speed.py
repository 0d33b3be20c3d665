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

State: per track, its samples inside the speed window; a track unseen for ``evict_s`` is evicted.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from schemas.messages import Tracks, VehicleSamples

DIR_CLASSES = ("right", "top", "left", "bottom")


@dataclass(frozen=True)
class Config:
    speed_window_s: float = 1.0
    min_span_s: float = 0.3
    road_angle_deg: float = 0.0
    direction_min_m: float = 3.0
    evict_s: float = 5.0

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


@dataclass
class State:
    hist: dict[int, list[tuple[int, float, float]]] = field(default_factory=dict)  # id -> [(t_ns, x, y)]
    first: dict[int, tuple[float, float]] = field(default_factory=dict)             # id -> first position
    last_seen: dict[int, int] = field(default_factory=dict)


def along_across(x: np.ndarray, y: np.ndarray, road_angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground (x, y) to (along the road, across it), m."""
    a = np.radians(road_angle_deg)
    return x * np.cos(a) + y * np.sin(a), -x * np.sin(a) + y * np.cos(a)


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st

    def snapshot(self) -> State:
        st = self.st
        return State({k: list(v) for k, v in st.hist.items()}, dict(st.first), dict(st.last_seen))

    def on_eof(self) -> list:
        return []

    def on_item(self, tr: Tracks) -> list:
        cfg, st = self.cfg, self.st
        t = tr.ctx.t_ns
        n = len(tr)
        speed = np.zeros(n)
        direction = np.zeros(n, np.int8)
        win = int(cfg.speed_window_s * 1e9)
        for i, (vid, x, y) in enumerate(zip(tr.id.tolist(), tr.x_m.tolist(), tr.y_m.tolist())):
            h = st.hist.setdefault(vid, [])
            h.append((t, x, y))
            while len(h) > 1 and h[1][0] <= t - win:
                h.pop(0)
            st.first.setdefault(vid, (x, y))
            st.last_seen[vid] = t
            t0, x0, y0 = h[0]
            span = (t - t0) / 1e9
            if span >= cfg.min_span_s:
                speed[i] = np.hypot(x - x0, y - y0) / span * 3.6
            else:
                speed[i] = np.hypot(tr.vx_mps[i], tr.vy_mps[i]) * 3.6
            fx, fy = st.first[vid]
            net, _ = along_across(np.array([x - fx]), np.array([y - fy]), cfg.road_angle_deg)
            if abs(net[0]) >= cfg.direction_min_m:
                direction[i] = 1 if net[0] > 0 else -1
            else:
                va, _ = along_across(tr.vx_mps[i:i + 1], tr.vy_mps[i:i + 1], cfg.road_angle_deg)
                direction[i] = 1 if va[0] >= 0 else -1
        for vid in sorted(k for k, v in st.last_seen.items() if t - v > cfg.evict_s * 1e9):
            del st.last_seen[vid], st.hist[vid], st.first[vid]
        heading = np.degrees(np.arctan2(tr.vy_mps, tr.vx_mps)) % 360.0
        out = replace(tr, speed_kmh=speed, heading_deg=heading, direction=direction,
                      lane=np.zeros(n, np.int8) if tr.lane is None else tr.lane)
        along, _ = along_across(tr.x_m, tr.y_m, cfg.road_angle_deg)
        ctx = tr.ctx
        info = {"frame": ctx.index, "altitude_m": ctx.altitude_m, "gsd_m_per_px": ctx.gsd_m,
                "reg_scale": float(np.sqrt(abs(np.linalg.det(ctx.A_ref[:, :2])))), "reg_ok": ctx.reg_ok}
        samples = VehicleSamples(t_ns=t, id=tr.id, x_m=along, direction=direction, lane=out.lane, info=info)
        return [out, samples]


def dir_class(heading_deg: np.ndarray) -> list[str]:
    """The paper's direction classes from the heading in the ground frame (x right, y up)."""
    k = (((np.asarray(heading_deg) + 45.0) % 360.0) // 90.0).astype(int)
    return [DIR_CLASSES[i] for i in k]
