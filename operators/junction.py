"""Stateful: the arms of a junction or roundabout, learned from the flight, and turning-movement counts.

:mod:`operators.road` learns the road (a junction's roads each an axis of their own), and
:mod:`operators.window_stats` counts crossings of lines across the first one: right for a road through the view, not for a junction, where vehicles come
from and go to several arms. This step, after ``road`` in the chain, finds the arms and counts,
per arm, the vehicles entering and leaving, and which arm each one left by:

* **Learning** (``mode = "auto"`` or ``"on"``): every track of the first ``learn_s`` seconds of
  log time (held back, as compact arrays) that travelled ``min_travel_m`` and was once
  ``min_path_kmh`` fast, in the statistics or not (a vehicle the road step left out at a
  junction whose roads it had not yet learned drove an arm all the same; standing clutter and
  pedestrians do not), gives an *entry* (its first position and the direction of its first
  ``head_m`` of travel) and an *exit* (its last position and the direction of its last
  ``head_m``). Learning goes on until ``min_tracks`` tracks did and, in ``"auto"`` mode, 3 arms
  are found (a signal's red, a quiet side street: checked once a second), at most
  ``max_learn_s``; a road through the view (no centre) is decided at once.
* **The centre**: the point nearest, in least squares, to the lines of travel of every entry and
  exit (robust: Cauchy weights, 5 m scale, a fixed 20 iterations from equal weights, so no
  random start). Where those lines are all nearly parallel (a road through the view) there is
  no centre and no junction. Or given: ``centre_m``.
* **The arms**: the endpoints beyond the gates (farther than ``gate_m`` + 2 ``hysteresis_m`` from
  the centre) by the bearing of their position from the centre, as directional data: a
  histogram of 1 degree bins, smoothed by a circular Gaussian of 3 degrees; its peaks at least
  ``min_arm_sep_deg`` apart, each holding at least ``min_arm_tracks`` endpoints and
  ``min_arm_share`` of them. An arm's bearing is the mean outward direction of travel of its
  endpoints (exits as they drive, entries reversed): the arm's road, whichever lane the
  vehicles drive in. Arms are numbered 1, 2, ... by bearing, counterclockwise from the ground
  frame's x axis (the ground frame is the reference image's: x right, y up; not the compass).
  Or given: ``approaches_deg`` (with ``centre_m``). In ``"auto"`` mode a junction needs at
  least 3 arms: a road through the view has 2, and gets nothing from this step (its outputs are
  what they were without it); ``"on"`` counts at any arms found; ``"off"`` does nothing.
* **Gates**: per arm a segment across it at ``gate_m`` from the centre, perpendicular to its
  bearing, centred where the arm's tracks cross that distance, ``gate_half_m`` each side (less
  where the neighbouring arms are close: 90% of the half-angle to the nearest arm).
* **Crossings**: a vehicle is beyond a gate (side +1) or inside it (side -1) once it is farther
  than ``hysteresis_m`` from the gate line, within the gate's length; from +1 to -1 it entered
  by that arm, from -1 to +1 it left by it (a vehicle standing on the gate line flips nothing).
  A track's crossings of one gate net out (:func:`_net`): to and fro (a queue standing on the
  gate line, its box jittering more than the hysteresis) is none, else the last of them counts.
  Only a track that was in the statistics (``tracks.left_out`` empty) in at least one sample
  counts, at every gate it crossed (a vehicle left out near one gate, where its road's
  carriageway was not learned yet, still crossed it); a track never in them counts nowhere. A vehicle's entry arm is
  that of its first entry, its exit arm that of its last exit after it (0: not seen).
* **Lost in the box**: a track that ended having entered and not left (the detector lost a
  turning vehicle in the box) is continued by a track born inside the gates at most ``link_s``
  after it was last measured and ``link_m`` from there, that drove ``link_drove_m`` (or left by
  an arm) and continues no other (:meth:`Logic._successor`): one vehicle, its crossings those of
  both tracks (each up to its last measurement), counted once in the turns.
* **Found inside a gate**: a vehicle the detector first finds between an arm's box and its gate
  (farther than ``born_from_m`` from the centre, inside ``gate_m``, in that arm's strip), whose
  first ``born_drove_m`` of travel (measured) runs in along the arm, and that no lost track
  continues or may still continue (one that entered, is still coasting, and was last measured
  within ``link_s`` and ``link_m`` of where this one was born: :meth:`Logic._may_continue`), entered
  by that arm, unseen at its gate: its entry is counted where and when it was
  first seen (``speed_kmh`` the tracker's speed there). Likewise a vehicle first found just beyond
  an arm's gate (at most ``born_beyond_m`` past it), driving out along the arm, and never crossing a
  gate: it left by that arm (lost before its gate, found after it). Neither for one first seen in
  the first ``born_after_s`` of the flight: it may have crossed its gate before the first frame.
* **Outputs**: table ``movements`` (a row per gate crossing: ``track_id`` (the track that crossed),
  ``vehicle_id`` (the vehicle's first track: the tracks linked above share it), ``t_ns`` (the sample
  beyond the hysteresis), ``arm``, ``bearing_deg``, ``event`` in/out, ``speed_kmh`` (the
  tracker's ground speed), ``x_m``, ``y_m``, and the vehicle's ``from_arm`` and ``to_arm``),
  written when the vehicle's track ends (unseen ``evict_s``); table ``turns`` (per window of
  ``window_s`` of log time from the first frame, or from ``origin_ns``; 0: one window for the
  run: ``t0_ns``, ``t1_ns``, ``from_arm``, ``to_arm``, ``count``, every pair of arms, and the
  pairs with arm 0 where counted). A vehicle counts in the window of its first crossing; in a
  range run (``origin_ns`` to ``end_ns``: ``--start``/``--end``) only a vehicle whose first
  crossing lies in the range, and :meth:`Logic.record`'s totals per arm are the range's crossings.

State: while learning, the held-back frames (bounded by ``max_learn_s``); then per track in view
its side of each gate and its crossings (evicted ``evict_s`` after it was last seen), and the
counts of the windows not yet closed. Bounded by the view, never by the length of the flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from harpy.schemas.messages import TableRows, Tracks
from harpy.streams.validate import Limit, checked

IN, OUT = 1, -1  # a crossing's event: entered by the arm, left by it


@checked({
    "mode": Limit(kind="str", choices=("auto", "on", "off"), what="auto: a junction where 3+ arms are found"),
    "approaches_deg": Limit(-360, 360, kind="floats", optional=True, unit="deg",
                            what="the arms' bearings from the ground x axis, counterclockwise; none: learned"),
    "centre_m": Limit(-1e6, 1e6, kind="floats", n=2, optional=True, unit="m", what="the junction's centre (x, y)"),
    "gate_m": Limit(0, 1000, lo_open=True, unit="m", what="distance of each arm's gate from the centre"),
    "gate_half_m": Limit(0, 200, lo_open=True, unit="m", what="half the length of a gate"),
    "hysteresis_m": Limit(0, 20, unit="m", what="how far past a gate line a vehicle must get to cross it"),
    "learn_s": Limit(0, 600, unit="s"), "max_learn_s": Limit(0, 1800, unit="s"),
    "min_tracks": Limit(1, 100_000, kind="int", what="tracks that travelled min_travel_m before the arms are learned"),
    "min_travel_m": Limit(0, 1000, unit="m"),
    "min_path_kmh": Limit(0, 300, unit="km/h", what="a track that arms are learned from was this fast once (a "
                          "pedestrian never is)"),
    "head_m": Limit(0, 200, lo_open=True, unit="m"),
    "min_arm_tracks": Limit(1, 100_000, kind="int"), "min_arm_share": Limit(0, 1),
    "min_arm_sep_deg": Limit(5, 180, unit="deg"),
    "window_s": Limit(0, 86_400, unit="s", what="turning-count window; 0: one window for the run"),
    "origin_ns": Limit(-2 ** 63, 2 ** 63 - 1, kind="int", optional=True),
    "end_ns": Limit(-2 ** 63, 2 ** 63 - 1, kind="int", optional=True),
    "evict_s": Limit(0, 600, lo_open=True, unit="s"),
    "link_s": Limit(0, 60, unit="s", what="a track born inside the gates continues one that entered and was lost "
                    "this long before; 0: never"),
    "link_m": Limit(0, 200, unit="m", what="how far from where the lost track was last measured"),
    "link_drove_m": Limit(0, 200, unit="m", what="how far the continuing track drove from where it was born (or it left)"),
    "born_from_m": Limit(0, 1000, unit="m", what="a track first seen inside an arm's gate farther than this from the centre, "
                         "driving in, entered by that arm"),
    "born_drove_m": Limit(0, 200, lo_open=True, unit="m", what="how far such a track drives before its way is judged"),
    "born_beyond_m": Limit(0, 1000, unit="m", what="a track first seen at most this far beyond an arm's gate, driving "
                           "out, left by that arm; 0: never"),
    "born_after_s": Limit(0, 600, unit="s", what="such a track first seen this soon after the first frame may have "
                          "entered before the view began: not counted"),
}, relations=(
    (lambda c: c.max_learn_s >= c.learn_s, lambda c: f"max_learn_s = {c.max_learn_s!r}: under learn_s {c.learn_s!r}; "
     "give max_learn_s >= learn_s"),
    (lambda c: c.approaches_deg is None or c.centre_m is not None,
     lambda c: "approaches_deg given without centre_m; give the junction's centre_m = [x, y] too"),
    (lambda c: c.approaches_deg is None or len(c.approaches_deg) >= 1,
     lambda c: "approaches_deg: empty; give at least one bearing"),
    (lambda c: c.approaches_deg is None or _min_gap(c.approaches_deg) >= 5.0,
     lambda c: f"approaches_deg = {list(c.approaches_deg)}: two arms within 5 degrees; give distinct bearings"),
))
@dataclass(frozen=True)
class Config:
    """The ``[junction]`` section: how arms are found and vehicles counted at them (module docstring)."""

    mode: str = "auto"
    approaches_deg: tuple | None = None
    centre_m: tuple | None = None
    gate_m: float = 30.0
    gate_half_m: float = 15.0
    hysteresis_m: float = 1.0
    learn_s: float = 90.0
    max_learn_s: float = 180.0
    min_tracks: int = 20
    min_travel_m: float = 20.0
    min_path_kmh: float = 20.0
    head_m: float = 10.0
    min_arm_tracks: int = 5
    min_arm_share: float = 0.03
    min_arm_sep_deg: float = 30.0
    window_s: float = 900.0
    origin_ns: int | None = None  # the first window's start, log time (a --start); none: the first frame
    end_ns: int | None = None     # crossings from here on (an --end) are not in record()'s totals
    evict_s: float = 5.0
    link_s: float = 3.0
    link_m: float = 12.0
    link_drove_m: float = 5.0
    born_from_m: float = 12.0
    born_drove_m: float = 3.0
    born_beyond_m: float = 10.0
    born_after_s: float = 1.0

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


def _min_gap(bearings) -> float:
    """The smallest angle between two of ``bearings`` (degrees); 360 for one."""
    b = sorted(float(x) % 360.0 for x in bearings)
    if len(b) < 2:
        return 360.0
    return min(min(y - x for x, y in zip(b, b[1:])), b[0] + 360.0 - b[-1])


@dataclass
class State:
    t_first: int | None = None
    t_last: int | None = None
    held: list = field(default_factory=list)      # while learning, per frame: [t_ns, ids, x, y, speed_kmh, kept, measured, vx, vy]
    next_check_ns: int = 0                        # while learning: when the held tracks are next looked at (each 1 s)
    decided: bool = False
    why: str = ""                                 # why there is no junction (decided, no arms)
    centre: list | None = None                    # [x, y], m
    centre_source: str = ""                       # "learned" or "config"
    arms: list = field(default_factory=list)      # per arm: [bearing_deg, lateral offset of the gate's centre m, half m]
    side: dict = field(default_factory=dict)      # track id -> its side of each arm's gate (+1 beyond, -1 inside, 0)
    # track id -> [last_seen_ns, crossings [[t_ns, arm, event, speed, x, y, track id]], in the statistics once 0/1,
    #              last measured ns, x, y there, first seen ns, x, y there and inside the gates 0/1, continues a track 0/1,
    #              velocity vx, vy when last measured, the arm it was first seen inside the gate of (+ its number)
    #              or just beyond it (- its number; 0: neither), whether it then drove in (out) along it (1), not (-1)
    #              or is not judged yet (0), its speed when first seen]
    open: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)    # window -> {(from_arm, to_arm): vehicles}
    next_window: int = 0                          # the first window not yet written
    crossed: list = field(default_factory=list)   # per arm: [entries, exits] over the run
    vehicles: int = 0                             # vehicles counted in the turns


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st

    def snapshot(self) -> State:
        import copy

        return copy.deepcopy(self.st)

    # -- the stream ----------------------------------------------------------------------------
    def on_item(self, tr: Tracks) -> list:
        cfg, st = self.cfg, self.st
        if cfg.mode == "off":
            return [tr]
        t = tr.ctx.t_ns
        if st.t_first is None:
            st.t_first = t
        st.t_last = t
        kept = np.ones(len(tr), bool) if tr.road is None else tr.road == 0
        speed = tr.speed_kmh if tr.speed_kmh is not None else np.hypot(tr.vx_mps, tr.vy_mps) * 3.6
        frame = [t, tr.id.copy(), tr.x_m.copy(), tr.y_m.copy(), np.asarray(speed, float).copy(), kept, tr.measured.copy(),
                 tr.vx_mps.copy(), tr.vy_mps.copy()]
        if not st.decided:
            st.held.append(frame)
            if cfg.approaches_deg is None and not self._ready(t):
                return [tr]
            return [tr] + self._decide()
        if not st.arms:
            return [tr]
        return [tr] + self._count(*frame) + self._close(t)

    def on_eof(self) -> list:
        st = self.st
        out = self._decide() if not st.decided and st.t_first is not None else []
        if not st.arms:
            return out
        for vid in sorted(st.open):
            out += self._finish(vid)
        return out + self._windows(None)

    # -- learning ------------------------------------------------------------------------------
    def _ready(self, t: int) -> bool:
        cfg, st = self.cfg, self.st
        age = (t - st.t_first) / 1e9
        if age >= cfg.max_learn_s:
            return True
        if age < cfg.learn_s or t < st.next_check_ns:
            return False
        st.next_check_ns = t + 1_000_000_000  # the held tracks looked at once a second of log time, not every frame
        entries, exits = _paths(st.held, cfg)
        if len(entries) < cfg.min_tracks:
            return False
        if cfg.mode != "auto" or cfg.centre_m is not None:
            return True
        # a junction whose arms are not all driven yet (a signal's red, a quiet arm): learning goes on
        # until 3 arms are found or max_learn_s (a road through the view has no centre: decided now)
        centre = _centre(np.concatenate([entries, exits]))
        return centre is None or len(self._arms(entries, exits, st.held, centre)[0]) >= 3

    def _decide(self) -> list:
        """Centre, arms and gates from the held frames (or the config); then the held frames counted."""
        cfg, st = self.cfg, self.st
        st.decided = True
        held, st.held = st.held, []
        if cfg.approaches_deg is not None:
            st.centre, st.centre_source = [float(v) for v in cfg.centre_m], "config"
            bearings = [float(b) % 360.0 for b in cfg.approaches_deg]
            laterals = [0.0] * len(bearings)
        else:
            entries, exits = _paths(held, cfg)
            if len(entries) < cfg.min_tracks:
                st.why = (f"{len(entries)} tracks travelled {cfg.min_travel_m:g} m in the first "
                          f"{(held[-1][0] - held[0][0]) / 1e9 if held else 0:.0f} s (at least {cfg.min_tracks} needed)")
                return []
            if cfg.centre_m is not None:
                centre, st.centre_source = np.array(cfg.centre_m, float), "config"
            else:
                centre, st.centre_source = _centre(np.concatenate([entries, exits])), "learned"
            if centre is None:
                st.why = "the tracks' lines of travel are all nearly parallel: one road through the view, no junction"
                return []
            st.centre = [float(centre[0]), float(centre[1])]
            bearings, laterals = self._arms(entries, exits, held)
            need = 3 if cfg.mode == "auto" else 1
            if len(bearings) < need:
                st.why = f"{len(bearings)} arms found (a junction needs at least {need})"
                return []
        order = np.argsort(bearings, kind="stable")
        bearings = [bearings[i] for i in order]
        laterals = [laterals[i] for i in order]
        st.arms = []
        for k, b in enumerate(bearings):
            gap = min((abs((b - o + 180.0) % 360.0 - 180.0) for j, o in enumerate(bearings) if j != k), default=360.0)
            half = cfg.gate_half_m if gap >= 180.0 else min(cfg.gate_half_m, 0.9 * cfg.gate_m * math.tan(math.radians(gap / 2)))
            st.arms.append([round(b, 6), round(laterals[k], 6), round(half, 6)])
        st.crossed = [[0, 0] for _ in st.arms]
        out: list = []
        for frame in held:
            out += self._count(*frame)
            out += self._close(frame[0])
        return out

    def _arms(self, entries: np.ndarray, exits: np.ndarray, held: list,
              centre: np.ndarray | None = None) -> tuple[list[float], list[float]]:
        """Bearings (degrees, [0, 360)) and gate offsets of the arms, from the endpoints beyond the gates
        (round ``centre``, else the learned one)."""
        cfg = self.cfg
        c = np.array(self.st.centre if centre is None else centre, float)
        # endpoint rows: x, y, outward direction (exits as driven, entries reversed)
        ends = np.concatenate([np.c_[entries[:, :2], -entries[:, 2:4]], exits[:, :4]])
        rel = ends[:, :2] - c
        far = np.hypot(rel[:, 0], rel[:, 1]) > cfg.gate_m + 2 * cfg.hysteresis_m
        ends, rel = ends[far], rel[far]
        if not len(ends):
            return [], []
        pos = np.degrees(np.arctan2(rel[:, 1], rel[:, 0])) % 360.0
        hist = np.bincount(np.floor(pos).astype(int) % 360, minlength=360).astype(float)
        k = np.arange(-9, 10)
        kern = np.exp(-0.5 * (k / 3.0) ** 2)
        smooth = np.zeros(360)
        for dk, w in zip(k.tolist(), kern.tolist()):
            smooth += w * np.roll(hist, dk)
        peaks: list[int] = []
        half = cfg.min_arm_sep_deg / 2
        need = max(cfg.min_arm_tracks, cfg.min_arm_share * len(ends))
        for i in np.argsort(-smooth, kind="stable").tolist():
            if smooth[i] <= 0:
                break
            if any(abs((i - p + 180) % 360 - 180) < cfg.min_arm_sep_deg for p in peaks):
                continue
            near = np.abs((pos - (i + 0.5) + 180.0) % 360.0 - 180.0) <= half
            if near.sum() >= need:
                peaks.append(i)
        bearings, laterals = [], []
        allx = np.concatenate([f[2][f[5]] for f in held]) - c[0]
        ally = np.concatenate([f[3][f[5]] for f in held]) - c[1]
        allpos = np.degrees(np.arctan2(ally, allx)) % 360.0
        for p in peaks:
            near = np.abs((pos - (p + 0.5) + 180.0) % 360.0 - 180.0) <= half
            d = ends[near, 2:4].sum(0)
            b = math.degrees(math.atan2(d[1], d[0])) % 360.0
            if any(abs((b - o + 180.0) % 360.0 - 180.0) < cfg.min_arm_sep_deg for o in bearings):
                continue  # the endpoints of an arm already found, seen off its axis (a lane far from the centre)
            # the gate's centre: where this arm's samples pass the gate's distance, across the bearing
            u = np.array([math.cos(math.radians(b)), math.sin(math.radians(b))])
            s, lat = allx * u[0] + ally * u[1], -allx * u[1] + ally * u[0]
            sel = (np.abs(s - cfg.gate_m) <= 2.0) & (np.abs(lat) <= cfg.gate_half_m) & \
                  (np.abs((allpos - (p + 0.5) + 180.0) % 360.0 - 180.0) <= half)
            bearings.append(b)
            laterals.append(float(np.median(lat[sel])) if sel.any() else 0.0)
        return bearings, laterals

    # -- counting ------------------------------------------------------------------------------
    def _count(self, t: int, ids, x, y, speed, kept, measured, vx, vy) -> list:
        """One frame's gate crossings into the open vehicles, a track born inside linked to the one it
        continues (:meth:`_link`); the vehicles gone ``evict_s`` finished."""
        cfg, st = self.cfg, self.st
        n, na = len(ids), len(st.arms)
        if n:
            b = np.radians([a[0] for a in st.arms])
            ux, uy = np.cos(b), np.sin(b)
            rx, ry = x - st.centre[0], y - st.centre[1]
            s = rx[:, None] * ux[None] + ry[:, None] * uy[None]
            lat = -rx[:, None] * uy[None] + ry[:, None] * ux[None] - np.array([a[1] for a in st.arms])[None]
            strip = np.abs(lat) <= np.array([a[2] for a in st.arms])[None]
            now = np.where(s > cfg.gate_m + cfg.hysteresis_m, 1, np.where(s < cfg.gate_m - cfg.hysteresis_m, -1, 0))
            for i, vid in enumerate(ids.tolist()):
                prev = st.side.get(vid) or [0] * na
                new = [int(now[i, k]) if now[i, k] else prev[k] for k in range(na)]
                new = [v if strip[i, k] else 0 for k, v in enumerate(new)]
                if vid not in st.open:
                    inside = int(bool(1 not in new and math.hypot(rx[i], ry[i]) <= cfg.gate_m))
                    # first seen on an arm between the box and its gate: the arm it may have come by (+ its number);
                    # just beyond the gate: the arm it may have left by (- its number); decided below
                    on = [k for k in range(na) if strip[i, k] and cfg.born_from_m < s[i, k] < cfg.gate_m - cfg.hysteresis_m]
                    off = [k for k in range(na) if strip[i, k] and
                           cfg.gate_m + cfg.hysteresis_m < s[i, k] < cfg.gate_m + cfg.hysteresis_m + cfg.born_beyond_m]
                    arm = (on[0] + 1) if inside and len(on) == 1 else -(off[0] + 1) if len(off) == 1 and not on else 0
                    if t - st.t_first < cfg.born_after_s * 1e9:  # in view when filming began: it may have crossed before
                        arm = 0
                    st.open[vid] = [t, [], 0, t, float(x[i]), float(y[i]), t, float(x[i]), float(y[i]), inside, 0,
                                    float(vx[i]), float(vy[i]), arm, 0, float(speed[i])]
                o = st.open[vid]
                if o[13] and not o[14] and measured[i]:  # its way once it drove born_drove_m: in (out) along that arm, or not
                    dx, dy = float(x[i]) - o[7], float(y[i]) - o[8]
                    d = math.hypot(dx, dy)
                    if d >= cfg.born_drove_m:
                        k = abs(o[13]) - 1
                        o[14] = 1 if -math.copysign(1.0, o[13]) * (dx * ux[k] + dy * uy[k]) >= 0.8 * d else -1
                o[0] = t
                o[2] = max(o[2], int(bool(kept[i])))
                if measured[i]:
                    o[3], o[4], o[5], o[11], o[12] = t, float(x[i]), float(y[i]), float(vx[i]), float(vy[i])
                for k in range(na):
                    if prev[k] and new[k] and prev[k] != new[k]:
                        o[1].append([t, k + 1, IN if new[k] < 0 else OUT, float(speed[i]), float(x[i]), float(y[i]), vid])
                st.side[vid] = new
        out: list = []
        for vid in sorted(v for v, o in st.open.items() if t - o[0] > cfg.evict_s * 1e9):
            out += self._finish(vid)
        return out

    def _successor(self, vid: int) -> int | None:
        """The track that continues the vehicle of track ``vid``, which ended having entered and not
        left: one born inside the gates at most ``link_s`` after ``vid`` was last measured and
        ``link_m`` from where its last velocity would have taken it by then, still open, continuing no other, not itself entered, and that drove
        ``link_drove_m`` from where it was born or left by an arm (not a thing standing on the
        crossing); the nearest. A turning vehicle the detector lost in the box, found again as a
        new track."""
        cfg, st = self.cfg, self.st
        p = st.open[vid]
        best = None
        for sid, o in st.open.items():
            if sid == vid or not o[9] or o[10] or not p[3] < o[6] <= p[3] + cfg.link_s * 1e9:
                continue
            dt = (o[6] - p[3]) / 1e9  # from where its velocity would have taken it by then
            d = math.hypot(o[7] - p[4] - p[11] * dt, o[8] - p[5] - p[12] * dt)
            drove = math.hypot(o[4] - o[7], o[5] - o[8]) >= cfg.link_drove_m or any(c[2] == OUT for c in o[1])
            if d <= cfg.link_m and drove and (best is None or (d, sid) < best) and not any(c[2] == IN for c in _net(o[1])):
                best = (d, sid)
        return None if best is None else best[1]

    def _may_continue(self, o: list) -> bool:
        """Could the track of record ``o`` (born inside the gates) continue a track still open that
        entered and has not left (:meth:`_successor`'s time and place)? Then that track's end will
        say (it still coasts): its entry is that vehicle's, not one to infer."""
        cfg, st = self.cfg, self.st
        if not cfg.link_s:
            return False
        for p in st.open.values():
            if p is o or not p[1] or not p[3] < o[6] <= p[3] + cfg.link_s * 1e9 or not _dangling(p[1]):
                continue
            dt = (o[6] - p[3]) / 1e9
            if math.hypot(o[7] - p[4] - p[11] * dt, o[8] - p[5] - p[12] * dt) <= cfg.link_m:
                return True
        return False

    def _finish(self, vid: int) -> list:
        """A vehicle whose track ended: its crossings as rows, its turn counted."""
        st, cfg = self.st, self.cfg
        o = st.open[vid]
        if cfg.link_s and o[1] and _dangling(o[1]):
            sid = self._successor(vid)
            if sid is not None:  # its crossings go on with the track that continues it
                so = st.open[sid]
                so[1] = [c for c in o[1] if c[0] <= o[3]] + so[1]
                so[2], so[10] = max(so[2], o[2]), 1
                st.open.pop(vid)
                st.side.pop(vid, None)
                return []
        o = st.open.pop(vid)
        crossings, kept, t_born, xb, yb, linked = o[1], o[2], o[6], o[7], o[8], o[10]
        born = o[13] if o[14] > 0 else 0
        st.side.pop(vid, None)
        first_track = crossings[0][6] if crossings else vid  # the vehicle: its first track
        crossings = _net(crossings)
        first_in = next((k for k, c in enumerate(crossings) if c[2] == IN), None)
        if born > 0 and not linked and first_in is None and not any(c[1] == born for c in crossings) \
                and not self._may_continue(o):
            # first seen between an arm's box and its gate, driving in along it: it came by that arm, unseen at its gate
            crossings = [[t_born, born, IN, o[15], xb, yb, vid]] + crossings
            first_in = 0
        elif born < 0 and not crossings:
            # first seen just beyond an arm's gate, driving out along it (and never back): it left by that arm
            crossings = [[t_born, -born, OUT, o[15], xb, yb, vid]]
        if not crossings or not kept:  # a track never in the statistics is no vehicle, wherever it went
            return []
        frm = crossings[first_in][1] if first_in is not None else 0
        later = [c for c in crossings[(first_in or 0):] if c[2] == OUT]
        to = later[-1][1] if later else 0
        lo, hi = self._origin(), cfg.end_ns if cfg.end_ns is not None else 2 ** 63 - 1
        for c in crossings:
            if lo <= c[0] < hi:  # the totals of a range run are the range's
                st.crossed[c[1] - 1][0 if c[2] == IN else 1] += 1
        w = self._window_of(crossings[0][0])
        if w >= st.next_window and lo <= crossings[0][0] < hi:  # not in a warm-up or cool-down; each vehicle once
            cell = st.counts.setdefault(w, {})
            cell[(frm, to)] = cell.get((frm, to), 0) + 1
            st.vehicles += 1
        n = len(crossings)
        arm = np.array([c[1] for c in crossings], np.int16)
        cols = {"track_id": np.array([c[6] for c in crossings], np.int64), "vehicle_id": np.full(n, first_track, np.int64),
                "t_ns": np.array([c[0] for c in crossings], np.int64), "arm": arm,
                "bearing_deg": np.array([st.arms[a - 1][0] for a in arm.tolist()], float),
                "event": np.array(["in" if c[2] == IN else "out" for c in crossings], dtype=str),
                "speed_kmh": np.array([c[3] for c in crossings], float),
                "x_m": np.array([c[4] for c in crossings], float), "y_m": np.array([c[5] for c in crossings], float),
                "from_arm": np.full(n, frm, np.int16), "to_arm": np.full(n, to, np.int16)}
        return [TableRows("movements", cols)]

    def _origin(self) -> int:
        return self.cfg.origin_ns if self.cfg.origin_ns is not None else self.st.t_first

    def _window_of(self, t: int) -> int:
        if not self.cfg.window_s:
            return 0
        return (t - self._origin()) // int(round(self.cfg.window_s * 1e9))

    def _close(self, t: int) -> list:
        """The windows no open vehicle can still be counted in."""
        if not self.cfg.window_s:
            return []
        return self._windows(t)

    def _windows(self, t: int | None) -> list:
        """Write the windows before ``t``'s (all of them: ``t`` None) whose vehicles have all finished."""
        cfg, st = self.cfg, self.st
        if t is None:
            last = self._window_of(st.t_last)
        else:
            last = self._window_of(t) - 1
            pending = [self._window_of(o[1][0][0]) for o in st.open.values() if o[1]]
            if pending:
                last = min(last, min(pending) - 1)
        if st.next_window < 0:
            st.next_window = 0
        out = []
        na = len(st.arms)
        while st.next_window <= last:
            w = st.next_window
            cell = st.counts.pop(w, {})
            if cfg.window_s:
                span = int(round(cfg.window_s * 1e9))
                t0, t1 = self._origin() + w * span, self._origin() + (w + 1) * span
            else:
                t0, t1 = self._origin(), st.t_last + 1
            pairs = [(f, to) for f in range(1, na + 1) for to in range(1, na + 1)]
            pairs += sorted(p for p in cell if 0 in p)
            out.append(TableRows("turns", {
                "t0_ns": np.full(len(pairs), t0, np.int64), "t1_ns": np.full(len(pairs), t1, np.int64),
                "from_arm": np.array([p[0] for p in pairs], np.int16), "to_arm": np.array([p[1] for p in pairs], np.int16),
                "count": np.array([cell.get(p, 0) for p in pairs], np.int64)}))
            st.next_window += 1
        for w in [w for w in st.counts if w < st.next_window]:
            del st.counts[w]
        return out

    def record(self) -> dict | None:
        """The junction for run.json (None when off or before anything was seen)."""
        st = self.st
        if self.cfg.mode == "off" or st.t_first is None:
            return None
        if not st.arms:
            return {"junction": False, "why_not": st.why or None}
        arms = []
        for k, (b, _, _) in enumerate(st.arms):
            gate = self.gate(k)
            arms.append({"arm": k + 1, "bearing_deg": round(b, 3), "gate_m": [[round(v, 3) for v in p] for p in gate],
                         "entered": st.crossed[k][0], "left": st.crossed[k][1]})
        return {"junction": True, "centre_m": [round(v, 3) for v in st.centre], "centre_source": st.centre_source,
                "arms": arms, "vehicles_counted": st.vehicles}

    def gate(self, k: int) -> np.ndarray:
        """Arm ``k``'s gate (0-based): its two ends (x, y), m."""
        b, lat, half = self.st.arms[k]
        u = np.array([math.cos(math.radians(b)), math.sin(math.radians(b))])
        n = np.array([-u[1], u[0]])
        mid = np.array(self.st.centre) + self.cfg.gate_m * u + lat * n
        return np.stack([mid - half * n, mid + half * n])


def _net(crossings: list) -> list:
    """A track's crossings of each gate netted out: to and fro over one gate (a queue standing on the
    gate line, its box jittering more than the hysteresis) is none, else the last of them (in time
    order). A vehicle's crossings of one gate alternate in and out, so what is left says whether it
    got in or out by that arm, and when it did for good."""
    last: dict[int, list] = {}
    net: dict[int, int] = {}
    for c in crossings:
        net[c[1]] = net.get(c[1], 0) + (1 if c[2] == IN else -1)
        last[c[1]] = c
    return sorted((last[a] for a in last if net[a]), key=lambda c: c[0])


def _dangling(crossings: list) -> bool:
    """Did the vehicle of these crossings enter and not leave after (netted: :func:`_net`)?"""
    net = _net(crossings)
    first_in = next((k for k, c in enumerate(net) if c[2] == IN), None)
    return first_in is not None and not any(c[2] == OUT for c in net[first_in:])


def _paths(held: list, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Per track of the held frames that travelled ``min_travel_m`` (every sample of it, in the
    statistics or not: a vehicle the road step left out, at a junction whose roads it had not yet
    learned, drove an arm all the same; standing clutter travels nowhere): its entry (x, y, unit
    direction of its first ``head_m``) and exit (x, y, direction of its last), rows in track id order."""
    if not held:
        return np.zeros((0, 4)), np.zeros((0, 4))
    ids = np.concatenate([f[1] for f in held])
    x = np.concatenate([f[2] for f in held])
    y = np.concatenate([f[3] for f in held])
    v = np.concatenate([f[4] for f in held])
    if not len(ids):  # frames without a track
        return np.zeros((0, 4)), np.zeros((0, 4))
    order = np.argsort(ids, kind="stable")  # frames are in time order: stable keeps each track's in time
    ids, x, y, v = ids[order], x[order], y[order], v[order]
    starts = np.r_[0, np.flatnonzero(np.diff(ids)) + 1]
    ends = np.r_[starts[1:], len(ids)]
    entries, exits = [], []
    for a, b in zip(starts.tolist(), ends.tolist()):
        px, py = x[a:b], y[a:b]
        if math.hypot(px[-1] - px[0], py[-1] - py[0]) < cfg.min_travel_m or not np.nanmax(v[a:b]) >= cfg.min_path_kmh:
            continue
        d0 = np.hypot(px - px[0], py - py[0])
        d1 = np.hypot(px - px[-1], py - py[-1])
        i = int(np.argmax(d0 >= cfg.head_m)) if (d0 >= cfg.head_m).any() else len(px) - 1
        j = len(px) - 1 - int(np.argmax(d1[::-1] >= cfg.head_m)) if (d1 >= cfg.head_m).any() else 0
        vin = np.array([px[i] - px[0], py[i] - py[0]])
        vout = np.array([px[-1] - px[j], py[-1] - py[j]])
        entries.append([px[0], py[0], *(vin / max(1e-9, float(np.hypot(*vin))))])
        exits.append([px[-1], py[-1], *(vout / max(1e-9, float(np.hypot(*vout))))])
    return np.array(entries).reshape(-1, 4), np.array(exits).reshape(-1, 4)


def _centre(lines: np.ndarray, scale_m: float = 5.0, iterations: int = 20) -> np.ndarray | None:
    """The point nearest the lines (x, y, unit dx, dy) in robust least squares (Cauchy weights of
    ``scale_m``, from equal weights); None where the lines are nearly parallel (the normal
    matrix's smaller eigenvalue under 5% of the larger)."""
    p, d = lines[:, :2], lines[:, 2:4]
    proj = np.eye(2)[None] - d[:, :, None] * d[:, None, :]  # (n, 2, 2): removes the part along each line
    w = np.ones(len(lines))
    c = None
    for _ in range(iterations):
        A = (w[:, None, None] * proj).sum(0)
        ev = np.linalg.eigvalsh(A)
        if ev[0] < 0.05 * ev[1] or ev[1] <= 0:
            return None
        c = np.linalg.solve(A, (w[:, None, None] * proj @ p[:, :, None])[:, :, 0].sum(0))
        r = np.linalg.norm((proj @ (c - p)[:, :, None])[:, :, 0], axis=1)
        w = 1.0 / (1.0 + (r / scale_m) ** 2)
    return c
