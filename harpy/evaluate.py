"""``harpy eval``: a run scored against the simulator's ``/truth/vehicles`` (PRODUCT.md's keys).

* detection — detections matched to truth boxes of vehicles at least half visible, per frame,
  greedily by score at each IoU threshold (COCO style); detections on vehicles less than half
  visible are ignored, not counted as false. ``ap50`` and the paper's table: ``map_pct`` (AP) and
  ``iou_pct`` (mean IoU of the matched pairs) at IoU 15, 25, 50, 75 %.
* tracking — MOTA (CLEAR), IDF1 (Identity) and HOTA computed by TrackEval on the same truth, the
  confirmed tracks as the tracker's output (coasting tracks over hidden vehicles ignored);
  ``coasting_boxes`` (track boxes not measured that frame), of them ``coasting_on_hidden`` (on a
  vehicle less than half visible: not scored) and ``coasting_on_nothing`` (on no vehicle: a coast
  past the vehicle's end, or off it; false positives in MOTA).
* speed — every track sample matched (IoU >= 0.3) to a truth vehicle: MAE, RMSE (km/h) and
  ``accuracy_pct`` = 100 - MAPE over samples whose true speed is at least 10 km/h (the paper's
  comparison with the on-board unit, which is of a moving car).
* positions — every measured track sample in the statistics matched (IoU >= 0.3) to a truth
  vehicle: the distance on the ellipsoid (pyproj's geodesic) between its ``lat_deg``/``lon_deg``
  and the true vehicle's (the truth's road frame placed on the Earth by the log's
  ``harpy.source``: :func:`harpy.sim.simulate.truth_anchor`): median, 90th and 95th percentile,
  share within 1 m; None without positions on the map.
* counts — crossings of the run's count lines against the crossings of the true trajectories.
* windows — Edie's values of the run against those of the true trajectories over the same
  windows (the same operator, the same stretch, the same origin): MAPE of density, flow, speed
  over windows the truth has vehicles in.
* fd — the run's best model fitted to the true windows too: errors of capacity, critical
  density and free-flow speed.

Time range: a run of ``--start S --end E`` is compared with the truth over the same range
(``range_ns`` of its run.json); ``start_s`` / ``end_s`` (seconds from the video's first frame)
narrow any run further, e.g. a whole run to the range of a partial one. Truth frames, crossings
and windows outside the range are left out; the truth's windows and count lines see the same
history before the range as the run did (its warm-up), so a vehicle crossing a line just after
the start counts on both sides.
"""

from __future__ import annotations


import json
from pathlib import Path

import numpy as np
import polars as pl
from scipy.optimize import linear_sum_assignment

from harpy.operators.associate import iou_batch
from harpy.operators.window_stats import Config as WindowConfig
from harpy.schemas import topics
from harpy.schemas.messages import VehicleSamples
from harpy.schemas.truth import TruthFrame, road_angle_deg
from harpy.streams.errors import BadInput, fmt_time
from harpy.streams.reader import LogReader
from harpy.streams.validate import Limit, check, escape, read_table

from .fd import FitConfig, fit, fit_windows
from .progress import Progress

THRESHOLDS = (0.15, 0.25, 0.50, 0.75)
VISIBLE = 0.5
CONGESTED_KMH = 50.0  # a window of the truth slower than this is congested (free flow here is ~100 km/h)


def load_truth(log: Path) -> dict[int, TruthFrame]:
    out = {}
    reader = LogReader(log)
    st = reader.statistics
    n = None if st is None else sum(c for cid, c in (st.channel_message_counts or {}).items()
                                    if cid in reader.channels and reader.channels[cid].topic == topics.TRUTH)
    with Progress("harpy eval: reading the truth", n) as bar:
        for m in reader.messages(topics={topics.TRUTH}):
            tf = TruthFrame.decode(m.data)
            out[tf.t_ns] = tf
            bar.update(len(out))
    if not out:
        raise BadInput(f"{log}: no {topics.TRUTH} messages: eval needs a simulated log")
    return out


def _groups(df: pl.DataFrame, cols: list[str]) -> dict[int, np.ndarray]:
    out = {}
    if len(df) == 0:
        return out
    df = df.sort("t_ns", maintain_order=True)
    t = df["t_ns"].to_numpy()
    vals = df.select(cols).to_numpy()
    cuts = np.nonzero(np.diff(t))[0] + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)]):
        out[int(t[a])] = vals[a:b]
    return out


def _ap(scores: np.ndarray, tps: np.ndarray, n_gt: int) -> float:
    if n_gt == 0 or len(scores) == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(tps[order])
    fp = np.cumsum(~tps[order])
    rec = tp / n_gt
    prec = tp / np.maximum(tp + fp, 1)
    # all-point interpolation
    mrec = np.r_[0.0, rec, 1.0]
    mpre = np.r_[0.0, prec, 0.0]
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def score_detections(frames) -> dict:
    """The detection keys of PRODUCT.md from ``frames``: an iterable of (detections (n, 5) x0 y0 x1 y1
    score, truth boxes (m, 4), ignored boxes (k, 4)) per image. Greedy matching by score at each IoU
    threshold (COCO style); a detection on an ignored box is neither right nor wrong."""
    frames = list(frames)
    res = {}
    for thr in THRESHOLDS:
        scores, tps, ious = [], [], []
        n_gt = 0
        for d, gt, ign in frames:
            n_gt += len(gt)
            order = np.argsort(-d[:, 4], kind="stable")
            M = iou_batch(d[order, :4], gt)
            Mi = iou_batch(d[order, :4], ign)
            used = np.zeros(len(gt), bool)
            for r, j in enumerate(order):
                if len(gt):
                    cand = np.where(used, -1, M[r])
                    g = int(np.argmax(cand))
                    if cand[g] >= thr:
                        used[g] = True
                        scores.append(d[j, 4]); tps.append(True); ious.append(cand[g])
                        continue
                if len(ign) and Mi[r].max() >= thr:
                    continue  # a hidden vehicle: neither right nor wrong
                scores.append(d[j, 4]); tps.append(False)
        scores, tps = np.array(scores), np.array(tps, bool)
        res[thr] = {"ap": _ap(scores, tps, n_gt), "tp": int(tps.sum()), "fp": int((~tps).sum()), "n_gt": n_gt,
                    "mean_iou": float(np.mean(ious)) if ious else 0.0}
    r50 = res[0.5]
    return {
        "precision": 100.0 * r50["tp"] / max(1, r50["tp"] + r50["fp"]),
        "recall": 100.0 * r50["tp"] / max(1, r50["n_gt"]),
        "ap50": 100.0 * r50["ap"], "mean_iou": 100.0 * r50["mean_iou"],
        "iou_pct": {str(int(t * 100)): 100.0 * res[t]["mean_iou"] for t in THRESHOLDS},
        "map_pct": {str(int(t * 100)): 100.0 * res[t]["ap"] for t in THRESHOLDS},
        "truth_boxes": r50["n_gt"], "detections": r50["tp"] + r50["fp"],
    }


def detection_metrics(dets: pl.DataFrame, truth: dict[int, TruthFrame]) -> dict:
    by_t = _groups(dets, ["x0_px", "y0_px", "x1_px", "y1_px", "score"])

    def frames():
        for t, tf in truth.items():
            vis = tf.visible >= VISIBLE
            yield by_t.get(t, np.zeros((0, 5))), tf.box_px[vis], tf.box_px[(tf.visible > 0) & ~vis]
    return score_detections(frames())


def congested_recall(dets: pl.DataFrame, truth: dict[int, TruthFrame], windows: pl.DataFrame,
                     max_speed_kmh: float = CONGESTED_KMH) -> dict:
    """Recall (IoU 0.5) of the vehicles inside congested windows: windows of the truth whose space-mean
    speed is under ``max_speed_kmh``, the branch of the FD a motion detector loses first."""
    cong = windows.filter((pl.col("lane") == 0) & (pl.col("speed_kmh") < max_speed_kmh) & (pl.col("density_vpkm") > 0))
    if len(cong) == 0:
        return {"recall": None, "truth_boxes": 0, "windows": 0, "max_speed_kmh": max_speed_kmh}
    W = cong.select("direction", "x0_m", "x1_m", "t0_ns", "t1_ns").to_numpy()
    by_t = _groups(dets, ["x0_px", "y0_px", "x1_px", "y1_px"])
    n_gt = found = 0
    for t, tf in truth.items():
        vis = tf.visible >= VISIBLE
        if not vis.any():
            continue
        w = W[(W[:, 3] <= t) & (t < W[:, 4])]
        if not len(w):
            continue
        x, dirn = tf.x_m[vis], tf.direction[vis]
        inside = ((dirn[:, None] == w[None, :, 0]) & (x[:, None] >= w[None, :, 1]) & (x[:, None] < w[None, :, 2])).any(1)
        gt = tf.box_px[vis][inside]
        if not len(gt):
            continue
        d = by_t.get(t, np.zeros((0, 4)))
        n_gt += len(gt)
        if len(d):
            M = iou_batch(gt, d)
            r, c = linear_sum_assignment(-M)
            found += int((M[r, c] >= 0.5).sum())
    return {"recall": 100.0 * found / n_gt if n_gt else None, "truth_boxes": n_gt, "windows": len(cong),
            "max_speed_kmh": max_speed_kmh}


def _match_tracks(tracks: dict, truth: dict[int, TruthFrame], min_iou: float, label: str = "matching tracks"):
    """Per frame: (t, track rows, truth frame, pairs [track row, truth idx]) with IoU >= min_iou to any truth."""
    with Progress(f"harpy eval: {label}", len(truth)) as bar:
        for k, (t, tf) in enumerate(truth.items()):
            tr = tracks.get(t, np.zeros((0, 7)))
            M = iou_batch(tr[:, 1:5], tf.box_px)
            if M.size:
                r, c = linear_sum_assignment(-M)
                ok = M[r, c] >= min_iou
                pairs = np.stack([r[ok], c[ok]], 1)
            else:
                pairs = np.zeros((0, 2), int)
            bar.update(k + 1)
            yield t, tr, tf, pairs


def _road_vehicles(tracks: pl.DataFrame, traffic: dict[int, TruthFrame], min_share: float) -> tuple[int, list[int]]:
    """(tracks, the ids of those not road vehicles): a track is a road vehicle where in at least
    ``min_share`` of its frames it matches (IoU >= 0.3, one to one per frame) a vehicle of the
    traffic truth (``TruthFrame.traffic``: no parked vehicles)."""
    frames: dict[int, int] = {}
    matched: dict[int, int] = {}
    cols = ["track_id", "x0_px", "y0_px", "x1_px", "y1_px"]
    for _, tr, _, pairs in _match_tracks(_groups(tracks, cols), traffic, 0.3):
        for vid in tr[:, 0].astype(np.int64).tolist():
            frames[vid] = frames.get(vid, 0) + 1
        for i in pairs[:, 0].tolist():
            matched[int(tr[i, 0])] = matched.get(int(tr[i, 0]), 0) + 1
    return len(frames), sorted(v for v, n in frames.items() if matched.get(v, 0) < min_share * n)


def statistics_purity(tracks: pl.DataFrame, traffic: dict[int, TruthFrame], min_share: float = 0.5) -> dict:
    """Which tracks entered the statistics (a sample not ``left_out``) and were not road vehicles
    (:func:`_road_vehicles` on the samples in the statistics); also the tracks left out wholly that
    were road vehicles (what leaving out cost)."""
    has = "left_out" in tracks.columns
    kept = tracks.filter(pl.col("left_out") == "") if has else tracks
    out_ids = sorted(set(tracks["track_id"].unique().to_list()) - set(kept["track_id"].unique().to_list()))
    n, not_road = _road_vehicles(kept, traffic, min_share)
    left_road = 0
    if out_ids:
        n_left, left_not_road = _road_vehicles(tracks.filter(pl.col("track_id").is_in(out_ids)), traffic, min_share)
        left_road = n_left - len(left_not_road)
    return {"tracks": n, "not_road_vehicles": len(not_road), "not_road_pct": 100.0 * len(not_road) / n if n else None,
            "left_out_tracks": len(out_ids), "left_out_road_vehicles": left_road}


def tracking_metrics(tracks: pl.DataFrame, truth: dict[int, TruthFrame]) -> tuple[dict, dict]:
    from trackeval.metrics import CLEAR, HOTA, Identity

    by_t = _groups(tracks, ["track_id", "x0_px", "y0_px", "x1_px", "y1_px", "speed_kmh", "measured"])
    gt_map, tr_map = {}, {}
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": []}
    n_gt = n_tr = 0
    speed_pairs = []
    coasting = coasting_hidden = coasting_false = 0
    for t, tr, tf, pairs in _match_tracks(by_t, truth, 0.3, "tracking"):
        for i, j in pairs:
            speed_pairs.append((float(tr[i, 5]), float(tf.speed_mps[j]) * 3.6))
        if len(tr):  # coasting boxes: on a hidden vehicle (ignored below), on a visible one, or on none (false)
            coast = tr[:, 6] == 0
            on = np.zeros(len(tr), bool)
            on[pairs[:, 0]] = True
            hidden_pair = np.zeros(len(tr), bool)
            hidden_pair[pairs[:, 0]] = tf.visible[pairs[:, 1]] < VISIBLE
            coasting += int(coast.sum())
            coasting_hidden += int((coast & hidden_pair).sum())
            coasting_false += int((coast & ~on).sum())
        vis = tf.visible >= VISIBLE
        # tracks on hidden vehicles (coasting through an occlusion) are ignored, as MOT does with distractors
        hidden_rows = {int(i) for i, j in pairs if not vis[j]}
        keep = np.array([k not in hidden_rows for k in range(len(tr))], bool) if len(tr) else np.zeros(0, bool)
        trk = tr[keep]
        gids = np.array([gt_map.setdefault(int(v), len(gt_map)) for v in tf.id[vis]], int)
        tids = np.array([tr_map.setdefault(int(v), len(tr_map)) for v in trk[:, 0]], int)
        data["gt_ids"].append(gids)
        data["tracker_ids"].append(tids)
        data["similarity_scores"].append(iou_batch(tf.box_px[vis], trk[:, 1:5]))
        n_gt += len(gids)
        n_tr += len(tids)
    data.update(num_timesteps=len(data["gt_ids"]), num_gt_ids=len(gt_map), num_tracker_ids=len(tr_map),
                num_gt_dets=n_gt, num_tracker_dets=n_tr)
    hota = HOTA().eval_sequence(data)
    clear = CLEAR({"PRINT_CONFIG": False}).eval_sequence(data)
    ident = Identity({"PRINT_CONFIG": False}).eval_sequence(data)
    tracking = {"mota": 100.0 * float(clear["MOTA"]), "idf1": 100.0 * float(ident["IDF1"]),
                "hota": 100.0 * float(np.mean(hota["HOTA"])), "id_switches": int(clear["IDSW"]),
                "truth_ids": len(gt_map), "track_ids": len(tr_map),
                "coasting_boxes": coasting, "coasting_on_hidden": coasting_hidden, "coasting_on_nothing": coasting_false}
    sp = np.array(speed_pairs).reshape(-1, 2)
    err = sp[:, 0] - sp[:, 1]
    moving = sp[:, 1] >= 10.0
    speed = {"mae_kmh": float(np.mean(np.abs(err))) if len(err) else None,
             "rmse_kmh": float(np.sqrt(np.mean(err ** 2))) if len(err) else None,
             "accuracy_pct": float(100.0 - 100.0 * np.mean(np.abs(err[moving]) / sp[moving, 1])) if moving.any() else None,
             "samples": int(len(err))}
    return tracking, speed


def position_metrics(tracks: pl.DataFrame, truth: dict[int, TruthFrame], source: dict) -> dict | None:
    """Distances (m) between the measured samples' WGS84 positions and their true vehicles' (module docstring)."""
    if not len(tracks) or any(c not in tracks.columns or not tracks.schema[c].is_float() for c in ("lat_deg", "lon_deg")) \
            or tracks["lat_deg"].null_count() == len(tracks):
        return None  # a run of an older harpy, or one without positions on the map
    import pyproj

    from harpy.sim.simulate import truth_anchor
    from harpy.schemas.geo import to_wgs84

    anchor = truth_anchor(source)
    by_t = _groups(tracks.filter(pl.col("measured")), ["track_id", "x0_px", "y0_px", "x1_px", "y1_px", "lat_deg", "lon_deg"])
    est, tru = [], []
    for _, tr, tf, pairs in _match_tracks(by_t, truth, 0.3):
        if len(pairs):
            lat, lon = to_wgs84(anchor, tf.x_m[pairs[:, 1]], tf.y_m[pairs[:, 1]])
            est.append(tr[pairs[:, 0]][:, 5:7])
            tru.append(np.stack([lat, lon], 1))
    if not est:
        return None
    e, t = np.concatenate(est), np.concatenate(tru)
    _, _, d = pyproj.Geod(ellps="WGS84").inv(e[:, 1], e[:, 0], t[:, 1], t[:, 0])
    return {"median_m": float(np.median(d)), "p90_m": float(np.percentile(d, 90)), "p95_m": float(np.percentile(d, 95)),
            "within_1m_pct": float(100.0 * np.mean(d <= 1.0)), "samples": int(len(d))}


def truth_movements(truth: dict[int, TruthFrame], bearings_deg, gate_m: float, half_m: float, hysteresis_m: float,
                    centre=(0.0, 0.0)) -> list[tuple[int, int, int, int]]:
    """Gate crossings of the true trajectories, as :mod:`operators.junction` counts a track's: per arm a gate
    across it at ``gate_m`` from ``centre`` (road frame), ``half_m`` each side; a vehicle beyond it (farther than
    ``hysteresis_m`` past the line) then inside entered by the arm, inside then beyond left by it. Rows (vehicle
    id, t_ns, arm (1-based), +1 entered / -1 left), in time order; parked vehicles are not traffic."""
    b = np.radians(np.asarray(bearings_deg, float))
    ux, uy = np.cos(b), np.sin(b)
    side: dict[int, np.ndarray] = {}
    out = []
    for t in sorted(truth):
        tf = truth[t].traffic()
        rx, ry = tf.x_m - centre[0], tf.y_m - centre[1]
        sa = rx[:, None] * ux[None] + ry[:, None] * uy[None]
        strip = np.abs(-rx[:, None] * uy[None] + ry[:, None] * ux[None]) <= half_m
        now = np.where(sa > gate_m + hysteresis_m, 1, np.where(sa < gate_m - hysteresis_m, -1, 0))
        for i, vid in enumerate(tf.id.tolist()):
            prev = side.get(vid, np.zeros(len(b), int))
            new = np.where(now[i] != 0, now[i], prev) * strip[i]
            for k in np.nonzero((prev != 0) & (new != 0) & (prev != new))[0]:
                out.append((vid, t, int(k) + 1, 1 if new[k] < 0 else -1))
            side[vid] = new
    return out


def _routes(moves, lo: int, hi: int) -> dict[int, tuple[int, int]]:
    """Per vehicle whose first crossing lies in [lo, hi): (its first entry arm, its last exit arm after it; 0: none)."""
    by: dict[int, list] = {}
    for vid, t, arm, ev in moves:
        by.setdefault(vid, []).append((t, arm, ev))
    out = {}
    for vid, cs in by.items():
        if not lo <= cs[0][0] < hi:
            continue
        first = next((k for k, c in enumerate(cs) if c[2] > 0), None)
        frm = cs[first][1] if first is not None else 0
        later = [c for c in cs[(first or 0):] if c[2] < 0]
        out[vid] = (frm, later[-1][1] if later else 0)
    return out


def junction_metrics(run_dir: Path, rec: dict, all_truth: dict[int, TruthFrame], kept: pl.DataFrame, lo: int, hi: int,
                     history: int, source: dict) -> dict | None:
    """The ``junction`` section (a log of a junction scenario only, one whose truth says from which arm each
    vehicle came: ``from_arm``): per true arm the vehicles entering and leaving by it against the run's
    ``movements``, the turning matrix, and the speed of the tracks in the statistics inside the box (between
    the stop lines) and outside it. None for a log without a junction."""
    from harpy.sim.junction import Geometry
    from harpy.sim.scenario import get

    name = source.get("scenario", "")
    try:
        sc = get(name)
    except ValueError:
        return None
    if sc.junction is None:
        return None
    geo = Geometry(sc)
    n_arms = 4
    truth_b = [90.0 * k for k in range(n_arms)]
    angle = road_angle_deg(source)
    jrec = rec.get("junction") or {}
    jcfg = (rec.get("config") or {}).get("junction") or {}
    gate_m, hyst = float(jcfg.get("gate_m", 30.0)), float(jcfg.get("hysteresis_m", 1.0))
    half = float(jcfg.get("gate_half_m", 15.0))
    moves = truth_movements({t: f for t, f in all_truth.items() if history <= t <= hi}, truth_b, gate_m, half, hyst)
    t_in = [sum(1 for _, t, a, e in moves if a == k and e > 0 and lo <= t < hi) for k in range(1, n_arms + 1)]
    t_out = [sum(1 for _, t, a, e in moves if a == k and e < 0 and lo <= t < hi) for k in range(1, n_arms + 1)]
    routes = _routes(moves, lo, hi)
    T = np.zeros((n_arms + 1, n_arms + 1), int)
    for frm, to in routes.values():
        T[frm, to] += 1
    # the truth's own routes: does the simulator's from/to agree with the crossings?
    ids_route: dict[int, tuple[int, int]] = {}
    for tf in all_truth.values():
        for vid, f, o in zip(tf.id.tolist(), tf.from_arm.tolist(), tf.to_arm.tolist()):
            if f:
                ids_route[vid] = (f, o)
    full = [v for v, (f, o) in routes.items() if f and o]
    agree = sum(1 for v in full if ids_route.get(v) == routes[v])
    out = {"found": bool(jrec.get("junction")), "why_not": jrec.get("why_not"), "gate_m": gate_m,
           "truth_routes_agree_pct": 100.0 * agree / len(full) if full else None}
    # the run's arms matched to the truth's by bearing (the truth's turned by the road's angle in the image)
    arm_map: dict[int, int] = {}
    for a in jrec.get("arms", []):
        d = [abs((a["bearing_deg"] - (tb + angle) + 180.0) % 360.0 - 180.0) for tb in truth_b]
        k = int(np.argmin(d))
        if d[k] <= 25.0:
            arm_map[int(a["arm"])] = k + 1
    out["arms"] = {str(r): t for r, t in sorted(arm_map.items())}
    mp = run_dir / "movements.parquet"
    E = np.zeros_like(T)
    e_in, e_out = [0] * n_arms, [0] * n_arms
    if mp.exists() and arm_map:
        mv = read_table(mp, ["track_id", "t_ns", "arm", "from_arm", "to_arm"])
        if "event" not in mv.columns or mv.schema["event"] != pl.String:
            raise BadInput(f"{mp}: no text column event (in / out): another kind of table or an older version; "
                           "rerun `harpy run` with this version")
        for arm, ev, t in zip(mv["arm"].to_list(), mv["event"].to_list(), mv["t_ns"].to_list()):
            if lo <= t < hi and arm in arm_map:
                (e_in if ev == "in" else e_out)[arm_map[arm] - 1] += 1
        # a vehicle's movement once (linked tracks: operators/junction.py's vehicle_id; an older run: per track)
        vid = "vehicle_id" if "vehicle_id" in mv.columns else "track_id"
        first = mv.sort("t_ns").group_by(vid, maintain_order=True).first()
        for t, f, o in zip(first["t_ns"].to_list(), first["from_arm"].to_list(), first["to_arm"].to_list()):
            if lo <= t < hi:
                E[arm_map.get(f, 0), arm_map.get(o, 0)] += 1

    def err(e, t):
        return float(100.0 * abs(e - t) / t) if t else None
    out["per_arm"] = {str(k + 1): {"bearing_deg": truth_b[k], "entered": [t_in[k], e_in[k]], "left": [t_out[k], e_out[k]],
                                   "entered_error_pct": err(e_in[k], t_in[k]), "left_error_pct": err(e_out[k], t_out[k])}
                      for k in range(n_arms)}
    out["entered"] = {"truth": sum(t_in), "estimated": sum(e_in), "error_pct": err(sum(e_in), sum(t_in)),
                      "abs_error_pct": float(100.0 * sum(abs(a - b) for a, b in zip(e_in, t_in)) / max(1, sum(t_in)))}
    out["left"] = {"truth": sum(t_out), "estimated": sum(e_out), "error_pct": err(sum(e_out), sum(t_out)),
                   "abs_error_pct": float(100.0 * sum(abs(a - b) for a, b in zip(e_out, t_out)) / max(1, sum(t_out)))}
    Tf, Ef = T[1:, 1:], E[1:, 1:]  # complete movements: an arm in and an arm out
    out["turns"] = {"truth": Tf.tolist(), "estimated": Ef.tolist(), "truth_movements": int(Tf.sum()),
                    "estimated_movements": int(Ef.sum()),
                    "matrix_error_pct": float(100.0 * np.abs(Ef - Tf).sum() / Tf.sum()) if Tf.sum() else None,
                    "estimated_incomplete": int(E.sum() - Ef.sum()), "truth_incomplete": int(T.sum() - Tf.sum())}
    # speeds in the box (between the stop lines) and outside it
    by_t = _groups(kept, ["track_id", "x0_px", "y0_px", "x1_px", "y1_px", "speed_kmh"])
    traffic = {t: f.traffic() for t, f in all_truth.items() if lo <= t < hi}
    sx, sy = geo.stop_d[1], geo.stop_d[2]
    pairs = {True: [], False: []}
    box_truth = 0
    for _, tr, tf, pr in _match_tracks(by_t, traffic, 0.3, "junction speeds"):
        inside_all = (np.abs(tf.x_m) <= sx) & (np.abs(tf.y_m) <= sy)
        box_truth += int((inside_all & (tf.visible >= VISIBLE)).sum())
        for i, j in pr:
            pairs[bool(inside_all[j])].append((float(tr[i, 5]), float(tf.speed_mps[j]) * 3.6))

    def speed(sp):
        sp = np.array(sp).reshape(-1, 2)
        e, m = sp[:, 0] - sp[:, 1], sp[:, 1] >= 10.0
        return {"mae_kmh": float(np.mean(np.abs(e))) if len(e) else None,
                "accuracy_pct": float(100.0 - 100.0 * np.mean(np.abs(e[m]) / sp[m, 1])) if m.any() else None,
                "bias_pct": float(100.0 * np.mean(e[m] / sp[m, 1])) if m.any() else None,  # signed: < 0 too slow
                "samples": int(len(e)), "moving_samples": int(m.sum())}
    out["speed"] = {"box": speed(pairs[True]), "outside": speed(pairs[False]), "all": speed(pairs[True] + pairs[False]),
                    "box_truth_samples": box_truth, "box_m": [sx, sy]}
    return out


def axis_flipped(log: Path, rec: dict) -> bool:
    """Does the run's road axis point against the truth's +x? The simulator writes the road's angle
    in the image (``road_angle_deg`` in its source metadata, absent: 0); the run its learned axis."""
    truth_deg = road_angle_deg(LogReader(log).metadata.get(topics.META_SOURCE, {}))
    run_deg = float((rec.get("road") or {}).get("angle_deg") or 0.0)
    return bool(np.cos(np.radians(truth_deg - run_deg)) < 0)


def truth_tables(truth: dict[int, TruthFrame], cfg: WindowConfig, flip: bool = False) -> dict[str, pl.DataFrame]:
    """The truth's traffic (parked vehicles are not) through the run's windows and count lines; with
    ``flip`` its along axis and directions reversed (the run's axis points the other way)."""
    logic = cfg.build(None)
    rows: dict[str, list] = {}
    sign = -1 if flip else 1
    for t in sorted(truth):
        tf = truth[t].traffic()
        for r in logic.on_item(VehicleSamples(t_ns=t, id=tf.id, x_m=sign * tf.x_m, direction=sign * tf.direction, lane=tf.lane)):
            rows.setdefault(r.table, []).append(pl.DataFrame(r.columns))
    for r in logic.on_eof():
        rows.setdefault(r.table, []).append(pl.DataFrame(r.columns))
    return {k: pl.concat(v) for k, v in rows.items()}


def _mape(est: np.ndarray, true: np.ndarray) -> float | None:
    m = np.isfinite(est) & np.isfinite(true) & (true > 0)
    return float(100.0 * np.mean(np.abs(est[m] - true[m]) / true[m])) if m.any() else None


_RUN_FIELDS = {"window_s": Limit(1, 3600, unit="s"), "cell_m": Limit(0, 50_000, unit="m", optional=True)}


def _run_record(path: Path) -> dict:
    """run.json, with what evaluation reads from it (the windows' configuration) checked."""
    todo = "rerun `harpy run` with this version"
    try:
        rec = json.loads(path.read_bytes())
    except (ValueError, OSError) as e:
        raise BadInput(f"{path}: not a run record ({escape(str(e))[:100]}); {todo}") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("config"), dict):
        raise BadInput(f"{path}: no config in this run record (another program's, or an older version's); {todo}")
    for k, lim in _RUN_FIELDS.items():
        check(f"{path}: config.{k}", rec["config"].get(k), lim, todo)
    check(f"{path}: x_range_m", rec.get("x_range_m"), Limit(-50_000, 50_000, kind="floats", n=2, increasing=True), todo)
    return rec


def time_range(rec: dict, dets: pl.DataFrame, tracks: pl.DataFrame, start_s: float | None = None,
               end_s: float | None = None) -> tuple[int, int, int]:
    """(lo, hi, history_from) in ns: compare over ``lo <= t < hi``; the truth's windows and counts
    are fed from ``history_from`` (where the run's chain began: its warm-up, or its first frame)."""
    lo, hi = (rec.get("range_ns") or [None, None])
    if lo is None:  # a whole run (or a run.json from before ranges): the frames it processed
        lo = int(dets["t_ns"].min()) if len(dets) else -2 ** 62
    if hi is None:
        hi = 1 + max(int(dets["t_ns"].max()) if len(dets) else lo, int(tracks["t_ns"].max()) if len(tracks) else lo)
    history = rec.get("warmup_from_ns")
    history = lo if history is None else int(history)
    if start_s is not None or end_s is not None:
        ff = rec.get("first_frame_ns")
        if ff is None:
            raise BadInput("harpy eval --start/--end: this run.json has no first_frame_ns (made before ranges): rerun it")
        if start_s is not None:
            lo = max(lo, ff + int(round(start_s * 1e9)))
        if end_s is not None:
            hi = min(hi, ff + int(round(end_s * 1e9)))
        if not hi > lo:
            raise BadInput("harpy eval: the range asked for does not overlap the run's")
    return lo, hi, history


def evaluate(run_dir: Path, log: Path, start_s: float | None = None, end_s: float | None = None) -> dict:
    """The run in ``run_dir`` scored against the truth in ``log`` (over the run's range, narrowed by
    ``start_s``/``end_s``, seconds from the video's first frame)."""
    run_dir, log = Path(run_dir), Path(log)
    from .folders import check_run_folder

    if (run_dir / "run.json").exists():
        _run_record(run_dir / "run.json")  # what evaluation reads from it, checked
    # a finished run whose tables are the ones its run.json records (not a partial or mixed folder)
    rec = check_run_folder(run_dir, needed=("detections.parquet", "tracks.parquet", "windows.parquet",
                                            "crossings.parquet"))
    all_truth = load_truth(log)
    box = ["t_ns", "x0_px", "y0_px", "x1_px", "y1_px"]
    dets = read_table(run_dir / "detections.parquet", box + ["score"])
    tracks = read_table(run_dir / "tracks.parquet", box + ["track_id", "speed_kmh", "measured"])
    if "left_out" in tracks.columns and tracks.schema["left_out"] != pl.String:
        raise BadInput(f"{run_dir / 'tracks.parquet'}: column left_out holds {tracks.schema['left_out']}, not text; "
                       "rerun `harpy run` with this version")
    windows = read_table(run_dir / "windows.parquet", ["direction", "lane", "x0_m", "t0_ns", "t1_ns", "density_vpkm",
                                                       "flow_vph", "speed_kmh"])
    crossings = read_table(run_dir / "crossings.parquet", ["t_ns", "line"])
    lo, hi, history = time_range(rec, dets, tracks, start_s, end_s)
    dets = dets.filter((pl.col("t_ns") >= lo) & (pl.col("t_ns") < hi))
    tracks = tracks.filter((pl.col("t_ns") >= lo) & (pl.col("t_ns") < hi))
    crossings = crossings.filter((pl.col("t_ns") >= lo) & (pl.col("t_ns") < hi))
    windows = windows.filter((pl.col("t0_ns") >= lo) & (pl.col("t0_ns") < hi) & (pl.col("t1_ns") <= hi))
    truth = {t: f for t, f in all_truth.items() if lo <= t < hi}
    if not truth:
        raise BadInput(f"{log}: no {topics.TRUTH} frame within the run's time range ({fmt_time(lo)} .. "
                       f"{fmt_time(hi)}): not the log this run came from, or packed on another clock?")
    out = {"run": str(run_dir), "truth": str(log), "frames": len(truth),
           "range_s": [(lo - rec["first_frame_ns"]) / 1e9, (hi - rec["first_frame_ns"]) / 1e9] if rec.get("first_frame_ns") else None}
    out["detection"] = detection_metrics(dets, truth)
    traffic = {t: f.traffic() for t, f in truth.items()}  # parked vehicles are not traffic
    out["statistics"] = statistics_purity(tracks, traffic)
    # the tracker scored on what enters the statistics, against the traffic
    kept = tracks.filter(pl.col("left_out") == "") if "left_out" in tracks.columns else tracks
    out["tracking"], out["speed"] = tracking_metrics(kept, traffic)
    source = LogReader(log).metadata.get(topics.META_SOURCE, {})
    out["positions"] = position_metrics(kept, traffic, source)
    jn = junction_metrics(run_dir, rec, all_truth, kept, lo, hi, history, source)
    if jn is not None:
        out["junction"] = jn
    cfg = rec["config"]
    xr = tuple(rec["x_range_m"])
    origin = int(windows["t0_ns"].min()) if len(windows) else lo
    wcfg = WindowConfig(x_range_m=xr, window_s=cfg["window_s"], cell_m=cfg["cell_m"] or None, origin_ns=origin)
    # the truth's windows and count lines see what the run's did: from its warm-up to the end included
    tt = truth_tables({t: f for t, f in all_truth.items() if history <= t <= hi}, wcfg, flip=axis_flipped(log, rec))
    tt["windows"] = tt["windows"].filter((pl.col("t0_ns") >= max(origin, lo)) & (pl.col("t0_ns") < hi) & (pl.col("t1_ns") <= hi))
    if "crossings" in tt:
        tt["crossings"] = tt["crossings"].filter((pl.col("t_ns") >= lo) & (pl.col("t_ns") < hi))
    out["detection"]["congested"] = congested_recall(dets, truth, tt["windows"])
    tc = tt.get("crossings", pl.DataFrame({"line": []}))
    out["counts"] = {"truth": len(tc), "estimated": len(crossings),
                     "error_pct": float(100.0 * abs(len(crossings) - len(tc)) / max(1, len(tc))),
                     "per_line": {str(k): [int((tc["line"] == k).sum()), int((crossings["line"] == k).sum())]
                                  for k in range(3)} if len(tc) else {}}
    key = ["direction", "lane", "x0_m", "t0_ns"]
    tw = tt["windows"].filter(pl.col("lane") == 0)
    ew = windows.filter(pl.col("lane") == 0)
    j = tw.join(ew, on=key, suffix="_est")
    has = j.filter(pl.col("density_vpkm") > 0)
    out["windows"] = {
        "density_mape_pct": _mape(has["density_vpkm_est"].to_numpy(), has["density_vpkm"].to_numpy()),
        "flow_mape_pct": _mape(has["flow_vph_est"].to_numpy(), has["flow_vph"].to_numpy()),
        "speed_mape_pct": _mape(has["speed_kmh_est"].to_numpy(), has["speed_kmh"].to_numpy()),
        "windows": len(has), "unmatched": len(tw) - len(j)}
    fd_p = run_dir / "fd.json"
    narrowed = start_s is not None or end_s is not None
    if fd_p.exists() or narrowed:
        # a run narrowed here: its fd.json fits all its windows, so fit those of the range instead
        fd_run = (fit_windows(windows, FitConfig(n_boot=0), keys=("all",)) if narrowed else json.loads(fd_p.read_text())).get("all", {})
        if fd_run.get("models"):
            # where no model qualifies as the best (fd.py's physical checks), every model is still scored
            best = fd_run.get("best")
            tf_ = tw.filter(pl.col("density_vpkm") > 0)
            models = tuple(fd_run["models"])
            fd_true = fit(tf_["density_vpkm"].to_numpy(), tf_["speed_kmh"].to_numpy(), models=models,
                          cfg=FitConfig(n_boot=0, max_jam_vpkm=fd_run.get("max_jam_vpkm", 2000.0)))["models"]
            keys = ("capacity_vph", "critical_density_vpkm", "free_flow_speed_kmh", "jam_density_vpkm")

            def errors(name):
                e, tr = fd_run["models"][name], fd_true.get(name, {})

                def err(k):
                    a, b = e.get(k), tr.get(k)
                    return float(100.0 * abs(a - b) / b) if a is not None and b else None
                return {"capacity_error_pct": err("capacity_vph"), "critical_density_error_pct": err("critical_density_vpkm"),
                        "free_flow_speed_error_pct": err("free_flow_speed_kmh"), "jam_density_error_pct": err("jam_density_vpkm"),
                        "estimated": {k: e.get(k) for k in keys}, "truth": {k: tr.get(k) for k in keys},
                        "at_bounds": e.get("at_bounds", []), "truth_at_bounds": tr.get("at_bounds", [])}
            none = {k: None for k in ("capacity_error_pct", "critical_density_error_pct", "free_flow_speed_error_pct",
                                      "jam_density_error_pct")}
            out["fd"] = {"model": best, **(errors(best) if best else none), "why_no_best": fd_run.get("why_no_best"),
                         "per_model": {m: errors(m) for m in models}}
    return out


def _f(v, spec: str, unit: str = "") -> str:
    """A figure, or n/a where there is nothing to compute it from (no windows in a short range)."""
    return "n/a" if v is None else format(v, spec) + unit


def _statistics_line(st: dict | None) -> str:
    if not st:
        return "  statistics: (no left_out column: a run of an older version)"
    return (f"  statistics: {st['tracks']} tracks in them, {st['not_road_vehicles']} not road vehicles "
            f"({_f(st['not_road_pct'], '.1f', '%')}); {st['left_out_tracks']} tracks left out, "
            f"{st['left_out_road_vehicles']} of them road vehicles")


def _junction_lines(jn: dict) -> list[str]:
    if not jn["found"]:
        L = [f"  junction: not found by the run ({jn.get('why_not') or 'no arms'})"]
    else:
        L = [f"  junction: run arms -> true arms {jn['arms']}"]
    e, o, tu = jn["entered"], jn["left"], jn["turns"]
    L.append(f"    entering: truth {e['truth']}, estimated {e['estimated']} (per arm, sum of |errors| {e['abs_error_pct']:.1f}%); "
             f"leaving: truth {o['truth']}, estimated {o['estimated']} ({o['abs_error_pct']:.1f}%)")
    L.append("    per arm (truth/estimated) in: " + ", ".join(f"{k} {v['entered'][0]}/{v['entered'][1]}" for k, v in jn["per_arm"].items())
             + "; out: " + ", ".join(f"{k} {v['left'][0]}/{v['left'][1]}" for k, v in jn["per_arm"].items()))
    L.append(f"    turning matrix: {tu['truth_movements']} true movements, {tu['estimated_movements']} estimated, "
             f"error {_f(tu['matrix_error_pct'], '.1f', '%')} (sum of |cell errors|)")
    sp = jn["speed"]
    L.append(f"    speed accuracy in the box {_f(sp['box']['accuracy_pct'], '.1f', '%')} (bias {_f(sp['box']['bias_pct'], '+.1f', '%')}, "
             f"{sp['box']['samples']} samples), outside {_f(sp['outside']['accuracy_pct'], '.1f', '%')} "
             f"(bias {_f(sp['outside']['bias_pct'], '+.1f', '%')}, {sp['outside']['samples']})")
    return L


def render(res: dict) -> str:
    d, t, s, c, w = res["detection"], res["tracking"], res["speed"], res["counts"], res["windows"]
    rng = "" if not res.get("range_s") else f", {res['range_s'][0]:.1f}-{res['range_s'][1]:.1f} s"
    L = [f"{res['run']} against {res['truth']} ({res['frames']} frames{rng})",
         f"  detection: precision {d['precision']:.1f}%, recall {d['recall']:.1f}%, AP50 {d['ap50']:.1f}%, mean IoU {d['mean_iou']:.1f}%",
         "    IoU threshold %:  " + "  ".join(f"{k:>6}" for k in d["iou_pct"]),
         "    IoU %:            " + "  ".join(f"{v:6.2f}" for v in d["iou_pct"].values()),
         "    mAP %:            " + "  ".join(f"{v:6.2f}" for v in d["map_pct"].values()),
         f"  tracking: MOTA {t['mota']:.1f}%, IDF1 {t['idf1']:.1f}%, HOTA {t['hota']:.1f}%, {t['id_switches']} id switches"
         + ("" if "coasting_boxes" not in t else f"; {t['coasting_boxes']} coasting boxes ({t['coasting_on_hidden']} on hidden "
            f"vehicles, not scored; {t['coasting_on_nothing']} on no vehicle)"),
         _statistics_line(res.get("statistics")),
         f"  speed: MAE {_f(s['mae_kmh'], '.2f')} km/h, RMSE {_f(s['rmse_kmh'], '.2f')} km/h, accuracy {_f(s['accuracy_pct'], '.1f', '%')} ({s['samples']} samples)",
         *([f"  positions on the map: median {p['median_m']:.2f} m, 90% within {p['p90_m']:.2f} m, "
            f"{p['within_1m_pct']:.1f}% within 1 m ({p['samples']} samples)"] if (p := res.get("positions")) else []),
         f"  counts: truth {c['truth']}, estimated {c['estimated']}, error {c['error_pct']:.1f}%",
         f"  windows ({w['windows']}): density MAPE {_f(w['density_mape_pct'], '.1f', '%')}, flow {_f(w['flow_mape_pct'], '.1f', '%')}, speed {_f(w['speed_mape_pct'], '.1f', '%')}"]
    if (jn := res.get("junction")) is not None:
        L += _junction_lines(jn)
    cg = d.get("congested", {})
    if cg.get("recall") is not None:
        L.insert(2, f"    in congested windows (< {cg['max_speed_kmh']:.0f} km/h): recall {cg['recall']:.1f}% of {cg['truth_boxes']} boxes")
    if "fd" in res:
        f = res["fd"]
        if f["model"] is None:
            L.append("  fd: no model qualifies as the best (fd.json's why_no_best says why); every model against the truth:")
        head = [(f["model"] + ", best", f)] if f["model"] is not None else []
        for name, e in head + sorted(f.get("per_model", {}).items()):
            jam = "" if e.get("jam_density_error_pct") is None else f", jam density {_f(e['jam_density_error_pct'], '.1f', '%')}"
            if e.get("at_bounds") or e.get("truth_at_bounds"):
                jam += f" (on a bound: {', '.join(sorted(set(e.get('at_bounds', []) + e.get('truth_at_bounds', []))))})"
            L.append(f"  fd ({name}): capacity error {_f(e['capacity_error_pct'], '.1f', '%')}, critical density "
                     f"{_f(e['critical_density_error_pct'], '.1f', '%')}, free-flow speed {_f(e['free_flow_speed_error_pct'], '.1f', '%')}{jam}")
    return "\n".join(L)
