"""Stateful: register every frame to the reference frame, so a hovering drone's drift is no motion.

The frame's luma (the decoder's own plane: no colour conversion) is shrunk to ``proc_width`` by
halving with area averaging. Corners of the reference frame (the first one) are followed into
every frame by Lucas-Kanade optical flow, started from where the previous frame's transform puts
them, and a similarity (rotation, uniform scale, translation) is fitted to the pairs with RANSAC:
sub-pixel, and about a millisecond a 1080p frame. Moving vehicles are masked out: a corner whose
patch no longer looks like the reference's (a vehicle drove onto it, or off it) is not used,
and what moves anyway is a RANSAC outlier. When too few corners agree, ORB features matched to
the reference's start it again. The fitted transform ``A_ref`` maps this frame's pixels to the
reference's; its scale follows the altitude drift, so the ground frame of the run is the
reference frame at the reference altitude's GSD, placed on the Earth by the reference frame's
telemetry (``FrameContext.anchor``: :mod:`schemas.geo`).

When too few features agree (``min_inliers``), the last good transform is kept and the frame
is flagged (``reg_ok`` False), never silently.

**The road frame.** A road diagonal in the image puts its vehicles diagonal too: their axis-aligned
boxes are loose and those of vehicles side by side overlap, so the detector and the tracker work in
the reference frame turned to the road (``FrameContext.turn_deg``, :meth:`~schemas.messages.FrameContext.turned`).
The turn is ``turn_deg`` when given, else measured on the reference frame (:func:`edge_turn`): the
dominant orientation of its edges modulo 90 degrees (a road's kerbs, markings and vehicles; a
city's blocks, which run with its streets), used where it lies at least ``turn_min_deg`` off the
image's axes and its edges outnumber those along the axes (``TURN_PEAK``: a junction of a diagonal
road with an aligned one, which no turn serves, is not turned); else 0 (no turn, no cost).
Modulo 90: the detector finds vehicles along either axis, so a crossroads needs no turn.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from harpy.schemas.geo import Anchor
from harpy.schemas.messages import GeoFrame
from harpy.streams.validate import MAX_FRAME_PX, Limit, checked

TURN_PEAK = 2.0  # the edges along the dominant orientation against those along the image's axes: below this, no turn
TURN_BIN_DEG = 0.5  # the orientation histogram's bins (the measured turn is a multiple of this)
TURN_SIGMA_PX = 1.5  # smoothing before the gradients: a bare 3x3 Sobel pulls orientations toward the axes (2 degrees
#                      of 35 on the simulator's diagonal highway at 480 px; 0.1 with this)


def edge_turn(gray: np.ndarray) -> tuple[float, float]:
    """(turn, peak) of a grey image: ``turn`` in (-45, 45] degrees (as :func:`cv2.getRotationMatrix2D`
    takes it) lines its dominant edges up with the image's axes; ``peak`` how far that orientation
    stands out over the image's axes (the smoothed histogram's top over its value at 0 degrees: 1 where
    the axes hold as many edges, as at a crossroads of a diagonal road and an aligned one, where no
    turn serves both). Gradients by Sobel after a Gaussian of ``TURN_SIGMA_PX``; each orientation
    modulo 90 degrees, weighted by its squared magnitude (edges over texture), in ``TURN_BIN_DEG`` bins
    smoothed circularly by a 2-degree Gaussian. Deterministic: integer bins."""
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), TURN_SIGMA_PX)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)[5:-5, 5:-5]
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)[5:-5, 5:-5]
    n = int(round(90 / TURN_BIN_DEG))
    if gx.size == 0:
        return 0.0, 1.0
    a = np.degrees(np.arctan2(gy, gx)) % 90.0
    b = np.minimum((a / TURN_BIN_DEG).astype(np.int64), n - 1)
    hist = np.bincount(b.ravel(), weights=(gx * gx + gy * gy).ravel().astype(np.float64), minlength=n)
    if not hist.sum() > 0:
        return 0.0, 1.0
    h = int(round(6 / TURN_BIN_DEG))
    k = np.exp(-0.5 * (np.arange(-h, h + 1) / (2.0 / TURN_BIN_DEG)) ** 2)
    smooth = np.convolve(np.r_[hist[-h:], hist, hist[:h]], k, "valid")
    i = int(np.argmax(smooth))
    deg = (i + 0.5) * TURN_BIN_DEG
    axis = max(smooth[0], smooth[-1])  # the bins either side of 0 degrees
    return (deg - 90.0 if deg > 45.0 else deg), float(smooth[i] / max(axis, 1e-12))


@checked({
    "proc_width": Limit(32, MAX_FRAME_PX, kind="int", unit="px"),
    "corners": Limit(10, 10_000, kind="int"),
    "lk_window": Limit(3, 101, kind="int", unit="px"),
    "lk_levels": Limit(0, 8, kind="int"),
    "max_patch_err": Limit(0, 255, lo_open=True, what="grey levels"),
    "ransac_px": Limit(0, 50, lo_open=True, unit="px"),
    "min_inliers": Limit(3, 10_000, kind="int"),
    "max_features": Limit(10, 100_000, kind="int"),
    "turn_deg": Limit(-45, 45, optional=True, unit="deg", what="the road frame's turn; none: measured, 0: none"),
    "turn_min_deg": Limit(0, 45, unit="deg", what="a measured turn smaller than this is none"),
})
@dataclass(frozen=True)
class Config:
    """``proc_width``: width the registration works at, px (smaller is faster, coarser);
    ``corners``: reference corners followed; ``lk_window``/``lk_levels``: Lucas-Kanade window (px
    at proc width) and pyramid levels above it (the previous transform's guess is within a pixel
    or two for a hovering drone); ``max_patch_err``: a followed corner whose patch differs from the
    reference's by more than this mean grey level (or three times the frame's median) is not used;
    ``ransac_px``: inlier threshold at proc width; ``min_inliers``: fewer agreeing pairs keep the
    previous transform; ``max_features``: ORB features of the fallback; ``turn_deg``: the turn
    (degrees, counter-clockwise on the screen) from the reference frame to the road frame the
    detector and the tracker work in (None: measured on the reference frame, :func:`edge_turn`; 0:
    none); ``turn_min_deg``: a measured turn under this is none (a road along the image's axes)."""

    proc_width: int = 480
    corners: int = 200
    lk_window: int = 9
    lk_levels: int = 1
    max_patch_err: float = 6.0
    ransac_px: float = 0.75
    min_inliers: int = 40
    max_features: int = 1000
    turn_deg: float | None = None
    turn_min_deg: float = 10.0

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


@dataclass
class State:
    ref_pts: np.ndarray | None = None      # (N, 2) float32 ORB keypoints of the reference, proc scale
    ref_desc: np.ndarray | None = None     # (N, 32) uint8
    gsd_ref_m: float | None = None         # metres per reference pixel (full resolution)
    last_A: np.ndarray | None = None       # 2x3, frame px -> reference px (full resolution)
    ref_gray: np.ndarray | None = None     # the reference frame, proc scale
    ref_corners: np.ndarray | None = None  # (N, 2) float32 corners of the reference, proc scale
    anchor: Anchor | None = None           # the reference frame on the Earth (its telemetry's fix)
    anchor_why: str = ""                   # why there is none
    turn_deg: float = 0.0                  # reference frame -> road frame (FrameContext.turn_deg)


def shrink(gray: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """``gray`` area-averaged down to about ``width`` px (halvings first: OpenCV's fast path), and the
    3x3 matrix from full-resolution pixel coordinates to the shrunk image's (pixel centres kept)."""
    S = np.eye(3)
    while gray.shape[1] >= 2 * width:
        h, w = gray.shape
        small = cv2.resize(gray, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        S = _resize_matrix(w, h, w // 2, h // 2) @ S
        gray = small
    if gray.shape[1] > width:
        h, w = gray.shape
        h2 = max(1, int(round(h * width / w)))
        small = cv2.resize(gray, (width, h2), interpolation=cv2.INTER_AREA)
        S = _resize_matrix(w, h, width, h2) @ S
        gray = small
    return gray, S


def _resize_matrix(w, h, w2, h2) -> np.ndarray:
    sx, sy = w2 / w, h2 / h
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st
        self._orb = cv2.ORB_create(nfeatures=cfg.max_features, fastThreshold=20)
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self._scale: dict = {}  # frame shape -> (S, S^-1) of its shrinking

    def snapshot(self) -> State:
        s = self.st
        cp = lambda a: None if a is None else a.copy()  # noqa: E731
        return State(cp(s.ref_pts), cp(s.ref_desc), s.gsd_ref_m, cp(s.last_A), cp(s.ref_gray), cp(s.ref_corners),
                     s.anchor, s.anchor_why, s.turn_deg)

    def on_eof(self) -> list:
        return []

    def road_frame(self, road_deg: float | None = None) -> dict:
        """For run.json: the turn from the reference frame to the road frame and where it came from; with
        ``road_deg`` (the road's angle the road step learned from the tracks, ground frame) how far that
        road lies off the road frame's axes, and a ``warning`` where it is ``turn_min_deg`` or more (the
        edges said another direction than the traffic: a junction, a building grid off the street's),
        with the turn that lines that road up; none where ``turn_deg`` 0 was given (no turn wanted)."""
        source = "config" if self.cfg.turn_deg is not None else "measured"
        rec = {"turn_deg": self.st.turn_deg, "source": source if self.st.ref_gray is not None else "no frame"}
        if road_deg is not None:
            # the ground frame's y is up, the pixels' down: a road at +a in the ground is at -a on the screen
            off = (-road_deg - self.st.turn_deg + 45.0) % 90.0 - 45.0
            rec["road_off_axis_deg"] = round(off, 3)
            if abs(off) >= self.cfg.turn_min_deg and self.cfg.turn_deg != 0:  # 0 given: no turn wanted
                want = round((-road_deg + 45.0) % 90.0 - 45.0, 1)
                rec["warning"] = (f"the road learned from the tracks lies {abs(off):.1f} degrees off the road frame's axes "
                                  f"(turn {self.st.turn_deg:g}, {source}): give [stabilise] turn_deg = {want:g} "
                                  "(or 0 for none) and run again")
        return rec

    def on_item(self, gf: GeoFrame) -> list:
        cfg, st = self.cfg, self.st
        fr = gf.frame
        luma = fr.luma if fr.luma is not None else cv2.cvtColor(fr.image, cv2.COLOR_BGR2GRAY)
        gray, S = shrink(luma, cfg.proc_width)
        if luma.shape not in self._scale:
            self._scale[luma.shape] = (S, np.linalg.inv(S))
        S, S_inv = self._scale[luma.shape]
        if st.ref_gray is None:
            kps, st.ref_desc = self._orb.detectAndCompute(gray, None)
            st.ref_pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
            st.ref_gray = gray
            c = cv2.goodFeaturesToTrack(gray, maxCorners=cfg.corners, qualityLevel=0.01, minDistance=6)
            st.ref_corners = np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2).astype(np.float32)
            st.gsd_ref_m = gf.ctx.gsd_m
            st.anchor, st.anchor_why = gf.ctx.geo, gf.ctx.geo_why
            st.last_A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
            if cfg.turn_deg is not None:
                st.turn_deg = float(cfg.turn_deg)
            else:
                turn, peak = edge_turn(gray)
                st.turn_deg = turn if abs(turn) >= cfg.turn_min_deg and peak >= TURN_PEAK else 0.0
            ctx = replace(gf.ctx, A_ref=st.last_A.copy(), reg_ok=True, reg_inliers=len(st.ref_corners),
                          gsd_ref_m=st.gsd_ref_m, anchor=st.anchor, anchor_why=st.anchor_why, turn_deg=st.turn_deg)
            return [GeoFrame(gf.frame, ctx)]
        A, inliers, ok = self._lk(gray, st.last_A, S, S_inv)
        if not ok:
            A, inliers, ok = self._orb_ransac(gray, S, S_inv)
            if ok:
                A2, inl2, ok2 = self._lk(gray, A, S, S_inv)
                if ok2:
                    A, inliers = A2, inl2
        if ok:
            st.last_A = A
        ctx = replace(gf.ctx, A_ref=st.last_A.copy(), reg_ok=ok, reg_inliers=inliers, gsd_ref_m=st.gsd_ref_m,
                      anchor=st.anchor, anchor_why=st.anchor_why, turn_deg=st.turn_deg)
        return [GeoFrame(gf.frame, ctx)]

    def _lk(self, gray, A0, S, S_inv):
        """Follow the reference corners into this frame from A0's guess; (A, inliers, ok)."""
        cfg, st = self.cfg, self.st
        ref = st.ref_corners
        if ref is None or len(ref) < cfg.min_inliers:
            return None, 0, False
        A_proc = (S @ np.vstack([A0, [0, 0, 1]]) @ S_inv)[:2]
        inv = cv2.invertAffineTransform(A_proc)
        guess = (ref @ inv[:, :2].T + inv[:, 2]).astype(np.float32)
        win = (cfg.lk_window, cfg.lk_window)
        cur, status, err = cv2.calcOpticalFlowPyrLK(st.ref_gray, gray, ref.reshape(-1, 1, 2), guess.reshape(-1, 1, 2),
                                                    winSize=win, maxLevel=cfg.lk_levels, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                                    criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
        good = status.ravel() == 1
        err = err.ravel()
        if good.any():
            # patches that changed since the reference: a vehicle on the corner, or gone from it
            good &= err <= max(cfg.max_patch_err, 3.0 * float(np.median(err[good])))
        src, dst = cur.reshape(-1, 2)[good], ref[good]
        if len(src) < cfg.min_inliers:
            return None, 0, False
        M, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=cfg.ransac_px,
                                             maxIters=1000, confidence=0.999, refineIters=10)
        if M is None or int(inl.sum()) < cfg.min_inliers:
            return None, 0, False
        A = (S_inv @ np.vstack([M, [0, 0, 1]]) @ S)[:2]
        return A, int(inl.sum()), True

    def _orb_ransac(self, gray, S, S_inv):
        cfg, st = self.cfg, self.st
        kps, desc = self._orb.detectAndCompute(gray, None)
        pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        A, inliers, ok = None, 0, False
        if desc is not None and len(pts) >= cfg.min_inliers and st.ref_desc is not None:
            matches = self._bf.match(desc, st.ref_desc)
            if len(matches) >= cfg.min_inliers:
                src = pts[[m.queryIdx for m in matches]]
                dst = st.ref_pts[[m.trainIdx for m in matches]]
                M, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=2 * cfg.ransac_px,
                                                     maxIters=2000, confidence=0.999, refineIters=10)
                if M is not None:
                    inliers = int(inl.sum())
                    if inliers >= cfg.min_inliers:
                        A = (S_inv @ np.vstack([M, [0, 0, 1]]) @ S)[:2]
                        ok = True
        return A, inliers, ok
