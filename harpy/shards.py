"""``harpy run LOG -o OUT --shards N``: one long flight cut in time shards, run in parallel, joined at the seams.

A 30-minute flight replays in one process at the speed of one core's share. Here it is cut into
``N`` stretches of log time, each replayed by :func:`harpy.pipeline.run` (``harpy run``'s own chain
and range semantics) as a task of the Dask cluster ``harpy batch`` uses (:func:`harpy.batch.connect`:
a local one, or ``--address``), and the pieces are joined into one output folder with the files
and columns of a plain ``harpy run``:

* **The seams** lie on Edie's window grid (multiples of ``[run] window_s`` from the video's first
  frame, the shards as even as the windows allow), so that every window lies inside one shard and
  is the sequential run's window; ``N`` is at most the windows the flight holds.
* **Each shard is warmed up** as ``harpy run --start`` is: the telemetry rebuilt from everything
  before it, the flight's first frame as the registration's reference, and the chain (tracking,
  speeds, count lines) run over ``--warmup-s`` (default ``[run] warmup_s``) seconds before its
  start with the outputs dropped; it writes only its own interval ``[start, end)``. The first
  shard starts at the flight's start and the last ends at its end, as the sequential run does.
* **The road** (:mod:`operators.road`: axis, centreline, lanes, stretch, learned on the flight's
  first ``[road] learn_s``) is learned once, by a task of its own that replays the flight's start
  until the road step has learned it, and every later shard starts its road step from that state
  (a warm-up of seconds could learn a different axis, lanes or stretch, and then its directions,
  lanes and windows would not be the sequential run's). The carriageway grid goes on learning in
  each shard from there. A shard's cool-down is at least ``[road] decide_s`` + 1 s, so that the
  road's decisions on its last frames look as far ahead as the sequential run's.
* **Tracks are joined across a seam**: both shards run the frames of the seam's cool-down (the
  earlier shard after its end, outputs dropped; the later one as its first written frames). A
  track of each is one vehicle where their ground positions are mutual nearest neighbours within
  :data:`SEAM_MATCH_M` in at least :data:`SEAM_MIN_FRAMES` of those frames (the pairs with most
  such frames first, one to one). The joined tracks are renumbered 1, 2, ... by their first
  sample's time (then shard, then the shard's own id): the same input, configuration and shards
  give the same ids, whatever the workers. ``frame`` is renumbered to the flight's frame index.
* **What spans a seam is computed on the joined result**: ``vehicles.parquet`` (one row per
  joined track: path, duration, class, ends, ...) from the joined ``tracks.parquet``, with the
  same fold as :class:`harpy.outputs.TrackOutputs`; ``tracks_left_out``; the FD (``fd.json``
  and the plots) fitted on the joined windows; ``harpy.mcap``'s annotations redrawn from the
  joined tracks (ids, colours and 2 s trails that go on across the seam). Crossings, frames,
  detections, windows (and a junction's movements and turns) are the shards' rows, ids mapped.
* **Complete or not**: the shards run inside ``OUT.partial/.shards/``; the joined folder takes
  ``OUT``'s place only when every shard finished, as ``harpy run`` does. A shard that fails fails
  the run (``OUT`` is left as it was, ``OUT.partial`` says why). ``run.json`` is a plain run's
  record plus ``shards``: their count, the seams (s from the first frame), the warm-up and
  cool-down, and the tracks joined at each seam.

Not handled: a damaged log (run it without ``--shards``: a shard cannot know what the damage
before it cost the others), ``--resume`` (a shard is short: an interrupted sharded run is run
again) and a junction's arms, which each shard learns from its own warm-up (a road through the
view has none; a junction flight should be run whole).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np

from harpy.streams.errors import BadInput, HarpyError, LogDamaged

SEAM_MATCH_M = 2.0  # two shards' tracks at a seam are one vehicle within this ground distance (mutual nearest) ...
SEAM_MIN_FRAMES = 3  # ... in at least this many of the frames both shards ran
SHARDS_DIR = ".shards"  # inside the staging folder: one run folder per shard, removed once joined
MAX_SHARDS = 256


def seams(duration_s: float, shards: int, window_s: float) -> list[float]:
    """The seams (s from the video's first frame) cutting ``duration_s`` into ``shards`` pieces on
    the ``window_s`` grid, as even as the windows allow; a BadInput if there are fewer windows.

    >>> seams(600.0, 4, 30.0)
    [150.0, 300.0, 450.0]
    >>> seams(600.0, 3, 30.0)
    [210.0, 390.0]
    """
    windows = max(1, math.ceil(duration_s / window_s - 1e-9))
    if shards > windows:
        raise BadInput(f"--shards {shards}: the flight's {duration_s:.1f} s of video hold {windows} Edie window(s) of "
                       f"[run] window_s {window_s:g} s, and the seams lie between windows; give --shards {windows} or "
                       "fewer")
    return [round(k * windows / shards + 1e-9) * window_s for k in range(1, shards)]


def _road_state(st):
    """The road step's state as a later shard starts from it: what was learned (model, grid, the
    reference view, the time learning began), none of the flight's tracks."""
    from harpy.operators import road

    return road.State(t_first=st.t_first, model=st.model, grid=None if st.grid is None else st.grid.copy(),
                      reference=st.reference)


class _Learned(Exception):
    """Raised out of the learning replay once the road model came out (nothing later is needed)."""


def learn_road(log: str, cfg, threads: int | None = None) -> tuple:
    """On a worker: the flight's start replayed through the chain up to the road step until the road
    is learned (``[road] learn_s``, at most ``max_learn_s``, or the log's end); returns the road
    step's state to start later shards from and the :class:`RoadModel` it announced."""
    from harpy.schemas.messages import RoadModel
    from harpy.streams.reader import LogReader
    from harpy.streams.runtime import Runtime

    from .pipeline import _executed, chain

    steps = [s for s in chain(_executed(cfg, threads), None if cfg.x_range_m is None else tuple(cfg.x_range_m))
             if s.name in ("telemetry", "stabilise", "detect", "kalman", "gsd_speed", "road")]
    got: list = []

    def sink(item) -> None:
        if isinstance(item, RoadModel) and not got:
            got.append(item)
            raise _Learned

    rt = Runtime(steps, sink)
    try:
        rt.run(LogReader(log))
    except _Learned:
        pass
    if not got:
        raise BadInput(f"{log}: the road step announced no road (no frame processed?); run without --shards")
    return _road_state(rt.logic("road").st), got[0]


def run_shard(log: str, out_dir: str, cfg, start_s: float | None, end_s: float | None, road, threads: int | None):
    """On a worker: one shard, ``harpy run --start/--end`` into ``out_dir`` (the road from ``road``
    unless it is the first), and the tracks of its cool-down for the seam after it."""
    from .pipeline import run

    if threads:
        import cv2

        cv2.setNumThreads(threads)
    tail: dict[str, list] = {"t_ns": [], "track_id": [], "x_m": [], "y_m": []}

    def keep(tr) -> None:
        tail["t_ns"].append(np.full(len(tr), tr.ctx.t_ns, np.int64))
        tail["track_id"].append(np.asarray(tr.id, np.int64))
        tail["x_m"].append(np.asarray(tr.x_m, float))
        tail["y_m"].append(np.asarray(tr.y_m, float))

    t = time.perf_counter()
    rec = run(log, out_dir, cfg, start_s, end_s, progress=False, checkpoint_s=0, threads=threads, road=road,
              tail=keep if end_s is not None else None)
    return {"record": rec, "wall_s": time.perf_counter() - t,
            "tail": {k: (np.concatenate(v) if v else np.zeros(0, np.int64 if k in ("t_ns", "track_id") else float))
                     for k, v in tail.items()}}


# --- the join ---------------------------------------------------------------------------------

def match_seam(tail: dict, after) -> list[tuple[int, int, int]]:
    """(id before, id after, frames) of the tracks that are one vehicle at a seam: ``tail`` the
    earlier shard's tracks in the frames after its end, ``after`` the later shard's tracks (polars,
    ``t_ns, track_id, x_m, y_m``) in the same frames. Per frame the mutual nearest pairs within
    :data:`SEAM_MATCH_M`; the pairs seen in the most frames first, one to one, at least
    :data:`SEAM_MIN_FRAMES`."""
    votes: dict[tuple[int, int], int] = {}
    t_a = np.asarray(tail["t_ns"])
    b = after.filter(after["t_ns"].is_in(np.unique(t_a).tolist())) if len(t_a) else after.head(0)
    t_b = b["t_ns"].to_numpy()
    ids_b, xy_b = b["track_id"].to_numpy(), np.stack([b["x_m"].to_numpy(), b["y_m"].to_numpy()], 1)
    xy_a = np.stack([np.asarray(tail["x_m"]), np.asarray(tail["y_m"])], 1)
    ids_a = np.asarray(tail["track_id"])
    for t in np.unique(t_b):
        ia, ib = np.flatnonzero(t_a == t), np.flatnonzero(t_b == t)
        if not len(ia):
            continue
        d = np.hypot(*(xy_a[ia][:, None, :] - xy_b[ib][None, :, :]).transpose(2, 0, 1))
        na, nb = d.argmin(1), d.argmin(0)
        for i, j in enumerate(na):
            if nb[j] == i and d[i, j] <= SEAM_MATCH_M:
                key = (int(ids_a[ia[i]]), int(ids_b[ib[j]]))
                votes[key] = votes.get(key, 0) + 1
    used_a, used_b, out = set(), set(), []
    for (a, bb), n in sorted(votes.items(), key=lambda kv: (-kv[1], kv[0])):
        if n >= SEAM_MIN_FRAMES and a not in used_a and bb not in used_b:
            used_a.add(a)
            used_b.add(bb)
            out.append((a, bb, n))
    return sorted(out)


def renumber(firsts: list[dict[int, int]], links: list[dict[int, int]]) -> list[dict[int, int]]:
    """Global ids: ``firsts[k]`` maps shard k's track ids to the time of their first written sample,
    ``links[k]`` shard k+1's ids to the shard k id they continue. A joined track takes the number
    of its rank by (first sample's time, shard, shard's id) of its first piece, from 1.

    >>> renumber([{1: 10, 2: 5}, {7: 30, 8: 31}], [{8: 1}])
    [{1: 2, 2: 1}, {7: 3, 8: 2}]
    """
    root: list[dict[int, tuple[int, int]]] = []
    for k, f in enumerate(firsts):
        r = {}
        for tid in f:
            prev = links[k - 1].get(tid) if k > 0 else None
            r[tid] = root[k - 1][prev] if prev is not None and prev in root[k - 1] else (k, tid)
        root.append(r)
    heads = sorted({rt for r in root for rt in r.values()}, key=lambda kt: (firsts[kt[0]][kt[1]], kt[0], kt[1]))
    number = {h: i + 1 for i, h in enumerate(heads)}
    return [{tid: number[r[tid]] for tid in r} for r in root]


def vehicles_from_tracks(tracks, frame_t, evict_s: float, anchor, columns: list[str]):
    """``vehicles.parquet``'s rows from a whole run's ``tracks.parquet`` rows (time order): the fold of
    :class:`harpy.outputs.TrackOutputs` (first and last sample, path, mean speed, direction, last
    lane, left-out samples and reason, mean and end positions, class votes, measured box), in the
    order the sequential run writes them: by the first frame more than ``evict_s`` (the outputs'
    longer of their eviction and the tracker's re-identification time) after the track's last sample (``frame_t``: every frame's time; the log's end for the last), then id."""
    import polars as pl

    from harpy.schemas.truth import CLASSES

    from .outputs import FRAGMENT_S, _latlon

    # numpy, not a polars group_by: its sums run in threads, in an order that changes from run to run
    tid = tracks["track_id"].to_numpy()
    order = np.argsort(tid, kind="stable")  # each track's rows together, in time order
    col = {c: tracks[c].to_numpy()[order] for c in ("t_ns", "x_m", "y_m", "speed_kmh", "direction", "lane")}
    tid = tid[order]
    left = tracks["left_out"].to_numpy()[order].astype(str)
    klass = tracks["class"].to_numpy()[order].astype(str)
    length = tracks["length_m"].to_numpy()[order].astype(float)  # null: NaN
    width = tracks["width_m"].to_numpy()[order].astype(float)
    starts = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1]]) if len(tid) else np.zeros(0, int)
    ends = np.r_[starts[1:], len(tid)] - 1
    n = np.diff(np.r_[starts, len(tid)])
    step = np.hypot(np.diff(col["x_m"], prepend=np.nan), np.diff(col["y_m"], prepend=np.nan))
    step[starts] = 0.0

    def total(v):
        return np.add.reduceat(np.asarray(v, float), starts) if len(starts) else np.zeros(0)

    pos = np.arange(len(tid))

    def last_where(mask):
        return np.maximum.reduceat(np.where(mask, pos, -1), starts) if len(starts) else np.zeros(0, int)

    known = np.isfinite(length) & np.isfinite(width)
    n_known = total(known)
    lane_at, reason_at = last_where(col["lane"] != 0), last_where(left != "")
    votes = np.stack([total(klass == c) for c in CLASSES], 1).reshape(len(starts), len(CLASSES))
    n_out = total(left != "").astype(np.int64)
    reason = np.where(reason_at >= 0, left[np.maximum(reason_at, 0)] if len(left) else "", "")
    first, last = col["t_ns"][starts], col["t_ns"][ends]
    with np.errstate(invalid="ignore", divide="ignore"):
        g = pl.DataFrame({
            "track_id": pl.Series(tid[starts], dtype=tracks["track_id"].dtype),
            "first_t_ns": first, "last_t_ns": last, "duration_s": (last - first) / 1e9, "path_m": total(step),
            "mean_speed_kmh": total(col["speed_kmh"]) / n,
            "direction": pl.Series(np.where(total(col["direction"]) >= 0, 1, -1), dtype=pl.Int8),
            "lane": pl.Series(np.where(lane_at >= 0, col["lane"][np.maximum(lane_at, 0)] if len(tid) else 0, 0), dtype=pl.Int8),
            "samples": n.astype(np.int64), "left_out_samples": n_out,
            "left_out": pl.Series(np.where(n_out == n, reason, "").astype(str), dtype=pl.String),
            "class": pl.Series([CLASSES[int(np.argmax(v))] if v.any() else "" for v in votes], dtype=pl.String),
            "length_m": pl.Series(np.where(n_known > 0, total(np.where(known, length, 0.0)) / n_known, np.nan),
                                  dtype=pl.Float64, nan_to_null=True),
            "width_m": pl.Series(np.where(n_known > 0, total(np.where(known, width, 0.0)) / n_known, np.nan),
                                 dtype=pl.Float64, nan_to_null=True),
            "_x": total(col["x_m"]) / n, "_y": total(col["y_m"]) / n, "_x0": col["x_m"][starts], "_y0": col["y_m"][starts],
            "_x1": col["x_m"][ends], "_y1": col["y_m"][ends]})
    frame_t = np.asarray(frame_t, np.int64)
    i = np.searchsorted(frame_t, last + int(evict_s * 1e9), side="right")
    emit = np.where(i < len(frame_t), frame_t[np.minimum(i, len(frame_t) - 1)], np.iinfo(np.int64).max)
    out = g.with_columns(pl.Series("_emit", emit, pl.Int64))
    out = out.with_columns((pl.col("duration_s") < FRAGMENT_S).alias("fragment"))
    for pre, kx, ky in (("", "_x", "_y"), ("first_", "_x0", "_y0"), ("last_", "_x1", "_y1")):
        lat, lon = _latlon(anchor, out[kx].to_numpy(), out[ky].to_numpy())
        out = out.with_columns(pl.Series(f"{pre}lat_deg", lat, pl.Float64), pl.Series(f"{pre}lon_deg", lon, pl.Float64))
    out = out.sort("_emit", "track_id")
    return out.select([c for c in columns if c in out.columns])


def _annotation_messages(tracks, mcap_times: list[int]):
    """``/harpy/annotations`` for every frame in ``mcap_times`` from the joined tracks, as
    :class:`harpy.outputs.TrackOutputs` draws them (boxes, ids, speeds, trails)."""
    from harpy.schemas import foxglove, topics
    from harpy.schemas.messages import McapOut

    from . import annotations
    from .outputs import ANNOTATIONS, TrackOutputs, _colour, trail_points

    cfg = TrackOutputs()
    step_ns, keep_ns, evict_ns = int(cfg.trail_step_s * 1e9), int(cfg.trail_s * 1e9), cfg.evict_s * 1e9
    t_all = tracks["t_ns"].to_numpy()
    ids_all = tracks["track_id"].to_numpy()
    xyxy_all = np.stack([tracks[c].to_numpy() for c in ("x0_px", "y0_px", "x1_px", "y1_px")], 1)
    meas_all, speed_all = tracks["measured"].to_numpy(), tracks["speed_kmh"].to_numpy()
    trails: dict[int, list] = {}
    schema = foxglove.descriptor_set(topics.SCHEMA_ANNOTATIONS)
    for t in mcap_times:
        lo, hi = np.searchsorted(t_all, t, "left"), np.searchsorted(t_all, t, "right")
        xyxy, ids, speeds = xyxy_all[lo:hi], ids_all[lo:hi].tolist(), speed_all[lo:hi].tolist()
        centres = (0.5 * (xyxy[:, :2] + xyxy[:, 2:])).tolist()
        colours, trail_xy, trail_n = [], [], []
        for i, vid in enumerate(ids):
            colours.append(_colour(vid))
            u, v = centres[i]
            pts = trail_points(trails.setdefault(vid, []), t, u, v, step_ns, keep_ns)
            trail_xy += pts
            trail_n.append(len(pts))
        for vid in sorted(k for k, v in trails.items() if t - v[-1][0] > evict_ns):
            del trails[vid]
        labels = [f"{vid} {sp:.0f} km/h" for vid, sp in zip(ids, speeds)]
        ann = annotations.image_annotations(t, xyxy, colours, np.where(meas_all[lo:hi], 2.0, 1.0),
                                           np.array(trail_xy, float).reshape(-1, 2), trail_n, labels)
        yield McapOut(ANNOTATIONS, topics.SCHEMA_ANNOTATIONS, "protobuf", schema, "protobuf", int(t), ann)


def _derived(names) -> set[str]:
    """The columns :func:`harpy.times.columns` derives (``*_s``, ``*_utc`` beside each ``*t_ns``)."""
    from .times import TIME_COLUMN

    timed = [n for n in names if TIME_COLUMN.search(n)]
    return {n[:-3] + "_s" for n in timed} | {n[:-3] + "_utc" for n in timed}


def join(stage: Path, dirs: list[Path], results: list[dict], cfg, log: Path) -> dict:
    """The shards' folders ``dirs`` into one run folder ``stage`` (module docstring); returns what
    run.json says of the join."""
    import polars as pl

    from harpy.schemas import geo
    from harpy.schemas.messages import McapOut, TableRows
    from harpy.streams.reader import LogReader
    from harpy.streams.runtime import Sinks

    from . import __version__, times
    from .outputs import ANNOTATIONS, TRACKS, TrackOutputs, _JSON_SCHEMA

    recs = [r["record"] for r in results]
    t0 = recs[0]["first_frame_ns"]
    tracks = [pl.read_parquet(d / "tracks.parquet") if (d / "tracks.parquet").exists() else None for d in dirs]
    frames = [pl.read_parquet(d / "frames.parquet") for d in dirs]
    # the flight's frame index: shard k's first written frame comes after every frame of the shards before it
    offsets, before = [], 0
    for f in frames:
        offsets.append(before - (int(f["frame"].min()) if len(f) else 0))
        before += len(f)
    firsts = [{} if tr is None else dict(zip(*tr.group_by("track_id", maintain_order=True).agg(pl.col("t_ns").min())
                                             .to_numpy().T.tolist())) for tr in tracks]
    links, joined = [], []
    for k in range(len(dirs) - 1):
        after = tracks[k + 1] if tracks[k + 1] is not None else pl.DataFrame(
            {"t_ns": [], "track_id": [], "x_m": [], "y_m": []}, schema={"t_ns": pl.Int64, "track_id": pl.Int64,
                                                                        "x_m": pl.Float64, "y_m": pl.Float64})
        pairs = [(a, b, n) for a, b, n in match_seam(results[k]["tail"], after) if a in firsts[k]]
        links.append({b: a for a, b, _ in pairs})
        joined.append(len(pairs))
    ids = renumber(firsts, links)

    def mapped(df, k: int):
        cols = []
        for col in ("track_id", "vehicle_id"):  # a junction's movements: a vehicle is its first track
            if col in df.columns and ids[k]:
                m = ids[k]
                cols.append(pl.col(col).replace_strict(list(m), list(m.values()), return_dtype=df[col].dtype, default=None))
        if "frame" in df.columns:
            cols.append(pl.col("frame") + offsets[k])
        df = df.with_columns(cols) if cols else df
        return df.drop([c for c in df.columns if c in _derived(df.columns)])

    sinks = Sinks(stage)
    # harpy.mcap: the shards' messages in order, ids and frames mapped, the annotations redrawn
    joined_tracks = pl.concat([mapped(tr, k) for k, tr in enumerate(tracks) if tr is not None], how="vertical") \
        .sort("t_ns", maintain_order=True) if any(tr is not None for tr in tracks) else None
    ann_times: list[int] = []
    messages = []
    for k, d in enumerate(dirs):
        for m in LogReader(d / "harpy.mcap").messages():
            if m.topic == ANNOTATIONS:
                ann_times.append(m.log_time)
                messages.append(None)
                continue
            doc = json.loads(m.data)
            if "frame" in doc:
                doc["frame"] += offsets[k]
            if m.topic == TRACKS:
                doc["id"] = [ids[k][i] for i in doc["id"]]
            messages.append(McapOut(m.topic, m.schema_name, "jsonschema", _JSON_SCHEMA, m.message_encoding, m.log_time,
                                    json.dumps(doc, separators=(",", ":")).encode()))
    drawn = _annotation_messages(joined_tracks, ann_times) if joined_tracks is not None else iter(())
    for msg in messages:
        sinks(next(drawn) if msg is None else msg)
    # the tables: the shards' rows mapped; vehicles folded anew from the joined tracks
    names = sorted({p.stem for d in dirs for p in d.glob("*.parquet")})
    for name in names:
        parts = [mapped(pl.read_parquet(d / f"{name}.parquet"), k) for k, d in enumerate(dirs) if (d / f"{name}.parquet").exists()]
        if name == "vehicles":
            g = recs[0].get("geo") or {}
            a = g.get("anchor")
            anchor = None if a is None else geo.Anchor(lat_deg=a["lat_deg"], lon_deg=a["lon_deg"], bearing_deg=g["bearing_deg"])
            to = TrackOutputs(summary_s=cfg.kalman.reid_s)  # as the chain's track_outputs (harpy/pipeline.py)
            df = vehicles_from_tracks(joined_tracks, pl.concat(frames)["t_ns"].to_numpy(), max(to.evict_s, to.summary_s),
                                      anchor, parts[0].columns)
            df = df.cast({c: parts[0].schema[c] for c in df.columns})
        else:
            df = pl.concat(parts, how="vertical")
        for i in range(0, max(df.height, 1), 50_000):
            sinks(TableRows(name, {c: df[c][i:i + 50_000] for c in df.columns}))
    sinks.metadata("harpy.run", {"input": str(log), "harpy_version": __version__,
                                 "config": json.dumps(cfg.to_dict(), sort_keys=True)})
    sinks.close(derive=lambda schema: times.columns(schema, t0))
    v = pl.read_parquet(stage / "vehicles.parquet") if (stage / "vehicles.parquet").exists() else None
    by_reason = {} if v is None else dict(sorted(v.filter(pl.col("left_out") != "").group_by("left_out").len()
                                                 .iter_rows()))
    return {"frames": before, "joined_at_seams": joined,
            "tracks_left_out": {"kept": 0 if v is None else int((v["left_out"] == "").sum()),
                                "left_out": int(sum(by_reason.values())), "by_reason": by_reason}}


# --- what a sharded run must reproduce (tests/test_shards.py, python -m bench.run --shards) ---

def figures(seq: Path, sharded: Path) -> dict[str, tuple[float, float]]:
    """(sequential, sharded) of what a sharded run must reproduce: the count-line crossings (passes
    and in/outflows), the vehicles counted (in the statistics, not fragments), the Edie windows'
    mean density and flow (over every window and direction), and the pooled FD's capacity and
    critical density."""
    import polars as pl

    seq, sharded = Path(seq), Path(sharded)

    out = {}
    runs = (seq, sharded)
    cross = [pl.read_parquet(d / "crossings.parquet") for d in runs]
    for ev in ("pass", "inflow", "outflow"):
        out[f"crossings {ev}"] = tuple(float((c["event"] == ev).sum()) for c in cross)
    veh = [pl.read_parquet(d / "vehicles.parquet") for d in runs]
    out["vehicles counted"] = tuple(float(v.filter((pl.col("left_out") == "") & ~pl.col("fragment")).height) for v in veh)
    win = [pl.read_parquet(d / "windows.parquet") for d in runs]
    out["windows"] = tuple(float(len(w)) for w in win)
    out["window density veh/km"] = tuple(float(w["density_vpkm"].mean()) for w in win)
    out["window flow veh/h"] = tuple(float(w["flow_vph"].mean()) for w in win)
    fd = [json.loads((d / "run.json").read_text()).get("fd", {}) for d in runs]
    for k in ("capacity_vph", "critical_density_vpkm"):
        out[f"FD {k}"] = tuple(float(f.get(k, float("nan"))) for f in fd)
    return out



# --- the command ------------------------------------------------------------------------------

def _video_s(reader, t0: int) -> float:
    """Seconds from the first video frame to just after the last (one frame's interval past it)."""
    from harpy.schemas import topics

    from .pipeline import readable

    end = reader.end_time or t0
    times = [m.log_time for m in readable(reader.messages(start_ns=max(t0, end - 10 * 10**9),
                                                          topics={topics.VIDEO, topics.IMAGE}))]
    if len(times) < 2:
        return max(0.0, (end - t0) / 1e9)
    return (times[-1] - t0 + (times[-1] - times[-2])) / 1e9


def run_sharded(log: str | Path, out_dir: str | Path, cfg, shards: int, workers: int | None = None,
                warmup_s: float | None = None, address: str | None = None, memory_bytes: int | None = None) -> dict:
    """``harpy run LOG -o OUT --shards N``: the run record (also OUT/run.json; module docstring)."""
    from . import __version__, batch, folders, foxglove_layout

    batch._require_engine()  # before dask.config.set: distributed's own defaults must be loaded first
    import dask

    from .pipeline import _versions, preflight
    from harpy.streams.reader import LogReader

    log, out = Path(log), Path(out_dir)
    if not (isinstance(shards, int) and 1 <= shards <= MAX_SHARDS):
        raise BadInput(f"--shards {shards!r}: a whole number of shards from 1 to {MAX_SHARDS}")
    warm = cfg.warmup_s if warmup_s is None else warmup_s
    if not (np.isfinite(warm) and 0 <= warm <= 600):
        raise BadInput(f"--warmup-s {warm!r}: seconds of log time before each shard, 0 to 600")
    stage = folders.staging(out)
    inputs = {"LOG": log}
    folders.refuse_overwrite({"-o": out}, inputs, {"-o": out, "its staging folder": stage})
    folders.recover(out)
    folders.check_replaceable(out)
    reader = LogReader(log)
    pre = preflight(reader, None, cfg)
    t0 = pre["first_video_ns"]
    duration = _video_s(reader, t0)
    cuts = seams(duration, shards, cfg.window_s)
    cool = max(cfg.cooldown_s, cfg.road.decide_s + 1.0)
    shard_cfg = dataclasses.replace(cfg, warmup_s=warm, cooldown_s=cool, fd=False)
    bounds = list(zip([None] + cuts, cuts + [None]))
    sha = folders.sha256_file(log)
    ident = {"input": {"path": str(log), "sha256": sha, "bytes": log.stat().st_size}, "config": cfg.to_dict()}
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    plan = {"count": shards, "seams_s": cuts, "warmup_s": warm, "cooldown_s": cool,
            "seam_match_m": SEAM_MATCH_M, "seam_min_frames": SEAM_MIN_FRAMES}
    folders.write_record(stage, {**ident, "harpy_version": __version__, "shards": plan, "status": "running", "error": None})
    root = stage / SHARDS_DIR
    dirs = [root / f"{k:03d}" for k in range(shards)]
    logp = str(log if address is None else log.resolve())
    with dask.config.set(batch.SCHEDULER_CONFIG):
        client, cluster, threads, mem = batch.connect(workers, address, memory_bytes, shards + (shards > 1))
    error = None
    results: list = [None] * shards
    try:
        road = client.submit(learn_road, logp, cfg, threads, key=f"harpy-road-{sha[:16]}", pure=False,
                             priority=shards + 1) if shards > 1 else None
        futs = [client.submit(run_shard, logp, str(dirs[k] if address is None else dirs[k].resolve()), shard_cfg, s, e,
                              road if k else None, threads, key=f"harpy-shard-{k}-{sha[:16]}", pure=False,
                              priority=shards - k) for k, (s, e) in enumerate(bounds)]
        for k, f in enumerate(futs):
            try:
                results[k] = f.result()
            except LogDamaged as e:
                raise BadInput(f"{log}: damaged ({e}); a sharded run needs a whole log: run it without --shards") from None
            except HarpyError:
                raise
            except Exception as e:  # noqa: BLE001 - a worker that died every time, or a bug: one line
                raise HarpyError(f"shard {k + 1} of {shards} ({bounds[k][0] or 0:g} s on): "
                                 f"{batch._why(e, mem)}") from None
    except HarpyError as e:
        error = e
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if error is not None:
        folders.write_record(stage, {**ident, "harpy_version": __version__, "shards": plan, "status": "failed",
                                     "error": str(error)})
        raise error
    recs = [r["record"] for r in results]
    j = join(stage, dirs, results, cfg, log)
    shutil.rmtree(root)
    first, last = recs[0], recs[-1]
    unknown = {}
    for r in recs:
        unknown.update(r["unknown_topics"])
    record = {
        "harpy_version": __version__, **ident, "x_range_m": first["x_range_m"], "start_s": None, "end_s": None,
        "first_frame_ns": t0, "range_ns": [None, None], "warmup_from_ns": None,
        "shards": {**plan, "joined_at_seams": j["joined_at_seams"]},
        "frames": j["frames"], "unknown_topics": dict(sorted(unknown.items())),
        "road": last["road"], **({"junction": last["junction"]} if "junction" in last else {}),
        "tracks_left_out": j["tracks_left_out"], "geo": first["geo"],
        **({"road_frame": last["road_frame"]} if "road_frame" in last else {}), "frame_px": first["frame_px"],
        "versions": _versions(), "status": "ok", "error": None,
    }
    if cfg.fd and (stage / "windows.parquet").exists():
        from .fd import fit_run

        record["fd"] = fit_run(stage)
    foxglove_layout.write(stage)
    outputs = sorted(p.name for p in stage.iterdir() if p.is_file() and p.name != "run.json" and not p.name.startswith("."))
    record["outputs"] = {name: folders.sha256_file(stage / name) for name in outputs}
    folders.write_record(stage, record)
    folders.commit(stage, out)
    record["_wall_s"] = [r["wall_s"] for r in results]  # not in run.json: how long each shard took (the bench)
    return record
