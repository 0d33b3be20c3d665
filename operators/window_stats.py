"""Stateful: Edie's generalised definitions of flow, density and speed over space-time windows.

For a window of road length L and duration T (area A = L T), Edie (1963) defines

* flow ``q = (total distance travelled in the window) / A``,
* density ``k = (total time spent in the window) / A``,
* space-mean speed ``v = q / k``,

which count every part of every trajectory inside the window, partial ones included. The
windows tile the road stretch ``x_range_m`` in cells of ``cell_m`` and time in windows of
``window_s``, per direction and per lane (lane 0 = all lanes of a direction together).

Trajectories arrive as :class:`~schemas.messages.VehicleSamples`; consecutive samples of a
vehicle are joined by a straight segment when they are at most ``max_gap_s`` apart (a longer
gap is a vehicle that left and came back), and each segment is split exactly at cell and
window borders. A window is emitted once every sample that could still fall into it has
arrived (its end plus ``max_gap_s``); every (direction, lane) seen so far gets a row, empty
windows included (zero flow is an observation). State stays bounded: per vehicle the last sample
(evicted ``max_gap_s`` after it), per open window its sums.

The step ``window_stats`` is a thin composition (:class:`Config`) of three logics fed the same
samples: :class:`EdieConfig` (the windows), :class:`CountConfig` (count lines: inflow and
outflow events) and :class:`DensityConfig` (vehicles in view and density per frame).

>>> cfg = EdieConfig(x_range_m=(0.0, 100.0), window_s=10.0)
>>> logic = cfg.build(None)
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import TableRows, VehicleSamples

TABLE = "windows"
_NS = 1_000_000_000


@dataclass(frozen=True)
class EdieConfig:
    """``x_range_m``: (x0, x1) stretch of road observed, m; ``cell_m``: cell length (None: the whole
    stretch, one cell); ``window_s``: window duration, s; ``max_gap_s``: longest gap between two
    samples of a vehicle that is still bridged; ``origin_ns``: window alignment (None: first sample);
    ``table``: name of the output table."""

    x_range_m: tuple[float, float]
    cell_m: float | None = None
    window_s: float = 30.0
    max_gap_s: float = 1.0
    origin_ns: int | None = None
    table: str = TABLE

    def __post_init__(self):
        x0, x1 = self.x_range_m
        if not x1 > x0:
            raise ValueError(f"x_range_m must be increasing, got {self.x_range_m}")
        if self.window_s <= 0 or self.max_gap_s <= 0 or (self.cell_m is not None and self.cell_m <= 0):
            raise ValueError("window_s, max_gap_s and cell_m must be positive")

    @property
    def n_cells(self) -> int:
        x0, x1 = self.x_range_m
        return 1 if self.cell_m is None else max(1, int(np.ceil((x1 - x0) / self.cell_m - 1e-9)))

    def build(self, state: "EdieState | None") -> "EdieLogic":
        return EdieLogic(self, state if state is not None else EdieState())


@dataclass
class EdieState:
    """Snapshot: window origin, watermark, last sample per vehicle, sums per open window."""

    origin_ns: int | None = None
    watermark_ns: int | None = None
    last: dict[int, tuple[int, float, int, int]] = field(default_factory=dict)  # id -> (t_ns, x, dir, lane)
    sums: dict[tuple[int, int, int, int], list] = field(default_factory=dict)  # (win, dir, lane, cell) -> [m, s]
    ids: dict[tuple[int, int, int, int], set] = field(default_factory=dict)
    first_ns: int | None = None
    next_win: int = 0                     # first window not yet emitted
    groups: set = field(default_factory=set)  # (direction, lane) seen so far, lane 0 included
    late_pieces: int = 0                  # pieces of segments that fell into windows already emitted


class EdieLogic:
    def __init__(self, cfg: EdieConfig, state: EdieState):
        self.cfg, self.st = cfg, state
        x0, x1 = cfg.x_range_m
        self._edges = np.linspace(x0, x1, cfg.n_cells + 1) if cfg.cell_m is None else \
            np.minimum(x0 + cfg.cell_m * np.arange(cfg.n_cells + 1), x1)
        self._win_ns = int(round(cfg.window_s * _NS))
        self._edge_list = [float(e) for e in self._edges]

    def _cell(self, x: float) -> int:
        return min(bisect.bisect_right(self._edge_list, x) - 1, len(self._edge_list) - 2)

    def snapshot(self) -> EdieState:
        import copy

        return copy.deepcopy(self.st)

    def _add(self, win: int, d: int, lane: int, cell: int, dist_m: float, dt_s: float, vid: int) -> None:
        for ln in (lane, 0) if lane else (0,):
            self.st.groups.add((d, ln))
            key = (win, d, ln, cell)
            s = self.st.sums.get(key)
            if s is None:
                s = self.st.sums[key] = [0.0, 0.0]
                self.st.ids[key] = set()
            s[0] += dist_m
            s[1] += dt_s
            self.st.ids[key].add(vid)

    def _segment(self, vid: int, ta: int, xa: float, tb: int, xb: float, d: int, lane: int) -> None:
        """Split one straight segment at cell and window borders and add each piece."""
        o, wn, edges = self.st.origin_ns, self._win_ns, self._edges
        lo, hi = edges[0], edges[-1]
        wa, wb = (ta - o) // wn, (tb - o) // wn
        if wa == wb and lo <= xa < hi and lo <= xb < hi:
            ca = self._cell(xa)
            if ca == self._cell(xb):  # the usual case: one cell, one window
                self._add(int(wa), d, lane, ca, abs(xb - xa), (tb - ta) / _NS, vid)
                return
        # break points as fractions of the segment
        us = [0.0, 1.0]
        if xb != xa:
            for e in edges:
                u = (e - xa) / (xb - xa)
                if 0 < u < 1:
                    us.append(u)
        for w in range(wa + 1, wb + 1):
            u = (o + w * wn - ta) / (tb - ta)
            if 0 < u < 1:
                us.append(u)
        us.sort()
        for u0, u1 in zip(us[:-1], us[1:]):
            if u1 <= u0:
                continue
            um = 0.5 * (u0 + u1)
            xm = xa + um * (xb - xa)
            if not lo <= xm < hi:
                continue
            tm = ta + um * (tb - ta)
            cell = self._cell(xm)
            win = int((tm - o) // wn)
            self._add(win, d, lane, cell, abs(xb - xa) * (u1 - u0), (tb - ta) * (u1 - u0) / _NS, vid)

    def _segments(self, t: int, vids: list, prev: list, xb: np.ndarray) -> None:
        """The segments from each vehicle's last sample to now: those inside one cell and one window
        (nearly all) summed per (window, direction, lane, cell) at once, the others split piece by piece."""
        o, wn, edges = self.st.origin_ns, self._win_ns, self._edges
        ta = np.array([p[0] for p in prev], np.int64)
        xa = np.array([p[1] for p in prev])
        d = np.array([p[2] for p in prev], np.int64)
        lane = np.array([p[3] for p in prev], np.int64)
        wa = (ta - o) // wn
        wb = (t - o) // wn
        nc = len(edges) - 1
        ca = np.minimum(np.searchsorted(edges, xa, "right") - 1, nc - 1)
        cb = np.minimum(np.searchsorted(edges, xb, "right") - 1, nc - 1)
        lo, hi = edges[0], edges[-1]
        simple = (wa == wb) & (ca == cb) & (xa >= lo) & (xa < hi) & (xb >= lo) & (xb < hi)
        for i in np.nonzero(~simple)[0].tolist():
            self._segment(vids[i], int(ta[i]), float(xa[i]), t, float(xb[i]), int(d[i]), int(lane[i]))
        s = np.nonzero(simple)[0]
        if not len(s):
            return
        dist = np.abs(xb[s] - xa[s])
        dt = (t - ta[s]) / _NS
        vid_s = np.array(vids, np.int64)[s]
        w, dd, ll, cc = wa[s], d[s], lane[s], ca[s]
        with_lane = ll != 0  # every piece counts in lane 0 (all lanes) and, where known, in its own lane
        W = np.concatenate([w, w[with_lane]]); D = np.concatenate([dd, dd[with_lane]])
        Ln = np.concatenate([np.zeros_like(ll), ll[with_lane]]); C = np.concatenate([cc, cc[with_lane]])
        dist = np.concatenate([dist, dist[with_lane]]); dt = np.concatenate([dt, dt[with_lane]])
        V = np.concatenate([vid_s, vid_s[with_lane]])
        # group by (window, direction, lane, cell): a stable sort keeps each group's pieces in input order
        order = np.lexsort((C, Ln, D, W))
        keys = np.stack([W, D, Ln, C], 1)[order]
        starts = np.nonzero(np.r_[True, (keys[1:] != keys[:-1]).any(1)])[0]
        ends = np.r_[starts[1:], len(order)]
        sd = np.add.reduceat(dist[order], starts)
        sdt = np.add.reduceat(dt[order], starts)
        V = V[order]
        for j, key in enumerate(map(tuple, keys[starts].tolist())):
            self.st.groups.add((key[1], key[2]))
            acc = self.st.sums.get(key)
            if acc is None:
                acc = self.st.sums[key] = [0.0, 0.0]
                self.st.ids[key] = set()
            acc[0] += float(sd[j])
            acc[1] += float(sdt[j])
            self.st.ids[key].update(V[starts[j]:ends[j]].tolist())

    def on_item(self, item: VehicleSamples) -> list:
        st, cfg = self.st, self.cfg
        t = int(item.t_ns)
        if st.origin_ns is None:
            st.origin_ns = cfg.origin_ns if cfg.origin_ns is not None else t
            st.first_ns = t
        gap_ns = int(round(cfg.max_gap_s * _NS))
        ids, xs = item.id.tolist(), item.x_m.tolist()
        prev = [st.last.get(v) for v in ids]
        k = [i for i, p in enumerate(prev) if p is not None and 0 < t - p[0] <= gap_ns]
        if k:
            self._segments(t, [ids[i] for i in k], [prev[i] for i in k], np.array([xs[i] for i in k]))
        for vid, x, d, lane in zip(ids, xs, item.direction.tolist(), item.lane.tolist()):
            st.last[vid] = (t, x, d, lane)
        st.watermark_ns = t
        # evict vehicles not seen for longer than the gap, in sorted order (determinism)
        for vid in sorted(k for k, v in st.last.items() if t - v[0] > gap_ns):
            del st.last[vid]
        return self._emit(complete_before=t - gap_ns)

    def _emit(self, complete_before: int | None) -> list:
        """Rows of every window that can no longer change, empty ones included (zero flow)."""
        st, cfg, wn = self.st, self.cfg, self._win_ns
        if st.origin_ns is None or st.watermark_ns is None:
            return []
        if complete_before is None:  # end of stream: up to the window holding the last sample
            last_win = (st.watermark_ns - st.origin_ns - 1) // wn if st.watermark_ns > st.origin_ns else -1
        else:
            last_win = (complete_before - st.origin_ns) // wn - 1
        if last_win < st.next_win:
            return []
        cols: dict[str, list] = {c: [] for c in (
            "direction", "lane", "x0_m", "x1_m", "t0_ns", "t1_ns", "duration_s", "length_m", "vehicles",
            "distance_veh_m", "time_veh_s", "flow_vph", "density_vpkm", "speed_kmh", "complete")}
        groups = sorted(st.groups, key=lambda g: (-g[0], g[1]))
        for win in range(st.next_win, last_win + 1):
            t0 = st.origin_ns + win * wn
            t1 = t0 + wn
            t0e, t1e = max(t0, st.first_ns), min(t1, st.watermark_ns)
            dur = (t1e - t0e) / _NS
            for d, lane in groups:
                for cell in range(len(self._edges) - 1):
                    key = (win, d, lane, cell)
                    dist, tsum = st.sums.pop(key, (0.0, 0.0))
                    nveh = len(st.ids.pop(key, ()))
                    x0, x1 = float(self._edges[cell]), float(self._edges[cell + 1])
                    L = x1 - x0
                    area = L * dur  # m s
                    cols["direction"].append(d)
                    cols["lane"].append(lane)
                    cols["x0_m"].append(x0)
                    cols["x1_m"].append(x1)
                    cols["t0_ns"].append(t0e)
                    cols["t1_ns"].append(t1e)
                    cols["duration_s"].append(dur)
                    cols["length_m"].append(L)
                    cols["vehicles"].append(nveh)
                    cols["distance_veh_m"].append(dist)
                    cols["time_veh_s"].append(tsum)
                    cols["flow_vph"].append(dist / area * 3600.0 if area > 0 else float("nan"))
                    cols["density_vpkm"].append(tsum / area * 1000.0 if area > 0 else float("nan"))
                    cols["speed_kmh"].append(dist / tsum * 3.6 if tsum > 0 else float("nan"))
                    cols["complete"].append(t0e == t0 and t1e == t1)
        st.next_win = last_win + 1
        # sums of windows before next_win can only come from late samples: drop them
        for key in [k for k in st.sums if k[0] < st.next_win]:
            st.late_pieces += 1
            st.sums.pop(key)
            st.ids.pop(key, None)
        if not cols["direction"]:
            return []
        cols["direction"] = np.array(cols["direction"], np.int8)
        cols["lane"] = np.array(cols["lane"], np.int8)
        cols["vehicles"] = np.array(cols["vehicles"], np.int32)
        return [TableRows(cfg.table, cols)]

    def on_eof(self) -> list:
        return self._emit(complete_before=None)


@dataclass(frozen=True)
class CountConfig:
    """Count lines across the road at along-road positions ``lines_m``. A vehicle is counted once per
    line, when consecutive samples fall on both sides of it (the crossing time interpolated);
    the first line a direction meets is its inflow, the last its outflow."""

    lines_m: tuple[float, ...]
    max_gap_s: float = 1.0
    table: str = "crossings"

    def build(self, state: "CountState | None") -> "CountLogic":
        return CountLogic(self, state or CountState())


@dataclass
class CountState:
    last: dict[int, tuple[int, float]] = field(default_factory=dict)   # id -> (t_ns, x)
    crossed: dict[int, set] = field(default_factory=dict)              # id -> lines already counted


class CountLogic:
    def __init__(self, cfg: CountConfig, st: CountState):
        self.cfg, self.st = cfg, st
        self._lines = np.sort(np.asarray(cfg.lines_m, float))

    def snapshot(self) -> CountState:
        import copy

        return copy.deepcopy(self.st)

    def on_eof(self) -> list:
        return []

    def on_item(self, item: VehicleSamples) -> list:
        st, cfg, lines = self.st, self.cfg, self._lines
        t = int(item.t_ns)
        gap = int(cfg.max_gap_s * 1e9)
        rows = {"t_ns": [], "id": [], "line": [], "line_x_m": [], "direction": [], "event": []}
        ids, xs, ds = item.id.tolist(), item.x_m.tolist(), item.direction.tolist()
        prev = [st.last.get(v) for v in ids]
        for vid, x in zip(ids, xs):
            st.last[vid] = (t, x)
        k = [i for i, p in enumerate(prev) if p is not None and 0 < t - p[0] <= gap and xs[i] != p[1]]
        if k:
            x0s = np.array([prev[i][1] for i in k])
            x1s = np.array([xs[i] for i in k])
            lo, hi = np.minimum(x0s, x1s), np.maximum(x0s, x1s)
            hit = (lines[None, :] > lo[:, None]) & (lines[None, :] <= hi[:, None])
            for r, kk in zip(*np.nonzero(hit)):  # row-major: vehicles in input order, lines ascending
                i = k[r]
                vid, x, d = ids[i], xs[i], ds[i]
                t0, x0 = prev[i]
                kk = int(kk)
                done = st.crossed.setdefault(vid, set())
                if kk in done:
                    continue
                done.add(kk)
                u = (lines[kk] - x0) / (x - x0)
                first, last = (0, len(lines) - 1) if d > 0 else (len(lines) - 1, 0)
                rows["t_ns"].append(int(round(t0 + u * (t - t0))))
                rows["id"].append(vid)
                rows["line"].append(kk)
                rows["line_x_m"].append(float(lines[kk]))
                rows["direction"].append(d)
                rows["event"].append("inflow" if kk == first else "outflow" if kk == last else "pass")
        for vid in sorted(k for k, v in st.last.items() if t - v[0] > gap):
            del st.last[vid]
            st.crossed.pop(vid, None)
        if not rows["t_ns"]:
            return []
        rows["direction"] = np.array(rows["direction"], np.int8)
        rows["line"] = np.array(rows["line"], np.int8)
        return [TableRows(cfg.table, rows)]


@dataclass(frozen=True)
class DensityConfig:
    """Per frame: vehicles inside ``x_range_m`` and density per direction, veh/km (all lanes)."""

    x_range_m: tuple[float, float]
    table: str = "frames"

    def build(self, state=None) -> "DensityLogic":
        return DensityLogic(self)


class DensityLogic:
    def __init__(self, cfg: DensityConfig):
        self.cfg = cfg

    def snapshot(self):
        return None

    def on_eof(self) -> list:
        return []

    def on_item(self, item: VehicleSamples) -> list:
        x0, x1 = self.cfg.x_range_m
        inside = (item.x_m >= x0) & (item.x_m < x1)
        L_km = (x1 - x0) / 1000.0
        pos = int(np.sum(inside & (item.direction > 0)))
        neg = int(np.sum(inside & (item.direction < 0)))
        row = {"t_ns": [int(item.t_ns)], "vehicles": [pos + neg], "vehicles_pos": [pos], "vehicles_neg": [neg],
               "density_pos_vpkm": [pos / L_km], "density_neg_vpkm": [neg / L_km]}
        for k, v in (item.info or {}).items():
            row[k] = [v]
        return [TableRows(self.cfg.table, row)]


@dataclass(frozen=True)
class Config:
    """The ``window_stats`` step: Edie windows, count lines and per-frame density over one road stretch.

    ``count_lines_m`` defaults to three lines at 15%, 50% and 85% of the stretch (clear of its
    ends, where tracks are still being confirmed); ``prefix`` names the
    tables (``truth_`` for the reference computed from the simulator's truth).
    """

    x_range_m: tuple[float, float]
    window_s: float = 30.0
    cell_m: float | None = None
    max_gap_s: float = 1.0
    origin_ns: int | None = None
    count_lines_m: tuple[float, ...] | None = None
    prefix: str = ""

    def parts(self):
        x0, x1 = self.x_range_m
        L = x1 - x0
        lines = self.count_lines_m if self.count_lines_m is not None else (x0 + 0.15 * L, x0 + 0.5 * L, x0 + 0.85 * L)
        return (EdieConfig(self.x_range_m, self.cell_m, self.window_s, self.max_gap_s, self.origin_ns, self.prefix + TABLE),
                CountConfig(tuple(lines), self.max_gap_s, self.prefix + "crossings"),
                DensityConfig(self.x_range_m, self.prefix + "frames"))

    def build(self, state: "tuple | None") -> "Logic":
        parts = self.parts()
        states = state if state is not None else (None,) * len(parts)
        return Logic([p.build(s) for p, s in zip(parts, states)])


class Logic:
    def __init__(self, parts: list):
        self.parts = parts

    def snapshot(self):
        return tuple(p.snapshot() for p in self.parts)

    def on_item(self, item: VehicleSamples) -> list:
        out = []
        for p in self.parts:
            out += p.on_item(item)
        return out

    def on_eof(self) -> list:
        out = []
        for p in self.parts:
            out += p.on_eof()
        return out
