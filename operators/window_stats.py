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

from dataclasses import dataclass, field

import numpy as np

from harpy.schemas.messages import RoadModel, TableRows, VehicleSamples
from harpy.streams.errors import BadInput, fmt_time
from harpy.streams.validate import MAX_CELLS, MAX_STRETCH_M, Limit, checked

MAX_ROWS_AT_ONCE = 500_000  # Edie rows emitted at once: about a week of 30 s windows over 10 cells, both directions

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
    """Snapshot: window origin, watermark, last sample per vehicle (arrays sorted by id), sums per
    open window (an array over direction, lane and cell), the vehicles seen per window key."""

    origin_ns: int | None = None
    watermark_ns: int | None = None
    last_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_d: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_lane: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_key: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int64))  # (window, cell, lane, dir) last counted
    sums: dict[int, np.ndarray] = field(default_factory=dict)  # win -> (2 directions, lanes, cells, [m, s])
    ids: dict[tuple[int, int, int, int], set] = field(default_factory=dict)  # (win, dir, lane, cell) -> ids
    first_ns: int | None = None
    next_win: int = 0                     # first window not yet emitted
    seen: np.ndarray = field(default_factory=lambda: np.zeros((2, 1), bool))  # (direction, lane) seen so far
    late_pieces: int = 0                  # pieces of segments that fell into windows already emitted


def _travel(dx: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance travelled along the vehicle's direction ``d`` (+1/-1) over displacements ``dx``: signed,
    so a standing vehicle's measured position jittering back and forth adds nothing (summing |dx| made
    every stop-and-go window's flow and speed too high: the noise of a queue's positions counted as
    travel); where the direction is unknown (0), |dx|."""
    return np.where(d != 0, dx * np.sign(d), np.abs(dx))


def _di(d):
    """Row of a direction in the sums: +1 -> 0, -1 -> 1."""
    return (1 - d) // 2


class EdieLogic:
    def __init__(self, cfg: EdieConfig, state: EdieState):
        self.cfg, self.st = cfg, state
        x0, x1 = cfg.x_range_m
        self._edges = np.linspace(x0, x1, cfg.n_cells + 1) if cfg.cell_m is None else \
            np.minimum(x0 + cfg.cell_m * np.arange(cfg.n_cells + 1), x1)
        self._win_ns = int(round(cfg.window_s * _NS))

    def snapshot(self) -> EdieState:
        import copy

        return copy.deepcopy(self.st)

    def _lanes(self, top: int) -> None:
        """Room in the sums for lanes up to ``top``."""
        st = self.st
        n = st.seen.shape[1]
        if top < n:
            return
        m = max(2 * n, top + 1)
        st.seen = np.concatenate([st.seen, np.zeros((2, m - n), bool)], 1)
        for w, a in st.sums.items():
            st.sums[w] = np.concatenate([a, np.zeros((2, m - n) + a.shape[2:])], 1)

    def _window(self, win: int) -> np.ndarray:
        a = self.st.sums.get(win)
        if a is None:
            a = self.st.sums[win] = np.zeros((2, self.st.seen.shape[1], len(self._edges) - 1, 2))
        return a

    def _split(self, ta, xa, tb, xb, wa, wb, d):
        """Segments crossing a cell or window border, cut there: (segment index, window, cell,
        distance, time) of every piece inside the road stretch, in segment then time order."""
        o, wn, edges = self.st.origin_ns, self._win_ns, self._edges
        n = len(ta)
        dx = xb - xa
        span = (tb - ta).astype(float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ue = (edges[None, :] - xa[:, None]) / dx[:, None]           # where each cell edge is crossed
            k = np.arange(int((wb - wa).max()))
            uw = (o + (wa[:, None] + 1 + k[None, :]) * wn - ta[:, None]) / span[:, None]  # window borders
        uw[k[None, :] >= (wb - wa)[:, None]] = np.nan
        U = np.concatenate([np.zeros((n, 1)), np.ones((n, 1)), ue, uw], 1)
        U[~((U > 0) & (U < 1))] = 1.0  # not inside the segment: a piece of length zero, dropped
        U[:, 0] = 0.0
        U.sort(axis=1)
        u0, u1 = U[:, :-1], U[:, 1:]
        um = 0.5 * (u0 + u1)
        xm = xa[:, None] + um * dx[:, None]
        tm = ta[:, None] + um * span[:, None]
        lo, hi = edges[0], edges[-1]
        keep = (u1 > u0) & (xm >= lo) & (xm < hi)
        seg, j = np.nonzero(keep)
        cell = np.minimum(np.searchsorted(edges, xm[seg, j], "right") - 1, len(edges) - 2)
        win = ((tm[seg, j] - o) // wn).astype(np.int64)
        du = u1[seg, j] - u0[seg, j]
        return seg, win, cell, _travel(dx[seg], d[seg]) * du, span[seg] * du / _NS

    def _segments(self, t: int, rows: np.ndarray, xb: np.ndarray) -> None:
        """The segments from the last samples (``rows`` of the state's arrays) to now, cut at cell and
        window borders, summed per (window, direction, lane, cell): every piece in lane 0 (all
        lanes) and, where known, in its own lane. Those inside one cell and one window (nearly
        all) are one piece each; a vehicle joins a window key's set of vehicles when its key
        changes."""
        st = self.st
        o, wn, edges = st.origin_ns, self._win_ns, self._edges
        ta, xa, d, lane = st.last_t[rows], st.last_x[rows], st.last_d[rows], st.last_lane[rows]
        wa = (ta - o) // wn
        wb = np.full(len(ta), (t - o) // wn)
        nc = len(edges) - 1
        ca = np.minimum(np.searchsorted(edges, xa, "right") - 1, nc - 1)
        cb = np.minimum(np.searchsorted(edges, xb, "right") - 1, nc - 1)
        lo, hi = edges[0], edges[-1]
        simple = (wa == wb) & (ca == cb) & (xa >= lo) & (xa < hi) & (xb >= lo) & (xb < hi)
        s = np.nonzero(simple)[0]
        seg, w, c = s, wa[s], ca[s]
        dist, dt = _travel(xb[s] - xa[s], d[s]), (t - ta[s]) / _NS
        cut = np.nonzero(~simple)[0]
        if len(cut):
            tb = np.full(len(cut), t, np.int64)
            sg, w2, c2, dist2, dt2 = self._split(ta[cut], xa[cut], tb, xb[cut], wa[cut], wb[cut], d[cut])
            seg, w, c = np.concatenate([seg, cut[sg]]), np.concatenate([w, w2]), np.concatenate([c, c2])
            dist, dt = np.concatenate([dist, dist2]), np.concatenate([dt, dt2])
        if not len(seg):
            return
        di, ll = _di(d[seg]), lane[seg]
        self._lanes(int(ll.max()))
        nl = st.seen.shape[1]
        st.seen[di, 0] = True
        st.seen[di, ll] = True
        size = 2 * nl * nc
        own = ll != 0
        for win in range(int(w.min()), int(w.max()) + 1):  # one window, or two at a border
            m = w == win
            if not m.any():
                continue
            idx = np.concatenate([(di[m] * nl) * nc + c[m], ((di[m] * nl + ll[m]) * nc + c[m])[own[m]]])
            acc = self._window(win).reshape(size, 2)
            acc[:, 0] += np.bincount(idx, np.concatenate([dist[m], dist[m][own[m]]]), size)
            acc[:, 1] += np.bincount(idx, np.concatenate([dt[m], dt[m][own[m]]]), size)
        # the vehicles per key, where a piece's key differs from its vehicle's last counted one
        r = rows[seg]
        key = np.stack([w, c, ll, d[seg]], 1)
        new = (st.last_key[r] != key).any(1)
        new[len(s):] = True  # pieces of cut segments: a few, always counted (the sets ignore repeats)
        vids = st.last_id[r]
        for i in np.nonzero(new)[0].tolist():
            vid, win, dd, ln, cc = int(vids[i]), int(w[i]), int(d[seg[i]]), int(ll[i]), int(c[i])
            st.ids.setdefault((win, dd, 0, cc), set()).add(vid)
            if ln:
                st.ids.setdefault((win, dd, ln, cc), set()).add(vid)
        # each vehicle's last piece is its key now (a segment's pieces are consecutive, in time order)
        last = np.r_[seg[1:] != seg[:-1], True]
        st.last_key[r[last]] = key[last]

    def on_item(self, item: VehicleSamples) -> list:
        st, cfg = self.st, self.cfg
        t = int(item.t_ns)
        if st.origin_ns is None:
            st.origin_ns = cfg.origin_ns if cfg.origin_ns is not None else t
            st.first_ns = t
        gap_ns = int(round(cfg.max_gap_s * _NS))
        ids = np.asarray(item.id, np.int64)
        pos = np.searchsorted(st.last_id, ids)
        known = pos < len(st.last_id)
        known[known] = st.last_id[pos[known]] == ids[known]
        rows = pos[known]
        bridge = (t - st.last_t[rows] > 0) & (t - st.last_t[rows] <= gap_ns)
        if bridge.any():
            self._segments(t, rows[bridge], np.asarray(item.x_m, float)[known][bridge])
        # this sample becomes each vehicle's last; new vehicles inserted in id order
        st.last_t[rows] = t
        st.last_x[rows] = item.x_m[known]
        st.last_d[rows] = item.direction[known]
        st.last_lane[rows] = item.lane[known]
        if not known.all():
            new = ~known
            k = int(new.sum())
            cat = lambda a, v: np.concatenate([a, v])  # noqa: E731
            st.last_id, st.last_t = cat(st.last_id, ids[new]), cat(st.last_t, np.full(k, t, np.int64))
            st.last_x, st.last_d = cat(st.last_x, np.asarray(item.x_m, float)[new]), cat(st.last_d, item.direction[new])
            st.last_lane = cat(st.last_lane, item.lane[new])
            st.last_key = cat(st.last_key, np.full((k, 4), np.iinfo(np.int64).min, np.int64))
            self._keep(np.argsort(st.last_id, kind="stable"))
        st.watermark_ns = t
        # forget vehicles not seen for longer than the gap
        stale = t - st.last_t > gap_ns
        if stale.any():
            self._keep(~stale)
        return self._emit(complete_before=t - gap_ns)

    def _keep(self, sel) -> None:
        st = self.st
        for f in ("last_id", "last_t", "last_x", "last_d", "last_lane", "last_key"):
            setattr(st, f, getattr(st, f)[sel])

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
        groups = [(d, lane) for d in (1, -1) for lane in np.nonzero(st.seen[_di(d)])[0].tolist()]
        rows = (last_win + 1 - st.next_win) * max(1, len(groups)) * (len(self._edges) - 1)
        if rows > MAX_ROWS_AT_ONCE:  # only a jump of the log time gets here: rows would fill the memory
            raise BadInput(f"{cfg.table}: the samples jump {(last_win + 1 - st.next_win) * cfg.window_s:.3g} s ahead, to log "
                           f"time {fmt_time(st.watermark_ns)}: {rows} window rows at once (plausible at most "
                           f"{MAX_ROWS_AT_ONCE}); the log's timestamps are damaged there: replay it with --end before")
        for win in range(st.next_win, last_win + 1):
            sums = st.sums.pop(win, None)
            t0 = st.origin_ns + win * wn
            t1 = t0 + wn
            t0e, t1e = max(t0, st.first_ns), min(t1, st.watermark_ns)
            dur = (t1e - t0e) / _NS
            for d, lane in groups:
                for cell in range(len(self._edges) - 1):
                    key = (win, d, lane, cell)
                    dist, tsum = (0.0, 0.0) if sums is None else sums[_di(d), lane, cell].tolist()
                    dist = max(dist, 0.0)  # signed travel (see _travel): a window of standing vehicles nets about 0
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
        for win in [w for w in st.sums if w < st.next_win]:
            st.late_pieces += int(np.count_nonzero(st.sums.pop(win)[..., 1]))
        for key in [k for k in st.ids if k[0] < st.next_win]:
            st.ids.pop(key)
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
    last_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # sorted; each vehicle's last sample
    last_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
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
        rows = {"t_ns": [], "track_id": [], "line": [], "line_x_m": [], "direction": [], "event": []}
        ids, xs = np.asarray(item.id, np.int64), np.asarray(item.x_m, float)
        pos = np.searchsorted(st.last_id, ids)
        known = pos < len(st.last_id)
        known[known] = st.last_id[pos[known]] == ids[known]
        p = pos[known]
        t0s, x0s = st.last_t[p], st.last_x[p]
        i_known = np.nonzero(known)[0]
        ok = (t - t0s > 0) & (t - t0s <= gap) & (xs[known] != x0s)
        k, t0s, x0s = i_known[ok], t0s[ok], x0s[ok]
        if len(k):
            x1s = xs[k]
            lo, hi = np.minimum(x0s, x1s), np.maximum(x0s, x1s)
            hit = (lines[None, :] > lo[:, None]) & (lines[None, :] <= hi[:, None])
            for r, kk in zip(*np.nonzero(hit)):  # row-major: vehicles in input order, lines ascending
                i = int(k[r])
                vid, x, d = int(ids[i]), float(xs[i]), int(item.direction[i])
                t0, x0 = int(t0s[r]), float(x0s[r])
                kk = int(kk)
                done = st.crossed.setdefault(vid, set())
                if kk in done:
                    continue
                done.add(kk)
                u = (lines[kk] - x0) / (x - x0)
                first, last = (0, len(lines) - 1) if d > 0 else (len(lines) - 1, 0)
                rows["t_ns"].append(int(round(t0 + u * (t - t0))))
                rows["track_id"].append(vid)
                rows["line"].append(kk)
                rows["line_x_m"].append(float(lines[kk]))
                rows["direction"].append(d)
                rows["event"].append("inflow" if kk == first else "outflow" if kk == last else "pass")
        # this sample becomes each vehicle's last
        st.last_t[p], st.last_x[p] = t, xs[known]
        if not known.all():
            new = ~known
            st.last_id = np.concatenate([st.last_id, ids[new]])
            st.last_t = np.concatenate([st.last_t, np.full(int(new.sum()), t, np.int64)])
            st.last_x = np.concatenate([st.last_x, xs[new]])
            o = np.argsort(st.last_id, kind="stable")
            st.last_id, st.last_t, st.last_x = st.last_id[o], st.last_t[o], st.last_x[o]
        stale = t - st.last_t > gap
        if stale.any():
            for vid in st.last_id[stale].tolist():
                st.crossed.pop(vid, None)
            keep = ~stale
            st.last_id, st.last_t, st.last_x = st.last_id[keep], st.last_t[keep], st.last_x[keep]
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


@checked({
    "x_range_m": Limit(-MAX_STRETCH_M, MAX_STRETCH_M, kind="floats", n=2, increasing=True, optional=True, unit="m"),
    "window_s": Limit(1, 3600, unit="s"),
    "cell_m": Limit(1, MAX_STRETCH_M, optional=True, unit="m"),
    "max_gap_s": Limit(0, 60, unit="s"),
    "origin_ns": Limit(kind="int", optional=True, unit="ns"),
    "count_lines_m": Limit(-MAX_STRETCH_M, MAX_STRETCH_M, kind="floats", optional=True, unit="m"),
    "prefix": Limit(kind="str"),
}, relations=(
    (lambda c: c.x_range_m is None or c.x_range_m[1] - c.x_range_m[0] <= MAX_STRETCH_M,
     lambda c: f"x_range_m = {list(c.x_range_m)}: a stretch over {MAX_STRETCH_M / 1000:.0f} km; give a shorter x_range_m"),
    (lambda c: c.x_range_m is None or c.cell_m is None or (c.x_range_m[1] - c.x_range_m[0]) / c.cell_m <= MAX_CELLS,
     lambda c: f"cell_m = {c.cell_m!r}: {c.x_range_m[1] - c.x_range_m[0]:.0f} m of road would be "
               f"{(c.x_range_m[1] - c.x_range_m[0]) / c.cell_m:.0f} cells (plausible at most {MAX_CELLS}); give a larger cell_m"),
))
@dataclass(frozen=True)
class Config:
    """The ``window_stats`` step: Edie windows, count lines and per-frame density over one road stretch.

    ``count_lines_m`` defaults to three lines at 15%, 50% and 85% of the stretch (clear of its
    ends, where tracks are still being confirmed); ``prefix`` names the
    tables (``truth_`` for the reference computed from the simulator's truth). With ``x_range_m``
    None the stretch comes from the :class:`~schemas.messages.RoadModel` that
    :mod:`operators.road` sends before the first samples (the road learned from the flight).
    """

    x_range_m: tuple[float, float] | None
    window_s: float = 30.0
    cell_m: float | None = None
    max_gap_s: float = 1.0
    origin_ns: int | None = None
    count_lines_m: tuple[float, ...] | None = None
    prefix: str = ""

    def parts(self):
        if self.x_range_m is None:
            raise ValueError("window_stats: no x_range_m yet (it comes with the road model)")
        x0, x1 = self.x_range_m
        L = x1 - x0
        lines = self.count_lines_m if self.count_lines_m is not None else (x0 + 0.15 * L, x0 + 0.5 * L, x0 + 0.85 * L)
        return (EdieConfig(self.x_range_m, self.cell_m, self.window_s, self.max_gap_s, self.origin_ns, self.prefix + TABLE),
                CountConfig(tuple(lines), self.max_gap_s, self.prefix + "crossings"),
                DensityConfig(self.x_range_m, self.prefix + "frames"))

    def build(self, state: "WindowsState | None") -> "Logic":
        return Logic(self, state or WindowsState(x_range_m=self.x_range_m))


@dataclass
class WindowsState:
    """The stretch in use (the configured one, or the road model's once it came) and the parts' states."""

    x_range_m: tuple[float, float] | None = None
    parts: tuple | None = None


class Logic:
    def __init__(self, cfg: Config, st: WindowsState):
        self.cfg = cfg
        self.x_range_m = None
        self.parts = None
        if st.x_range_m is not None:
            self._build(st.x_range_m, st.parts)

    def _build(self, x_range_m, states: tuple | None) -> None:
        """The windows, count lines and densities over ``x_range_m`` (from their states, if any)."""
        from dataclasses import replace

        self.x_range_m = tuple(x_range_m)
        parts = replace(self.cfg, x_range_m=self.x_range_m).parts()
        self.parts = [p.build(s) for p, s in zip(parts, states if states is not None else (None,) * len(parts))]

    def snapshot(self) -> WindowsState:
        return WindowsState(self.x_range_m, None if self.parts is None else tuple(p.snapshot() for p in self.parts))

    def on_item(self, item) -> list:
        if isinstance(item, RoadModel):
            if self.parts is None:  # the stretch learned from the flight (a configured one stays)
                if item.x_range_m is None:
                    raise BadInput("window_stats: no stretch of road is wholly in view along the learned road axis "
                                   f"({item.angle_deg:.1f} deg); give [run] x_range_m")
                self._build(item.x_range_m, None)
            return []
        if self.parts is None:
            raise ValueError("window_stats: samples before the stretch is known (no x_range_m and no road model)")
        out = []
        for p in self.parts:
            out += p.on_item(item)
        return out

    def on_eof(self) -> list:
        out = []
        for p in self.parts or ():
            out += p.on_eof()
        return out
