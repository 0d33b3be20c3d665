"""The ``harpy`` command line (PRODUCT.md). Errors are one line on stderr and a non-zero exit.

Exit codes (README): 0 done; 1 an error in the input or the run (one line naming the file, key or
topic and log time); 2 a command line that cannot be used (unknown flag, a value out of its
range: one line naming the flag); 3 ``harpy info`` on a damaged or incomplete log (after printing
what it could read); 130 interrupted (Ctrl-C); 141 the output was closed early (piped into
``head``), quietly.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import stat
import sys
from pathlib import Path

from harpy.streams.errors import BadInput, HarpyError
from harpy.streams.validate import MAX_ALTITUDE_M, MAX_FRAME_PX, MAX_GSD_M, MIN_ALTITUDE_M, MIN_GSD_M, Limit, check, escape

NOT_BUILT: dict[str, str] = {}
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_DAMAGED, EXIT_INTERRUPTED, EXIT_PIPE = 0, 1, 2, 3, 130, 141


class BadArgument(HarpyError):
    """A command-line value that cannot be used (exit 2): the message names the flag."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line (``harpy run: ...; see harpy run --help``) and exit 2."""

    def error(self, message: str):
        print(f"{self.prog}: {escape(message)}; see {self.prog} --help", file=sys.stderr)
        sys.exit(EXIT_USAGE)


_ALT = Limit(MIN_ALTITUDE_M, MAX_ALTITUDE_M, optional=True, unit="m", what="height above ground")
_TIME = Limit(0, 1e7, optional=True, unit="s")
# every numeric flag and its plausible range, per command: checked once, before anything runs
FLAGS: dict[str, dict[str, tuple[str, Limit]]] = {
    "simulate": {
        "duration": ("--duration", Limit(0, 4 * 3600, lo_open=True, unit="s", what="recording length")),
        "seed": ("--seed", Limit(0, 2**32 - 1, kind="int")),
        "fps": ("--fps", Limit(1, 240, unit="frames/s")),
        "altitude": ("--altitude", _ALT),
        "crf": ("--crf", Limit(0, 51, kind="int", what="libx264 constant rate factor")),
        "road_angle": ("--road-angle", Limit(-180, 180, unit="deg", what="road angle to the image's x axis")),
        "road_bearing": ("--road-bearing", Limit(0, 359.999, optional=True, unit="deg", what="the road's bearing from north")),
    },
    "pack": {
        "focal_mm": ("--focal-mm", Limit(0.5, 2000, optional=True, unit="mm", what="true focal length")),
        "altitude": ("--altitude", _ALT),
        "offset": ("--offset", Limit(-86400, 86400, optional=True, unit="s")),
    },
    "run": {
        "altitude": ("--altitude", _ALT),
        "start": ("--start", _TIME),
        "end": ("--end", Limit(0, 1e7, lo_open=True, unit="s")),  # --end 0 would run nothing
        "decode_ahead": ("--decode-ahead", Limit(0, 16, kind="int", what="frames decoded ahead of the chain")),
    },
    "fd": {"boot": ("--boot", Limit(0, 100_000, kind="int", what="bootstrap resamples"))},
    "eval": {
        "image_scale": ("--image-scale", Limit(0.05, 8, what="resampling factor of the images")),
        "pad_px": ("--pad-px", Limit(0, 512, kind="int", unit="px", what="margin round every image, model pixels")),
        "score_threshold": ("--score-threshold", Limit(0.01, 1, what="lowest score kept")),
    },
}


def check_flags(a) -> None:
    """Every numeric flag of ``a`` within its range (:data:`FLAGS`), and what depends on two of them."""
    for dest, (flag, lim) in FLAGS.get(a.cmd, {}).items():
        if getattr(a, dest) is None:  # not given
            continue
        try:
            setattr(a, dest, check(flag, getattr(a, dest), dataclasses.replace(lim, optional=False)))
        except HarpyError as e:
            raise BadArgument(str(e)) from None
    if a.cmd == "run" and a.start is not None and a.end is not None and a.end <= a.start:
        raise BadArgument(f"--end = {a.end!r}: not after --start = {a.start!r}; give --end > --start")
    if a.cmd == "pack" and a.start is not None:
        from harpy.pack.pack import _parse_start

        try:
            t = _parse_start(a.start) / 1e9
        except HarpyError as e:
            raise BadArgument(str(e)) from None
        if not 0 <= t <= 4_102_444_800:  # the log's clock is unsigned ns since 1970
            raise BadArgument(f"--start = {a.start!r}: out of range (plausible 1970-01-01 to 2100-01-01 UTC); "
                              "give the UTC time of the first frame, e.g. 2026-05-28T20:26:40Z")
    if a.cmd == "eval" and a.gsd is not None and a.gsd.strip().lower() == "auto":
        if a.image_scale is not None:
            raise BadArgument(f"--gsd auto and --image-scale {a.image_scale:g}: give one (--gsd auto finds each still's "
                              "ground resolution from its detections; --image-scale resamples by a factor you chose)")
        a.gsd = "auto"
    elif a.cmd == "eval" and a.gsd is not None:
        if a.image_scale is not None:
            raise BadArgument(f"--gsd {a.gsd} and --image-scale {a.image_scale:g}: give one (--gsd resamples the stills "
                              "to the model's ground resolution; --image-scale by a factor you chose)")
        try:
            g = [float(v) for v in a.gsd.split(",")]
            if not 1 <= len(g) <= 2:
                raise ValueError
        except ValueError:
            raise BadArgument(f"--gsd = {a.gsd!r}: not M or MX,MY; give the stills' ground resolution in m/px, e.g. "
                              "0.225, or along x and along y for stretched stills, e.g. 0.25,0.225") from None
        lim = Limit(MIN_GSD_M, MAX_GSD_M, unit="m/px", what="the stills' ground resolution")
        try:
            a.gsd = tuple(check("--gsd", v, lim) for v in g)
        except HarpyError as e:
            raise BadArgument(str(e)) from None
    if a.cmd == "pack" and a.sensor_mm is not None:
        try:
            sw, sh = (float(v) for v in a.sensor_mm.lower().split("x"))
        except ValueError:
            raise BadArgument(f"--sensor-mm = {a.sensor_mm!r}: not WIDTHxHEIGHT; give the active sensor area in mm, "
                              "e.g. 17.3x9.73") from None
        lim = Limit(0.5, 100, unit="mm", what="sensor width and height")
        try:
            check("--sensor-mm width", sw, lim), check("--sensor-mm height", sh, lim)
        except HarpyError as e:
            raise BadArgument(str(e)) from None


def check_output(flag: str, path: str | None, folder: bool) -> None:
    """``-o``: a folder that may exist (``folder``) or a file that is not a folder, FIFO or device."""
    if path is None:
        return
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise BadArgument(f"{flag} {path}: cannot be used: {e.strerror}") from None
    if folder and not stat.S_ISDIR(st.st_mode):
        raise BadArgument(f"{flag} {path}: exists and is not a folder; give a folder (new or a previous run's)")
    if not folder and not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO or a device)"
        raise BadArgument(f"{flag} {path}: {kind}; give the path of a file to write")


def _resolution(s: str) -> tuple[int, int]:
    try:
        w, h = s.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 1920x1080, got {s!r}") from None
    if not (16 <= w <= MAX_FRAME_PX and 16 <= h <= MAX_FRAME_PX and w % 2 == 0 and h % 2 == 0):
        raise argparse.ArgumentTypeError(f"{s!r}: out of range (plausible even sizes from 16 to {MAX_FRAME_PX} px); "
                                         "give WIDTHxHEIGHT such as 1920x1080")
    return w, h


def _latlon(s: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees such as 48.137,11.575, got {s!r}") from None
    if not (-85 <= lat <= 85 and -180 <= lon <= 180):  # NaN fails too
        raise argparse.ArgumentTypeError(f"{s!r}: out of range (plausible latitude -85 to 85, longitude -180 to 180 "
                                         "degrees); give LAT,LON such as 48.137,11.575")
    return lat, lon


def _parser() -> argparse.ArgumentParser:
    from harpy import __version__
    from harpy.sim.scenario import SCENARIOS

    p = _Parser(prog="harpy", description="Traffic science from drone footage: trajectories, "
                                "Edie windows and the fundamental diagram from recorded flight logs (MCAP).")
    p.add_argument("--version", action="version", version=f"harpy {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate a drone filming a road, with ground truth, into an MCAP log",
                       description="Simulate a drone hovering over a two-way road: IDM traffic through a bottleneck "
                       "or a signalised junction (--scenario urban, with its city), or a crossroads with traffic turning on both "
                       "streets (--scenario junction), "
                       "a drifting camera, rendered top-down frames encoded with libx264, MAVLink telemetry and "
                       "/truth/vehicles. Same arguments, byte-identical file.")
    s.add_argument("out", metavar="OUT.mcap")
    s.add_argument("--scenario", default="highway", choices=sorted(SCENARIOS), help="scenario name (default highway)")
    s.add_argument("--duration", type=float, default=150.0, help="recording length, s (default 150)")
    s.add_argument("--seed", type=int, default=0, help="seed of traffic, flight and noise (default 0)")
    s.add_argument("--fps", type=float, default=30.0, help="video frame rate, frames/s (default 30)")
    s.add_argument("--resolution", type=_resolution, default=(1920, 1080), help="frame size WxH, px (default 1920x1080)")
    s.add_argument("--altitude", type=float, default=None, help="hover altitude above ground, m (default: the scenario's)")
    s.add_argument("--crf", type=int, default=23, help="libx264 constant rate factor: lower = better and bigger (default 23)")
    s.add_argument("--road-angle", type=float, default=0.0, metavar="DEG",
                   help="the road runs DEG degrees counter-clockwise from the image's x axis (the camera's mean yaw; "
                   "the truth stays in the road frame; default 0)")
    s.add_argument("--origin", type=_latlon, default=None, metavar="LAT,LON",
                   help="where on the Earth the road frame's origin (below the hover point) is, WGS84 degrees; the "
                   "telemetry's GPS and the truth follow (default: the scenario's, 35.148,33.34)")
    s.add_argument("--road-bearing", type=float, default=None, metavar="DEG",
                   help="the road's +x direction, degrees clockwise from true north (default: the scenario's, 70)")
    s.add_argument("--export-dir", default=None, help="also write DIR/flight.mp4, flight.tlog and flight.SRT as a drone would have recorded them")

    i = sub.add_parser("info", help="topics, counts, video, camera and altitude of a log, and whether it is complete",
                       description="Show what a log holds: topics with schemas, counts and rates, duration, frame size "
                       "and rate, B-frames, camera intrinsics, altitude range (m) and ground sample distance; says "
                       "whether the file is complete and where it is damaged.")
    i.add_argument("log", metavar="LOG.mcap")
    i.add_argument("--json", action="store_true", help="print one JSON object")

    k = sub.add_parser("pack", help="pack a drone's video (H.264/H.265) and its telemetry into a Harpy log",
                       description="Repack VIDEO losslessly into /camera/video (Annex B, no re-encoding) with one "
                       "telemetry source (MAVLink tlog, ArduPilot dataflash, DJI SRT, PX4 ULog or DJI flight-record CSV) into OUT.mcap, written atomically.")
    k.add_argument("video", metavar="VIDEO")
    k.add_argument("-o", dest="out", required=True, metavar="OUT.mcap")
    g = k.add_mutually_exclusive_group()
    g.add_argument("--tlog", help="MAVLink telemetry log (.tlog)")
    g.add_argument("--dataflash", help="ArduPilot dataflash log (.bin)")
    g.add_argument("--srt", help="DJI subtitle telemetry (.SRT)")
    g.add_argument("--ulog", help="PX4 flight log (.ulg)")
    g.add_argument("--dji-csv", help="DJI flight record exported as CSV (Airdata's columns)")
    k.add_argument("--camera", help="camera model from the table (dji-mavic-3e, dji-mavic-2-pro, ...)")
    k.add_argument("--focal-mm", type=float, help="true focal length, mm")
    k.add_argument("--sensor-mm", help="active sensor area WxH, mm (e.g. 17.3x9.73)")
    k.add_argument("--altitude", type=float, help="height above ground, m, when the telemetry has none")
    k.add_argument("--start", help="UTC time of the first frame, ISO 8601 (with --offset only for a log without UTC)")
    k.add_argument("--offset", type=float, help="s after the telemetry's first message at which the video starts")
    k.add_argument("--reencode", action="store_true", help="re-encode with libx264 without B-frames (Foxglove can play it)")

    r = sub.add_parser("run", help="replay a log through the pipeline: tracks, speeds, windows, FD, plots",
                       description="Replay a log through stabilise, detect, associate+kalman, gsd_speed and "
                       "window_stats; writes harpy.mcap, detections/tracks/vehicles/frames/crossings/windows.parquet "
                       "(units in the column names), fd.json, the plots and run.json into DIR.")
    r.add_argument("log", metavar="LOG.mcap")
    r.add_argument("-o", dest="out", required=True, metavar="DIR")
    r.add_argument("--config", help="TOML file; sections named after the steps ([detect], [kalman], [run]...)")
    r.add_argument("--detector", help="harpy (default: our own CNN, models/harpy-vehicles.onnx), harpy-real (the same "
                   "fine-tuned on real nadir images too: better on real footage, worse on the simulator; models/README.md), "
                   "motion (background modelling, no weights) or MODEL.onnx (a YOLO-family or YOLOX export)")
    r.add_argument("--altitude", type=float, help="height above ground, m, when the telemetry lacks it or is wrong")
    r.add_argument("--start", type=float, help="start, s from the video's first frame (the chain warms up on the [run] warmup_s before)")
    r.add_argument("--end", type=float, help="end, s from the video's first frame")
    r.add_argument("--resume", action="store_true", help="continue an interrupted run from its last checkpoint in "
                   "DIR.partial (same log, config and range); the outputs are the bytes an uninterrupted run writes")
    r.add_argument("--checkpoint", type=float, default=30.0, metavar="S",
                   help="write a resume checkpoint into DIR.partial every S s of log time (default 30; 0: none)")
    r.add_argument("--decode-ahead", type=int, default=None, metavar="N",
                   help="video frames a thread of its own decodes ahead of the CNN (default 0: decoded in line; 2 "
                   "lets decode run beside the CNN where a core is free: README, Speed); the outputs are the same "
                   "bytes at any N")
    _shards_args(r)

    f = sub.add_parser("fd", help="fit fundamental diagrams (Greenshields, triangular, Underwood, S3, Greenberg, Newell, "
                       "Van Aerde, Drake, Del Castillo, Edie, S3 joint) with uncertainty",
                       description="Fit speed-density models by the weighted least squares of Qu et al. (2015) with a "
                       "block bootstrap: to a run folder's windows.parquet, or to any CSV/semicolon/whitespace/parquet "
                       "table of flow (veh/h), density (veh/km) and speed (km/h), one lane unless --lanes says otherwise. "
                       "Columns by name or 1-based index. A model is best only if its parameters are physical and the "
                       "data cover both branches; the result says why not. Prints a table; --json for the JSON.")
    f.add_argument("source", metavar="DIR|TABLE", nargs="+", help="a run folder or a table; or several run folders, "
                   "or a batch's folder of them (harpy batch -o OUT): fitted per site and direction")
    f.add_argument("--model", default="all", help="greenshields, triangular, underwood, s3, greenberg, newell, "
                   "van_aerde, drake, del_castillo, edie, s3_joint, a comma-separated list or all (default)")
    f.add_argument("--flow", help="flow column, veh/h"); f.add_argument("--density", help="density column, veh/km")
    f.add_argument("--speed", help="speed column, km/h (without one, speed is flow / density)")
    f.add_argument("--lanes", type=float, default=None, help="table: lanes the flows and densities cover (default 1); "
                   "the physical ranges scale with it")
    f.add_argument("--units", choices=("si", "us"), help="table: si (km/h, veh/km; the default) or us (mi/h, veh/mi, "
                   "converted on input)")
    f.add_argument("--speed-unit", choices=("kmh", "mph", "ms"), help="table: the speed column's unit")
    f.add_argument("--density-unit", choices=("vpkm", "vpmi"), help="table: the density column's unit")
    f.add_argument("--block", metavar="COL", help="table: resample whole blocks sharing this column's value (day, "
                   "station) in the bootstrap")
    f.add_argument("--block-rows", type=int, metavar="N", help="table: resample blocks of N contiguous rows (default: "
                   "the square root of the rows; 1 resamples single rows)")
    f.add_argument("--facility", choices=("auto", "road", "freeway", "urban"), default="auto",
                   help="whose physical ranges a best model must keep to: road (any road), freeway (HCM's basic "
                        "freeway segment: capacity 1,800-2,400 veh/h a lane), urban (signalised streets: 400-1,900); "
                        "auto (default): urban where the observed speeds' 95th percentile is below 70 km/h, else road")
    f.add_argument("--unweighted", action="store_true", help="plain least squares instead of the density-bin weights")
    f.add_argument("--boot", type=int, default=100, help="bootstrap resamples, 0-10000 (default 100)")
    f.add_argument("--seed", type=int, default=0, help="the bootstrap's seed (default 0)")
    f.add_argument("--json", action="store_true", help="print one JSON object")
    f.add_argument("--write", action="store_true", help="DIR: rewrite the run's fd.json and plots with this fit")
    f.add_argument("--pool", action="store_true", help="several run folders: also fit every site's windows together")

    e = sub.add_parser("eval", help="score a run against the simulator's truth",
                       description="Compare a run folder with the /truth/vehicles of the simulated log it came from: "
                       "detection (precision, recall, AP, the paper's IoU/mAP table), tracking (MOTA, IDF1, HOTA by "
                       "TrackEval), speed, counts, Edie windows and the FD.")
    e.add_argument("dir", metavar="DIR", nargs="?", help="a `harpy run` output folder")
    e.add_argument("--truth", metavar="LOG.mcap", help="the simulated log the run came from")
    e.add_argument("--images", nargs="+", metavar="IMAGES_DIR",
                   help="instead of a run: score a detector on still images with YOLO labels (folders holding images/ "
                   "and labels/, e.g. ../shared/data/aerial-cars/datasets/test)")
    e.add_argument("--detector", help="with --images: harpy (default), harpy-real or MODEL.onnx")
    e.add_argument("--classes", default="0", help="with --images: label classes that are the truth, comma-separated "
                   "(default 0); boxes of other classes are ignored")
    e.add_argument("--gsd", metavar="M[,MY]|auto", help="with --images: the stills' ground resolution, m/px (MX,MY: along x "
                   "and y, for stills stretched to a square); they are resampled to the model's own (its gsd_m); "
                   "auto: found still by still from the detections' own sizes (a car 4.5 m long), no labels used")
    e.add_argument("--image-scale", type=float, help="with --images: resample the images by this factor instead "
                   "(not with --gsd; default 1: as they are)")
    e.add_argument("--pad-px", type=int, help="with --images: margin round every image, px at the model's resolution "
                   "(default: the detector's, 0)")
    e.add_argument("--flips", choices=("none", "h", "hv"), help="with --images: test-time flips merged by box fusion "
                   "(h: left-right, hv: and top-bottom; 2 or 4 times the time; default none)")
    e.add_argument("--score-threshold", type=float, help="with --images: lowest score kept (default: the model's)")
    e.add_argument("--start", type=float, help="compare from here only, s from the video's first frame (a run of "
                   "--start/--end is always compared over its own range)")
    e.add_argument("--end", type=float, help="compare up to here only, s from the video's first frame")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--write", action="store_true", help="also write DIR/eval.json (stamped with the run's run.json; "
                   "`harpy report DIR` shows it)")

    _report_parser(sub)
    _export_parser(sub)
    _track_args(sub)
    _batch_parser(sub)
    _adapt_parser(sub)
    d = sub.add_parser("demo", help="the default recording end to end: info, truth windows (and the pipeline, when built)")
    d.add_argument("-o", dest="out", default="demo", metavar="DIR", help="output folder (default ./demo)")
    return p


def _simulate(a) -> int:
    from harpy.sim.simulate import SimConfig, simulate

    w, h = a.resolution
    res = simulate(a.out, SimConfig(scenario=a.scenario, duration_s=a.duration, seed=a.seed, fps=a.fps, width=w,
                                    height=h, altitude_m=a.altitude, crf=a.crf, road_angle_deg=a.road_angle,
                                    origin=a.origin, road_bearing_deg=a.road_bearing),
                   export_dir=a.export_dir)
    print(f"{a.out}: {res['frames']} frames, {res['vehicles_seen']} vehicles seen, rendered and encoded in "
          f"{res['render_s']:.1f} s ({res['frames'] / max(res['render_s'], 1e-9):.1f} fps)")
    return 0


def _pack(a) -> int:
    from harpy.pack.pack import PackArgs, pack

    res = pack(PackArgs(video=a.video, out=a.out, tlog=a.tlog, dataflash=a.dataflash, srt=a.srt, ulog=a.ulog,
                        dji_csv=a.dji_csv, camera=a.camera,
                        focal_mm=a.focal_mm, sensor_mm=a.sensor_mm, altitude_m=a.altitude, start=a.start,
                        offset_s=a.offset, reencode=a.reencode))
    print(f"{a.out}: {res['frames']} {res['codec']} frames{' with B-frames' if res['b_frames'] else ''}, "
          f"{res['messages']} {res['telemetry']} messages, video starts {res['start']}, camera from {res['camera']}")
    for w in res["warnings"]:
        print(f"harpy pack: warning: {a.tlog or a.dataflash or a.srt or a.ulog or a.dji_csv}: {escape(w)}", file=sys.stderr)
    return 0


def _info(a) -> int:
    from harpy.info import render, summarize, to_json

    info = summarize(a.log)
    print(to_json(info) if a.json else render(info))
    return 0 if info["complete"] else 3


def _run(a) -> int:
    from harpy.pipeline import load_config, run

    from harpy import folders

    if a.shards is not None:
        return _run_sharded(a)
    extra = [f for f, v in (("--workers", a.workers), ("--address", a.address), ("--warmup-s", a.warmup_s)) if v is not None]
    if extra:
        raise BadArgument(f"{' / '.join(extra)} without --shards: they size a sharded run; add --shards N")

    if a.config:
        folders.refuse_overwrite({}, {"--config": Path(a.config)}, {"-o": Path(a.out)})
    cfg = load_config(a.config, a.altitude, a.detector)
    try:
        rec = run(a.log, a.out, cfg, a.start, a.end, resume=a.resume, checkpoint_s=a.checkpoint,
                  **({} if a.decode_ahead is None else {"frames_ahead": a.decode_ahead}))
    except KeyboardInterrupt:
        stage = folders.staging(Path(a.out))
        hint = (f"; {stage} holds the run up to its last checkpoint: add --resume to continue it"
                if (stage / ".checkpoint").exists() else f"; {a.out} is as it was")
        print(f"harpy run: interrupted{hint}", file=sys.stderr)
        return 130
    fd = rec.get("fd", {})
    msg = f"{a.out}: {rec['frames']} frames"
    if "best" in fd:
        msg += (f"; FD best fit {fd['best']}: free-flow {fd['free_flow_speed_kmh']:.1f} km/h, capacity "
                f"{fd['capacity_vph']:.0f} veh/h at {fd['critical_density_vpkm']:.1f} veh/km")
    print(msg)
    sc = rec.get("scale_check") or {}
    if sc.get("verdict") == "suspect":
        print(f"harpy run: warning: {a.out}: the ground resolution looks wrong: {sc['message']}", file=sys.stderr)
    _road_frame_warning(rec, a.out)
    for d in rec.get("input_damage", []):
        print(f"harpy run: warning: {a.log}: damaged at bytes {d['start']}-{d['end']} ({d['reason']}); no message "
              "was lost there", file=sys.stderr)
    for topic, schema in sorted(rec["unknown_topics"].items()):
        print(f"harpy run: {a.log}: unknown topic {escape(topic)} ({escape(schema)}) ignored", file=sys.stderr)
    return 0


def _shards_args(r) -> None:
    """``harpy run --shards N``: one long flight in time shards on a Dask cluster (harpy/shards.py)."""
    r.add_argument("--shards", type=int, metavar="N", help="cut the flight in N time shards (on Edie's window grid) "
                   "replayed in parallel on a Dask cluster, each warmed up on the seconds before it, tracks joined "
                   "across the seams: the files of a plain run (needs the extra `batch`)")
    r.add_argument("--workers", type=int, help="with --shards: local worker processes (default: the cores, at most "
                   "the shards + 1)")
    r.add_argument("--address", help="with --shards: the scheduler of an existing Dask cluster (as harpy batch)")
    r.add_argument("--warmup-s", type=float, metavar="S", help="with --shards: log time each shard runs before its "
                   "start, outputs dropped (default: [run] warmup_s, 10 s)")


FLAGS["run"].update({
    "shards": ("--shards", Limit(1, 256, optional=True, kind="int", what="time shards of the flight")),
    "workers": ("--workers", Limit(1, 256, optional=True, kind="int", what="local worker processes")),
    "warmup_s": ("--warmup-s", Limit(0, 600, optional=True, unit="s", what="warm-up before each shard")),
})


def _run_sharded(a) -> int:
    from harpy import folders, shards
    from harpy.pipeline import load_config

    given = [f for f, v in (("--start", a.start), ("--end", a.end), ("--resume", a.resume)) if v not in (None, False)]
    if given:
        raise BadArgument(f"--shards with {' / '.join(given)}: a sharded run covers the whole flight, afresh; "
                          "give one or the other")
    if a.decode_ahead is not None:
        raise BadArgument("--shards with --decode-ahead: a shard's worker decodes in line; give one or the other")
    if a.address and a.workers:
        raise BadArgument("--workers sizes the local cluster; an existing one (--address) has its own workers")
    if a.config:
        folders.refuse_overwrite({}, {"--config": Path(a.config)}, {"-o": Path(a.out)})
    cfg = load_config(a.config, a.altitude, a.detector)
    rec = shards.run_sharded(a.log, a.out, cfg, a.shards, workers=a.workers, warmup_s=a.warmup_s, address=a.address)
    sh = rec["shards"]
    fd = rec.get("fd", {})
    msg = (f"{a.out}: {rec['frames']} frames in {sh['count']} shards (seams at "
           f"{', '.join(f'{s:g}' for s in sh['seams_s']) or 'none'} s; tracks joined {sh['joined_at_seams']})")
    if "best" in fd:
        msg += (f"; FD best fit {fd['best']}: free-flow {fd['free_flow_speed_kmh']:.1f} km/h, capacity "
                f"{fd['capacity_vph']:.0f} veh/h at {fd['critical_density_vpkm']:.1f} veh/km")
    print(msg)
    _road_frame_warning(rec, a.out)
    for topic, schema in sorted(rec["unknown_topics"].items()):
        print(f"harpy run: {a.log}: unknown topic {escape(topic)} ({escape(schema)}) ignored", file=sys.stderr)
    return 0


def _road_frame_warning(rec: dict, out) -> None:
    """``harpy run``'s line where run.json's road frame does not line up with the road the tracks drove."""
    if (rec.get("road_frame") or {}).get("warning"):
        print(f"harpy run: warning: {out}: {rec['road_frame']['warning']}", file=sys.stderr)


def _fd(a) -> int:
    import json
    import math

    import polars as pl

    from harpy import fd

    models = fd.MODELS if a.model == "all" else tuple(m.strip() for m in a.model.split(","))
    for m in models:
        if m not in fd.MODELS:
            raise BadArgument(f"--model {m!r}: known models are {', '.join(fd.MODELS)} or all")
    if not 0 <= a.boot <= 10000:
        raise BadArgument(f"--boot {a.boot}: give 0 to 10000 resamples")
    if a.lanes is not None and not (math.isfinite(a.lanes) and 0 < a.lanes <= 50):
        raise BadArgument(f"--lanes {a.lanes:g}: give a number of lanes above 0 and at most 50")
    if a.block_rows is not None and a.block_rows < 1:
        raise BadArgument(f"--block-rows {a.block_rows}: give 1 or more rows")
    cfg = fd.FitConfig(weighted=not a.unweighted, n_boot=a.boot, seed=a.seed, facility=a.facility)
    if _fd_many(a, models, cfg):
        return 0
    src = Path(a.source)
    if src.is_dir():
        table_only = [o for o, v in (("--flow", a.flow), ("--density", a.density), ("--speed", a.speed),
                                     ("--lanes", a.lanes), ("--units", a.units), ("--speed-unit", a.speed_unit),
                                     ("--density-unit", a.density_unit), ("--block", a.block),
                                     ("--block-rows", a.block_rows)) if v is not None]
        if table_only:
            raise HarpyError(f"{src}: {', '.join(table_only)} apply to a table, not a run folder")
        from harpy import folders
        from harpy.folders import check_run_folder

        check_run_folder(src, needed=("windows.parquet",))  # a finished run, not a partial or mixed folder
        windows = fd.read_windows(src / "windows.parquet")
        res = fd.fit_windows(windows, cfg, models)
        if a.write:
            fd.write_run(src, res, windows)
            folders.record_rewritten(src, ["fd.json", "speed_density.png", "flow_density.png", "time_space.png"],
                                     {"fd": fd.summary(res), "fd_rewritten": {"by": "harpy fd --write", "models": list(models),
                                                                             "boot": a.boot, "seed": a.seed,
                                                                             "weighted": not a.unweighted,
                                                                             "facility": a.facility}})
    else:
        if a.write:
            raise HarpyError(f"{src}: --write rewrites a run folder's fd.json; a table's fit is printed (use --json)")
        if a.units and (a.speed_unit or a.density_unit):
            raise HarpyError("--units or --speed-unit/--density-unit, not both")
        su, du = {"us": ("mph", "vpmi"), "si": ("kmh", "vpkm"), None: (None, None)}[a.units]
        su, du = a.speed_unit or su, a.density_unit or du
        try:
            t = fd.load_table(str(src), a.flow, a.density, a.speed, speed_unit=su or "kmh",
                              density_unit=du or "vpkm", block=a.block)
        except (ValueError, UnicodeDecodeError, pl.exceptions.PolarsError) as e:  # not a table of numbers
            why = "".join(ch if ch.isprintable() else "?" for ch in (str(e).splitlines() or ["?"])[0][:120])
            raise HarpyError(f"{src}: not a table of flow, density and speed ({type(e).__name__}: {why})") from None
        cfg = fd.FitConfig(weighted=not a.unweighted, n_boot=a.boot, seed=a.seed, lanes=a.lanes or 1.0,
                           facility=a.facility)
        df = t.df
        if a.block is not None:
            # the labels' dense rank (0-based, in their sorted order: what np.unique would give, without its
            # sort of a million Python strings)
            blocks = (df["block"].rank("dense").cast(pl.Int64) - 1).to_numpy()
        else:
            # about sqrt(rows) rows a block, and never fewer than fd.MIN_BLOCKS blocks
            blocks = a.block_rows or max(1, min(round(math.sqrt(len(df))), len(df) // fd.MIN_BLOCKS))
        try:
            res = fd.fit(df["density_vpkm"].to_numpy(), df["speed_kmh"].to_numpy(), models, cfg, blocks=blocks,
                         flow=None if t.speed_derived else df["flow_vph"].to_numpy())
        except BadInput as e:  # the table's name with what it lacks
            raise BadInput(f"{src}: {e}") from None
        told = su is not None or du is not None
        units = [] if told else fd.units_check(df["density_vpkm"], df["speed_kmh"],
                                                None if t.speed_derived else df["flow_vph"], cfg.lanes)
        said = [n for n in t.notes if "converted from" in n or "derived as" in n]
        res["notes"] = said
        res["warnings"] = [f"{src}: {n}" for n in t.notes if n not in said] + units + res["warnings"]
        res["columns"] = t.columns
        res["units"] = {"speed": su or "kmh", "density": du or "vpkm", "flow": "vph", "told": told}
        res["bootstrap"]["by"] = (f"column {a.block!r}" if a.block is not None else
                                  "rows" if blocks == 1 else f"contiguous blocks of {blocks} rows")
        res = {"table": res}
    print(json.dumps(res, indent=2, sort_keys=True, default=float) if a.json else fd.render(res, str(src)))
    return 0


# --- harpy batch (issue #14; harpy/batch.py) and harpy fd over many run folders ---

def _batch_parser(sub) -> None:
    b = sub.add_parser("batch", help="many logs, each `harpy run` into OUT/<log name>/, as tasks of a Dask cluster",
                       description="Replay every log (LOG files, or every .mcap under DIR) through `harpy run`'s chain "
                       "into OUT/<log name>/ (the same bytes as `harpy run` on it alone), each log a task of a local "
                       "Dask cluster (--workers processes) or of an existing one (--address). A log already finished "
                       "with the same input, configuration and versions is skipped; a worker that dies costs its log "
                       "a retry. Writes OUT/batch.parquet (per flight: duration, vehicles, capacity, critical density, "
                       "quality flags) and OUT/windows.parquet (every flight's Edie windows with run_id and site). "
                       "Exit 1 if any log failed. The site of a flight is the folder its log lies in.")
    b.add_argument("logs", nargs="+", metavar="LOG|DIR")
    b.add_argument("-o", dest="out", required=True, metavar="OUT")
    b.add_argument("--workers", type=int, help="local worker processes, one log at a time each (default: the cores, "
                   "at most the logs); the CNN gets cores/N threads each")
    b.add_argument("--address", help="the scheduler of an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (its "
                   "workers must see the logs and OUT at the same paths)")
    b.add_argument("--worker-memory", type=float, metavar="GB", help="local workers: each one's memory bound, GB; a "
                   "worker over it is restarted and its log retried (default: 90%% of the memory shared out, at most 4)")
    b.add_argument("--config", help="TOML file for every log, as harpy run --config")
    b.add_argument("--detector", help="as harpy run --detector")
    b.add_argument("--altitude", type=float, help="as harpy run --altitude, for every log")
    b.add_argument("--checkpoint", type=float, default=30.0, metavar="S", help="as harpy run --checkpoint (an "
                   "interrupted batch continues each log from its last checkpoint)")


FLAGS["batch"] = {
    "workers": ("--workers", Limit(1, 256, optional=True, kind="int", what="local worker processes")),
    "worker_memory": ("--worker-memory", Limit(0.25, 1024, optional=True, unit="GB", what="memory bound of a worker")),
    "altitude": ("--altitude", _ALT),
    "checkpoint": ("--checkpoint", Limit(0, 1e7, unit="s", what="checkpoint interval")),
}


def _batch(a) -> int:
    from harpy import batch, folders
    from harpy.pipeline import load_config

    if a.address and (a.workers or a.worker_memory):
        raise BadArgument("--workers / --worker-memory size the local cluster; an existing one (--address) has its own "
                          "workers: give one or the other")
    out = Path(a.out)
    if a.config:
        folders.refuse_overwrite({}, {"--config": Path(a.config)}, {"-o": out})
    cfg = load_config(a.config, a.altitude, a.detector)
    jobs = batch.find_logs(a.logs, out)
    for j in jobs:
        folders.refuse_overwrite({}, {"LOG": Path(j.log)}, {"-o": j.out(out)})
    rows, fps = batch.run_batch(jobs, out, cfg, workers=a.workers, address=a.address,
                                memory_bytes=None if a.worker_memory is None else int(a.worker_memory * 1e9),
                                checkpoint_s=a.checkpoint)
    summary, n_windows = batch.write_tables(out, rows)
    print(batch.render_report(rows, summary, fps))
    print(f"{out / batch.SUMMARY}: {len(summary)} flights; {out / batch.WINDOWS}: {n_windows} windows")
    return 0 if all(r["status"] in ("ok", "skipped") for r in rows) else EXIT_ERROR


def _fd_many(a, models, cfg) -> bool:
    """``harpy fd`` over several run folders or a batch's folder (per site, ``--pool`` pooled): True
    when it did; False leaves a single run folder or table to ``_fd`` (``a.source`` then one path)."""
    import json

    from harpy import batch

    src = [Path(s) for s in a.source]
    many = len(src) > 1 or a.pool or (src[0].is_dir() and not (src[0] / "run.json").exists()
                                      and any((d / "run.json").exists() for d in src[0].iterdir() if d.is_dir()))
    if not many:
        a.source = a.source[0]
        return False
    if a.write or a.flow or a.density or a.speed or a.block or a.block_rows or a.lanes or a.units:
        raise BadArgument("several run folders: --write and the table flags apply to one run folder or table")
    res = batch.fit_many(a.source, cfg, models, pool=a.pool)
    print(json.dumps(res, indent=2, sort_keys=True, default=float) if a.json else batch.render_many(res))
    return True


def _eval(a) -> int:
    import json

    if a.images:
        from harpy.detector import images
        from harpy.pipeline import detector_config
        from harpy.operators.onnx_detect import OnnxConfig

        cfg = detector_config(a.detector)
        if not isinstance(cfg, OnnxConfig):
            raise HarpyError("harpy eval --images: the motion detector needs a video, not stills; give harpy or MODEL.onnx")
        try:
            classes = tuple(int(c) for c in a.classes.split(","))
        except ValueError:
            raise HarpyError(f"--classes {a.classes!r}: comma-separated integers") from None
        over = {k: v for k, v in (("pad_px", a.pad_px), ("flips", a.flips), ("score_threshold", a.score_threshold))
                if v is not None}
        det = dataclasses.replace(cfg, **over).build()
        if a.gsd == "auto":
            images.scale_for_gsd(det, (0.2,))  # the same clear refusal for a model with no working resolution
            scale = "auto"
        else:
            scale = images.scale_for_gsd(det, a.gsd) if a.gsd is not None else (a.image_scale or 1.0)
        res = images.evaluate_images([Path(d) for d in a.images], det, scale, classes)
        if a.gsd is not None:
            res["gsd_m"] = a.gsd if a.gsd == "auto" else list(a.gsd)
        res.update(over)
        res["detector"] = cfg.model
        print(json.dumps(res, indent=2, sort_keys=True) if a.json else images.render(res, Path(cfg.model).name))
        return 0
    from harpy.evaluate import evaluate, render

    if not a.dir or not a.truth:
        raise HarpyError("harpy eval: give a run folder and --truth LOG.mcap, or --images DIR")
    res = evaluate(Path(a.dir), Path(a.truth), a.start, a.end)
    if a.write:
        from harpy.report import write_eval

        write_eval(Path(a.dir), res)
    print(json.dumps(res, indent=2, sort_keys=True) if a.json else render(res))
    return 0


# -- harpy report RUN [--truth LOG]: RUN/report.html (harpy/report.py) --------------------------------
def _report_parser(sub) -> None:
    p = sub.add_parser("report", help="write RUN/report.html: the flight, data-quality flags, the FD per direction, "
                       "the plots and the accuracy",
                       description="Write one self-contained page, RUN/report.html (images inlined, nothing fetched): "
                       "the flight (position, altitude, GSD, duration), data-quality flags, the fundamental diagram per "
                       "direction with every model's parameters and 95% intervals, the time-space, speed-density, "
                       "flow-density and counts-over-time plots, and the accuracy against the truth from RUN/eval.json "
                       "(`harpy eval RUN --truth LOG --write`) or --truth.")
    p.add_argument("run", metavar="RUN", help="a `harpy run` output folder")
    p.add_argument("--truth", metavar="LOG.mcap", help="the simulated log the run came from: evaluate now for the "
                   "accuracy table (default: RUN/eval.json where it is this run's)")


def _report(a) -> int:
    from harpy.report import report

    if a.truth:
        from harpy import folders

        folders.refuse_overwrite({"report": Path(a.run) / "report.html"}, {"--truth": Path(a.truth)})
    print(report(Path(a.run), Path(a.truth) if a.truth else None))
    return 0


# -- harpy export (harpy/export.py) ------------------------------------------------------------
def _export_parser(sub) -> None:
    e = sub.add_parser("export", help="a finished run folder in the field's formats: highD, MOTChallenge, GeoJSON, "
                       "GeoParquet, CSV",
                       description="Write a finished run folder's trajectories as highD-style tracks.csv / tracksMeta.csv "
                       "/ recordingMeta.csv (metres, m/s, the road's axis), MOTChallenge txt (frames from 1, pixels), "
                       "GeoJSON or GeoParquet trajectories (one LineString per track, WGS84 lon/lat) or CSV of every "
                       "table. A file already in DIR is never overwritten.")
    e.add_argument("run", metavar="RUN", help="a finished `harpy run` folder")
    e.add_argument("-f", dest="format", required=True, choices=("highd", "mot", "geojson", "geoparquet", "csv"),
                   help="the format")
    e.add_argument("-o", dest="export_dir", required=True, metavar="DIR", help="output folder (created; not the run folder)")


def _export(a) -> int:
    from harpy.export import export

    for p in export(a.run, a.format, a.export_dir):
        print(p)
    return 0


def _demo(a) -> int:
    from harpy.demo import demo

    return demo(Path(a.out))


# ---- harpy track: the tracker on MOTChallenge files (harpy/track.py) ----
def _track_args(sub) -> None:
    t = sub.add_parser("track", help="track MOTChallenge detections (det.txt) with Harpy's tracker into a result file",
                       description="Run the tracker of `harpy run` (operators.kalman) on a MOTChallenge detection file "
                       "(frame,id,left,top,width,height,conf; frames from 1; conf in [0, 1]) and write the MOTChallenge "
                       "result (frame,id,left,top,width,height,conf,-1,-1,-1; conf 1 measured, 0 coasting).")
    t.add_argument("dets", metavar="DETS.txt")
    t.add_argument("-o", dest="out", required=True, metavar="TRACKS.txt")
    t.add_argument("--fps", type=float, required=True, help="frame rate of the detections, frames/s")
    t.add_argument("--gsd", type=float, required=True, help="ground sample distance, m/px (1 for boxes in metres)")
    t.add_argument("--image", type=_resolution, metavar="WxH", help="frame size, px: a track whose prediction leaves "
                   "the image ends there (default: no edge)")
    FLAGS["track"] = {"fps": ("--fps", Limit(1, 1000, unit="frames/s")),
                      "gsd": ("--gsd", Limit(1e-4, 10, unit="m/px", what="ground sample distance"))}


def _track(a) -> int:
    from harpy.track import read_mot, track_mot

    lines = track_mot(read_mot(a.dets), a.fps, a.gsd, a.image)
    tmp = Path(f"{a.out}.tmp")
    tmp.write_text("".join(f"{ln}\n" for ln in lines), encoding="utf-8")
    os.replace(tmp, a.out)
    print(f"{a.out}: {len(lines)} boxes of {len({ln.split(',')[1] for ln in lines})} tracks")
    return 0


# --- harpy adapt (issue #11 item 3; harpy/detector/adapt.py): the detector fine-tuned to one flight, no labels ---

def _adapt_parser(sub) -> None:
    a = sub.add_parser("adapt", help="fine-tune the detector to one flight (or stills) without labels: pseudo-labels "
                       "from the chain's own tracks, a few minutes on CPU, an ONNX file for harpy run --detector",
                       description="Adapt Harpy's detector to the user's own flight without labels: the boxes of "
                       "the tracks that moved consistently on the carriageway (interpolated through the frames "
                       "where the detector missed them) are vehicles, standing detections the road step left out "
                       "(roofs, furniture) are background, the motion detector on the stabilised hover cross-checks "
                       "the moving tracks; then a short fine-tune on CPU (one thread) from the base model. With "
                       "--images: stills, the base's detections that agree under flips and scales. Writes MODEL.onnx "
                       "(harpy run LOG --detector MODEL.onnx) with its provenance in its metadata (adapt) and in "
                       "MODEL.json. Needs the optional train extra (torch). Deterministic for a seed.")
    a.add_argument("log", nargs="?", metavar="LOG", help="the flight's MCAP log")
    a.add_argument("-o", dest="out", required=True, metavar="MODEL.onnx")
    a.add_argument("--images", nargs="+", metavar="DIR", help="adapt on stills instead of a flight (DIR or DIR/images; "
                   "labels, if any, are not read)")
    a.add_argument("--detector", help="the base model: harpy (default), harpy-real or a MODEL.onnx of harpy.detector.train")
    a.add_argument("--run", metavar="RUNDIR", help="a harpy run folder of LOG made with that detector (default: "
                   "run the chain here)")
    a.add_argument("--end", type=float, metavar="S", help="learn from the flight up to here only, s from the first frame")
    a.add_argument("--steps", type=int, default=400, help="fine-tune steps (default 400: a few minutes)")
    a.add_argument("--batch", type=int, default=16, help="crops of 256 px a step (default 16)")
    a.add_argument("--lr", type=float, default=5e-4, help="peak learning rate (default 5e-4)")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--no-motion", action="store_true", help="skip the motion detector's cross-check (a moving camera)")


FLAGS["adapt"] = {
    "steps": ("--steps", Limit(1, 100_000, kind="int", what="fine-tune steps")),
    "batch": ("--batch", Limit(1, 256, kind="int", what="crops a step")),
    "lr": ("--lr", Limit(1e-6, 0.1, what="learning rate")),
    "seed": ("--seed", Limit(0, 2 ** 31 - 1, kind="int", what="seed")),
    "end": ("--end", Limit(0.1, 1e7, optional=True, unit="s", what="end of the flight learnt from")),
}


def _adapt(a) -> int:
    from harpy.detector import adapt

    if (a.log is None) == (a.images is None):
        raise BadArgument("give a flight's LOG or --images DIR, one of them")
    if a.images and (a.run or a.end is not None or a.no_motion):
        raise BadArgument("--run, --end and --no-motion are for a flight's LOG, not --images")
    if not a.out.endswith(".onnx"):
        raise BadArgument(f"-o {a.out}: give a MODEL.onnx path")
    # an output never overwrites an input: the base model (and its card MODEL.json), the log
    from harpy.operators.onnx_detect import OnnxConfig
    from harpy.pipeline import detector_config

    base_cfg = detector_config(a.detector)
    inputs = {"the base model": Path(base_cfg.model)} if isinstance(base_cfg, OnnxConfig) else {}
    if a.log is not None:
        inputs["the log"] = Path(a.log)
    out_files = [Path(a.out), Path(a.out).with_suffix(".json")]
    for what, p in inputs.items():
        for i, o in itertools.product((p, p.with_suffix(".json")), out_files):
            if i.exists() and o.exists() and os.path.samefile(i, o):
                raise BadArgument(f"-o {a.out}: would overwrite {what} ({p}); give another path")
    say = lambda s: print(f"harpy adapt: {s}", file=sys.stderr, flush=True)  # noqa: E731
    if a.images:
        prov = adapt.adapt_images([Path(d) for d in a.images], Path(a.out), a.detector, a.steps, a.seed, a.batch, a.lr,
                                  say=say)
    else:
        prov = adapt.adapt_log(Path(a.log), Path(a.out), a.detector, Path(a.run) if a.run else None, a.end, a.steps,
                               a.seed, a.batch, a.lr, motion=not a.no_motion, say=say)
    pl_ = prov["pseudo_labels"]
    print(f"{a.out}: adapted from {prov['base']['file']} in {prov['steps']} steps (seed {prov['seed']}) on "
          f"{pl_.get('frames', pl_.get('images'))} images, {pl_['positives']} pseudo-labelled vehicles; harpy run LOG "
          f"--detector {a.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit code (module docstring). Every message is one escaped line."""
    args = _parser().parse_args(argv)
    try:
        if args.cmd in NOT_BUILT:
            print(f"harpy {args.cmd}: {NOT_BUILT[args.cmd]}", file=sys.stderr)
            return EXIT_USAGE
        check_flags(args)
        check_output("-o", getattr(args, "out", None) if args.cmd != "simulate" else None, folder=args.cmd in ("run", "demo", "batch"))
        if args.cmd == "simulate":
            check_output("OUT.mcap", args.out, folder=False)
        code = {"simulate": _simulate, "info": _info, "pack": _pack, "run": _run, "fd": _fd, "eval": _eval,
                "demo": _demo, "report": _report, "export": _export, "track": _track, "batch": _batch, "adapt": _adapt}[args.cmd](args)
        sys.stdout.flush()  # a closed pipe shows here, not in Python's flush at exit
        return code
    except BadArgument as e:
        print(f"harpy {args.cmd}: {escape(e)}", file=sys.stderr)
        return EXIT_USAGE
    except HarpyError as e:
        print(f"harpy {args.cmd}: {escape(e)}", file=sys.stderr)
        return EXIT_ERROR
    except FileNotFoundError as e:
        print(f"harpy {args.cmd}: {escape(e.filename)}: no such file", file=sys.stderr)
        return EXIT_ERROR
    except IsADirectoryError as e:
        print(f"harpy {args.cmd}: {escape(e.filename)}: a folder where a file is expected", file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:
        # the reader of our output went away (``| head``): stop quietly, and keep Python's own flush at
        # exit from complaining about the closed pipe
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_PIPE
    except KeyboardInterrupt:
        print(f"harpy {args.cmd}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
