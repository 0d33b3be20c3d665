"""``harpy run``: a recorded flight through the operator chain into the output folder of PRODUCT.md.

The chain (one module each in ``operators/``)::

    telemetry -> stabilise -> detect -> kalman (with associate) -> gsd_speed -> road -> junction -> window_stats
                                  \\-> detection outputs    \\-> track outputs (tables, Foxglove)

Configuration: a TOML file whose sections are named after the steps (``[detect]``,
``[kalman]``...), each key a field of that step's ``Config``; ``--altitude`` fixes the height
above ground. ``run.json`` records the resolved configuration, the input's hash, the versions
and the hashes of every output.

A time range (``--start S --end E``, seconds from the video's first frame) is processed as the
same stretch of a whole run would be: the telemetry state is rebuilt from every telemetry
message before the range, the registration keeps the flight's first frame as its reference
(the ground frame of a whole run), and the whole chain (registration, tracking, speeds, windows) runs
over ``[run] warmup_s`` seconds of log time before ``S`` with its outputs dropped; no table row,
crossing or annotation before ``S``, and Edie's windows start at ``S``. Likewise the chain runs
``[run] cooldown_s`` past ``E`` (speeds are final 1.5 s after a frame) and nothing from ``E`` on
is written. ``run.json`` records the range (``range_ns``) for ``harpy eval``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
import platform
import shutil
import tomllib
from pathlib import Path
from typing import Callable

import numpy as np

from harpy.operators import detect, gsd_speed, junction, kalman, road, stabilise, telemetry, window_stats
from harpy.operators.onnx_detect import OnnxConfig
from harpy.schemas import foxglove, mavlink, topics
from harpy.schemas.messages import Detections, Frame, GeoFrame, McapOut, RoadModel, TableRows, Tracks, VehicleSamples
from harpy.streams import state as state_codec
from harpy.streams.errors import BadInput, HarpyError, LogDamaged, fmt_time
from harpy.streams.reader import LogMessage, LogReader
from harpy.streams.runtime import FRAMES_AHEAD, RunState, Runtime, Sinks, Step
from harpy.streams.validate import MAX_CELLS, MAX_STRETCH_M, Limit, at, checked, config_from, escape, shown

from . import __version__, folders, foxglove_layout, scale, times
from .outputs import TrackOutputs, detection_outputs, frame_outputs
from .progress import Progress

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "harpy-vehicles.onnx"  # our own CNN (models/README.md)
REAL_MODEL = DEFAULT_MODEL.with_name("harpy-vehicles-real.onnx")  # fine-tuned on real nadir images too (--detector harpy-real)
RUN_KEYS = ("window_s", "cell_m", "x_range_m", "fd", "warmup_s", "cooldown_s")  # the [run] section (or [window_stats])
SECTIONS = ("telemetry", "stabilise", "detect", "kalman", "gsd_speed", "road", "junction", "window_stats", "run")
STEP_SECTIONS = ("telemetry", "stabilise", "detect", "kalman", "gsd_speed", "road", "junction")  # each a step's own Config
# keys that moved to another section, so that an older configuration gets a pointer, not "unknown key"
MOVED = {("gsd_speed", k): "road" for k in ("road_angle_deg", "direction_min_m", "lane_bin_m", "min_lane_gap_m",
                                               "max_lane_offset_m", "lane_samples")}
_STEP = Limit(kind="config", what="a step's Config, checked when it was made")


@checked({
    "telemetry": _STEP, "stabilise": _STEP, "detect": _STEP, "kalman": _STEP, "gsd_speed": _STEP, "road": _STEP,
    "junction": _STEP,
    "window_s": Limit(1, 3600, unit="s", what="Edie window duration"),
    "cell_m": Limit(0, MAX_STRETCH_M, unit="m", what="Edie cell length, 0: one cell over the whole stretch"),
    "x_range_m": Limit(-MAX_STRETCH_M, MAX_STRETCH_M, kind="floats", n=2, increasing=True, optional=True, unit="m",
                       what="the observed stretch (x0, x1)"),
    "fd": Limit(kind="bool"),
    "warmup_s": Limit(0, 600, unit="s", what="log time run through the chain before a --start"),
    "cooldown_s": Limit(0, 600, unit="s", what="log time run through the chain after an --end"),
}, relations=(
    (lambda c: c.cell_m == 0 or c.cell_m >= 1,
     lambda c: f"cell_m = {c.cell_m!r}: under 1 m (plausible 0 for one cell, or 1 to {MAX_STRETCH_M:.0f} m); "
               "give a larger cell_m"),
    (lambda c: c.x_range_m is None or c.x_range_m[1] - c.x_range_m[0] <= MAX_STRETCH_M,
     lambda c: f"x_range_m = {list(c.x_range_m)}: a stretch over {MAX_STRETCH_M / 1000:.0f} km; give a shorter one"),
    (lambda c: c.x_range_m is None or not c.cell_m or (c.x_range_m[1] - c.x_range_m[0]) / c.cell_m <= MAX_CELLS,
     lambda c: f"cell_m = {c.cell_m!r}: x_range_m {list(c.x_range_m)} would be "
               f"{(c.x_range_m[1] - c.x_range_m[0]) / c.cell_m:.0f} cells (plausible at most {MAX_CELLS}); "
               "give a larger cell_m"),
))
@dataclasses.dataclass(frozen=True)
class RunConfig:
    telemetry: telemetry.Config = telemetry.Config()
    stabilise: stabilise.Config = stabilise.Config()
    detect: object = OnnxConfig(model=str(DEFAULT_MODEL))  # our CNN; or detect.MotionConfig, or another OnnxConfig
    kalman: kalman.Config = kalman.Config()
    gsd_speed: gsd_speed.Config = gsd_speed.Config()
    road: road.Config = road.Config()
    junction: junction.Config = junction.Config()
    window_s: float = 30.0
    cell_m: float = 50.0
    x_range_m: tuple[float, float] | None = None
    fd: bool = True
    warmup_s: float = 10.0  # log time run through the chain before a --start, outputs dropped
    cooldown_s: float = 3.0  # and after an --end: the tracks' speeds are final 1.5 s late (gsd_speed)

    def to_dict(self) -> dict:
        def plain(v):
            if dataclasses.is_dataclass(v):
                return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, tuple):
                return [plain(x) for x in v]  # a polygon's points too
            return v
        return plain(self)


def detector_config(name: str | None):
    """``harpy`` (our own CNN, the default), ``harpy-real`` (the same fine-tuned on real nadir images
    too: models/README.md), ``motion`` (background modelling) or a model file MODEL.onnx."""
    if name in (None, "harpy"):
        return OnnxConfig(model=str(DEFAULT_MODEL))
    if name == "harpy-real":
        return OnnxConfig(model=str(REAL_MODEL))
    if name == "motion":
        return detect.MotionConfig()
    if not str(name).endswith(".onnx"):
        raise BadInput(f"--detector {name!r}: harpy (our CNN, the default), harpy-real, motion, or a model file MODEL.onnx")
    return OnnxConfig(model=str(name))


def load_config(path: str | None, altitude_m: float | None = None, detector: str | None = None) -> RunConfig:
    """The run's configuration from a TOML file (sections = steps) and the command-line overrides.

    The detector is chosen first (``--detector``), so that a ``[detect]`` section sets the fields of
    the chosen one."""
    cfg = RunConfig()
    if detector is not None:
        cfg = dataclasses.replace(cfg, detect=detector_config(detector))
    if path:
        try:
            data = tomllib.loads(Path(path).read_text())
        except UnicodeDecodeError as e:
            raise BadInput(f"{path}: not a TOML configuration (not UTF-8 text at byte {e.start})") from None
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise BadInput(f"{path}: cannot read the configuration: {escape(e)}") from None
        for section, values in data.items():
            if section not in SECTIONS:
                m = difflib.get_close_matches(section, SECTIONS, n=1)
                raise BadInput(f"{path}: unknown section [{escape(section)}]{f'; did you mean [{m[0]}]?' if m else ';'} "
                               f"known: {', '.join(SECTIONS)}")
            if not isinstance(values, dict):
                raise BadInput(f"{path}: {escape(section)} = {shown(values)}: a value where a section is expected; "
                               f"write [{escape(section)}] above its keys")
            where = f"{path}: [{section}]"
            for key in values:
                if (section, key) in MOVED:
                    raise BadInput(f"{where} {key}: moved to [{MOVED[section, key]}] (the road is learned there); "
                                   f"write it under [{MOVED[section, key]}]")
            if section in STEP_SECTIONS:
                cfg = dataclasses.replace(cfg, **{section: config_from(where, getattr(cfg, section), values)})
            else:  # [run] and [window_stats]: the run's own fields
                cfg = config_from(where, cfg, values, known=RUN_KEYS)
    if cfg.road.carriageway_geojson is not None:
        base = Path(path).parent if path else Path(".")
        src = Path(cfg.road.carriageway_geojson)
        src = src if src.is_absolute() else base / src
        pts = read_geojson_polygon(src, f"{path}: [road] carriageway_geojson")
        try:
            cfg = dataclasses.replace(cfg, road=dataclasses.replace(cfg.road, carriageway_geojson=str(src),
                                                                   carriageway_lonlat=pts))
        except BadInput as e:
            raise BadInput(f"{path}: [road] {e}") from None
    if altitude_m is not None:
        try:
            cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, altitude_m=altitude_m))
        except BadInput as e:
            raise BadInput(f"--altitude: {e}") from None
    if isinstance(cfg.detect, OnnxConfig):
        cfg.detect.build()  # a wrong model file is an error now, not after the first frames
    return cfg


def read_geojson_polygon(path: Path, where: str) -> tuple:
    """The exterior ring of the one Polygon in a GeoJSON file (a Polygon, a Feature or a
    FeatureCollection of one), as ((lon, lat), ...) in WGS84 degrees, checked; else one line."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BadInput(f"{where} = {path}: cannot read it as GeoJSON: {escape(e)}") from None
    geoms = []
    if isinstance(doc, dict) and doc.get("type") == "FeatureCollection":
        geoms = [f.get("geometry") for f in doc.get("features") or [] if isinstance(f, dict)]
    elif isinstance(doc, dict) and doc.get("type") == "Feature":
        geoms = [doc.get("geometry")]
    elif isinstance(doc, dict):
        geoms = [doc]
    polys = [g for g in geoms if isinstance(g, dict) and g.get("type") == "Polygon"]
    if len(polys) != 1 or len(geoms) != 1:
        raise BadInput(f"{where} = {path}: holds {len(polys)} Polygon(s) among {len(geoms)} geometries; "
                       "give a file with exactly one Polygon (the carriageway, WGS84 lon/lat)")
    rings = polys[0].get("coordinates")
    ring = rings[0] if isinstance(rings, list) and rings and isinstance(rings[0], list) else None
    out = []
    for p in ring or []:
        if not (isinstance(p, list) and len(p) >= 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                             for v in p[:2])):
            ring = None
            break
        lon, lat = float(p[0]), float(p[1])
        if not (-180 <= lon <= 180 and -90 <= lat <= 90):
            raise BadInput(f"{where} = {path}: point [{lon}, {lat}] out of range (longitude -180 to 180, latitude "
                           "-90 to 90 degrees; GeoJSON is [lon, lat]); give WGS84 degrees")
        out.append((lon, lat))
    if ring is None or len(set(out)) < 3:
        raise BadInput(f"{where} = {path}: the Polygon's exterior ring is not 3 or more [lon, lat] points")
    if out[0] == out[-1]:
        out = out[:-1]  # GeoJSON closes its rings
    return tuple(out)


def readable(messages):
    """The messages, stopping quietly at damage (the run itself reads it all again and reports it)."""
    try:
        yield from messages
    except LogDamaged:
        return


def preflight(reader: LogReader, start_ns: int | None, cfg: RunConfig) -> dict:
    """Frame size, intrinsics and altitude over the first second of video from ``start_ns``, to size
    the observed stretch before the run, and the log time of that first video message."""
    calib = caminfo = None
    alts: list[float] = []
    first_video = None
    for m in readable(reader.messages(start_ns=start_ns)):
        if m.topic == topics.CALIBRATION and calib is None:
            try:
                calib = _in(reader, lambda: foxglove.Calibration.decode(m.data, at(m)))
            except BadInput:
                if cfg.telemetry.fx_px is None:  # with fx_px the calibration is not used by the chain
                    raise
        elif m.topic == topics.mavlink_topic("CAMERA_INFORMATION") and caminfo is None:
            caminfo = (m, _in(reader, lambda: mavlink.decode(m.data, at(m), "CAMERA_INFORMATION")))
        elif m.topic == topics.mavlink_topic("GLOBAL_POSITION_INT") and cfg.telemetry.altitude_m is None:
            # decode checks relative_alt as the int32 it is (or null)
            ra = _in(reader, lambda: mavlink.decode(m.data, at(m), "GLOBAL_POSITION_INT").get("relative_alt"))
            a = float("nan") if ra is None else ra / 1000.0
            if not (np.isfinite(a) and cfg.telemetry.min_altitude_m <= a <= cfg.telemetry.max_altitude_m):
                raise BadInput(f"{reader.path}: {m.topic}: absurd relative altitude {a} m at log time "
                               f"{fmt_time(m.log_time)} (plausible {cfg.telemetry.min_altitude_m}-"
                               f"{cfg.telemetry.max_altitude_m} m); give --altitude")
            alts.append(a)
        elif m.topic in (topics.VIDEO, topics.IMAGE) and first_video is None:
            first_video = m.log_time
        if first_video is not None and m.log_time > first_video + 1_000_000_000:
            break
    if first_video is None:
        raise BadInput(f"{reader.path}: no {topics.VIDEO} or {topics.IMAGE} messages to process")
    alt = cfg.telemetry.altitude_m if cfg.telemetry.altitude_m is not None else (float(np.median(alts)) if alts else None)
    if calib is not None:
        w, fx = calib.width, calib.fx
    elif cfg.telemetry.fx_px is not None:
        w, fx = None, cfg.telemetry.fx_px
    elif caminfo is not None:
        m, rec = caminfo
        f, sw, _, w, _ = _in(reader, lambda: mavlink.camera_information(rec, at(m)))
        fx = None if w is None else f / sw * w
    else:
        raise BadInput(f"{reader.path}: {topics.CALIBRATION}: no camera intrinsics in the log; give [telemetry] fx_px")
    return {"altitude_m": alt, "width": w, "fx": fx, "first_video_ns": first_video}


def _in(reader: LogReader, fn):
    """``fn()``, its BadInput naming the log file (the decoders name the topic and log time)."""
    try:
        return fn()
    except BadInput as e:
        raise BadInput(f"{reader.path}: {e}") from None


def chain(cfg: RunConfig, xr: tuple[float, float] | None, start_ns: int | None = None,
          end_ns: int | None = None, road_model: RoadModel | None = None,
          tail: Callable[[Tracks], None] | None = None) -> list[Step]:
    """The operator chain. With a range ``[start_ns, end_ns)`` (run with a warm-up before it and a
    cool-down after it) Edie's windows start at ``start_ns`` and nothing outside the range is
    written: tracks outside it are held back from the track outputs (whose per-vehicle summaries
    would count them), the windows and count lines see samples up to ``end_ns`` included (so a
    window ending there is whole), every other output is trimmed at the end of the chain. With
    ``xr`` None the stretch is the one :mod:`operators.road` learns.

    For a time shard (:mod:`harpy.shards`): ``road_model``, the road another run learned (the road
    step then starts from that run's learned state), is announced to the windows before the first
    samples; ``tail(tracks)`` sees the tracks from ``end_ns`` on (the cool-down: not written), where
    the next shard's written tracks overlap them."""
    ws = window_stats.Config(x_range_m=xr, window_s=cfg.window_s, cell_m=cfg.cell_m or None, origin_ns=start_ns)
    steps = [
        Step("telemetry", (LogMessage, Frame), config=cfg.telemetry),
        Step("stabilise", (GeoFrame,), config=cfg.stabilise),
        Step("detect", (GeoFrame,), config=cfg.detect),
        Step("kalman", (Detections,), config=cfg.kalman),
        Step("detection_outputs", (Detections,), fn=detection_outputs),
        Step("gsd_speed", (Tracks,), config=cfg.gsd_speed),
        Step("road", (Tracks,), config=cfg.road),
        # arms and turning counts (operators/junction.py): Tracks pass through; it learns from the warm-up too
        Step("junction", (Tracks,), config=dataclasses.replace(cfg.junction, origin_ns=start_ns,
                                                                   end_ns=end_ns)),
        Step("track_outputs", (Tracks,), config=TrackOutputs(summary_s=cfg.kalman.reid_s)),
        Step("window_stats", (VehicleSamples, RoadModel), config=ws),
        Step("frame_outputs", (TableRows,), fn=frame_outputs),
    ]
    if road_model is not None:
        told = []

        def announce(item) -> list:  # before the first samples, whichever comes first
            if told:
                return [item]
            told.append(True)
            return [road_model, item]
        steps.insert(7, Step("road_known", (Tracks, VehicleSamples), fn=announce))
    if start_ns is None and end_ns is None:
        return steps
    lo = -2 ** 63 if start_ns is None else start_ns
    hi = 2 ** 63 - 1 if end_ns is None else end_ns

    def in_range(tr: Tracks) -> list:
        if tail is not None and tr.ctx.t_ns >= hi:
            tail(tr)
        return [tr] if lo <= tr.ctx.t_ns < hi else []
    at_track_outputs = next(i for i, s in enumerate(steps) if s.name == "track_outputs")
    steps.insert(at_track_outputs, Step("range_tracks", (Tracks,), fn=in_range))
    steps.insert(at_track_outputs + 2, Step("range_samples", (VehicleSamples,), fn=lambda vs: [vs] if vs.t_ns <= hi else []))
    steps.append(Step("range_trim", (TableRows, McapOut), fn=lambda item: trim_to(item, lo, hi)))
    return steps


def trim_to(item, lo: int, hi: int) -> list:
    """``item`` without what lies outside ``lo <= t < hi`` (ns): an MCAP message by its log time, table
    rows by their ``t_ns`` (a window by its ``t0_ns``); rows of other tables pass.

    >>> trim_to(TableRows("crossings", {"t_ns": [5, 15, 25], "track_id": [1, 2, 3]}), 10, 20)[0].columns
    {'t_ns': [15], 'track_id': [2]}
    """
    if isinstance(item, McapOut):
        return [item] if lo <= item.log_time < hi else []
    col = next((c for c in ("t_ns", "t0_ns") if c in item.columns), None)
    if col is None or len(item) == 0:
        return [item]
    t = np.asarray(item.columns[col])
    keep = (t >= lo) & (t < hi)
    if keep.all():
        return [item]
    if not keep.any():
        return []
    import polars as pl

    cols = {k: v[keep] if isinstance(v, np.ndarray) else v.filter(pl.Series(keep)) if isinstance(v, pl.Series)
            else [x for x, k_ in zip(v, keep) if k_] for k, v in item.columns.items()}
    return [TableRows(item.table, cols)]


def _reference(reader: LogReader, cfg: RunConfig, first_ns: int, warm_from: int) -> dict:
    """The registration's state after the flight's first frame, so that a range run has the ground
    frame of a whole run (the reference is the first frame: origin, axes and GSD); {} when the
    warm-up starts there anyway or no frame decodes by then."""
    if warm_from <= first_ns:
        return {}
    rt = Runtime([Step("telemetry", (LogMessage, Frame), config=cfg.telemetry),
                  Step("stabilise", (GeoFrame,), config=cfg.stabilise)], lambda _: None)
    try:
        rt.run(reader, end_ns=first_ns + 1)
    except HarpyError:  # no altitude or intrinsics at the first frame: the warm-up's first frame is the reference
        return {}
    snap = rt.snapshot().steps["stabilise"]
    return {"stabilise": snap} if snap.ref_gray is not None else {}


sha256_file = folders.sha256_file
CHECKPOINT = ".checkpoint"  # in the staging folder: the last resume point (streams.state plain data)
CHECKPOINT_S = 30.0  # default: a checkpoint every 30 s of log time


def run(log: str | Path, out_dir: str | Path, cfg: RunConfig, start_s: float | None = None,
        end_s: float | None = None, progress: bool | None = None, resume: bool = False,
        checkpoint_s: float = CHECKPOINT_S, threads: int | None = None, frames_ahead: int = FRAMES_AHEAD,
        observe: Callable[[int], None] | None = None, road: tuple | None = None,
        tail: Callable[[Tracks], None] | None = None) -> dict:
    """Replay ``log`` into ``out_dir``; returns the run record (also written as run.json).

    The run is written into the staging folder ``out_dir.partial`` and moved into ``out_dir``'s
    place only when complete (:mod:`harpy.folders`); an input inside ``out_dir`` is refused.
    Every ``checkpoint_s`` s of log time (0: never) the staging folder gets a checkpoint; after an
    interruption ``resume=True`` continues from it and writes the same bytes as an uninterrupted
    run. ``progress``: a bar on stderr (None: when stderr is a terminal; :mod:`harpy.progress`). A damaged log gives a complete folder of what could be read (``"status": "damaged"``) and
    raises the LogDamaged after it; a failed run (bad input) leaves ``out_dir`` as it was, its
    partial outputs in the staging folder with ``"status": "failed"``, and raises.

    ``threads``: ONNX Runtime intra-op threads of the CNN in this process instead of the
    configuration's ``[detect] threads`` (``harpy batch`` gives each of N workers its share of the
    cores). The network's outputs are the same bits at any count (FACTS.md, and
    ``tests/test_batch.py`` compares whole folders), so this is how the run executes, not what it
    is: run.json keeps the configuration as given. ``frames_ahead``: video frames a thread decodes
    ahead of the chain (:class:`streams.runtime.Runtime`; 0, the default: in line), likewise how, not what: the
    same bytes at any value. ``observe(frames)``: called after every
    delivered message with the frames decoded so far (progress across a batch).

    A time shard of a longer run (:mod:`harpy.shards`, with ``--start``): ``road`` is the road step's
    learned state and its :class:`RoadModel`, as the whole run learned them at the flight's start
    (a shard's warm-up is too short to learn the same road); ``tail(tracks)`` gets the tracks of
    the cool-down after ``--end`` (see :func:`chain`).
    """
    log, out = Path(log), Path(out_dir)
    stage = folders.staging(out)
    inputs = {"LOG": log}
    if isinstance(cfg.detect, OnnxConfig) and Path(cfg.detect.model).resolve() not in (DEFAULT_MODEL, REAL_MODEL):
        inputs["--detector"] = Path(cfg.detect.model)
    folders.refuse_overwrite({"-o": out}, inputs, {"-o": out, "its staging folder": stage})
    if not (checkpoint_s >= 0 and np.isfinite(checkpoint_s)):
        raise BadInput(f"checkpoint interval must be a finite number of seconds >= 0, got {checkpoint_s}")
    for name, v in (("--start", start_s), ("--end", end_s), ("[run] warmup_s", cfg.warmup_s),
                    ("[run] cooldown_s", cfg.cooldown_s)):
        if v is not None and not (np.isfinite(v) and v >= 0):
            raise BadInput(f"{name} {v}: a number of seconds >= 0 (from the video's first frame)")
    if start_s is not None and end_s is not None and not end_s > start_s:
        raise BadInput(f"--end {end_s} s is not after --start {start_s} s")
    folders.recover(out)
    folders.check_replaceable(out)
    reader = LogReader(log)  # everything that can refuse the log does so before a folder is touched
    # the first second of video: the intrinsics and altitude are there (else one line now), the time base
    pre = preflight(reader, None, cfg)
    xr = None if cfg.x_range_m is None else tuple(cfg.x_range_m)  # None: the stretch the road step learns
    t0 = pre["first_video_ns"]  # --start / --end count from the video's first frame
    start_ns = None if start_s is None else t0 + int(round(start_s * 1e9))
    end_ns = None if end_s is None else t0 + int(round(end_s * 1e9))
    last = reader.end_time
    if start_ns is not None and last is not None and start_ns > last:
        raise BadInput(f"{log}: --start {start_s} s is after the log's end ({(last - t0) / 1e9:.1f} s after the "
                       "first frame)")
    warm_from = None if start_ns is None else max(t0, start_ns - int(round(cfg.warmup_s * 1e9)))
    ident = {"input": {"path": str(log), "sha256": sha256_file(log), "bytes": log.stat().st_size},
             "config": cfg.to_dict(), "x_range_m": None if xr is None else list(xr), "start_s": start_s, "end_s": end_s,
             "first_frame_ns": t0, "range_ns": [start_ns, end_ns], "warmup_from_ns": warm_from}
    every = int(round(checkpoint_s * 1e9))
    state = None
    if resume:
        sinks, state, next_cp = _resume(stage, ident)
    else:
        if warm_from is not None:
            # the telemetry as it stood at the warm-up's first frame (intrinsics may be logged once)
            tele_topics = set(telemetry.TOPICS)
            st = telemetry.warm_state(cfg.telemetry, readable(reader.messages(end_ns=warm_from, topics=tele_topics)))
            state = RunState(position=None, steps={"telemetry": st, **_reference(reader, cfg, t0, warm_from),
                                                   **({} if road is None else {"road": road[0]})},
                             keyframe_time={}, frames=0)
        if stage.exists():
            shutil.rmtree(stage)
        stage.mkdir(parents=True)
        folders.write_record(stage, {**ident, "harpy_version": __version__, "status": "running", "error": None})
        sinks = Sinks(stage, spool=True)
        next_cp = t0 + every
    rt = Runtime(chain(_executed(cfg, threads), xr, start_ns, end_ns, road_model=None if road is None else road[1],
                       tail=tail), sinks, state=state, frames_ahead=frames_ahead)
    read_to = None if end_ns is None else end_ns + int(round(cfg.cooldown_s * 1e9))

    def checkpoint(m: LogMessage) -> None:
        nonlocal next_cp
        if m.log_time < next_cp:
            return
        next_cp = t0 + ((m.log_time - t0) // every + 1) * every
        _write_checkpoint(stage, {"ident": _resume_key(ident), "run": rt.snapshot().dumps(),
                                  "sinks": sinks.checkpoint(), "next_ns": next_cp})

    bar = Progress("harpy run", _frames_expected(reader, warm_from, read_to), show=progress)
    frames0 = rt.frames

    def tick(m: LogMessage) -> None:
        if every > 0:
            checkpoint(m)
        bar.update(rt.frames - frames0)
        if observe is not None:
            observe(rt.frames)

    error: HarpyError | None = None
    try:
        rt.run(reader, start_ns=warm_from, end_ns=read_to,
               checkpoint=tick if every > 0 or bar.enabled or observe is not None else None)
    except HarpyError as e:  # a damaged log or bad input; an interruption leaves the stage and its checkpoint
        error = e
    finally:
        bar.close()
    sinks.metadata("harpy.run", {"input": str(log), "harpy_version": __version__,
                                 "config": json.dumps(cfg.to_dict(), sort_keys=True)})
    sinks.close(derive=lambda schema: times.columns(schema, t0))  # t_s, t_utc beside every t_ns
    (stage / CHECKPOINT).unlink(missing_ok=True)
    status = "ok" if error is None else "damaged" if isinstance(error, LogDamaged) else "failed"
    road_rec = rt.logic("road").record()
    if xr is None:
        ident = {**ident, "x_range_m": None if road_rec is None else road_rec["x_range_m"]}
    record = {
        "harpy_version": __version__, **ident,
        "frames": rt.frames, "unknown_topics": rt.unknown,
        "road": road_rec, **_junction_record(rt), "tracks_left_out": rt.logic("track_outputs").left_out(),
        "geo": rt.logic("track_outputs").geo(cfg.telemetry.heading_sigma_deg),
        "road_frame": rt.logic("stabilise").road_frame(road_rec["angle_deg"] if road_rec and road_rec["learned"] else None),
        "frame_px": rt.logic("track_outputs").frame_px(),
        "versions": _versions(),
        "status": status, "error": None if error is None else str(error),
    }
    if status != "failed":  # the ground resolution read off two rulers every road carries (harpy/scale.py)
        record["scale_check"] = scale.check(road_rec, stage / "vehicles.parquet")
    if reader.damaged:
        record["input_damage"] = [{"start": d.start, "end": d.end, "reason": d.reason, "messages_lost": d.messages}
                                  for d in sorted(reader.damaged, key=lambda d: d.start)]
    if cfg.fd and status != "failed" and (stage / "windows.parquet").exists():
        from .fd import fit_run

        record["fd"] = fit_run(stage)
    if status != "failed":
        foxglove_layout.write(stage)  # harpy.mcap with the input log in Foxglove: video, tracks, densities
    outputs = sorted(p.name for p in stage.iterdir() if p.is_file() and p.name != "run.json" and not p.name.startswith("."))
    record["outputs"] = {name: sha256_file(stage / name) for name in outputs}
    folders.write_record(stage, record)
    if status == "failed":
        raise error
    folders.commit(stage, out)
    if error is not None:
        raise error
    return record


def _frames_expected(reader: LogReader, start_ns: int | None, end_ns: int | None) -> int | None:
    """About how many frames a run from ``start_ns`` to ``end_ns`` decodes (for the progress bar):
    the video messages of the log's statistics, in proportion to the time range; None if unknown."""
    st = reader.statistics
    if st is None or not getattr(st, "channel_message_counts", None):
        return None
    n = sum(c for cid, c in st.channel_message_counts.items()
            if cid in reader.channels and reader.channels[cid].topic in (topics.VIDEO, topics.IMAGE))
    t0, t1 = reader.start_time, reader.end_time
    if not n or t0 is None or t1 is None or t1 <= t0:
        return n or None
    lo, hi = max(t0, start_ns or t0), min(t1, end_ns or t1)
    return max(1, round(n * max(0, hi - lo) / (t1 - t0)))


def _junction_record(rt: Runtime) -> dict:
    """``{"junction": ...}`` for run.json where the junction step looked (not with ``[junction] mode = "off"``)."""
    rec = rt.logic("junction").record()
    return {} if rec is None else {"junction": rec}


def _executed(cfg: RunConfig, threads: int | None) -> RunConfig:
    """``cfg`` with the CNN's session on ``threads`` threads (None: as configured)."""
    if threads is None or not isinstance(cfg.detect, OnnxConfig) or threads == cfg.detect.threads:
        return cfg
    return dataclasses.replace(cfg, detect=dataclasses.replace(cfg.detect, threads=int(threads)))


def _resume_key(ident: dict) -> dict:
    """What a resumed run must share with the interrupted one: the log's content, config, range."""
    return {**ident, "input": {k: v for k, v in ident["input"].items() if k != "path"}}


def _write_checkpoint(stage: Path, data: dict) -> None:
    tmp = stage / f"{CHECKPOINT}.partial"
    with open(tmp, "wb") as f:
        f.write(state_codec.dumps(data, where="checkpoint"))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, stage / CHECKPOINT)


def _resume(stage: Path, ident: dict):
    """Sinks, run state and next checkpoint time of the interrupted run in ``stage``."""
    ck = stage / CHECKPOINT
    if not ck.exists():
        raise BadInput(f"--resume: {stage} holds no checkpoint of an interrupted run (none was written yet, or "
                       "the run finished or failed): run without --resume")
    saved = state_codec.loads(ck.read_bytes())
    if not isinstance(saved, dict) or set(saved) != {"ident", "run", "sinks", "next_ns"}:
        raise BadInput(f"--resume: {ck}: not a checkpoint of `harpy run`")
    if saved["ident"] != _resume_key(ident):
        raise BadInput(f"--resume: {stage} is a run of another log, configuration or time range: run without --resume")
    try:
        sinks = Sinks.restore(stage, saved["sinks"])
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise BadInput(f"--resume: {stage}: the outputs written before the checkpoint are damaged ({e}): run "
                       "without --resume") from None
    return sinks, RunState.loads(saved["run"]), saved["next_ns"]


def _versions() -> dict:
    import av
    import cv2
    import mcap
    import polars
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__, "av": av.__version__, "polars": polars.__version__,
            "mcap": getattr(mcap, "__version__", "?")}
