"""``harpy adapt``: the detector fine-tuned to one flight (or one set of stills) without labels.

Nobody labels the user's flight; the chain's own outputs label it. From a ``harpy run`` folder of
the flight (or a run made here, up to ``--end``):

* **positives**: the boxes of the tracks that entered the statistics and moved consistently (net
  displacement at least ``MOVE_M`` and at least ``STRAIGHT`` of the path they travelled), in every
  sampled frame of their life, *interpolated through the frames where the detector missed them*
  (up to ``GAP_S``): those are the vehicles it did not find, what the fine-tune can gain;
* **negatives**: the boxes of standing tracks the road step left out (``left_out``
  ``off_carriageway``, ``brief``, ``intermittent``, ``unconfirmed``, ``oversize``; path under
  ``STAND_M``): roofs, rooftop units, street furniture, which the base detector calls vehicles;
  crops are centred on them a third of the time, and they are trained as background;
* **ignored** (neither vehicle nor background): every other box of the run (tracks that are
  neither, the base detector's weaker detections at ``IGNORE_SCORE``) and the motion detector's
  moving blobs that no track explains, so that a vehicle the chain did not confirm is not taught
  as background;
* **the motion detector as a cross-check**: it runs over the same frames on the stabilised hover;
  a moving positive track that it never sees move (under ``MOTION_AGREE`` of its moving samples
  overlapped by a motion blob, where at least 5 were looked at) is dropped as a false track.

For stills (``--images DIR``, no video, no tracks) the positives are the base detector's confident
detections that agree under flips and scales: found with flips h and v fused (weighted box fusion,
score at least ``STILL_SCORE``) and at 0.85x and 1.2x the resolution (IoU 0.5); weaker detections are
ignored. Each still is resampled to the working resolution from its detections (``detect_auto``:
no labels).

Then a short fine-tune on CPU (:mod:`harpy.detector.train`'s net, losses and crops: 256 px crops
at the working resolution, batch 16, one-cycle AdamW, one thread), from the base ONNX file
(BatchNorm unfolded with statistics from the flight's crops), exported as an ONNX file that ``harpy
run --detector MODEL.onnx`` takes: the base's metadata (names, working resolution, threshold) and
``adapt``, the provenance (base file and hash, log and hash, run, counts, steps, seed, torch), also
written beside it as MODEL.json. Deterministic: the same inputs, seed and arguments give the same
bytes (torch.manual_seed, deterministic algorithms, one thread; nothing from the clock).
Needs the optional ``train`` extra (torch).
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from harpy.folders import sha256_file as sha256  # the log and base model hashes of the provenance
from harpy.streams.errors import BadInput

MOVE_M = 10.0  # a positive track's net displacement, m
STRAIGHT = 0.6  # ... at least this share of the path it travelled (consistent motion, not jitter)
STAND_M = 3.0  # a negative track's path at most, m
GAP_S = 2.0  # a positive interpolated through misses up to this long
SAMPLE_S = 0.5  # frames sampled every
IGNORE_SCORE = 0.3  # the base detector's detections down to this score are ignored, not background
MOTION_AGREE = 0.2  # a moving positive track the motion detector sees move in under this share is dropped
MOVING_MPS = 2.0  # a sample is moving above this speed (for the motion cross-check)
STILL_SCORE = 0.5  # stills: fused flips score of a positive
NEG_REASONS = ("off_carriageway", "brief", "intermittent", "unconfirmed", "oversize")
CLASSES = {"car": 0, "van": 1, "truck": 2, "bus": 3}


def need_torch():
    try:
        import torch  # noqa: F401
    except ImportError:
        raise BadInput("needs torch, in the optional train extra: pip install 'harpy[train]' "
                       "(torch 2.13.0 CPU)") from None


@dataclass
class Sample:
    """One training image at the working resolution: BGR, labels (n, 6) x0 y0 x1 y1 vis class
    (vis 1 a positive, 0.3 ignored; class -1 unknown), negative centres (k, 2)."""
    image: np.ndarray
    lab: np.ndarray
    neg: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    x0 = np.maximum(a[:, None, 0], b[None, :, 0]); y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2]); y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    ar = lambda q: (q[:, 2] - q[:, 0]) * (q[:, 3] - q[:, 1])
    return inter / (ar(a)[:, None] + ar(b)[None, :] - inter + 1e-9)


# -- pseudo-labels from a run's tracks -------------------------------------------------------------
def classify_tracks(tracks) -> tuple[set, set, dict]:
    """(positive track ids, negative track ids, counts) from a run's tracks.parquet (polars)."""
    import polars as pl

    meas = tracks.filter(pl.col("measured")).sort("track_id", "t_ns")
    pos, neg = set(), set()
    for (tid,), g in meas.group_by(["track_id"], maintain_order=True):
        if len(g) < 5:
            continue
        t = g["t_ns"].to_numpy()
        xy = g.select("x_m", "y_m").to_numpy()
        keep = np.r_[0, np.flatnonzero(np.diff(t // 1_000_000_000)) + 1]  # one sample a second: jitter does not add path
        p = xy[keep]
        path = float(np.hypot(*np.diff(np.r_[p, xy[-1:]], axis=0).T).sum())
        net = float(np.hypot(*(xy[-1] - xy[0])))
        lo = g["left_out"].to_numpy()
        in_stats = float(np.mean(lo == ""))
        if in_stats >= 0.8 and len(g) >= 10 and net >= MOVE_M and net >= STRAIGHT * path:
            pos.add(int(tid))
        elif in_stats == 0.0 and path <= STAND_M and np.isin(lo, NEG_REASONS).all():
            neg.add(int(tid))
    return pos, neg, {"tracks": int(meas["track_id"].n_unique()), "positive_tracks": len(pos),
                      "negative_tracks": len(neg)}


def boxes_at(tracks, ids: set, times: np.ndarray, gap_s: float = GAP_S) -> dict:
    """{t_ns: (boxes (n, 4), classes (n,), interpolated (n,) bool)} of the tracks ``ids`` at ``times``:
    a measured box where the track was measured then, else interpolated between its measured boxes
    either side when they are at most ``gap_s`` apart."""
    import polars as pl

    out = {int(t): ([], [], []) for t in times}
    meas = tracks.filter(pl.col("measured") & pl.col("track_id").is_in(sorted(ids))).sort("track_id", "t_ns")
    for (tid,), g in meas.group_by(["track_id"], maintain_order=True):
        t = g["t_ns"].to_numpy()
        b = g.select("x0_px", "y0_px", "x1_px", "y1_px").to_numpy()
        cls = [CLASSES.get(c, -1) for c in g["class"].to_list()]
        c = int(np.bincount([k for k in cls if k >= 0] or [0]).argmax()) if any(k >= 0 for k in cls) else -1
        for tt in times[(times >= t[0]) & (times <= t[-1])]:
            j = int(np.searchsorted(t, tt))
            if t[j] == tt:
                box, interp = b[j], False
            else:
                if (t[j] - t[j - 1]) > gap_s * 1e9:
                    continue
                w = (tt - t[j - 1]) / (t[j] - t[j - 1])
                box, interp = (1 - w) * b[j - 1] + w * b[j], True
            o = out[int(tt)]
            o[0].append(box); o[1].append(c); o[2].append(interp)
    return {t: (np.array(v[0], float).reshape(-1, 4), np.array(v[1], int), np.array(v[2], bool)) for t, v in out.items()}


def _grab_frames(log: Path, times: set, end_ns: int | None, motion: bool):
    """{t_ns: (BGR frame, gsd_m, reg_ok)} of the frames at ``times``, and {t_ns: motion boxes} of every frame
    (the motion detector on the stabilised frames; empty without ``motion``)."""
    from harpy.operators import detect as motion_detect
    from harpy.operators import stabilise, telemetry
    from harpy.schemas.messages import Detections, Frame, GeoFrame
    from harpy.streams.reader import LogMessage, LogReader
    from harpy.streams.runtime import Runtime, Step

    frames, moving = {}, {}

    def grab(gf):
        if gf.ctx.t_ns in times:
            frames[gf.ctx.t_ns] = (gf.frame.image, float(gf.ctx.gsd_m), bool(gf.ctx.reg_ok))
        return [gf] if motion else []

    def take(d):
        moving[d.ctx.t_ns] = np.asarray(d.xyxy, float).reshape(-1, 4)
        return []
    steps = [Step("telemetry", (LogMessage, Frame), config=telemetry.Config()),
             Step("stabilise", (GeoFrame,), config=stabilise.Config()),
             Step("grab", (GeoFrame,), fn=grab)]
    if motion:
        steps += [Step("motion", (GeoFrame,), config=motion_detect.MotionConfig()),
                  Step("take", (Detections,), fn=take)]
    rt = Runtime(steps, lambda _: None)
    rt.run(LogReader(log), end_ns=end_ns)
    return frames, moving


def flight_samples(log: Path, run_dir: Path, det, end_s: float | None, motion: bool = True,
                   say=lambda s: None) -> tuple[list[Sample], dict]:
    """The training images of one flight (every ``SAMPLE_S``) with their pseudo-labels, and the counts."""
    import polars as pl

    tracks = pl.read_parquet(run_dir / "tracks.parquet")
    if not len(tracks):
        raise BadInput(f"{run_dir / 'tracks.parquet'}: no tracks: nothing to learn the flight from")
    rec = json.loads((run_dir / "run.json").read_text())
    t0 = int(rec["first_frame_ns"])
    end_ns = None if end_s is None else t0 + int(round(end_s * 1e9))
    if end_ns is not None:
        tracks = tracks.filter(pl.col("t_ns") < end_ns)
    pos, neg, counts = classify_tracks(tracks)
    if not pos:
        raise BadInput(f"{run_dir / 'tracks.parquet'}: no track moved consistently on the carriageway "
                       f"({counts['tracks']} tracks): no vehicle to learn the flight from")
    all_t = np.unique(tracks["t_ns"].to_numpy())
    step = max(1, int(round(SAMPLE_S * 1e9 / np.median(np.diff(all_t))))) if len(all_t) > 1 else 1
    times = all_t[::step]
    say(f"{counts['tracks']} tracks: {len(pos)} moving on the carriageway (positives), {len(neg)} standing off it "
        f"(negatives); {len(times)} frames, one every {SAMPLE_S:g} s; reading them")
    frames, moving = _grab_frames(log, set(int(t) for t in times), end_ns, motion)
    P = boxes_at(tracks, pos, times)
    N = boxes_at(tracks, neg, times, gap_s=0.0)
    others = set(tracks["track_id"].unique().to_list()) - pos - neg
    O = boxes_at(tracks, others, times)
    # the motion cross-check: a moving positive sample overlapped by a motion blob (where the hover is steady)
    dropped = set()
    agree = {"samples": 0, "seen": 0}
    if motion and moving:
        mv = tracks.filter(pl.col("measured") & pl.col("track_id").is_in(sorted(pos))
                           & (pl.col("speed_kmh") > MOVING_MPS * 3.6)).sort("track_id", "t_ns")
        per = {}
        for tid, t, *b in mv.select("track_id", "t_ns", "x0_px", "y0_px", "x1_px", "y1_px").iter_rows():
            if t not in moving:
                continue
            m = moving[t]
            hit = bool(len(m)) and _iou(np.array([b], float), m).max() >= 0.2
            n, k = per.get(tid, (0, 0))
            per[tid] = (n + 1, k + hit)
        for tid, (n, k) in per.items():
            agree["samples"] += n; agree["seen"] += k
            if n >= 5 and k < MOTION_AGREE * n:
                dropped.add(int(tid))
        if dropped:
            P = boxes_at(tracks, pos - dropped, times)
            O = boxes_at(tracks, others | dropped, times)
    samples = []
    n_pos = n_interp = n_neg = n_ign = 0
    for t in times:
        t = int(t)
        if t not in frames:
            continue
        img, gsd, _ok = frames[t]
        s = det.scale_for(gsd)
        if s != 1.0:
            img = cv2.resize(img, (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))),
                             interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        pb, pc, pi = P[t]
        nb = N[t][0]
        ign = [O[t][0]]
        wb, ws, _ = det.detect(frames[t][0], s)  # the base's detections down to IGNORE_SCORE (det's pass threshold)
        ign.append(wb)
        if t in moving and len(moving[t]):
            ign.append(moving[t])
        ign = np.concatenate(ign) if ign else np.zeros((0, 4))
        known = np.concatenate([pb, nb]) if len(pb) + len(nb) else np.zeros((0, 4))
        if len(ign) and len(known):
            ign = ign[_iou(ign, known).max(1) < 0.3]
        lab = np.r_[np.c_[pb * s, np.ones(len(pb)), pc], np.c_[ign * s, np.full(len(ign), 0.3), -np.ones(len(ign))]]
        neg_c = np.c_[(nb[:, 0] + nb[:, 2]) / 2, (nb[:, 1] + nb[:, 3]) / 2] * s if len(nb) else np.zeros((0, 2))
        samples.append(Sample(np.ascontiguousarray(img), lab.astype(np.float32).reshape(-1, 6), neg_c.astype(np.float32)))
        n_pos += len(pb); n_interp += int(pi.sum()); n_neg += len(nb); n_ign += len(ign)
    counts.update({"frames": len(samples), "sample_s": SAMPLE_S, "positives": n_pos, "interpolated": n_interp,
                   "negatives": n_neg, "ignored": n_ign, "motion_dropped_tracks": len(dropped),
                   "motion_agreement": None if not agree["samples"] else round(agree["seen"] / agree["samples"], 4)})
    return samples, counts


# -- pseudo-labels of stills -------------------------------------------------------------------------
def still_samples(paths: list[Path], det_flips, det_plain, det_weak, say=lambda s: None) -> tuple[list[Sample], dict]:
    """Training images from stills: confident detections under flips that agree at two other scales."""
    samples, n_pos, n_ign = [], 0, 0
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise BadInput(f"{p}: not a readable image")
        _b, _s, _c, info = det_plain.detect_auto(img)
        sc = info["scale"]
        sx, sy = (sc, sc) if not isinstance(sc, list) else sc
        fb, fs, fc = det_flips.detect(img, (sx, sy) if sx != sy else sx)
        strong = fs >= STILL_SCORE
        agree = strong.copy()
        for k in (0.85, 1.2):
            b, _, _ = det_plain.detect(img, (sx * k, sy * k) if sx != sy else sx * k)
            agree &= (_iou(fb, b).max(1) >= 0.5) if len(b) else False
        weak, _, _ = det_weak.detect(img, (sx, sy) if sx != sy else sx)
        pb, pc = fb[agree], fc[agree]
        ign = np.r_[fb[~agree], weak]
        if len(ign) and len(pb):
            ign = ign[_iou(ign, pb).max(1) < 0.3]
        w = cv2.resize(img, (max(1, round(img.shape[1] * sx)), max(1, round(img.shape[0] * sy))), interpolation=cv2.INTER_AREA)
        S = np.array([sx, sy, sx, sy])
        lab = np.r_[np.c_[pb * S, np.ones(len(pb)), pc], np.c_[ign * S, np.full(len(ign), 0.3), -np.ones(len(ign))]]
        samples.append(Sample(w, lab.astype(np.float32).reshape(-1, 6)))
        n_pos += len(pb); n_ign += len(ign)
        say(f"{p.name}: {len(pb)} positives, {len(ign)} ignored (x{sx:.3f}, {sy:.3f})")
    return samples, {"images": len(samples), "positives": n_pos, "ignored": n_ign}


# -- the fine-tune -----------------------------------------------------------------------------------
def _batch(rng, samples: list[Sample], n: int, hard: float):
    import torch

    from . import train

    xs, H, HW, BT, BW, CT = [], [], [], [], [], []
    looks = train.NadirLooks(hard=hard)
    for _ in range(n):
        sm = samples[rng.integers(len(samples))]
        img, lab = train.augment_nadir(rng, sm.image, sm.lab, scale_range=(0.9, 1.1), looks=looks, hard=sm.neg)
        h, hw, bt, bw, ct = train.targets(lab)
        xs.append(img[..., ::-1].transpose(2, 0, 1)); H.append(h); HW.append(hw); BT.append(bt); BW.append(bw); CT.append(ct)
    x = torch.from_numpy(np.ascontiguousarray(np.stack(xs))).float() / 255.0
    return x, *(torch.from_numpy(np.stack(a)) for a in (H, HW, BT, BW, CT))


def fine_tune(base: Path, samples: list[Sample], out: Path, provenance: dict, steps: int, seed: int,
              batch: int = 16, lr: float = 5e-4, hard: float = 0.33, say=lambda s: None) -> dict:
    """Fine-tune ``base`` (an ONNX file of :mod:`harpy.detector.train`) on ``samples``; write ``out``
    (and OUT.json) with the base's metadata and ``adapt`` = ``provenance`` plus the run's arguments."""
    import onnx
    import torch
    import torch.nn.functional as F

    from . import train

    if not samples:
        raise BadInput("no images to adapt on")
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    net = train.Net()
    crng = np.random.default_rng(seed + 7919)
    train.load_onnx(net, base, [_batch(crng, samples, batch, 0.0)[0] for _ in range(4)])
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    net.train()
    for k in range(steps):
        x, h, hw, bt, bw, ct = _batch(rng, samples, batch, hard)
        ph, pb, pc = net(x)
        lh = train.focal(ph[:, 0], h, hw)
        lb = train.giou_loss(pb, bt, bw)
        lc = F.cross_entropy(pc, ct, ignore_index=-1) if (ct >= 0).any() else pc.sum() * 0
        loss = lh + 2.0 * lb + 0.2 * lc
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if k % 50 == 0 or k == steps - 1:
            say(f"step {k:4d}/{steps}  heat {lh.item():.3f}  giou {lb.item():.3f}  cls {lc.item():.3f}")
    m = onnx.load(str(base))
    meta = {p.key: p.value for p in m.metadata_props}
    prov = {**provenance, "steps": steps, "seed": seed, "batch": batch, "lr": lr, "hard_frac": hard,
            "crop_px": train.CROP, "threads": 1, "torch": torch.__version__}
    meta["adapt"] = json.dumps(prov, sort_keys=True)
    meta["harpy_model"] = f"{meta.get('harpy_model', 'harpy-vehicles')}-adapted"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial.onnx")
    train.export(net, tmp, meta)
    tmp.replace(out)
    out.with_suffix(".json").write_text(json.dumps({"adapt": prov}, indent=1, sort_keys=True) + "\n")
    return prov


def _base(detector: str | None) -> Path:
    from harpy.operators.onnx_detect import OnnxConfig
    from harpy.pipeline import detector_config

    cfg = detector_config(detector)
    if not isinstance(cfg, OnnxConfig):
        raise BadInput(f"--detector {detector}: the motion detector has no weights to adapt; give harpy, harpy-real "
                       "or a MODEL.onnx that harpy.detector.train exported")
    p = Path(cfg.model)
    if not p.is_file():
        raise BadInput(f"--detector {detector}: {p}: no such file")
    import onnx

    m = onnx.load(str(p))
    names = {i.name for i in m.graph.initializer}
    if "net.heat.weight" not in names:
        raise BadInput(f"--detector {p}: not a model harpy.detector.train exported (no net.heat weights): only Harpy's "
                       "own detector can be adapted")
    return p


def adapt_log(log: Path, out: Path, detector: str | None = None, run_dir: Path | None = None,
              end_s: float | None = None, steps: int = 400, seed: int = 0, batch: int = 16, lr: float = 5e-4,
              motion: bool = True, say=lambda s: None) -> dict:
    """``harpy adapt LOG -o OUT``: pseudo-labels from the flight, fine-tune, export (module docstring)."""
    from harpy.operators.onnx_detect import OnnxConfig
    from harpy.pipeline import load_config, run

    need_torch()
    log = Path(log)
    if not log.is_file():
        raise BadInput(f"{log}: no such file")
    base = _base(detector)
    log_hash = sha256(log)
    with tempfile.TemporaryDirectory(prefix="harpy-adapt-") as tmp:
        if run_dir is None:
            say(f"running the chain on {log} with {base.name}" + (f" up to {end_s:g} s" if end_s is not None else ""))
            run_dir = Path(tmp) / "run"
            run(log, run_dir, load_config(None, None, str(base)), end_s=end_s, progress=False)
            run_label = None
        else:
            run_dir = Path(run_dir)
            if not (run_dir / "run.json").is_file() or not (run_dir / "tracks.parquet").is_file():
                raise BadInput(f"--run {run_dir}: not a finished harpy run folder (no run.json and tracks.parquet)")
            rec = json.loads((run_dir / "run.json").read_text())
            if rec.get("input", {}).get("sha256") not in (None, log_hash):
                raise BadInput(f"--run {run_dir}: a run of another log ({rec['input'].get('path')}), not {log}")
            run_label = run_dir.name
            used = Path(str(rec.get("config", {}).get("detect", {}).get("model", ""))).name
            if used and used != base.name:
                say(f"--run {run_dir} was made with {used}, not {base.name}: its tracks label the flight all the same")
        det = OnnxConfig(str(base), score_threshold=IGNORE_SCORE, threads=1).build()
        samples, counts = flight_samples(log, run_dir, det, end_s, motion=motion, say=say)
    say(f"{counts['frames']} frames: {counts['positives']} positives ({counts['interpolated']} interpolated through "
        f"misses), {counts['negatives']} negatives, {counts['ignored']} ignored; motion agreement "
        f"{counts['motion_agreement']}, {counts['motion_dropped_tracks']} tracks dropped")
    prov = {"base": {"file": base.name, "sha256": sha256(base)}, "log": {"file": log.name, "sha256": log_hash},
            "run": run_label, "end_s": end_s, "motion": motion, "pseudo_labels": counts}
    return fine_tune(base, samples, Path(out), prov, steps, seed, batch, lr, say=say)


def adapt_images(folders: list[Path], out: Path, detector: str | None = None, steps: int = 400, seed: int = 0,
                 batch: int = 16, lr: float = 5e-4, say=lambda s: None) -> dict:
    """``harpy adapt --images DIR -o OUT``: stills, no labels read (module docstring)."""
    from harpy.operators.onnx_detect import OnnxConfig

    from .images import IMAGE_EXT

    need_torch()
    base = _base(detector)
    paths = []
    for f in folders:
        f = Path(f)
        d = f / "images" if (f / "images").is_dir() else f
        if not d.is_dir():
            raise BadInput(f"--images {f}: no such folder")
        paths += sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_EXT)
    if not paths:
        raise BadInput(f"--images {' '.join(map(str, folders))}: no images ({', '.join(IMAGE_EXT)})")
    plain = OnnxConfig(str(base), threads=1).build()
    flips = OnnxConfig(str(base), threads=1, flips="hv", pad_px=32).build()
    weak = OnnxConfig(str(base), threads=1, score_threshold=IGNORE_SCORE).build()
    samples, counts = still_samples(paths, flips, plain, weak, say=say)
    if not counts["positives"]:
        raise BadInput(f"--images: the base detector agrees with itself on no vehicle in {len(paths)} images: "
                       "nothing to learn from")
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode()); h.update(sha256(p).encode())
    prov = {"base": {"file": base.name, "sha256": sha256(base)}, "images": {"count": len(paths), "sha256": h.hexdigest()},
            "pseudo_labels": counts}
    return fine_tune(base, samples, Path(out), prov, steps, seed, batch, lr, hard=0.0, say=say)
