"""Typed messages that flow between operators inside a replay (never written as-is).

Inputs come from the runtime (:class:`Frame` for every decoded video frame, and the log's own
messages as :class:`streams.reader.LogMessage`); operators emit their own kinds and, for what
leaves the chain, :class:`McapOut` (a message for the output MCAP) and :class:`TableRows`
(rows for a parquet table).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .geo import Anchor


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded video frame: BGR ``uint8`` (H, W, 3), its log time and its ordinal in this replay;
    ``luma``: the decoder's own luma plane (H, W) where it has one (video), else None."""

    t_ns: int
    index: int
    image: np.ndarray
    topic: str = "/camera/video"
    luma: np.ndarray | None = None

    def __post_init__(self):
        if self.image.ndim != 3 or self.image.shape[2] != 3 or self.image.dtype != np.uint8:
            raise ValueError(f"frame image: expected (H, W, 3) uint8, got {self.image.shape} {self.image.dtype}")
        if self.luma is not None and self.luma.shape != self.image.shape[:2]:
            raise ValueError(f"frame luma: expected {self.image.shape[:2]}, got {self.luma.shape}")

    @property
    def width(self) -> int:
        return self.image.shape[1]

    @property
    def height(self) -> int:
        return self.image.shape[0]


@dataclass(frozen=True)
class McapOut:
    """A message for the output MCAP on ``topic`` (channel registered on first use)."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" | "jsonschema"
    schema_data: bytes
    message_encoding: str  # "protobuf" | "json"
    log_time: int
    data: bytes


@dataclass(frozen=True, eq=False)
class TableRows:
    """A batch of rows for the parquet table ``table``: equal-length columns, units in the names."""

    table: str
    columns: dict

    def __post_init__(self):
        lengths = {k: len(v) for k, v in self.columns.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"table {self.table}: columns of unequal length {lengths}")

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def __eq__(self, other) -> bool:
        if not isinstance(other, TableRows) or self.table != other.table or list(self.columns) != list(other.columns):
            return False
        return all(_same(np.asarray(self.columns[k]), np.asarray(other.columns[k])) for k in self.columns)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Exact equality of two columns, NaN equal to NaN."""
    if a.dtype.kind == "f" and b.dtype.kind == "f":
        return np.array_equal(a, b, equal_nan=True)
    return np.array_equal(a, b)


@dataclass(frozen=True, eq=False)
class VehicleSamples:
    """Positions of vehicles at one instant (truth or tracks), struct of arrays.

    ``x_m`` is along the road (ground frame), ``direction`` +1/-1, ``lane`` 1 = rightmost (0 = unknown).
    """

    t_ns: int
    id: np.ndarray
    x_m: np.ndarray
    direction: np.ndarray
    lane: np.ndarray
    info: dict | None = None  # per-frame values carried to the frames table (altitude, GSD...)

    def __post_init__(self):
        n = len(self.id)
        for name, dtype in (("id", np.int64), ("x_m", np.float64), ("direction", np.int8), ("lane", np.int8)):
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if arr.shape != (n,):
                raise ValueError(f"vehicle samples {name}: expected shape ({n},), got {arr.shape}")
            object.__setattr__(self, name, arr)


@dataclass(frozen=True)
class RoadModel:
    """The road as :mod:`operators.road` learned it, sent once before the first samples: the axis
    (degrees from the ground frame's x axis), the stretch the whole carriageway is seen along
    (None: none), lane centres per direction, and whether anything could be learned."""

    t_ns: int
    angle_deg: float
    x_range_m: tuple[float, float] | None
    lanes: dict
    learned: bool


def turn_matrix(deg: float) -> np.ndarray:
    """2x2 linear part of a turn by ``deg`` as :func:`cv2.getRotationMatrix2D` takes it (counter-clockwise
    on the screen, image y down)."""
    a = np.radians(deg)
    return np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])


def box_corners(xyxy: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corners of boxes (N, 4) x0 y0 x1 y1: top-left, top-right, bottom-right, bottom-left."""
    return np.stack([xyxy[:, [0, 1]], xyxy[:, [2, 1]], xyxy[:, [2, 3]], xyxy[:, [0, 3]]], 1)


def bounds_in(corners: np.ndarray, A: np.ndarray) -> np.ndarray:
    """(N, 4) boxes holding the (N, 4, 2) ``corners`` mapped by the 2x3 affine ``A``."""
    if not len(corners):
        return np.zeros((0, 4))
    p = (corners.reshape(-1, 2) @ A[:, :2].T + A[:, 2]).reshape(-1, 4, 2)
    return np.concatenate([p.min(1), p.max(1)], 1)


@dataclass(frozen=True, eq=False)
class FrameContext:
    """What the pipeline knows about one frame's geometry.

    ``altitude_m``: height above ground from the telemetry (smoothed); ``gsd_m``: the paper's GSD
    for this frame from that altitude and the intrinsics (m/px at full resolution, worst of
    width and height); ``A_ref``: 2x3 affine taking this frame's pixels to the reference frame's
    (from :mod:`operators.stabilise`); ``gsd_ref_m``: metres per reference pixel, which fixes
    the one ground frame of the run (x right, y up, origin at the reference image centre).
    ``geo``: where this frame's principal point is on the Earth and the bearing of its +x axis
    (from :mod:`operators.telemetry`; None, and ``geo_why`` says why, without GPS or heading);
    ``anchor``: the same for the reference frame, which places the run's ground frame on the
    Earth (:mod:`schemas.geo`; set by :mod:`operators.stabilise`, ``anchor_why`` when None).
    ``turn_deg``: the turn (degrees, as :func:`cv2.getRotationMatrix2D` takes it: counter-clockwise
    on the screen) about the reference centre that lines the road up with the image's axes, the
    *road frame* the detector and the tracker work in (set by :mod:`operators.stabilise`; 0: none,
    the reference frame is the road frame).
    """

    t_ns: int
    index: int
    width: int
    height: int
    altitude_m: float
    gsd_m: float
    fx: float
    fy: float
    cx: float
    cy: float
    A_ref: np.ndarray = None
    reg_ok: bool = True
    reg_inliers: int = 0
    gsd_ref_m: float = float("nan")
    geo: Anchor | None = None
    geo_why: str = ""
    anchor: Anchor | None = None
    anchor_why: str = ""
    turn_deg: float = 0.0

    def to_ground(self, uv: np.ndarray) -> np.ndarray:
        """Frame pixels (N, 2) to ground metres (N, 2) in the run's ground frame."""
        ref = uv @ self.A_ref[:, :2].T + self.A_ref[:, 2]
        return self.ref_to_ground(ref)

    def ref_to_ground(self, ref: np.ndarray) -> np.ndarray:
        g = np.empty_like(ref, dtype=np.float64)
        g[:, 0] = (ref[:, 0] - self.cx) * self.gsd_ref_m
        g[:, 1] = -(ref[:, 1] - self.cy) * self.gsd_ref_m
        return g

    def ground_to_ref(self, g: np.ndarray) -> np.ndarray:
        ref = np.empty_like(g, dtype=np.float64)
        ref[:, 0] = g[:, 0] / self.gsd_ref_m + self.cx
        ref[:, 1] = -g[:, 1] / self.gsd_ref_m + self.cy
        return ref

    def ref_inverse(self) -> np.ndarray:
        """2x3 affine taking reference pixels to this frame's (the inverse of ``A_ref``)."""
        (a, b, tx), (c, d, ty) = self.A_ref.tolist()
        det = a * d - b * c
        ia, ib, ic, id_ = d / det, -b / det, -c / det, a / det
        return np.array([[ia, ib, -(ia * tx + ib * ty)], [ic, id_, -(ic * tx + id_ * ty)]])

    def boxes_to_ref(self, xyxy: np.ndarray) -> np.ndarray:
        """Frame-pixel boxes (N, 4) to the reference boxes that hold their mapped corners (N, 4)."""
        return bounds_in(box_corners(xyxy), self.A_ref)

    def ref_to_frame(self, ref: np.ndarray) -> np.ndarray:
        Mi = self.ref_inverse()
        return ref @ Mi[:, :2].T + Mi[:, 2]

    def turn(self) -> np.ndarray:
        """2x2 linear part of the turn by ``turn_deg`` (reference pixels about the centre to road-frame pixels)."""
        return turn_matrix(self.turn_deg)

    def turned(self) -> "FrameContext":
        """This frame's context with the road frame as its reference: ``A_ref`` then takes frame pixels to
        road-frame pixels and the ground frame turns with it (its x along the road); ``turn_deg`` 0.
        :meth:`ground_turn` takes its ground coordinates back to the run's."""
        if not self.turn_deg:
            return self
        R, c = self.turn(), np.array([self.cx, self.cy])
        A = np.empty((2, 3))
        A[:, :2] = R @ self.A_ref[:, :2]
        A[:, 2] = R @ (self.A_ref[:, 2] - c) + c
        return replace(self, A_ref=A, turn_deg=0.0)

    def ground_turn(self) -> np.ndarray:
        """2x2 matrix taking the run's ground coordinates to those of :meth:`turned` (its transpose: back)."""
        F = np.diag([1.0, -1.0])
        return F @ self.turn() @ F


@dataclass(frozen=True, eq=False)
class GeoFrame:
    """A frame with its geometry (after :mod:`operators.telemetry`, then :mod:`operators.stabilise`)."""

    frame: Frame
    ctx: FrameContext


def _boxes(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a.reshape(-1, 4) if a.size else np.zeros((0, 4))


@dataclass(frozen=True, eq=False)
class Detections:
    """Vehicles found in one frame: boxes (x0, y0, x1, y1) in frame pixels and in reference pixels.

    ``xyxy_road``: the same boxes in the road frame (``ctx.turned()``'s reference pixels), where a
    detector found them in the frame turned to the road (:mod:`operators.onnx_detect`): tight round a
    vehicle that is diagonal in the image, where its frame and reference boxes are not. None: not
    given (the tracker then works in the reference frame)."""

    ctx: FrameContext
    xyxy: np.ndarray
    xyxy_ref: np.ndarray
    score: np.ndarray
    cls: np.ndarray
    xyxy_road: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "xyxy", _boxes(self.xyxy))
        object.__setattr__(self, "xyxy_ref", _boxes(self.xyxy_ref))
        n = len(self.xyxy)
        object.__setattr__(self, "score", np.asarray(self.score, np.float64).reshape(n))
        object.__setattr__(self, "cls", np.asarray(self.cls, np.int8).reshape(n))
        if self.xyxy_ref.shape != (n, 4):
            raise ValueError(f"detections: xyxy_ref expected ({n}, 4), got {self.xyxy_ref.shape}")
        if self.xyxy_road is not None:
            object.__setattr__(self, "xyxy_road", _boxes(self.xyxy_road))
            if self.xyxy_road.shape != (n, 4):
                raise ValueError(f"detections: xyxy_road expected ({n}, 4), got {self.xyxy_road.shape}")

    def __len__(self) -> int:
        return len(self.xyxy)


@dataclass(frozen=True, eq=False)
class Tracks:
    """Confirmed tracks at one frame, ground metres in the run's ground frame.

    ``measured`` is False for a track coasting on its prediction (occlusion, missed detection).
    ``speed_kmh`` and ``heading_deg`` are filled by :mod:`operators.gsd_speed`; ``direction``
    (+1/-1 along the road), ``lane`` (1 = rightmost, 0 = unknown), ``along_m``/``across_m`` (road
    coordinates: along the axis, offset from the centreline) and ``road`` (0: in the statistics,
    else why not, an index into :data:`operators.road.REASONS`) by :mod:`operators.road`.
    ``cls``: the class (:data:`schemas.truth.CLASSES` index) of the detection that measured the track
    this frame, -1 while it coasts (:mod:`operators.kalman`); ``length_m`` / ``width_m``: its box
    along and across the road, m, NaN where the box cannot tell (:mod:`operators.road`);
    ``road_wh_m``: (n, 2) its box's ground extents along the road frame's x and y, m, where the
    tracker worked in the road frame (``ctx.turn_deg``; None: it did not), where a diagonal vehicle's
    box is tight (:mod:`operators.kalman`).
    """

    ctx: FrameContext
    id: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    xyxy: np.ndarray
    measured: np.ndarray
    speed_kmh: np.ndarray | None = None
    heading_deg: np.ndarray | None = None
    direction: np.ndarray | None = None
    lane: np.ndarray | None = None
    along_m: np.ndarray | None = None
    across_m: np.ndarray | None = None
    road: np.ndarray | None = None
    cls: np.ndarray | None = None
    length_m: np.ndarray | None = None
    width_m: np.ndarray | None = None
    road_wh_m: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "xyxy", _boxes(self.xyxy))
        n = len(self.xyxy)
        for name, dt in (("id", np.int64), ("x_m", np.float64), ("y_m", np.float64), ("vx_mps", np.float64),
                         ("vy_mps", np.float64), ("measured", bool)):
            arr = np.asarray(getattr(self, name), dtype=dt)
            if arr.shape != (n,):
                raise ValueError(f"tracks {name}: expected shape ({n},), got {arr.shape}")
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.id)
