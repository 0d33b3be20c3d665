"""``foxglove.ImageAnnotations`` written straight to protobuf wire bytes, many boxes at once.

Building the message with the generated classes costs a Python object per point, colour and
annotation: about 35 us a vehicle, more than the whole tracker. This writes the same message's
wire format (field numbers from Foxglove's own schema, checked against its descriptor when the
module loads) with NumPy: every box annotation has the same layout, so all of a frame's boxes
are one structured array; trails and texts, whose lengths vary, are joined per vehicle. Every
field is written, defaults included (valid protobuf; a parser reads the same message).
``tests/test_outputs.py`` parses the bytes with Foxglove's class and compares them with the
message built field by field.
"""

from __future__ import annotations

import struct

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation

_LEN, _F64, _VARINT = 2, 1, 0


def _field_numbers(msg) -> dict[str, int]:
    return {f.name: f.number for f in msg.DESCRIPTOR.fields}


def _check_schema() -> None:
    """The field numbers this module writes are Foxglove's (a schema change fails at import)."""
    want = {ImageAnnotations: {"timestamp": 5, "points": 2, "texts": 3},
            PointsAnnotation: {"timestamp": 1, "type": 2, "points": 3, "outline_color": 4, "thickness": 7},
            TextAnnotation: {"timestamp": 1, "position": 2, "text": 3, "font_size": 4, "text_color": 5,
                             "background_color": 6},
            Color: {"r": 1, "g": 2, "b": 3, "a": 4}, Point2: {"x": 1, "y": 2}}
    for msg, fields in want.items():
        got = _field_numbers(msg)
        if any(got.get(k) != v for k, v in fields.items()):
            raise ImportError(f"{msg.DESCRIPTOR.full_name}: field numbers {got} differ from {fields}")


_check_schema()


def _tag(field: int, wire: int) -> int:
    return field << 3 | wire


_SMALL = [bytes([i]) for i in range(128)]


def varint(n: int) -> bytes:
    if 0 <= n < 128:
        return _SMALL[n]
    out = bytearray()
    n &= (1 << 64) - 1  # negative int64 as protobuf writes it
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _len_field(field: int, payload: bytes) -> bytes:
    return bytes([_tag(field, _LEN)]) + varint(len(payload)) + payload


def timestamp(t_ns: int, field: int = 1) -> bytes:
    """A ``google.protobuf.Timestamp`` field (seconds, nanos)."""
    s, n = divmod(t_ns, 1_000_000_000)
    return _len_field(field, bytes([_tag(1, _VARINT)]) + varint(s) + bytes([_tag(2, _VARINT)]) + varint(n))


def colour(r: float, g: float, b: float, a: float) -> bytes:
    """A ``foxglove.Color`` message body (36 bytes)."""
    return struct.pack("<BdBdBdBd", _tag(1, _F64), r, _tag(2, _F64), g, _tag(3, _F64), b, _tag(4, _F64), a)


# one Point2 inside a PointsAnnotation: tag, length 18, x, y
_POINT = np.dtype([("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8")])
assert _POINT.itemsize == 20


def _fill_points(p: np.ndarray, x, y) -> None:
    """Write ``points`` fields of a PointsAnnotation into ``_POINT`` records (any shape)."""
    p["tag"], p["len"], p["tx"], p["ty"] = _tag(3, _LEN), 18, _tag(1, _F64), _tag(2, _F64)
    p["x"], p["y"] = x, y


def points(xy: np.ndarray) -> bytes:
    """``points`` fields of a PointsAnnotation for (N, 2) coordinates."""
    a = np.empty(len(xy), _POINT)
    _fill_points(a, xy[:, 0], xy[:, 1])
    return a.tobytes()


def _boxes(xyxy: np.ndarray, colours: list[bytes], thickness: np.ndarray, ts: bytes) -> bytes:
    """One LINE_LOOP PointsAnnotation per box, each wrapped as an ImageAnnotations ``points`` field."""
    n = len(xyxy)
    head = ts + bytes([_tag(2, _VARINT), PointsAnnotation.LINE_LOOP])
    body_len = len(head) + 4 * 20 + 2 + 36 + 9
    prefix = bytes([_tag(2, _LEN)]) + varint(body_len) + head
    dt = np.dtype([("prefix", f"V{len(prefix)}"), ("pts", _POINT, (4,)), ("ctag", "u1"), ("clen", "u1"),
                   ("col", "V36"), ("ttag", "u1"), ("thick", "<f8")])
    a = np.empty(n, dt)
    a["prefix"] = np.frombuffer(prefix, f"V{len(prefix)}")[0]
    x0, y0, x1, y1 = xyxy.T
    _fill_points(a["pts"], np.stack([x0, x1, x1, x0], 1), np.stack([y0, y0, y1, y1], 1))
    a["ctag"], a["clen"] = _tag(4, _LEN), 36
    a["col"] = np.frombuffer(b"".join(colours), "V36") if n else a["col"]
    a["ttag"] = _tag(7, _F64)
    a["thick"] = thickness
    return a.tobytes()


def _strips(trail_xy: np.ndarray, lengths: list[int], colours: list[bytes], thickness: float, ts: bytes) -> list[bytes]:
    """One LINE_STRIP PointsAnnotation per trail of at least two points (``points`` fields); trail i
    is the next ``lengths[i]`` rows of ``trail_xy``."""
    pts = points(trail_xy)
    head = ts + bytes([_tag(2, _VARINT), PointsAnnotation.LINE_STRIP])
    tail = struct.pack("<Bd", _tag(7, _F64), thickness)
    ctag = bytes([_tag(4, _LEN), 36])
    out, o = [], 0
    for n, col in zip(lengths, colours):
        e = o + 20 * n
        if n > 1:
            body = b"".join((head, pts[o:e], ctag, col, tail))
            out.append(b"\x12" + varint(len(body)) + body)
        o = e
    return out


_TEXT_TAIL = struct.pack("<Bd", _tag(4, _F64), 12.0)
_TEXT_BACKGROUND = bytes([_tag(6, _LEN), 36]) + colour(0.0, 0.0, 0.0, 0.5)


def _text(x: float, y: float, text: str, col: bytes, ts: bytes) -> bytes:
    t = text.encode()
    body = b"".join((ts, struct.pack("<BBBdBd", _tag(2, _LEN), 18, _tag(1, _F64), x, _tag(2, _F64), y),
                     b"\x1a", varint(len(t)), t, _TEXT_TAIL, b"\x2a\x24", col, _TEXT_BACKGROUND))
    return b"\x1a" + varint(len(body)) + body


def image_annotations(t_ns: int, xyxy: np.ndarray, colours: list[bytes], thickness: np.ndarray,
                      trail_xy: np.ndarray, trail_lengths: list[int], labels: list[str]) -> bytes:
    """One frame's annotations: per vehicle its box (``thickness``), its trail (the next
    ``trail_lengths[i]`` points of ``trail_xy``: a LINE_STRIP where there are two or more) and its
    label above the box, in ``colours`` (:func:`colour` bodies); every annotation stamped ``t_ns``.
    Field order: boxes, trails, texts, timestamp."""
    ts = timestamp(t_ns)
    parts = [_boxes(xyxy, colours, thickness, ts)]
    parts += _strips(trail_xy, trail_lengths, colours, 1.0, ts)
    parts += [_text(b[0], max(0.0, b[1] - 2), s, c, ts) for b, s, c in zip(xyxy.tolist(), labels, colours)]
    parts.append(timestamp(t_ns, field=5))
    return b"".join(parts)
