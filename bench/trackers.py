"""``python -m bench.trackers``: Harpy's tracker beside its peers on the same detections.

The detections are made from the simulator's truth (``/truth/vehicles`` of a ``harpy simulate``
log, :mod:`schemas.truth`): each vehicle is missed with a probability that grows with its
occlusion (``MISS_BASE + MISS_HIDDEN * (1 - visible)``, never found under ``MIN_VISIBLE``), its
box is moved and resized by Gaussian noise (``CENTRE_SIGMA`` / ``SIZE_SIGMA`` of its size), its
score falls with occlusion, and about ``FALSE_PER_FRAME`` false boxes a frame are added (half
anywhere, half beside a vehicle, where clutter grabs tracks), all from one seeded generator.
Every tracker gets the same boxes; only its ``update()`` is timed, in wall seconds and in CPU
seconds of the process that runs it alone (``time.process_time``: every thread of that process,
which does nothing else meanwhile; on a shared machine the wall time moves with the load, the CPU
time far less); one run. The peers
(:data:`PEERS`) are pip-installed into their own environments under ``bench/.cache/peer-*``
(:data:`ENVS`; never runtime dependencies) and run there by :mod:`bench._peers`.

Scoring is TrackEval's (HOTA, CLEAR's MOTA and ID switches, Identity's IDF1) with the rules of
``harpy eval``: the truth is every vehicle at least half visible; a track box matched (IoU >= 0.3)
to a vehicle less visible is ignored, not false.

    python -m bench.trackers                    # the default recording (recordings/highway.mcap)
    python -m bench.trackers --log u.mcap       # any simulated log, e.g. the urban one of issue #11
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from harpy.operators.associate import iou_batch

ROOT = Path(__file__).resolve().parent
CACHE = ROOT / ".cache"
#: each peer's environment under bench/.cache (their pins conflict: trackers 2.6 and norfair 2.3 want
#: different supervision/numpy ranges, and supervision dropped its ByteTrack after 0.29) and its pip pins
ENVS = {"trackers": ["trackers==2.6.1"], "supervision": ["supervision==0.29.0"], "norfair": ["norfair==2.3.0"],
        "sort": ["sort-tracker-py==1.0.2", "filterpy==1.4.5"]}
PEERS = {"trackers_sort": "trackers", "trackers_bytetrack": "trackers", "sv_bytetrack": "supervision",
         "norfair": "norfair", "sort": "sort"}

MIN_VISIBLE = 0.2      # a vehicle less visible than this is never detected
MISS_BASE = 0.05       # miss probability of a fully visible vehicle
MISS_HIDDEN = 0.8      # added miss probability per unit of occlusion
CENTRE_SIGMA = 0.05    # centre noise, share of the box size
SIZE_SIGMA = 0.05      # size noise, share of the box size
FALSE_PER_FRAME = 3.0  # mean false boxes a frame (Poisson)
VISIBLE = 0.5          # the truth scored: vehicles at least this visible (as harpy eval)


def make_detections(truth: list, wh: tuple[int, int], seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per truth frame: (xyxy (N, 4), score (N,)) as a detector with misses, noise and clutter would give."""
    rng = np.random.default_rng(seed)
    W, H = wh
    sizes = np.concatenate([tf.box_px[:, 2:] - tf.box_px[:, :2] for tf in truth if len(tf)] or [np.array([[40.0, 20.0]])])
    out = []
    for tf in truth:
        b = tf.box_px
        n = len(b)
        p_miss = np.where(tf.visible < MIN_VISIBLE, 1.0, MISS_BASE + MISS_HIDDEN * (1 - tf.visible))
        found = rng.random(n) >= p_miss
        c = 0.5 * (b[:, :2] + b[:, 2:])
        s = b[:, 2:] - b[:, :2]
        c = c + rng.normal(0, CENTRE_SIGMA, (n, 2)) * s
        s = s * np.exp(rng.normal(0, SIZE_SIGMA, (n, 2)))
        score = np.clip(0.45 + 0.5 * tf.visible + rng.normal(0, 0.08, n), 0.05, 1.0)
        boxes, scores = [np.concatenate([c - s / 2, c + s / 2], 1)[found]], [score[found]]
        k = rng.poisson(FALSE_PER_FRAME)
        if k:
            fs = sizes[rng.integers(0, len(sizes), k)] * rng.uniform(0.6, 1.2, (k, 1))
            fc = rng.uniform((0, 0), (W, H), (k, 2))
            near = rng.random(k) < 0.5
            if n and near.any():  # beside a vehicle: 1 to 2.5 box lengths off, any side
                j = rng.integers(0, n, int(near.sum()))
                ang = rng.uniform(0, 2 * np.pi, len(j))
                r = rng.uniform(1.0, 2.5, len(j)) * np.max(b[j, 2:] - b[j, :2], 1)
                fc[near] = 0.5 * (b[j, :2] + b[j, 2:]) + np.stack([np.cos(ang), np.sin(ang)], 1) * r[:, None]
            boxes.append(np.concatenate([fc - fs / 2, fc + fs / 2], 1))
            scores.append(rng.uniform(0.1, 0.6, k))
        bx = np.concatenate(boxes)
        bx[:, [0, 2]] = bx[:, [0, 2]].clip(0, W)
        bx[:, [1, 3]] = bx[:, [1, 3]].clip(0, H)
        keep = (bx[:, 2] - bx[:, 0] > 2) & (bx[:, 3] - bx[:, 1] > 2)
        out.append((bx[keep], np.concatenate(scores)[keep]))
    return out


def run_harpy(dets, fps: float, gsd_m: float, wh, config=None) -> tuple[list[np.ndarray], float, float, dict]:
    """Harpy's tracker (:class:`harpy.track.Tracker`, the code of ``harpy run``): per frame rows
    (id, x0, y0, x1, y1), the wall seconds and the CPU seconds (this process's, all its threads)
    spent in update(), and the count of coasting boxes."""
    from harpy.track import Tracker

    trk = Tracker(gsd_m, wh, config)
    res, spent, cpu, coasting = [], 0.0, 0.0, 0
    for k, (b, s) in enumerate(dets):
        t0, c0 = time.perf_counter(), time.process_time()
        out = trk.update(b, s, t_ns=int(round(k * 1e9 / fps)))
        cpu += time.process_time() - c0
        spent += time.perf_counter() - t0
        coasting += int(out.coasting.sum())
        res.append(np.concatenate([out.id[:, None].astype(float), out.xyxy], 1))
    return res, spent, cpu, {"coasting_boxes": coasting}


def ensure_env(env: str) -> Path:
    """The python of peer environment ``env`` (made once: a venv and pip install of its :data:`ENVS` pins)."""
    root = CACHE / f"peer-{env}"
    py = root / "bin" / "python"
    stamp = root / ".installed"
    if not stamp.exists() or stamp.read_text() != "\n".join(ENVS[env]):
        subprocess.run([sys.executable, "-m", "venv", str(root)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", *ENVS[env]], check=True)
        stamp.write_text("\n".join(ENVS[env]))
    return py


def run_peers(dets, fps: float, names: list[str]) -> dict[str, tuple[list[np.ndarray], float, float]]:
    """Each peer of ``names`` in the peers' environment (:mod:`bench._peers`) on the same boxes."""
    work = CACHE / "trackers" / "io"
    work.mkdir(parents=True, exist_ok=True)
    np.savez(work / "dets.npz", **{f"b{k}": b for k, (b, _) in enumerate(dets)},
             **{f"s{k}": s for k, (_, s) in enumerate(dets)})
    out = {}
    for name in names:
        res = work / f"{name}.npz"
        subprocess.run([str(ensure_env(PEERS[name])), "-P", str(ROOT / "_peers.py"), name, str(work / "dets.npz"), str(len(dets)), f"{fps:g}",
                        str(res)], check=True)
        z = np.load(res)
        out[name] = ([z[f"r{k}"] for k in range(len(dets))], float(z["seconds"]), float(z["cpu_seconds"]))
    return out


def score(truth: list, res: list[np.ndarray]) -> dict:
    """HOTA, MOTA, IDF1, ID switches (TrackEval) of per-frame rows (id, x0, y0, x1, y1), harpy eval's rules."""
    from trackeval.metrics import CLEAR, HOTA, Identity

    gt_map, tr_map = {}, {}
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": []}
    n_gt = n_tr = 0
    for tf, tr in zip(truth, res):
        M = iou_batch(tr[:, 1:5], tf.box_px)
        hidden = set()
        if M.size:
            r, c = linear_sum_assignment(-M)
            ok = M[r, c] >= 0.3
            hidden = {int(i) for i, j in zip(r[ok], c[ok]) if tf.visible[j] < VISIBLE}
        trk = tr[[k for k in range(len(tr)) if k not in hidden]] if len(tr) else tr
        vis = tf.visible >= VISIBLE
        data["gt_ids"].append(np.array([gt_map.setdefault(int(v), len(gt_map)) for v in tf.id[vis]], int))
        data["tracker_ids"].append(np.array([tr_map.setdefault(int(v), len(tr_map)) for v in trk[:, 0]], int))
        data["similarity_scores"].append(iou_batch(tf.box_px[vis], trk[:, 1:5]))
        n_gt += int(vis.sum())
        n_tr += len(trk)
    data.update(num_timesteps=len(truth), num_gt_ids=len(gt_map), num_tracker_ids=len(tr_map), num_gt_dets=n_gt,
                num_tracker_dets=n_tr)
    hota = HOTA().eval_sequence(data)
    clear = CLEAR({"PRINT_CONFIG": False}).eval_sequence(data)
    ident = Identity({"PRINT_CONFIG": False}).eval_sequence(data)
    return {"hota": 100 * float(np.mean(hota["HOTA"])), "mota": 100 * float(clear["MOTA"]),
            "idf1": 100 * float(ident["IDF1"]), "id_switches": int(clear["IDSW"]), "false_positives": int(clear["CLR_FP"]),
            "misses": int(clear["CLR_FN"]), "tracks": len(tr_map)}


def _speed(frames: int, wall_s: float, cpu_s: float) -> dict:
    """Frames per wall second and per CPU-second of update() alone. On a shared machine the wall
    figure moves with the load (a tracker waits for a core); the CPU time is the work it did."""
    return {"fps": frames / wall_s, "cpu_fps": frames / cpu_s, "wall_s": wall_s, "cpu_s": cpu_s}


LABELS = {"harpy": "Harpy (`harpy.track.Tracker`, defaults)", "norfair": "norfair 2.3 (IoU)",
          "trackers_sort": "Roboflow trackers 2.6 SORT", "trackers_bytetrack": "Roboflow trackers 2.6 ByteTrack",
          "sv_bytetrack": "supervision 0.29 ByteTrack", "sort": "abewley/sort (sort-tracker-py 1.0.2, max_age 1 s)"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.trackers", description=__doc__.split("\n\n")[0])
    p.add_argument("--log", default=str(ROOT.parent / "recordings" / "highway.mcap"),
                   help="a simulated log (default: the default recording, highway seed 7, 150 s, 960x540, 10 fps)")
    p.add_argument("--seed", type=int, default=0, help="seed of the detections' misses, noise and clutter (default 0)")
    p.add_argument("--only", default=",".join(LABELS), help="comma-separated trackers (default all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a field of Harpy's kalman.Config for this run (repeatable), e.g. --set max_coast_s=1")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    from harpy.operators import kalman

    cfg = kalman.Config(**{k: type(getattr(kalman.Config, k))(v) for k, v in (kv.split("=", 1) for kv in a.set)})
    from harpy.evaluate import load_truth
    from harpy.info import summarize

    src = summarize(a.log)["metadata"]["harpy.source"]
    wh = tuple(int(v) for v in src["resolution"].split("x"))
    fps = float(src["fps"])
    truth = [tf for _, tf in sorted(load_truth(Path(a.log)).items())]
    dets = make_detections(truth, wh, a.seed)
    # the GSD a telemetry would give: the truth's metres over its pixels (vehicles nearly axis-aligned or not,
    # the longer side against the length)
    px = np.concatenate([np.max(tf.box_px[:, 2:] - tf.box_px[:, :2], 1) for tf in truth if len(tf)])
    m = np.concatenate([tf.length_m for tf in truth if len(tf)])
    gsd = float(np.median(m / np.maximum(px, 1e-9)))
    names = a.only.split(",")
    results = {}
    if "harpy" in names:
        res, sec, cpu, extra = run_harpy(dets, fps, gsd, wh, cfg)
        results["harpy"] = {**score(truth, res), **_speed(len(dets), sec, cpu), **extra}
    peers = [n for n in names if n != "harpy"]
    for name, (res, sec, cpu) in run_peers(dets, fps, peers).items() if peers else ():
        results[name] = {**score(truth, res), **_speed(len(dets), sec, cpu)}
    n_det = sum(len(b) for b, _ in dets)
    head = (f"{Path(a.log).name} ({src.get('scenario')}, seed {src.get('seed')}, {fps:g} fps, {wh[0]}x{wh[1]}), detections "
            f"seed {a.seed}: {len(truth)} frames, {n_det} detections, GSD {gsd:.3f} m/px")
    if a.json:
        print(json.dumps({"data": head, "results": results}, indent=2, sort_keys=True))
        return 0
    print(head + (f"; Harpy with {', '.join(a.set)}" if a.set else ""))
    print("| tracker | HOTA | MOTA | IDF1 | ID switches | false positives | misses | frames per CPU-second | "
          "frames/s (wall) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in sorted(results, key=lambda n: -results[n]["hota"]):
        r = results[name]
        print(f"| {LABELS[name]} | {r['hota']:.1f} | {r['mota']:.1f} | {r['idf1']:.1f} | {r['id_switches']} | "
              f"{r['false_positives']} | {r['misses']} | {r['cpu_fps']:.0f} | {r['fps']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
