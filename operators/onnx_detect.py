"""Stateless (per frame): vehicle detection with a CNN through ONNX Runtime.

The models the common YOLO families export are read as they are, told apart by their output
shape and the model's metadata (Ultralytics exports carry ``names``, whose length tells
(1, 4 + C, N) from (1, N, 5 + C); YOLOX exports carry none):

=================  =====================  ==============================================
layout             output shape           rows
=================  =====================  ==============================================
``yolov8``         (1, 4 + C, N)          cx, cy, w, h, C class scores (v8, v9, v11...)
``yolov5``         (1, N, 5 + C)          cx, cy, w, h, objectness, C class scores
``end2end``        (1, N, 6)              x0, y0, x1, y1, score, class (NMS-free / one-to-one)
``yolox``          (1, N, 5 + C)          as yolov5, no ``names`` metadata; BGR 0-255 input,
                                          top-left letterbox
=================  =====================  ==============================================

Frames are letterboxed to the model's input (padding 114), boxes are thresholded by score,
filtered to vehicle classes (car, van, truck, bus; COCO 2, 5, 7 for 80-class models, all for
a vehicles-only model) and merged by non-maximum suppression. Large frames with small vehicles
can be cut into overlapping tiles (``tile_px``, ``tile_overlap``); boxes from all tiles are
merged by one more suppression, so a vehicle on a tile border is found once.

Reproducible: the session has a fixed thread count, sequential execution and a pinned graph
optimisation level (ORT_ENABLE_ALL; FACTS.md: bit-identical outputs across runs and thread
counts then, checked again for this level with our model at 1, 2 and 4 threads).
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from harpy.schemas.messages import Detections, GeoFrame, bounds_in, box_corners, turn_matrix
from harpy.schemas.truth import CLASSES
from harpy.streams.errors import BadInput
from harpy.streams.validate import MAX_FRAME_PX, MAX_GSD_M, MIN_GSD_M, Limit, check, checked, escape, shown

PAD_FILLS = ("grey", "mean", "reflect")
FLIPS = ("none", "h", "hv")
COCO_VEHICLES = {2: 0, 7: 2, 5: 3}  # COCO car, truck, bus -> harpy car, truck, bus (schemas.truth.CLASSES)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression, highest score first (ties by index)."""
    order = np.lexsort((np.arange(len(scores)), -scores))
    keep = []
    x0, y0, x1, y1 = boxes.T
    area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
    while len(order):
        i = order[0]
        keep.append(i)
        rest = order[1:]
        w = np.clip(np.minimum(x1[i], x1[rest]) - np.maximum(x0[i], x0[rest]), 0, None)
        h = np.clip(np.minimum(y1[i], y1[rest]) - np.maximum(y0[i], y0[rest]), 0, None)
        inter = w * h
        ov = inter / np.maximum(area[i] + area[rest] - inter, 1e-9)
        order = rest[ov < iou]
    return np.array(keep, np.int64)


def fuse(boxes: np.ndarray, scores: np.ndarray, cls: np.ndarray, passes: int, iou: float):
    """Weighted box fusion of ``passes`` detections of one image (test-time flips): clusters of boxes
    overlapping the strongest by ``iou`` or more become one box, their score-weighted mean, scored by
    the sum of their scores over ``passes`` (a vehicle every pass finds keeps its mean score, one
    found by a single pass of four gets a quarter of it); the class is the strongest box's.

    >>> b, s, c = fuse(np.array([[0., 0, 10, 10], [2, 0, 12, 10]]), np.array([0.6, 0.2]), np.zeros(2, int), 2, 0.5)
    >>> b.round(2).tolist(), s.round(2).tolist()
    ([[0.5, 0.0, 10.5, 10.0]], [0.4])
    """
    order = np.lexsort((np.arange(len(scores)), -scores))
    x0, y0, x1, y1 = boxes.T
    area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
    B, S, C = [], [], []
    while len(order):
        i, rest = order[0], order[1:]
        w = np.clip(np.minimum(x1[i], x1[rest]) - np.maximum(x0[i], x0[rest]), 0, None)
        h = np.clip(np.minimum(y1[i], y1[rest]) - np.maximum(y0[i], y0[rest]), 0, None)
        inter = w * h
        hit = inter / np.maximum(area[i] + area[rest] - inter, 1e-9) >= iou
        members = np.r_[i, rest[hit]][:passes]  # at most one box a pass, the strongest first
        wts = scores[members]
        B.append((boxes[members] * wts[:, None]).sum(0) / wts.sum())
        S.append(wts.sum() / passes)
        C.append(cls[i])
        order = rest[~hit]
    if not B:
        return boxes[:0], scores[:0], cls[:0]
    return np.array(B), np.array(S), np.array(C, cls.dtype)


def contained(boxes: np.ndarray, ratio: float) -> np.ndarray:
    """Mask of boxes that are a part of a longer vehicle's box: at least ``ratio`` of their area inside
    a box over 1.5 times larger that is elongated (2:1 or more) and whose long axis they sit on (the
    rear of a truck found twice). Boxes on a diagonal road, with no long axis, are never dropped."""
    n = len(boxes)
    if n < 2:
        return np.zeros(n, bool)
    x0, y0, x1, y1 = boxes.T
    w, h = np.maximum(x1 - x0, 1e-9), np.maximum(y1 - y0, 1e-9)
    area = w * h
    iw = np.clip(np.minimum(x1[:, None], x1[None]) - np.maximum(x0[:, None], x0[None]), 0, None)
    ih = np.clip(np.minimum(y1[:, None], y1[None]) - np.maximum(y0[:, None], y0[None]), 0, None)
    inside = iw * ih / area[:, None] >= ratio                       # [i, j]: i inside j
    bigger = area[None, :] > 1.5 * area[:, None]
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    horiz = (w >= 2 * h)[None, :] & (np.abs(cy[:, None] - cy[None, :]) <= 0.25 * h[None, :])
    vert = (h >= 2 * w)[None, :] & (np.abs(cx[:, None] - cx[None, :]) <= 0.25 * w[None, :])
    return (inside & bigger & (horiz | vert)).any(1)


def _bad_meta(p: Path, key: str, value, problem: str, plausible: str) -> BadInput:
    return BadInput(f"{p}: metadata {key} = {shown(value)}: {problem} (plausible {plausible}); fix the model's "
                    "metadata (or re-export it)")


def _meta(p: Path, meta: dict, key: str, default, lim: Limit):
    """Metadata ``key`` of model ``p`` as a number within ``lim`` (``default`` when absent)."""
    if key not in meta:
        return default
    raw = str(meta[key]).strip()
    try:
        v = float(raw)
        v = int(v) if lim.kind == "int" and v.is_integer() else v
    except ValueError:
        raise _bad_meta(p, key, meta[key], "not a number", lim.plausible()) from None
    return check(f"{p}: metadata {key}", v, dataclasses.replace(lim, optional=False),
                 "fix the model's metadata (or re-export it)")


@checked({
    "model": Limit(kind="str", what="path of the .onnx file"),
    "score_threshold": Limit(0.01, 1, optional=True, what="lowest score kept"),
    "nms_iou": Limit(0, 1, lo_open=True),
    "tile_px": Limit(0, MAX_FRAME_PX, kind="int", unit="px", what="0: the whole frame"),
    "tile_overlap": Limit(0, 0.9),
    "contained": Limit(0, 1),
    "threads": Limit(1, 64, kind="int"),
    "pad_px": Limit(0, 512, kind="int", unit="px", what="margin round every image and tile, at the model's resolution"),
    "pad_fill": Limit(kind="str", choices=PAD_FILLS, what="what fills the margin"),
    "flips": Limit(kind="str", choices=FLIPS, what="test-time flips merged by suppression"),
}, relations=(
    (lambda c: c.tile_px == 0 or c.tile_px >= 64,
     "tile_px = {self.tile_px}: tiles under 64 px hold no vehicle; give 0 (whole frame) or 64 to 8192"),
))
@dataclass(frozen=True)
class OnnxConfig:
    """``model``: path of the .onnx file; ``score_threshold``: lowest score kept (raise: fewer false
    boxes, more misses; default: the model's own ``score_threshold`` metadata, else 0.3); ``nms_iou``: overlap above which the weaker box goes; ``tile_px``: tile size
    for sliced inference (0: the whole frame at once); ``tile_overlap``: fraction shared by
    neighbouring tiles; ``contained``: a box with this fraction of its area on the long axis of
    a much larger one is dropped (0: never; see :func:`contained`); ``threads``: ONNX Runtime
    intra-op threads (fixed for reproducibility).

    ``pad_px``: a margin of this many pixels *at the model's working resolution* round every image
    and every tile before the network sees it (0: none, the image's edge is the input's edge). A
    network trained on crops with context all round finds vehicles cut by the border and stops
    inventing edge artefacts there; boxes are mapped back and clipped to the image, and a box whose
    centre lies in the margin is dropped. ``pad_fill``: ``grey`` (114, the letterbox grey), ``mean``
    (the image's mean colour) or ``reflect`` (the image mirrored across its edge). ``flips``:
    test-time augmentation, ``none``, ``h`` (also the image mirrored left-right) or ``hv`` (and
    top-bottom, and both): every pass's boxes merged by one suppression; 2 or 4 times the time.

    >>> OnnxConfig(model="models/harpy-vehicles.onnx", pad_px=32).pad_fill
    'grey'
    """

    model: str
    score_threshold: float | None = None
    nms_iou: float = 0.5
    tile_px: int = 0
    tile_overlap: float = 0.2
    contained: float = 0.8
    threads: int = 2
    pad_px: int = 0
    pad_fill: str = "grey"
    flips: str = "none"

    def build(self, state=None) -> "OnnxDetector":
        return OnnxDetector(self)


CAR_M = 4.5  # a typical car's length: the yardstick of stills whose ground resolution nobody gave


def gsd_from_sizes(wh: np.ndarray, car_m: float = CAR_M, min_each: int = 20) -> tuple[float, float] | None:
    """Ground resolution (m/px along x, along y) from car boxes' widths and heights ``wh`` (n, 2), px.

    The long side of an axis-aligned box round a car of length L lies between L and its diagonal
    whatever its heading, so ``car_m`` over the median long side is one figure for both axes. For
    stills whose pixels are not square (a 16:9 frame squeezed to a square), the boxes are split by
    the side that is longer on the ground (``w * gx`` against ``h * gy``, from gx = gy, ten rounds)
    and each axis is read from its own cars: ``car_m`` over the median width of the cars along x,
    over the median height of those along y. Fewer than ``min_each`` cars either way: the one
    figure. None without a box."""
    wh = np.asarray(wh, float).reshape(-1, 2)
    wh = wh[(wh > 0).all(1)]
    if len(wh) == 0:
        return None
    gx = gy = car_m / float(np.median(wh.max(1)))
    for _ in range(10):
        along_x = wh[:, 0] * gx >= wh[:, 1] * gy
        if along_x.sum() < min_each or (~along_x).sum() < min_each:
            g = car_m / float(np.median(wh.max(1)))
            return g, g
        gx, gy = car_m / float(np.median(wh[along_x, 0])), car_m / float(np.median(wh[~along_x, 1]))
    return gx, gy


#: an end-to-end graph keeps its K best cells of a stride-4 heatmap (ours: K 512): a free-size input must have
#: at least K cells, 16 K pixels, or ONNX Runtime's TopK fails (a 64 x 64 still has 256; ``detect_auto`` starts small)
CELL_PX = 16
TOPK = 512  # harpy/detector/train.py's export

class OnnxDetector:
    def __init__(self, cfg: OnnxConfig):
        import onnxruntime as ort

        self.cfg = cfg
        self._local = threading.local()  # each thread's reused input buffer (_into_input)
        p = Path(cfg.model)
        if not p.exists():
            raise BadInput(f"{p}: no such model file")
        so = ort.SessionOptions()
        so.intra_op_num_threads = cfg.threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # pinned: every level is deterministic across runs and thread counts (checked 1, 2, 4 threads), but
        # each gives other bits; ALL (layout transforms, fusions) runs our model 3x faster than BASIC
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # the pool's threads sleep between runs instead of spinning: a spinning thread burns a core the
        # decode thread, the rest of the chain and every other process want (harpy run of a 20 s 1080p
        # log: 57 -> 35 s of user CPU, README "Speed"); the same bits (tests/operators/test_onnx_detect.py)
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.log_severity_level = 3
        try:
            self.sess = ort.InferenceSession(str(p), so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for bad files
            raise BadInput(f"{p}: not a loadable ONNX model: {str(e).splitlines()[0][:200]}") from None
        inp = self.sess.get_inputs()[0]
        meta = self.sess.get_modelmeta().custom_metadata_map
        if len(inp.shape) != 4 or inp.shape[1] != 3:
            raise BadInput(f"{p}: input {inp.name} has shape {inp.shape}; expected (1, 3, H, W)")
        self.input_name = inp.name
        # a fixed (H, W): frames are letterboxed into it; a free one: frames are resampled to the
        # model's working ground resolution (metadata gsd_m) and padded to a multiple of its stride
        self.dynamic = not all(isinstance(d, int) for d in inp.shape[2:])
        self.in_h, self.in_w = (None, None) if self.dynamic else (int(inp.shape[2]), int(inp.shape[3]))
        self.stride = _meta(p, meta, "stride", 32, Limit(1, 256, kind="int", unit="px"))
        self.gsd_m = _meta(p, meta, "gsd_m", None, Limit(MIN_GSD_M, MAX_GSD_M, unit="m/px"))
        meta_score = _meta(p, meta, "score_threshold", 0.3, OnnxConfig.LIMITS["score_threshold"])
        self.score_threshold = cfg.score_threshold if cfg.score_threshold is not None else meta_score
        # with flips a vehicle's score is its passes' sum over their number: a box under threshold / passes
        # in every pass cannot reach the threshold, one pass's weak box can still tip a fused one over
        self.passes = {"none": 1, "h": 2, "hv": 4}[cfg.flips]
        self.pass_threshold = self.score_threshold / self.passes
        if "end2end" in meta and str(meta["end2end"]).strip().lower() not in ("true", "false", "1", "0", ""):
            raise _bad_meta(p, "end2end", meta["end2end"], "not true or false", "true or false")
        names = self._names(p, meta)
        self.layout, self.n_classes = self._layout(p, self.sess.get_outputs()[0].shape, meta, names)
        k = self.sess.get_outputs()[0].shape[1]
        # ours name K symbolically (it is TopK's k, 512): taken as ours
        self.min_input_area = CELL_PX * (k if isinstance(k, int) else TOPK) if self.layout == "end2end" else 0
        self.class_map = self._class_map(names)

    @staticmethod
    def _names(p: Path, meta) -> list[str] | None:
        """The class names of the model's ``names`` metadata (a list or an index -> name dict), if any."""
        import ast

        if "names" not in meta:
            return None
        raw = meta["names"]
        try:
            names = ast.literal_eval(raw) if len(raw) < 100_000 else None
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            names = None
        if isinstance(names, dict) and all(isinstance(k, int) for k in names):
            keys = sorted(names)
            if keys != list(range(len(keys))):
                raise _bad_meta(p, "names", raw, "class indices not 0, 1, 2...", "an index -> name dict from 0")
            names = [names[k] for k in keys]
        if not (isinstance(names, (list, tuple)) and 1 <= len(names) <= 10_000
                and all(isinstance(n, (str, int)) for n in names)):
            raise _bad_meta(p, "names", raw, "not a list of class names", "1 to 10000 names, as a list or an index -> name dict")
        return [str(n) for n in names]

    @staticmethod
    def _layout(p: Path, shape, meta, names: list[str] | None) -> tuple[str, int]:
        """Ultralytics exports carry ``names`` (the class count tells v8 from v5); YOLOX's carry none."""
        dims = [d if isinstance(d, int) else -1 for d in shape]
        if len(dims) != 3:
            raise BadInput(f"{p}: output shape {shape}: not a YOLO detection layout (expected 3 dimensions)")
        _, a, b = dims
        if names is not None:
            n = len(names)
            if b == 6 and str(meta.get("end2end", "")).lower() in ("true", "1"):
                return "end2end", n  # NMS-free exports say so (a one-class YOLOv5 has 6 columns too)
            if a == 4 + n:
                return "yolov8", n
            if b == 5 + n:
                return "yolov5", n
            if b == 6:
                return "end2end", n
        else:
            if b == 6:
                return "end2end", 1
            if b > 5:
                return "yolox", b - 5
        raise BadInput(f"{p}: output shape {shape}: unknown detection layout (yolov5, yolov8, yolox or end2end)")

    @staticmethod
    def _class_map(names: list[str] | None) -> np.ndarray | None:
        """Model class index -> harpy class, where the model names its classes after ours (car, van...)."""
        if names is None:
            return None
        names = [n.lower() for n in names]
        if len(names) < 80 and set(names) <= set(CLASSES):
            return np.array([CLASSES.index(n) for n in names], np.int8)
        return None

    def snapshot(self):
        return None

    def on_eof(self) -> list:
        return []

    # -- one image ------------------------------------------------------------------------------
    def _letterbox(self, img: np.ndarray, scale: float | tuple[float, float] = 1.0):
        h, w = img.shape[:2]
        if self.dynamic:
            sx, sy = scale if isinstance(scale, tuple) else (scale, scale)
            nw, nh = max(1, int(round(w * sx))), max(1, int(round(h * sy)))
            if max(nw, nh) > 2 * MAX_FRAME_PX:  # what is allocated below: keep it finite
                raise BadInput(f"{self.cfg.model}: a {w}x{h} px image resampled by {scale:g} to the model's gsd_m "
                               f"would be {nw}x{nh} px (plausible at most {2 * MAX_FRAME_PX} px); check the altitude "
                               "and the camera (the frame's ground sample distance), or the model's gsd_m")
            r = nw / w if sx == sy else np.array([nw / w, nh / h] * 2)  # one number: the frames of a video
            p = self.cfg.pad_px
            pw, ph = -(-(nw + 2 * p) // self.stride) * self.stride, -(-(nh + 2 * p) // self.stride) * self.stride
            while pw * ph < self.min_input_area:  # margin right and below until the graph's top-K has its cells
                pw, ph = (pw + self.stride, ph) if pw <= ph else (pw, ph + self.stride)
            src = img
            while src.shape[1] >= 2 * nw and src.shape[0] >= 2 * nh:  # halve with a Gaussian first: no aliasing
                src = cv2.pyrDown(src)
            src = src if src.shape[:2] == (nh, nw) else cv2.resize(src, (nw, nh), interpolation=cv2.INTER_LINEAR)
            colour = self._constant_fill(src)
            if colour is not None:  # the margin a constant colour: straight into the reused input
                return self._into_input(src, p, p, ph, pw, colour), r, p, p
            return self._planar_rgb(self._canvas(src, p, p, ph, pw)), r, p, p
        p = self.cfg.pad_px
        if 2 * p >= min(self.in_w, self.in_h):
            raise BadInput(f"{self.cfg.model}: pad_px = {p} leaves nothing of its {self.in_w}x{self.in_h} px input; "
                           f"give pad_px under {min(self.in_w, self.in_h) // 2}")
        r = min((self.in_w - 2 * p) / w, (self.in_h - 2 * p) / h)
        nw, nh = max(1, int(round(w * r))), max(1, int(round(h * r)))
        if self.layout == "yolox":
            dx = dy = p  # YOLOX pads bottom-right
        else:
            dx, dy = (self.in_w - nw) // 2, (self.in_h - nh) // 2
        src = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
        colour = self._constant_fill(src)
        if self.layout != "yolox" and colour is not None:
            return self._into_input(src, dy, dx, self.in_h, self.in_w, colour), r, dx, dy
        canvas = self._canvas(src, dy, dx, self.in_h, self.in_w)
        if self.layout == "yolox":
            x = canvas.astype(np.float32)                                  # BGR, 0-255
            return np.ascontiguousarray(x.transpose(2, 0, 1)[None]), r, dx, dy
        return self._planar_rgb(canvas), r, dx, dy

    def _canvas(self, src: np.ndarray, top: int, left: int, h: int, w: int) -> np.ndarray:
        """An (h, w) input holding ``src`` at (``top``, ``left``), the rest filled as ``pad_fill`` says."""
        sh, sw = src.shape[:2]
        colour = self._constant_fill(src)
        if colour is None:  # mirrored without repeating the edge row; a margin wider than the image repeats the mirror
            return cv2.copyMakeBorder(src, top, h - sh - top, left, w - sw - left, cv2.BORDER_REFLECT_101)
        return self._constant(src, top, left, h, w, colour)

    def _constant_fill(self, src: np.ndarray) -> tuple[int, int, int] | None:
        """The BGR colour :meth:`_canvas` fills the margin of ``src`` with, where it is one colour (None: mirrored)."""
        fill, p = self.cfg.pad_fill, self.cfg.pad_px
        if p == 0 or fill == "grey":
            return (114, 114, 114)
        if fill == "mean":
            return tuple(int(round(c)) for c in src.reshape(-1, 3).mean(0))
        return None if min(src.shape[:2]) > 1 else (114, 114, 114)  # reflect: as _canvas does

    def _into_input(self, src: np.ndarray, top: int, left: int, h: int, w: int, colour) -> np.ndarray:
        """:meth:`_planar_rgb` of :meth:`_canvas` (the same bytes) without building either: ``src``'s planes
        scaled straight into the (1, 3, h, w) input, whose margin keeps ``colour`` from the last frame of
        the same geometry. The input is this thread's one buffer, reused frame after frame (a fresh 8 MB
        array and canvas every 1080p frame cost their page faults: 10 ms of CPU against 2.6 ms for this);
        it is only valid until the next call, which is all ``session.run`` needs."""
        sh, sw = src.shape[:2]
        key = (h, w, top, left, sh, sw, tuple(colour))
        buf = getattr(self._local, "input", None)
        if buf is None or self._local.key != key:
            buf = np.empty((1, 3, h, w), np.float32)
            for i, c in enumerate(colour[::-1]):  # RGB planes of a BGR colour, scaled as the planes are
                buf[0, i] = np.multiply(np.uint8(c), np.float32(1 / 255.0), dtype=np.float32)
            self._local.input, self._local.key = buf, key
        for i, plane in enumerate(cv2.split(src)[::-1]):
            np.multiply(plane, np.float32(1 / 255.0), out=buf[0, i, top:top + sh, left:left + sw], casting="unsafe")
        return buf

    @staticmethod
    def _constant(src: np.ndarray, top: int, left: int, h: int, w: int, colour) -> np.ndarray:
        """``src`` in an (h, w) canvas of ``colour``: OpenCV's border in C (numpy's broadcast of a
        colour tuple over a 1080p canvas cost 3 ms a frame)."""
        sh, sw = src.shape[:2]
        return cv2.copyMakeBorder(src, top, h - sh - top, left, w - sw - left, cv2.BORDER_CONSTANT,
                                  value=tuple(int(c) for c in colour))

    @staticmethod
    def _planar_rgb(canvas: np.ndarray) -> np.ndarray:
        """(1, 3, H, W) float32 RGB in [0, 1] from a BGR uint8 image (planes split, then scaled: 4x faster
        than a strided transpose)."""
        b, g, r = cv2.split(canvas)
        out = np.empty((1, 3) + canvas.shape[:2], np.float32)
        for i, plane in enumerate((r, g, b)):
            np.multiply(plane, np.float32(1 / 255.0), out=out[0, i], casting="unsafe")
        return out

    def scale_for(self, gsd_m: float | None) -> float:
        """Resampling factor taking a frame of ground resolution ``gsd_m`` to the model's own (1: as it is)."""
        if not self.dynamic or self.gsd_m is None or gsd_m is None or not np.isfinite(gsd_m) or gsd_m <= 0:
            return 1.0
        return round(gsd_m / self.gsd_m * 64) / 64  # in steps of 1/64: one input size while the altitude wobbles

    def infer(self, img: np.ndarray,
              scale: float | tuple[float, float] = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes xyxy in image pixels, scores, harpy classes) for one BGR image resampled by ``scale`` (one
        factor, or (along x, along y) for stills whose pixels are not square)."""
        x, r, dx, dy = self._letterbox(img, scale)
        try:
            out = self.sess.run(None, {self.input_name: x})[0][0]
        except Exception as e:  # onnxruntime's errors (Fail, InvalidArgument, RuntimeException) share no public base
            why = (str(e).splitlines() or ["?"])[0][:160]
            raise BadInput(f"{self.cfg.model}: the network fails on a {x.shape[3]}x{x.shape[2]} px input ({escape(why)}); "
                           f"its metadata (stride {self.stride}, gsd_m {self.gsd_m}) does not fit the network: fix "
                           "the metadata or re-export the model") from None
        if self.layout == "yolov8":
            out = out.T
            boxes_c, cls_scores = out[:, :4], out[:, 4:]
        elif self.layout in ("yolov5", "yolox"):
            boxes_c, cls_scores = out[:, :4], out[:, 5:] * out[:, 4:5]
        else:
            boxes, scores, cls = out[:, :4].astype(np.float64), out[:, 4].astype(np.float64), out[:, 5].astype(int)
            boxes_c = None
        if boxes_c is not None:
            cls = cls_scores.argmax(1)
            scores = cls_scores[np.arange(len(cls)), cls].astype(np.float64)
            c = boxes_c.astype(np.float64)
            boxes = np.stack([c[:, 0] - c[:, 2] / 2, c[:, 1] - c[:, 3] / 2, c[:, 0] + c[:, 2] / 2, c[:, 1] + c[:, 3] / 2], 1)
        keep = scores >= self.pass_threshold
        if self.class_map is not None:
            harpy_cls = self.class_map[np.clip(cls, 0, len(self.class_map) - 1)]
        elif self.n_classes >= 80:
            keep &= np.isin(cls, list(COCO_VEHICLES))
            harpy_cls = np.array([COCO_VEHICLES.get(int(k), 0) for k in cls], np.int8)
        else:
            harpy_cls = np.zeros(len(cls), np.int8)
        boxes, scores, harpy_cls = boxes[keep], scores[keep], harpy_cls[keep]
        boxes = (boxes - [dx, dy, dx, dy]) / r
        h, w = img.shape[:2]
        if self.cfg.pad_px > 0 and len(boxes):  # found in the margin: a mirrored or invented vehicle
            cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
            inside = (cx >= 0) & (cx <= w) & (cy >= 0) & (cy <= h)
            boxes, scores, harpy_cls = boxes[inside], scores[inside], harpy_cls[inside]
        boxes = np.clip(boxes, 0, [w, h, w, h])
        if self.layout != "end2end" and len(boxes):
            k = nms(boxes, scores, self.cfg.nms_iou)
            boxes, scores, harpy_cls = boxes[k], scores[k], harpy_cls[k]
        return boxes, scores, harpy_cls

    def detect(self, img: np.ndarray, scale: float | tuple[float, float] = 1.0):
        """(boxes, scores, classes) of one BGR image: whole or tiled, parts of longer vehicles dropped."""
        boxes, scores, cls = self._detect(img, scale)
        if self.cfg.flips != "none":
            h, w = img.shape[:2]
            B, S, C = [boxes], [scores], [cls]
            for code in ((1,) if self.cfg.flips == "h" else (1, 0, -1)):  # cv2.flip: 1 left-right, 0 top-bottom
                b, sc, c = self._detect(cv2.flip(img, code), scale)
                b = b.copy()
                if code in (1, -1):
                    b[:, [0, 2]] = w - b[:, [2, 0]]
                if code in (0, -1):
                    b[:, [1, 3]] = h - b[:, [3, 1]]
                B.append(b); S.append(sc); C.append(c)
            boxes, scores, cls = fuse(np.concatenate(B), np.concatenate(S), np.concatenate(C), len(B), self.cfg.nms_iou)
            keep = scores >= self.score_threshold  # a vehicle found by too few passes is dropped
            boxes, scores, cls = boxes[keep], scores[keep], cls[keep]
        if self.cfg.contained > 0 and len(boxes) > 1:
            keep = ~contained(boxes, self.cfg.contained)
            boxes, scores, cls = boxes[keep], scores[keep], cls[keep]
        return boxes, scores, cls

    def detect_auto(self, img: np.ndarray, rounds: int = 4, min_boxes: int = 3, min_each: int = 6,
                    tol: float = 0.04) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """:meth:`detect` on a still whose ground resolution is unknown (or mixed), found from the detections alone.

        No labels: the image is first fed small (its long side 256 px, or as it is if smaller) and
        enlarged by half-octaves until the model finds ``min_boxes`` vehicles; then the ground
        resolution is read from their own boxes (:func:`gsd_from_sizes`: a car is ``CAR_M`` long,
        per axis where ``min_each`` cars lie along each, else one figure), the image resampled to the
        model's working resolution from it and detected again, at most ``rounds`` times, until the
        factor moves less than ``tol`` (4%). Starting small matters: fed far above its working size
        the model boxes car *parts* at about the working size, a false fixed point (a 0.06 m/px
        frame as it is: boxes of 21 px median, "0.21 m/px"); from below the cars are small, their
        boxes too, and the factor climbs to the true one. Returns (boxes, scores, classes, info),
        ``info``: ``gsd_m`` (x, y) the estimate (None when nothing was found), ``scale`` the factor(s)
        of the final pass, ``passes`` the passes run.

        Where it fails (models/README.md): stills with few cars and much clutter, and degraded ones
        (a dataset's squeezed, noised copies), where the clutter's boxes rule the median and each
        enlargement finds more of it."""
        if not self.dynamic or self.gsd_m is None:
            raise BadInput(f"{self.cfg.model}: a ground resolution found from the detections needs a model with a "
                           "free input size and a gsd_m metadata (its working ground resolution); this one has none")
        h, w = img.shape[:2]
        s = min(1.0, 256.0 / max(h, w))
        passes = 0
        while True:
            boxes, scores, cls = self.detect(img, s)
            passes += 1
            if len(boxes) >= min_boxes or s >= 2.0:
                break
            s = min(2.0, s * 2 ** 0.5)
        scale: float | tuple[float, float] = s
        g = None
        for _ in range(rounds):
            wh = np.c_[boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]]
            g = gsd_from_sizes(wh, CAR_M, min_each)
            if g is None:
                break
            lo, hi = 32.0 / min(h, w), min(4.0, 4096.0 / max(h, w))  # a few cars of a huge still: keep it sane
            new = tuple(float(np.clip(v / self.gsd_m, lo, hi)) for v in g)
            new = new[0] if abs(new[0] / new[1] - 1) < tol else (round(new[0], 4), round(new[1], 4))
            old = scale if isinstance(scale, tuple) else (scale, scale)
            nxy = new if isinstance(new, tuple) else (new, new)
            if max(abs(np.log(nxy[0] / old[0])), abs(np.log(nxy[1] / old[1]))) < tol:
                break
            scale = new
            boxes, scores, cls = self.detect(img, scale)
            passes += 1
        return boxes, scores, cls, {"gsd_m": None if g is None else [round(g[0], 4), round(g[1], 4)],
                                    "scale": list(scale) if isinstance(scale, tuple) else scale, "passes": passes}

    def _detect(self, img: np.ndarray, scale: float | tuple[float, float] = 1.0):
        """Whole frame, or overlapping tiles (``tile_px`` frame pixels) merged across their borders."""
        cfg = self.cfg
        h, w = img.shape[:2]
        if not cfg.tile_px or (w <= cfg.tile_px and h <= cfg.tile_px):
            return self.infer(img, scale)
        step = max(1, int(cfg.tile_px * (1 - cfg.tile_overlap)))
        xs = list(range(0, max(1, w - cfg.tile_px) + 1, step))
        ys = list(range(0, max(1, h - cfg.tile_px) + 1, step))
        if xs[-1] + cfg.tile_px < w:
            xs.append(w - cfg.tile_px)
        if ys[-1] + cfg.tile_px < h:
            ys.append(h - cfg.tile_px)
        B, S, C = [], [], []
        for y in ys:
            for x in xs:
                b, s, c = self.infer(img[y:y + cfg.tile_px, x:x + cfg.tile_px], scale)
                B.append(b + [x, y, x, y]); S.append(s); C.append(c)
        boxes, scores, cls = np.concatenate(B), np.concatenate(S), np.concatenate(C)
        if len(boxes):
            k = nms(boxes, scores, cfg.nms_iou)
            boxes, scores, cls = boxes[k], scores[k], cls[k]
        return boxes, scores, cls

    def on_item(self, gf: GeoFrame) -> list:
        ctx = gf.ctx
        if ctx.turn_deg and ctx.A_ref is not None:
            return [gf, self._road_frame(gf)]
        boxes, scores, cls = self.detect(gf.frame.image, self.scale_for(ctx.gsd_m))
        return [gf, Detections(ctx=ctx, xyxy=boxes, xyxy_ref=ctx.boxes_to_ref(boxes), score=scores, cls=cls)]

    def detect_turned(self, img: np.ndarray, turn_deg: float,
                      scale: float | tuple[float, float] = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`detect` on ``img`` turned by ``turn_deg`` (as :func:`cv2.getRotationMatrix2D` takes it:
        counter-clockwise on the screen), into a canvas that holds all of it, the corners filled as the
        margin is (``pad_fill``; ``reflect``: grey): a vehicle on a road that the turn lines up with the
        axes gets a tight box, apart from its neighbours'. Returns (corners (n, 4, 2): each box's corners
        mapped back to ``img``'s pixels, scores, classes); a box whose centre is off the image is dropped.
        The canvas has up to twice the image's pixels (at 45 degrees): so much more time."""
        h, w = img.shape[:2]
        R = turn_matrix(turn_deg)
        corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]) @ R.T
        lo = np.floor(corners.min(0))
        cw, ch = (int(v) for v in np.ceil(corners.max(0) - lo))
        # continuous pixel coordinates (a pixel spans [i, i + 1]); warpAffine takes pixel centres
        shift = -lo
        M_idx = np.c_[R, shift + R @ [0.5, 0.5] - 0.5]
        fill = self._constant_fill(img) or (114, 114, 114)
        turned = cv2.warpAffine(img, M_idx, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=tuple(int(c) for c in fill))
        boxes, scores, cls = self.detect(turned, scale)
        fr = ((box_corners(boxes).reshape(-1, 2) - shift) @ R).reshape(-1, 4, 2)  # R orthonormal: inverse = transpose
        c = fr.mean(1)
        inside = (c[:, 0] >= 0) & (c[:, 0] <= w) & (c[:, 1] >= 0) & (c[:, 1] <= h)
        return fr[inside], scores[inside], cls[inside]

    def _road_frame(self, gf: GeoFrame) -> Detections:
        """:meth:`detect_turned` by the rotation of the frame's map to the road frame (``ctx.turn_deg``,
        :mod:`operators.stabilise`: the reference's turn and the drone's own yaw since): ``xyxy`` and
        ``xyxy_ref`` hold each box's corners (loose, as the frame's axes see a diagonal vehicle),
        ``xyxy_road`` their road-frame box (tight), which the tracker uses."""
        ctx, img = gf.ctx, gf.frame.image
        h, w = img.shape[:2]
        road = ctx.turned()
        L = road.A_ref[:, :2]
        fr, scores, cls = self.detect_turned(img, float(np.degrees(np.arctan2(L[0, 1], L[0, 0]))),
                                             self.scale_for(ctx.gsd_m))
        xyxy = np.clip(np.concatenate([fr.min(1), fr.max(1)], 1), 0, [w, h, w, h]) if len(fr) else np.zeros((0, 4))
        return Detections(ctx=ctx, xyxy=xyxy, xyxy_ref=bounds_in(fr, ctx.A_ref), score=scores, cls=cls,
                          xyxy_road=bounds_in(fr, road.A_ref))
