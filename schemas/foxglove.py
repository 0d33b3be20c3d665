"""Foxglove protobuf messages used by Harpy logs, encoded and decoded side by side.

Foxglove draws a type only when the schema name is exact, so these use Foxglove's own
generated classes (``foxglove-schemas-protobuf``) and register the full descriptor set.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from google.protobuf.message import DecodeError
from mcap_protobuf.schema import build_file_descriptor_set

from harpy.streams.errors import BadInput
from harpy.streams.validate import DAMAGED, MAX_FRAME_PX, MAX_PTS_SKEW_S, Limit, check

from . import topics

_CLASSES = {
    topics.SCHEMA_VIDEO: CompressedVideo,
    topics.SCHEMA_IMAGE: CompressedImage,
    topics.SCHEMA_CALIBRATION: CameraCalibration,
    topics.SCHEMA_ANNOTATIONS: ImageAnnotations,
}


@lru_cache(maxsize=None)
def descriptor_set(schema_name: str) -> bytes:
    """Serialized FileDescriptorSet to register for ``schema_name`` (e.g. foxglove.CompressedVideo)."""
    return build_file_descriptor_set(_CLASSES[schema_name]).SerializeToString()


def _stamp(msg, t_ns: int) -> None:
    msg.timestamp.seconds = t_ns // 1_000_000_000
    msg.timestamp.nanos = t_ns % 1_000_000_000


def _t_ns(msg) -> int:
    return msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos


def _parse(pb_class, raw: bytes, where: str):
    """``raw`` parsed as ``pb_class``; random bytes are a one-line BadInput naming ``where``."""
    m = pb_class()
    try:
        m.ParseFromString(bytes(raw))
    except (DecodeError, ValueError, TypeError, RuntimeError):
        raise BadInput(f"{where or 'message'}: not a {pb_class.DESCRIPTOR.full_name} (its protobuf bytes do not parse); "
                       f"{DAMAGED}") from None
    return m


# a calibration's plausible values: frames up to 8K; a horizontal field of view from 1 to 170 degrees
_CAL_TODO = "fix the camera when packing (harpy pack --camera, or --focal-mm with --sensor-mm), or give [telemetry] fx_px"
_CAL_SIZE = Limit(16, MAX_FRAME_PX, kind="int", unit="px")
MIN_FX_PER_PX, MAX_FX_PER_PX = 0.044, 57.0  # fx / image width at 170 and at 1 degrees of horizontal field of view


@dataclass(frozen=True)
class VideoPacket:
    """One compressed video frame: Annex B bytes of exactly one access unit.

    ``fmt`` is ``"h264"`` or ``"h265"``; ``t_ns`` is the frame's time on the flight clock.
    """

    t_ns: int
    data: bytes
    fmt: str = "h264"
    frame_id: str = topics.CAMERA_FRAME_ID

    def encode(self) -> bytes:
        m = CompressedVideo(frame_id=self.frame_id, data=self.data, format=self.fmt)
        _stamp(m, self.t_ns)
        return m.SerializeToString()

    @classmethod
    def decode(cls, raw: bytes, where: str = "", log_time: int | None = None) -> "VideoPacket":
        """One message back; ``where`` (topic and log time) names it in the error for damaged bytes. With
        ``log_time``, the frame's own timestamp must lie within a minute of it (a frame stamped years
        away would open years of Edie windows)."""
        m = _parse(CompressedVideo, raw, where)
        if log_time is not None and abs(_t_ns(m) - log_time) > MAX_PTS_SKEW_S * 1e9:
            raise BadInput(f"{where or 'message'}: frame timestamp {_t_ns(m) / 1e9:.9f} s is "
                           f"{(_t_ns(m) - log_time) / 1e9:.3g} s from the log time (plausible within "
                           f"{MAX_PTS_SKEW_S:.0f} s); {DAMAGED}")
        return cls(t_ns=_t_ns(m), data=m.data, fmt=m.format, frame_id=m.frame_id)


@dataclass(frozen=True)
class ImagePacket:
    """One still image (``fmt`` ``"jpeg"`` or ``"png"``)."""

    t_ns: int
    data: bytes
    fmt: str = "jpeg"
    frame_id: str = topics.CAMERA_FRAME_ID

    def encode(self) -> bytes:
        m = CompressedImage(frame_id=self.frame_id, data=self.data, format=self.fmt)
        _stamp(m, self.t_ns)
        return m.SerializeToString()

    @classmethod
    def decode(cls, raw: bytes, where: str = "") -> "ImagePacket":
        """One message back; ``where`` (topic and log time) names it in the error for damaged bytes."""
        m = _parse(CompressedImage, raw, where)
        return cls(t_ns=_t_ns(m), data=m.data, fmt=m.format, frame_id=m.frame_id)


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics of the camera for images of ``width`` x ``height`` pixels.

    ``fx, fy`` are focal lengths in pixels, ``cx, cy`` the principal point in pixels; the
    distortion model is plumb_bob with coefficients ``d`` (k1 k2 t1 t2 k3).

    >>> c = Calibration(t_ns=0, width=1920, height=1080, fx=1364.0, fy=1364.0, cx=960.0, cy=540.0)
    >>> Calibration.decode(c.encode()) == c
    True
    """

    t_ns: int
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    d: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    frame_id: str = topics.CAMERA_FRAME_ID

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"calibration image size must be positive, got {self.width}x{self.height}")
        if not (np.isfinite(self.fx) and np.isfinite(self.fy) and self.fx > 0 and self.fy > 0):
            raise ValueError(f"calibration focal lengths must be finite and positive, got fx={self.fx} fy={self.fy}")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def encode(self) -> bytes:
        m = CameraCalibration(
            frame_id=self.frame_id,
            width=self.width,
            height=self.height,
            distortion_model="plumb_bob",
            D=list(self.d),
            K=[self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0],
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            P=[self.fx, 0.0, self.cx, 0.0, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        )
        _stamp(m, self.t_ns)
        return m.SerializeToString()

    @classmethod
    def decode(cls, raw: bytes, where: str = "") -> "Calibration":
        """One calibration back, its values checked: a frame size up to 8K, a focal length that gives a
        field of view from 1 to 170 degrees (a focal length of a millionth of a pixel would make the
        ground stretch, and what is sized by it, astronomically large). ``where`` names it in errors."""
        m = _parse(CameraCalibration, raw, where)
        w = where or topics.CALIBRATION
        if len(m.K) != 9:
            raise BadInput(f"{w}: K has {len(m.K)} entries, not 9; {DAMAGED}")
        width = check(f"{w}: width", m.width, _CAL_SIZE, _CAL_TODO)
        check(f"{w}: height", m.height, _CAL_SIZE, _CAL_TODO)
        fov = Limit(MIN_FX_PER_PX * width, MAX_FX_PER_PX * width, unit="px",
                    what=f"a field of view of 1 to 170 degrees at {width} px")
        check(f"{w}: fx", m.K[0], fov, _CAL_TODO), check(f"{w}: fy", m.K[4], fov, _CAL_TODO)
        free = Limit(-10.0 * width, 10.0 * width, unit="px", what="principal point")
        check(f"{w}: cx", m.K[2], free, _CAL_TODO), check(f"{w}: cy", m.K[5], free, _CAL_TODO)
        return cls(
            t_ns=_t_ns(m), width=m.width, height=m.height, fx=m.K[0], fy=m.K[4], cx=m.K[2], cy=m.K[5],
            d=tuple(m.D), frame_id=m.frame_id,
        )
