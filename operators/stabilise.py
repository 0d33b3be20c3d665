"""Stateful: register every frame to the reference frame, so a hovering drone's drift is no motion.

Corners of the reference frame (the first one) are followed into every frame by pyramidal
Lucas-Kanade optical flow, started from where the previous frame's transform puts them, and a
similarity (rotation, uniform scale, translation) is fitted to the pairs with RANSAC: sub-pixel,
and a few milliseconds a frame. Moving vehicles are masked out: corners that fall on pixels
that changed since the previous frame (once both are aligned) are not used, and what moves
anyway is a RANSAC outlier. When too few corners agree, ORB features matched to the
reference's start it again. The fitted transform
``A_ref`` maps this frame's pixels to the reference's; its scale follows the altitude drift, so
the ground frame of the run is the reference frame at the reference altitude's GSD.

When too few features agree (``min_inliers``), the last good transform is kept and the frame
is flagged (``reg_ok`` False), never silently.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from schemas.messages import GeoFrame


@dataclass(frozen=True)
class Config:
    """``proc_width``: width the registration works at, px (smaller is faster, coarser);
    ``max_features``: ORB features per frame; ``ransac_px``: inlier threshold at proc width;
    ``min_inliers``: fewer agreeing matches keep the previous transform; ``motion_threshold``:
    grey-level change that marks a moving pixel."""

    proc_width: int = 960
    max_features: int = 1000
    ransac_px: float = 1.5
    min_inliers: int = 40
    motion_threshold: int = 18
    corners: int = 400

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


@dataclass
class State:
    ref_pts: np.ndarray | None = None      # (N, 2) float32 at proc scale
    ref_desc: np.ndarray | None = None     # (N, 32) uint8
    gsd_ref_m: float | None = None         # metres per reference pixel (full resolution)
    last_A: np.ndarray | None = None       # 2x3, frame px -> reference px (full resolution)
    prev_gray: np.ndarray | None = None    # previous frame in reference coordinates, proc scale
    ref_gray: np.ndarray | None = None     # the reference frame, proc scale
    ref_corners: np.ndarray | None = None  # (N, 2) float32 corners of the reference, proc scale


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st
        self._orb = cv2.ORB_create(nfeatures=cfg.max_features, fastThreshold=20)
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)

    def snapshot(self) -> State:
        s = self.st
        cp = lambda a: None if a is None else a.copy()  # noqa: E731
        return State(cp(s.ref_pts), cp(s.ref_desc), s.gsd_ref_m, cp(s.last_A), cp(s.prev_gray), cp(s.ref_gray),
                     cp(s.ref_corners))

    def on_eof(self) -> list:
        return []

    def _features(self, gray: np.ndarray, mask: np.ndarray | None):
        kps, desc = self._orb.detectAndCompute(gray, mask)
        pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        return pts, desc

    def on_item(self, gf: GeoFrame) -> list:
        cfg, st = self.cfg, self.st
        img = gf.frame.image
        W = img.shape[1]
        s = min(1.0, cfg.proc_width / W)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if s < 1.0:
            gray = cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        gray = cv2.GaussianBlur(gray, (3, 3), 0.8)  # sensor noise makes corners that do not repeat
        S = np.array([[s, 0, 0], [0, s, 0], [0, 0, 1.0]])
        if st.ref_pts is None:
            st.ref_pts, st.ref_desc = self._features(gray, None)
            st.ref_gray = gray
            c = cv2.goodFeaturesToTrack(gray, maxCorners=cfg.corners, qualityLevel=0.01, minDistance=8)
            st.ref_corners = np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2).astype(np.float32)
            st.gsd_ref_m = gf.ctx.gsd_m
            st.last_A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
            st.prev_gray = gray
            ctx = replace(gf.ctx, A_ref=st.last_A.copy(), reg_ok=True, reg_inliers=len(st.ref_pts), gsd_ref_m=st.gsd_ref_m)
            return [GeoFrame(gf.frame, ctx)]
        # moving pixels: differences to the previous frame once both are in reference coordinates
        A_proc = (S @ np.vstack([st.last_A, [0, 0, 1]]) @ np.linalg.inv(S))[:2]
        warped = cv2.warpAffine(gray, A_proc, (gray.shape[1], gray.shape[0]), flags=cv2.INTER_LINEAR)
        moving = cv2.absdiff(warped, st.prev_gray) > cfg.motion_threshold
        moving = cv2.dilate(moving.astype(np.uint8), np.ones((9, 9), np.uint8))
        A, inliers, ok = self._lk(gray, moving, st.last_A, S)
        if not ok:
            # the fallback's feature mask, in this frame's coordinates (only built when needed)
            mask = cv2.warpAffine(1 - moving, cv2.invertAffineTransform(A_proc), (gray.shape[1], gray.shape[0]),
                                  flags=cv2.INTER_NEAREST, borderValue=1).astype(np.uint8) * 255
            A, inliers, ok = self._orb_ransac(gray, mask, S)
            if ok:
                A2, inl2, ok2 = self._lk(gray, moving, A, S)
                if ok2:
                    A, inliers = A2, inl2
        if ok:
            st.last_A = A
            A_proc = (S @ np.vstack([A, [0, 0, 1]]) @ np.linalg.inv(S))[:2]
            warped = cv2.warpAffine(gray, A_proc, (gray.shape[1], gray.shape[0]), flags=cv2.INTER_LINEAR)
        st.prev_gray = warped
        ctx = replace(gf.ctx, A_ref=st.last_A.copy(), reg_ok=ok, reg_inliers=inliers, gsd_ref_m=st.gsd_ref_m)
        return [GeoFrame(gf.frame, ctx)]

    def _lk(self, gray, moving, A0, S):
        """Follow the reference corners into this frame from A0's guess; (A, inliers, ok)."""
        cfg, st = self.cfg, self.st
        ref = st.ref_corners
        if ref is None or len(ref) < cfg.min_inliers:
            return None, 0, False
        A_proc = (S @ np.vstack([A0, [0, 0, 1]]) @ np.linalg.inv(S))[:2]
        inv = cv2.invertAffineTransform(A_proc)
        guess = (ref @ inv[:, :2].T + inv[:, 2]).astype(np.float32)
        h, w = gray.shape
        # corners on moving pixels (in reference coordinates) are not used
        ri = np.clip(ref[:, 1].astype(int), 0, h - 1)
        ci = np.clip(ref[:, 0].astype(int), 0, w - 1)
        still = moving[ri, ci] == 0
        cur, status, _ = cv2.calcOpticalFlowPyrLK(st.ref_gray, gray, ref[still].reshape(-1, 1, 2), guess[still].reshape(-1, 1, 2),
                                                 winSize=(15, 15), maxLevel=2, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                                 criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
        good = status.ravel() == 1
        src, dst = cur.reshape(-1, 2)[good], ref[still][good]
        if len(src) < cfg.min_inliers:
            return None, 0, False
        M, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=0.5 * cfg.ransac_px,
                                             maxIters=1000, confidence=0.999, refineIters=10)
        if M is None or int(inl.sum()) < cfg.min_inliers:
            return None, 0, False
        A = (np.linalg.inv(S) @ np.vstack([M, [0, 0, 1]]) @ S)[:2]
        return A, int(inl.sum()), True

    def _orb_ransac(self, gray, mask, S):
        cfg, st = self.cfg, self.st
        pts, desc = self._features(gray, mask)
        A, inliers, ok = None, 0, False
        if desc is not None and len(pts) >= cfg.min_inliers and st.ref_desc is not None:
            matches = self._bf.match(desc, st.ref_desc)
            if len(matches) >= cfg.min_inliers:
                src = pts[[m.queryIdx for m in matches]]
                dst = st.ref_pts[[m.trainIdx for m in matches]]
                M, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=cfg.ransac_px,
                                                     maxIters=2000, confidence=0.999, refineIters=10)
                if M is not None:
                    inliers = int(inl.sum())
                    if inliers >= cfg.min_inliers:
                        A = (np.linalg.inv(S) @ np.vstack([M, [0, 0, 1]]) @ S)[:2]
                        ok = True
        return A, inliers, ok
