"""``make bench``: frames per second of decode and of each stage, and peak memory, on a 1080p log.

Reference: decoding alone, measured in the same run; every stage is also given as a ratio to it.
Peak memory is the peak resident set of a fresh process running the chain up to that stage.
Also: tracking and statistics alone on synthetic detections with 100 vehicles in view, and their outputs;
and memory against the flight's length: the peak RSS of ``harpy run`` (the whole command, in a fresh
process each) on a 1-minute and a 10-minute log of the same scenario, resolution and frame rate,
and their ratio (``python -m bench.run --memory`` runs only that; the issue's bound is 1.1).
And ``harpy fd`` with every model and its bootstrap: wall clock, CPU time and peak RSS on GA400 (where
``../shared/data/fd`` has it) and on a million-row table generated from a fixed seed
(``python -m bench.run --fd`` runs only that; issue 15's bound is 10 s).

The batch row (``python -m bench.run --batch`` alone): the same four 20-second 640x360 logs run
one after the other by ``harpy run`` (a fresh process each) and by ``harpy batch --workers 2``
(a local Dask cluster), the wall-clock ratio (at most 2 on two cores) and each log's peak RSS.
The shards row (``python -m bench.run --shards`` alone): the memory row's 10-minute log by ``harpy
run`` and by ``harpy run --shards 2 --workers 2``: wall and CPU times, the speed-up, and the
differences of counts, Edie windows and FD (issue 14's bound: 0.5%; exit 1 beyond it).
The CNN's input row: CPU ms per 1080p frame of the input as the detector builds it (into a reused
buffer), as it was built before (a canvas and fresh planes; the same bytes, checked), and of the
network alone. The decode-ahead row (``python -m bench.run --ahead`` alone): the bench log's ``harpy
run`` with ``--decode-ahead 0`` and 2 alternated, wall and CPU time, and whether the bytes are the same.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CACHE = Path(__file__).resolve().parent / ".cache"
LOG = CACHE / "bench-1080p.mcap"
STAGES = ["decode", "telemetry", "stabilise", "detect", "kalman", "gsd_speed", "window_stats"]


def make_log() -> Path:
    if not LOG.exists():
        from harpy.sim.simulate import SimConfig, simulate

        CACHE.mkdir(exist_ok=True)
        print(f"simulating {LOG.name} (1920x1080, 30 fps, 20 s) ...", file=sys.stderr, flush=True)
        simulate(LOG, SimConfig(scenario="highway", duration_s=20.0, seed=11, fps=30.0, width=1920, height=1080),
                 progress=False)
    return LOG


# memory against length: the same flight simulated for 1 and 10 minutes (640x360, 10 fps)
MEMORY_LOGS = {60: CACHE / "memory-highway-640x360-10fps-60s.mcap", 600: CACHE / "memory-highway-640x360-10fps-600s.mcap"}
MEMORY_BOUND = 1.1  # issue 10: a 10-minute log's peak within 10% of a 1-minute log's


def make_memory_logs() -> dict[int, Path]:
    """The two logs of the memory row, simulated once into bench/.cache (the 10-minute one takes
    a few minutes)."""
    from harpy.sim.simulate import SimConfig, simulate

    for seconds, path in MEMORY_LOGS.items():
        if not path.exists():
            CACHE.mkdir(exist_ok=True)
            print(f"simulating {path.name} (640x360, 10 fps, {seconds} s) ...", file=sys.stderr, flush=True)
            simulate(path, SimConfig(scenario="highway", duration_s=float(seconds), seed=0, fps=10.0, width=640,
                                     height=360), progress=False)
    return MEMORY_LOGS


def run_peak_rss_mb(log: Path, out_dir: Path) -> tuple[float, float]:
    """Peak RSS (MB) and wall time (s) of ``harpy run LOG -o OUT`` in a fresh process: the
    child's own ``ru_maxrss`` (``os.wait4``: this child alone, not the largest of all children).

    Call it from a small process: the child's ``ru_maxrss`` includes the RSS of its parent at the
    fork (``make bench`` runs this row as ``python -m bench.run --memory`` for that reason)."""
    t = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "harpy.cli", "run", str(log), "-o", str(out_dir)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = p.stderr.read()
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise RuntimeError(f"harpy run {log} failed ({p.returncode}): {err.decode(errors='replace').strip()}")
    return usage.ru_maxrss / 1024, time.perf_counter() - t


def memory_vs_length() -> float:
    """Print the peak RSS of ``harpy run`` on the 1- and 10-minute logs and their ratio; returns it."""
    logs = make_memory_logs()
    peaks = {}
    with tempfile.TemporaryDirectory(prefix="harpy-bench-") as tmp:
        for seconds, log in logs.items():
            peaks[seconds] = run_peak_rss_mb(log, Path(tmp) / f"run{seconds}")
    ratio = peaks[600][0] / peaks[60][0]
    print(f"\nmemory against length: harpy run on {logs[60].name} / {logs[600].name} (highway, 640x360, 10 fps)")
    for seconds, (mb, wall) in peaks.items():
        print(f"  {seconds // 60:>2} min log: peak RSS {mb:6.0f} MB  ({wall:.0f} s)")
    print(f"  ratio 10 min / 1 min: {ratio:.3f}  ({'within' if ratio <= MEMORY_BOUND else 'OVER'} the bound "
          f"{MEMORY_BOUND})")
    return ratio


# ../shared beside the clone, or $HARPY_SHARED (as in tests/conftest.py)
GA400 = Path(os.environ.get("HARPY_SHARED") or Path(__file__).resolve().parent.parent.parent / "shared") / "data" / "fd" / \
    "ga400" / "GA400.txt"
FD_TABLE = CACHE / "fd-1m-rows-seed0.csv"
FD_BOUND_S = 10.0  # issue 15: a million rows, every model and the bootstrap, in at most 10 s


def make_fd_table(path: Path = FD_TABLE, n: int = 1_000_000, seed: int = 0) -> Path:
    """A million rows of flow, density and speed from an S3 road (vf 110 km/h, kc 30 veh/km, m 3)
    with noise, in 1,000 days of 1,000 rows; 85% of the rows free-flowing, as on a real freeway.
    The same bytes on every machine (a fixed seed, fixed decimals)."""
    if path.exists():
        return path
    import polars as pl

    rng = np.random.default_rng(seed)
    n_free = int(n * 0.85)
    k = np.concatenate([rng.uniform(2, 25, n_free), rng.uniform(25, 140, n - n_free)])
    rng.shuffle(k)
    v = np.maximum(110.0 / (1 + (k / 30.0) ** 3) ** (2 / 3) + rng.normal(0, 4, n), 1.0)
    q = k * v * rng.normal(1, 0.03, n)
    CACHE.mkdir(exist_ok=True)
    tmp = path.with_suffix(".partial")
    pl.DataFrame({"day": np.arange(n) // 1000, "flow": np.round(q, 1), "density": np.round(k, 3),
                  "speed": np.round(v, 2)}).write_csv(tmp)
    tmp.replace(path)
    return path


def _child_usage(argv: list[str]) -> tuple[float, float, float]:
    """(wall s, CPU s, peak RSS MB) of a command in a fresh process (``os.wait4``: that child alone)."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = p.stderr.read()
    _, status, usage = os.wait4(p.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(argv)} failed: {err.decode(errors='replace').strip()}")
    return time.perf_counter() - t, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def fd_rows() -> bool:
    """Print ``harpy fd``'s wall clock, CPU time and peak RSS (every model, 100 resamples, --json)
    on GA400 and on the million-row table; True where the million rows took at most FD_BOUND_S of CPU."""
    from harpy.fd import MODELS

    harpy = [sys.executable, "-m", "harpy.cli", "fd"]
    rows = []
    if GA400.exists():
        rows.append(("GA400 (44,787 rows)", harpy + [str(GA400), "--flow", "1", "--density", "2", "--speed", "3",
                                                    "--json"]))
    else:
        print(f"harpy fd on GA400: skipped, {GA400} is absent")
    table = make_fd_table()
    rows.append(("1,000,000 rows (seed 0)", harpy + [str(table), "--flow", "flow", "--density", "density", "--speed",
                                                   "speed", "--block", "day", "--json"]))
    print(f"\nharpy fd, all {len(MODELS)} models, 100 bootstrap resamples, --json (start-up and reading included)")
    print(f"  {'table':<26} {'wall s':>7} {'CPU s':>7} {'peak RSS MB':>12}")
    ok = True
    for name, argv in rows:
        wall, cpu, mb = _child_usage(argv)
        print(f"  {name:<26} {wall:7.1f} {cpu:7.1f} {mb:12.0f}")
        if name.startswith("1,000,000"):
            ok = cpu <= FD_BOUND_S
    print(f"  a million rows: {'within' if ok else 'OVER'} the bound of {FD_BOUND_S:g} s of CPU (wall clock is longer "
          "where other work shares the cores)")
    return ok


# the batch row: four short flights of the same scenario, different seeds
BATCH_LOGS = [CACHE / "batch" / f"batch-{seed}.mcap" for seed in (21, 22, 23, 24)]


def batch_row() -> float:
    """Print the four logs' wall time sequentially (``harpy run`` each, a fresh process) and in a
    batch on 2 workers, their ratio, and each log's peak RSS both ways; returns the ratio."""
    from harpy import batch
    from harpy.pipeline import load_config
    from harpy.sim.simulate import SimConfig, simulate

    for p in BATCH_LOGS:
        if not p.exists():
            p.parent.mkdir(parents=True, exist_ok=True)
            print(f"simulating {p.name} (640x360, 10 fps, 20 s) ...", file=sys.stderr, flush=True)
            simulate(p, SimConfig(scenario="highway", duration_s=20.0, seed=int(p.stem.split("-")[1]), fps=10.0,
                                  width=640, height=360), progress=False)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="harpy-bench-batch-") as tmp:
        seq = {}
        t = time.perf_counter()
        for p in BATCH_LOGS:
            seq[p.stem] = run_peak_rss_mb(p, Path(tmp) / "seq" / p.stem)
        seq_s = time.perf_counter() - t
        t = time.perf_counter()
        rows, fps = batch.run_batch(batch.find_logs([str(p) for p in BATCH_LOGS], Path(tmp) / "b"), Path(tmp) / "b",
                                    load_config(None), workers=2, progress=False)
        batch.write_tables(Path(tmp) / "b", rows)
        par_s = time.perf_counter() - t
        same = all((Path(tmp) / "seq" / r["name"] / f).read_bytes() == (Path(tmp) / "b" / r["name"] / f).read_bytes()
                   for r in rows for f in ("tracks.parquet", "windows.parquet", "harpy.mcap"))
    frames = sum(r["frames"] for r in rows)
    print(f"\nbatch: {len(BATCH_LOGS)} logs (highway, 640x360, 10 fps, 20 s; {frames} frames), sequential "
          f"`harpy run` against `harpy batch --workers 2` (load average {load0:.1f} at the start, "
          f"{os.getloadavg()[0]:.1f} at the end)")
    print(f"{'log':<12} {'sequential s':>13} {'peak RSS MB':>12} {'batch s':>8} {'peak RSS MB':>12}")
    for r in rows:
        rss, wall = seq[r["name"]]
        print(f"{r['name']:<12} {wall:13.1f} {rss:12.0f} {r['wall_s']:8.1f} {r['peak_rss_mb'] or float('nan'):12.0f}")
    ratio = seq_s / par_s
    print(f"{'whole':<12} {seq_s:13.1f} {'':>12} {par_s:8.1f}   speed-up {ratio:.2f}x (ceiling 2x on two cores); "
          f"{frames / seq_s:.1f} against {frames / par_s:.1f} frames/s; outputs identical: {same}")
    return ratio


SHARDS_BOUND = 0.005  # issue 14: the sharded run's counts, windows and FD within 0.5% of the sequential run's


def shards_row(shards: int = 2, workers: int = 2) -> bool:
    """Print the 10-minute log's ``harpy run`` against ``harpy run --shards`` (wall time, speed-up) and
    the differences of counts, windows and FD; True when every one is within :data:`SHARDS_BOUND`."""
    log = make_memory_logs()[600]
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="harpy-bench-shards-") as tmp:
        walls, cpus = {}, {}
        for name, extra in (("sequential", []), ("sharded", ["--shards", str(shards), "--workers", str(workers)])):
            t = time.perf_counter()
            p = subprocess.Popen([sys.executable, "-m", "harpy.cli", "run", str(log), "-o", str(Path(tmp) / name), *extra],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            err = p.stderr.read()
            _, status, usage = os.wait4(p.pid, 0)  # CPU of the command and of the workers it waited for
            walls[name] = time.perf_counter() - t
            cpus[name] = usage.ru_utime + usage.ru_stime
            if os.waitstatus_to_exitcode(status) != 0:
                raise RuntimeError(f"harpy run {' '.join(extra)} failed: {err.decode(errors='replace').strip()[-2000:]}")
        from harpy.shards import figures

        figs = figures(Path(tmp) / "sequential", Path(tmp) / "sharded")
        rec = json.loads((Path(tmp) / "sharded" / "run.json").read_text())["shards"]
    print(f"\nshards: harpy run on {log.name} (highway, 640x360, 10 fps, 600 s) against harpy run --shards {shards} "
          f"--workers {workers} (seams at {', '.join(f'{s:g}' for s in rec['seams_s'])} s, warm-up {rec['warmup_s']:g} s, "
          f"tracks joined {rec['joined_at_seams']}; load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end)")
    speed = walls["sequential"] / walls["sharded"]
    print(f"  wall time: sequential {walls['sequential']:.1f} s, sharded {walls['sharded']:.1f} s, speed-up {speed:.2f}x "
          f"(ceiling {workers}x on {workers} workers)")
    print(f"  CPU time (user + sys, the workers included): sequential {cpus['sequential']:.1f} s, sharded "
          f"{cpus['sharded']:.1f} s ({cpus['sharded'] / cpus['sequential']:.2f}x; the sequential CNN runs on the cores' "
          f"threads, each worker's on its share)")
    ok = True
    print(f"  {'figure':<32} {'sequential':>12} {'sharded':>12} {'difference':>11}")
    for k, (a, b) in figs.items():
        rel = abs(b - a) / abs(a) if a else (0.0 if b == a else float("inf"))
        ok &= rel <= SHARDS_BOUND
        print(f"  {k:<32} {a:12.3f} {b:12.3f} {100 * rel:10.2f}%")
    print(f"  every figure within {100 * SHARDS_BOUND:.1f}%: {ok}")
    return ok


def _truth_detector():
    """A stand-in for the CNN that costs nothing: each frame's visible truth boxes as its detections."""
    from harpy.evaluate import load_truth
    from harpy.schemas.messages import Detections

    truth = load_truth(LOG)

    def detect(gf):
        tf, ctx = truth[gf.ctx.t_ns], gf.ctx
        box = tf.box_px[tf.visible >= 0.5]
        return [gf, Detections(ctx=ctx, xyxy=box, xyxy_ref=ctx.boxes_to_ref(box), score=np.ones(len(box)),
                               cls=np.zeros(len(box)))]
    return detect


def _timed_chain(upto: str, truth_boxes: bool = False):
    """The pipeline's chain cut after ``upto``, each step timed; with ``truth_boxes`` the detector is
    the truth's boxes (what the chain costs without the CNN sharing the caches and cores)."""
    from harpy.pipeline import RunConfig, chain
    from harpy.streams.reader import LogReader
    from harpy.streams.runtime import Step

    cfg = RunConfig(fd=False)
    reader = LogReader(LOG)
    steps = chain(cfg, None)
    names = [s.name for s in steps]
    steps = steps[: names.index(upto) + 1] if upto != "decode" else []
    if truth_boxes:
        steps = [Step("detect", s.accepts, fn=_truth_detector()) if s.name == "detect" else s for s in steps]
    times = {s.name: 0.0 for s in steps}

    class Timed:
        def __init__(self, name, inner):
            self.name, self.inner = name, inner

        def on_item(self, item):
            t = time.perf_counter()
            out = self.inner.on_item(item)
            times[self.name] += time.perf_counter() - t
            return out

        def on_eof(self):
            return self.inner.on_eof()

        def snapshot(self):
            return self.inner.snapshot()

    return reader, steps, times, Timed


def stage_process(upto: str, truth_boxes: bool = False) -> dict:
    """One chain in this process: wall time, time per step, and the decoder's own time in this run
    (``decode_s``: the reference the steps are compared with, slowed by the same neighbours)."""
    from harpy.streams import video
    from harpy.streams.runtime import Runtime

    decode = [0.0]
    pictures = video.VideoDecoder.pictures

    def timed_pictures(self, data, t_ns):
        t = time.perf_counter()
        out = pictures(self, data, t_ns)
        decode[0] += time.perf_counter() - t
        return out
    video.VideoDecoder.pictures = timed_pictures
    reader, steps, times, Timed = _timed_chain(upto, truth_boxes)
    rt = Runtime(steps, lambda item: None)
    rt._logic = [Timed(s.name, lg) if lg is not None else None for s, lg in zip(steps, rt._logic)]
    for i, s in enumerate(steps):
        if s.fn is not None:
            fn = s.fn

            def wrapped(item, fn=fn, name=s.name):
                t = time.perf_counter()
                out = fn(item)
                times[name] += time.perf_counter() - t
                return out
            object.__setattr__(s, "fn", wrapped)
    t = time.perf_counter()
    rt.run(reader)
    wall = time.perf_counter() - t
    video.VideoDecoder.pictures = pictures
    return {"frames": rt.frames, "wall_s": wall, "step_s": times, "decode_s": decode[0], "peak_rss_mb": peak_rss_mb()}


def peak_rss_mb() -> float:
    """This process's peak resident set (VmHWM: per address space, so not inherited from the parent)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def tracking_only(n_vehicles: int = 100, n_frames: int = 600) -> tuple[float, float]:
    """ms per frame of kalman + gsd_speed + window_stats with n_vehicles in view (synthetic
    detections), and of the outputs of the same frames (rows, JSON, Foxglove annotations)."""
    from harpy.outputs import TrackOutputs, detection_outputs
    from harpy.operators import gsd_speed, kalman, window_stats
    from harpy.schemas.messages import Detections, FrameContext, Tracks

    rng = np.random.default_rng(0)
    lanes = np.arange(n_vehicles) % 6
    y = (lanes - 2.5) * 3.6
    d = np.where(lanes < 3, 1, -1)
    # evenly spaced in each lane (about 12 m apart for 100 vehicles), one speed per lane: no two overlap
    slot = np.arange(n_vehicles) // 6
    per_lane = -(-n_vehicles // 6)
    x0 = -100 + (slot + 0.5) * 200 / per_lane + rng.uniform(-2, 2, n_vehicles)
    v = rng.uniform(15, 35, 6)[lanes] * d
    k = kalman.Config().build(None)
    g = gsd_speed.Config().build(None)
    w = window_stats.Config(x_range_m=(-100.0, 100.0), cell_m=50.0).build(None)
    o = TrackOutputs().build(None)
    A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    total = outputs = 0.0
    for f in range(n_frames):
        t = f / 30
        x = (x0 + v * t + 100) % 200 - 100
        ctx = FrameContext(t_ns=int(t * 1e9), index=f, width=1920, height=1080, altitude_m=150, gsd_m=0.11, fx=1364,
                           fy=1364, cx=960, cy=540, A_ref=A, gsd_ref_m=0.11)
        ref = ctx.ground_to_ref(np.stack([x, y], 1))
        half = np.array([4.5, 1.8]) / 0.11 / 2
        box = np.concatenate([ref - half, ref + half], 1)
        det = Detections(ctx=ctx, xyxy=box, xyxy_ref=box, score=np.ones(n_vehicles), cls=np.zeros(n_vehicles))
        s = time.perf_counter()
        done = []
        for item in k.on_item(det)[1:]:
            for out in g.on_item(item):
                if hasattr(out, "info"):
                    w.on_item(out)
                else:
                    done.append(out)
        total += time.perf_counter() - s
        s = time.perf_counter()
        detection_outputs(det)
        for tr in done:
            assert isinstance(tr, Tracks)
            o.on_item(tr)
        outputs += time.perf_counter() - s
    return total / n_frames * 1000, outputs / n_frames * 1000


def detector_speed(seconds: float = 2.0) -> list[tuple[str, float, int]]:
    """(variant, ms per 1080p frame, boxes per frame) of our CNN over the first ``seconds`` of the bench
    log: the whole frame at its working ground resolution (the default), at the frame's own
    resolution, sliced into overlapping tiles, with a margin round the frame or every tile
    (``pad_px``), and with test-time flips."""
    from harpy.pipeline import DEFAULT_MODEL
    from harpy.operators.onnx_detect import OnnxConfig
    from harpy.schemas import topics
    from harpy.schemas.messages import GeoFrame
    from harpy.streams.runtime import Runtime, Step

    # the frames with their ground resolution, as the pipeline's telemetry step gives them
    reader, steps, _, _ = _timed_chain("telemetry")
    frames = []
    steps.append(Step("collect", (GeoFrame,), fn=lambda gf: (frames.append(gf), [])[1]))
    first_frame = next(iter(reader.messages(topics={topics.VIDEO}))).log_time
    Runtime(steps, lambda item: None).run(reader, end_ns=first_frame + int(seconds * 1e9))
    out = []
    for name, cfg, native in (
            ("whole frame, resampled to 0.2 m/px", OnnxConfig(model=str(DEFAULT_MODEL)), False),
            ("whole frame, native resolution", OnnxConfig(model=str(DEFAULT_MODEL)), True),
            ("sliced: 640 px tiles, 20% overlap, native", OnnxConfig(model=str(DEFAULT_MODEL), tile_px=640), True),
            ("sliced: 640 px tiles, 20% overlap, resampled", OnnxConfig(model=str(DEFAULT_MODEL), tile_px=640), False),
            ("whole frame, resampled, 32 px margin", OnnxConfig(model=str(DEFAULT_MODEL), pad_px=32), False),
            ("sliced, resampled, 32 px margin a tile",
             OnnxConfig(model=str(DEFAULT_MODEL), tile_px=640, pad_px=32), False),
            ("whole frame, resampled, flips h + v (4 passes)", OnnxConfig(model=str(DEFAULT_MODEL), flips="hv"), False)):
        det = cfg.build()
        scale = (lambda gf: 1.0) if native else (lambda gf: det.scale_for(gf.ctx.gsd_m))
        det.detect(frames[0].frame.image, scale(frames[0]))  # warm-up
        t = time.perf_counter()
        nb = 0
        for gf in frames:
            nb += len(det.detect(gf.frame.image, scale(gf))[0])
        out.append((name, (time.perf_counter() - t) / len(frames) * 1000, nb // len(frames)))
    return out


def input_speed(seconds: float = 2.0) -> dict:
    """CPU ms per 1080p frame of the CNN's input (resampled to the working ground resolution, planes
    scaled to [0, 1]) as the detector builds it (straight into its reused buffer) and as it did
    before (an OpenCV canvas, then fresh planes: the same bytes, checked here), and of the network
    alone (``session.run``) on it; CPU time (user + sys of this process), so neighbours count less."""
    import cv2

    from harpy.pipeline import DEFAULT_MODEL
    from harpy.operators.onnx_detect import OnnxConfig
    from harpy.schemas import topics
    from harpy.schemas.messages import GeoFrame
    from harpy.streams.runtime import Runtime, Step

    reader, steps, _, _ = _timed_chain("telemetry")
    frames = []
    steps.append(Step("collect", (GeoFrame,), fn=lambda gf: (frames.append(gf), [])[1]))
    first_frame = next(iter(reader.messages(topics={topics.VIDEO}))).log_time
    Runtime(steps, lambda item: None).run(reader, end_ns=first_frame + int(seconds * 1e9))
    det = OnnxConfig(model=str(DEFAULT_MODEL)).build()

    def canvas(img, scale):  # the path before the reused buffer
        nw, nh = int(round(img.shape[1] * scale)), int(round(img.shape[0] * scale))
        pw, ph = -(-nw // det.stride) * det.stride, -(-nh // det.stride) * det.stride
        src = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
        return det._planar_rgb(det._canvas(src, 0, 0, ph, pw))

    work = [(gf.frame.image, det.scale_for(gf.ctx.gsd_m)) for gf in frames]
    same = all(det._letterbox(img, s)[0].tobytes() == canvas(img, s).tobytes() for img, s in work)
    out = {"frames": len(work), "identical": same}
    for name, fn in (("input, reused buffer", lambda img, s: det._letterbox(img, s)),
                     ("input, canvas + fresh planes (before)", canvas),
                     ("network (session.run)", lambda img, s, x=det._letterbox(*work[0])[0].copy():
                      det.sess.run(None, {det.input_name: x}))):
        fn(*work[0])
        t = time.process_time()
        for img, s in work:
            fn(img, s)
        out[name] = (time.process_time() - t) / len(work) * 1000
    return out


def ahead_row(rounds: int = 2) -> bool:
    """``harpy run`` of the bench log with ``--decode-ahead 0`` (decode in line, the default) and 2,
    alternated ``rounds`` times in fresh processes: wall and CPU time, the ratio, and whether the
    output folders are the same bytes (run.json and every file it lists). ``python -m bench.run --ahead``."""
    log = make_log()
    runs = {0: [], 2: []}
    digests = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for ahead in (0, 2):
                out = Path(tmp) / f"a{ahead}"
                wall, cpu, mb = _child_usage([sys.executable, "-m", "harpy.cli", "run", str(log), "-o", str(out),
                                              "--decode-ahead", str(ahead)])
                runs[ahead].append((wall, cpu, mb, os.getloadavg()[0]))
                digests[ahead] = {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}
                frames = json.loads(digests[ahead]["run.json"])["frames"]
                shutil.rmtree(out)
    same = digests[0] == digests[2]
    print(f"\nharpy run of {log.name} ({frames} frames), decode in line (--decode-ahead 0, the default) against 2 "
          f"frames ahead, alternated {rounds} times")
    print(f"  {'decode':<10} {'wall s':>7} {'CPU s':>7} {'peak RSS MB':>12} {'load':>5}")
    for ahead, rs in runs.items():
        for wall, cpu, mb, load in rs:
            print(f"  {'in line' if ahead == 0 else f'{ahead} ahead':<10} {wall:7.1f} {cpu:7.1f} {mb:12.0f} {load:5.1f}")
    ratio = sum(r[0] for r in runs[0]) / sum(r[0] for r in runs[2])
    print(f"  wall in line / ahead: {ratio:.2f}x (the load average beside it: other processes share the cores); "
          f"the same output bytes: {same}")
    return same


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--stage":
        print(json.dumps(stage_process(sys.argv[2], truth_boxes="--truth-boxes" in sys.argv)))
        return 0
    if sys.argv[1:] == ["--memory"]:
        return 0 if memory_vs_length() <= MEMORY_BOUND else 1
    if sys.argv[1:] == ["--fd"]:
        return 0 if fd_rows() else 1
    if sys.argv[1:] == ["--shards"]:
        return 0 if shards_row() else 1
    if sys.argv[1:] == ["--ahead"]:
        return 0 if ahead_row() else 1
    if sys.argv[1:] == ["--batch"]:
        batch_row()
        return 0
    make_log()
    results = {}
    for stage in ("decode", "stabilise", "detect", "window_stats", "window_stats --truth-boxes"):
        r = subprocess.run([sys.executable, "-m", "bench.run", "--stage", *stage.split()], capture_output=True, text=True,
                           check=True)
        results[stage] = json.loads(r.stdout.strip().splitlines()[-1])
    dec = results["decode"]
    full = results["window_stats"]
    n = full["frames"]
    dec_fps = dec["frames"] / dec["wall_s"]
    print(f"bench log: {LOG.name}, 1920x1080, {n} frames (make bench)")
    print(f"{'stage':<22} {'frames/s':>10} {'ms/frame':>9} {'x decode':>9} {'peak RSS MB':>12}")
    print(f"{'decode (reference)':<22} {dec_fps:10.1f} {1000 / dec_fps:9.2f} {1.0:9.2f} {dec['peak_rss_mb']:12.0f}")
    rss = {"telemetry": results["stabilise"]["peak_rss_mb"], "stabilise": results["stabilise"]["peak_rss_mb"],
           "detect": results["detect"]["peak_rss_mb"], "kalman": full["peak_rss_mb"], "detection_outputs": full["peak_rss_mb"],
           "gsd_speed": full["peak_rss_mb"], "track_outputs": full["peak_rss_mb"], "window_stats": full["peak_rss_mb"]}
    for name, sec in full["step_s"].items():
        ms = sec / n * 1000
        print(f"{name:<22} {1000 / ms if ms else float('inf'):10.1f} {ms:9.2f} {ms / (1000 / dec_fps):9.2f} {rss[name]:12.0f}")
    chain_ms = sum(full["step_s"].values()) / n * 1000
    no_det = chain_ms - full["step_s"]["detect"] / n * 1000
    print(f"{'whole chain + decode':<22} {n / full['wall_s']:10.1f} {full['wall_s'] / n * 1000:9.2f} "
          f"{full['wall_s'] / n * 1000 / (1000 / dec_fps):9.2f} {full['peak_rss_mb']:12.0f}")
    print(f"{'chain without detect':<22} {1000 / no_det:10.1f} {no_det:9.2f} {no_det / (1000 / dec_fps):9.2f}")
    outs = sum(full["step_s"][k] for k in ("detection_outputs", "track_outputs")) / n * 1000
    ops = no_det - outs
    print(f"{'  of it, operators':<22} {1000 / ops:10.1f} {ops:9.2f} {ops / (1000 / dec_fps):9.2f}   "
          "(telemetry, stabilise, kalman, gsd_speed, window_stats)")
    print(f"{'  of it, outputs':<22} {1000 / outs:10.1f} {outs:9.2f} {outs / (1000 / dec_fps):9.2f}   "
          "(rows, JSON and Foxglove annotations)")
    in_run = full["decode_s"] / n * 1000
    print(f"{'  decode in this run':<22} {1000 / in_run:10.1f} {in_run:9.2f} {in_run / (1000 / dec_fps):9.2f}   "
          f"(beside the CNN; the chain without detect is {no_det / in_run:.2f}x of it)")
    tb = results["window_stats --truth-boxes"]
    tb_ms = (sum(tb["step_s"].values()) - tb["step_s"]["detect"]) / tb["frames"] * 1000
    print(f"{'the same, truth boxes':<22} {1000 / tb_ms:10.1f} {tb_ms:9.2f} {tb_ms / (1000 / dec_fps):9.2f}   "
          "(the truth's boxes for the CNN's: the chain without the CNN beside it)")
    print("  " + ", ".join(f"{k} {v / tb['frames'] * 1000:.2f}" for k, v in tb["step_s"].items() if k != "detect") + " ms")
    ms, out_ms = tracking_only()
    print(f"with 100 vehicles in view: tracking + statistics (kalman, gsd_speed, window_stats) {ms:.2f} ms/frame, "
          f"their outputs {out_ms:.2f} ms/frame")
    print(f"\n{'CNN detector (models/harpy-vehicles.onnx) on 1080p frames':<48} {'frames/s':>9} {'ms/frame':>9} {'boxes':>6}")
    for name, ms, nb in detector_speed():
        print(f"{name:<48} {1000 / ms:9.1f} {ms:9.2f} {nb:6d}")
    inp = input_speed()
    print(f"\nthe CNN's input and network, CPU ms per 1080p frame (user + sys; {inp['frames']} frames), "
          f"the two inputs the same bytes: {inp['identical']}")
    for k, v in inp.items():
        if k not in ("frames", "identical"):
            print(f"  {k:<46} {v:9.2f}")
    sys.stdout.flush()
    # from a fresh, small process: on Linux a child's ru_maxrss starts at the RSS of the process that
    # forked it (the mm it copied), and this one holds the CNN by now (910 MB for both logs, measured)
    code = subprocess.run([sys.executable, "-m", "bench.run", "--memory"]).returncode
    code = subprocess.run([sys.executable, "-m", "bench.run", "--fd"]).returncode or code
    code = subprocess.run([sys.executable, "-m", "bench.run", "--ahead"]).returncode or code
    code = subprocess.run([sys.executable, "-m", "bench.run", "--batch"]).returncode or code
    return subprocess.run([sys.executable, "-m", "bench.run", "--shards"]).returncode or code


if __name__ == "__main__":
    sys.exit(main())
