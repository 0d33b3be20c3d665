"""Stateful: speed and heading of every track, in the run's one ground frame.

Positions are already metres: :mod:`operators.telemetry` gives each frame the paper's GSD from
its altitude and intrinsics, :mod:`operators.stabilise` maps the frame into the reference, and
the reference's GSD turns reference pixels into metres. Speed is the paper's: the distance the
filtered track travelled over the last ``speed_window_s`` seconds of log time (the paper uses
the last 25 frames) divided by that time, in km/h; younger tracks use the span they have
(at least ``min_span_s``), else the Kalman velocity.

Direction, lanes and road coordinates come after, from :mod:`operators.road`, which learns the
road from these tracks.

State: the tracks waiting out the latency, and the positions of the last frames inside the widest
window as one (track slot x frame) array, so every track's window is found at once; a track
unseen for ``evict_s`` is evicted and its slot reused. The arrays grow (doubling) to the tracks
in view and the frames in the window, never with the length of the flight.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from harpy.schemas.messages import Tracks
from harpy.streams.validate import Limit, checked

DIR_CLASSES = ("right", "top", "left", "bottom")


@checked({
    "speed_window_s": Limit(0, 60, lo_open=True, unit="s"), "max_window_s": Limit(0, 60, lo_open=True, unit="s"),
    "min_travel_m": Limit(0, 1000, unit="m"), "min_span_s": Limit(0, 60, unit="s"),
    "evict_s": Limit(0, 600, lo_open=True, unit="s"),
    "speed_pieces": Limit(1, 100, kind="int", what="the speed window's path in this many chords; 1: its chord"),
    "speed_turn_deg": Limit(0, 180, unit="deg", what="the window's first and last chords this far apart: a turn"),
})
@dataclass(frozen=True)
class Config:
    """``speed_window_s``: nominal width of the centred speed window, s; ``max_window_s``: widest
    window (and twice the latency); ``min_travel_m``: distance the window must cover before it
    stops widening; ``min_span_s``: the shortest span a windowed speed is taken over (else the
    Kalman velocity); ``evict_s``: how long an unseen track keeps its row; ``speed_pieces``, ``speed_turn_deg``:
    where the window's first and last of ``speed_pieces`` chords are ``speed_turn_deg`` apart (a
    turn), the distance over it is the path through those chords (one chord falls short of the
    arc: 2.7% on a 20 m circle at 28.8 km/h, three 0.3%), else its one chord (a straight road,
    where the pieces would only add the track's sideways jitter)."""

    speed_window_s: float = 1.0
    max_window_s: float = 3.0
    min_travel_m: float = 8.0
    min_span_s: float = 0.3
    evict_s: float = 5.0
    speed_pieces: int = 3
    speed_turn_deg: float = 10.0

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


_EMPTY = np.iinfo(np.int64).min  # time of a frame column not written yet


@dataclass
class State:
    slot_of: dict[int, int] = field(default_factory=dict)    # track id -> row of the arrays below
    free: list[int] = field(default_factory=list)            # rows to reuse (a stack)
    row_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # per row: its track, -1 free
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))      # (rows, columns) positions, m
    y: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    has: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))  # track seen in that frame
    col_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # log time of each column
    head: int = 0                                            # the column the next frame overwrites (the oldest)
    last_seen: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pending: list = field(default_factory=list)  # (Tracks, their rows) waiting for the future half of their window


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st

    def snapshot(self) -> State:
        st = self.st
        return State(dict(st.slot_of), list(st.free), st.row_id.copy(), st.x.copy(), st.y.copy(), st.has.copy(), st.col_t.copy(), st.head,
                     st.last_seen.copy(), list(st.pending))

    def on_item(self, tr: Tracks) -> list:
        cfg, st = self.cfg, self.st
        t = tr.ctx.t_ns
        lag = int(cfg.max_window_s / 2 * 1e9)
        # the oldest frame still needed: the widest window of the oldest frame waiting
        keep_from = (st.pending[0][0].ctx.t_ns if st.pending else t) - lag
        if len(st.col_t) == 0 or st.col_t[st.head] >= keep_from:
            self._grow_columns()
        c = st.head
        st.head = (c + 1) % len(st.col_t)
        st.col_t[c] = t
        st.has[:, c] = False
        rows = self._rows(tr.id.tolist())
        st.x[rows, c] = tr.x_m
        st.y[rows, c] = tr.y_m
        st.has[rows, c] = True
        st.last_seen[rows] = t
        st.pending.append((tr, rows))
        out = []
        while st.pending and st.pending[0][0].ctx.t_ns <= t - lag:
            out += self._emit(*st.pending.pop(0))
        self._evict(t)
        return out

    def on_eof(self) -> list:
        out = []
        while self.st.pending:
            out += self._emit(*self.st.pending.pop(0))
        return out

    def _grow_columns(self) -> None:
        st = self.st
        n = len(st.col_t)
        order = (st.head + np.arange(n)) % n  # oldest first
        m = max(64, 2 * n)
        x, y, has = np.zeros((len(st.x), m)), np.zeros((len(st.x), m)), np.zeros((len(st.x), m), bool)
        x[:, :n], y[:, :n], has[:, :n] = st.x[:, order], st.y[:, order], st.has[:, order]
        col_t = np.full(m, _EMPTY, np.int64)
        col_t[:n] = st.col_t[order]
        st.x, st.y, st.has, st.col_t, st.head = x, y, has, col_t, n

    def _rows(self, ids: list[int]) -> np.ndarray:
        """The rows of ``ids``, new tracks given free rows."""
        st = self.st
        got = [st.slot_of.get(vid) for vid in ids]
        for i in [i for i, r in enumerate(got) if r is None]:
            if not st.free:
                self._grow_rows()
            r = got[i] = st.slot_of[ids[i]] = st.free.pop()
            st.row_id[r] = ids[i]
        return np.array(got, np.int64)

    def _grow_rows(self) -> None:
        st = self.st
        n, m = len(st.x), max(64, 2 * len(st.x))
        grow = lambda a, fill: np.concatenate([a, np.full((m - n,) + a.shape[1:], fill, a.dtype)])  # noqa: E731
        st.x, st.y, st.has = grow(st.x, 0.0), grow(st.y, 0.0), grow(st.has, False)
        st.last_seen, st.row_id = grow(st.last_seen, 0), grow(st.row_id, -1)
        st.free.extend(range(m - 1, n - 1, -1))  # lowest row first

    def _evict(self, t: int) -> None:
        """Free the rows of tracks unseen for ``evict_s`` (never less than the widest window, so
        that no track waiting in ``pending`` loses its row)."""
        st = self.st
        after = max(self.cfg.evict_s, self.cfg.max_window_s) * 1e9
        gone = np.nonzero((st.row_id >= 0) & (t - st.last_seen > after))[0]
        for r in sorted(gone.tolist(), key=lambda r: st.row_id[r]):
            del st.slot_of[int(st.row_id[r])]
            st.row_id[r] = -1
            st.has[r] = False
            st.free.append(r)

    def _speed(self, rows: np.ndarray, tc: int, fallback: np.ndarray) -> np.ndarray:
        """Centred windowed speed at tc (km/h) of the tracks in ``rows``, widening for slow vehicles:
        over the widest window that first covers ``min_travel_m``: its chord, or on a turn (the first
        and last of ``speed_pieces`` chords ``speed_turn_deg`` apart) the path through its first
        sample, the samples nearest each ``speed_pieces``-th of its span and its last (the chord of a
        turn's arc falls short of it; ``tests/operators/test_junction.py``)."""
        cfg, st = self.cfg, self.st
        n = len(st.col_t)
        order = (st.head + np.arange(n)) % n
        tt = st.col_t[order]  # ascending: columns not written yet hold the smallest time
        has = st.has[rows][:, order]
        xs, ys = st.x[rows][:, order], st.y[rows][:, order]
        # per row and column: the last column at or before it where the track was seen (-1: none)
        last = np.maximum.accumulate(np.where(has, np.arange(n)[None], -1), axis=1)
        r = np.arange(len(rows))
        best = fallback.copy()
        done = np.zeros(len(rows), bool)
        half = cfg.speed_window_s / 2
        for _ in range(4):
            a = int(np.searchsorted(tt, tc - int(half * 1e9), "left"))
            b = int(np.searchsorted(tt, tc + int(half * 1e9), "right"))
            w = has[:, a:b]
            if b > a:
                i0 = a + w.argmax(1)
                i1 = b - 1 - w[:, ::-1].argmax(1)
                span = (tt[i1] - tt[i0]) / 1e9
                path = np.zeros(len(rows))
                p = i0
                first = last_piece = None
                for j in range(1, cfg.speed_pieces + 1):
                    if j == cfg.speed_pieces:
                        q = i1
                    else:  # the sample nearest the j-th point of the span (or the last one before it)
                        tau = tt[i0] + (tt[i1] - tt[i0]) * j // cfg.speed_pieces
                        k = np.clip(np.searchsorted(tt, tau, "left"), 1, n - 1)
                        k = np.where(tau - tt[k - 1] <= tt[k] - tau, k - 1, k)
                        q = np.clip(last[r, np.clip(k, i0, i1)], i0, i1)
                    piece = (xs[r, q] - xs[r, p], ys[r, q] - ys[r, p])
                    path += np.hypot(*piece)
                    first = piece if first is None else first
                    last_piece = piece
                    p = q
                chord = np.hypot(xs[r, i1] - xs[r, i0], ys[r, i1] - ys[r, i0])
                # the path where the window turns (its first and last pieces speed_turn_deg apart), else the chord
                cross = first[0] * last_piece[1] - first[1] * last_piece[0]
                dot = first[0] * last_piece[0] + first[1] * last_piece[1]
                turned = np.degrees(np.abs(np.arctan2(cross, dot))) >= cfg.speed_turn_deg
                dist = np.where(turned, path, chord)
                upd = ~done & w.any(1) & (i1 > i0) & (span >= cfg.min_span_s)
                best[upd] = dist[upd] / span[upd] * 3.6
                done |= upd & (dist >= cfg.min_travel_m)
            if half >= cfg.max_window_s / 2 or done.all():
                break
            half = min(cfg.max_window_s / 2, half * 2)
        return best

    def _emit(self, tr: Tracks, rows: np.ndarray) -> list:
        # the Kalman velocity where no window has two samples
        speed = self._speed(rows, tr.ctx.t_ns, np.hypot(tr.vx_mps, tr.vy_mps) * 3.6) if len(tr) else np.zeros(0)
        heading = np.degrees(np.arctan2(tr.vy_mps, tr.vx_mps)) % 360.0
        return [replace(tr, speed_kmh=speed, heading_deg=heading)]


def dir_class(heading_deg: np.ndarray) -> list[str]:
    """The paper's direction classes from the heading in the ground frame (x right, y up)."""
    k = (((np.asarray(heading_deg) + 45.0) % 360.0) // 90.0).astype(int)
    return [DIR_CLASSES[i] for i in k]
