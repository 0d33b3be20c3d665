"""A small ArduPilot dataflash (.bin) writer for tests: FMT records, then GPS, POS, BARO, ATT."""

from __future__ import annotations

import struct

HEAD = b"\xa3\x95"
_TYPES = {"Q": "Q", "B": "B", "I": "I", "H": "H", "L": "i", "f": "f"}


def _fmt(mtype: int, name: str, fmt: str, cols: str) -> bytes:
    length = 3 + struct.calcsize("<" + "".join(_TYPES[c] for c in fmt))
    return HEAD + struct.pack("<BBB4s16s64s", 0x80, mtype, length, name.encode(), fmt.encode(), cols.encode())


MSGS = {
    "GPS": (130, "QBIHBLLf", "TimeUS,Status,GMS,GWk,NSats,Lat,Lng,Alt"),
    "POS": (131, "QLLff", "TimeUS,Lat,Lng,Alt,RelHomeAlt"),
    "ATT": (132, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
    "BARO": (133, "Qf", "TimeUS,Alt"),
}


def write_bin(path, seconds: float = 60.0, hz: float = 10.0, gps_week: int = 2420, gms0: int = 200_000_000,
              altitude_m: float = 120.0, with_pos: bool = True) -> None:
    out = bytearray()
    for name, (t, fmt, cols) in MSGS.items():
        out += _fmt(t, name, fmt, cols)
    n = int(seconds * hz)
    for k in range(n):
        us = 10_000_000 + int(k * 1e6 / hz)
        lat, lng = int(35.148 * 1e7), int(33.34 * 1e7)
        rel = altitude_m + 0.2 * ((k % 7) - 3)
        t, fmt, _ = MSGS["GPS"]
        out += HEAD + struct.pack("<B" + "".join(_TYPES[c] for c in fmt), t, us, 3, gms0 + int(k * 1000 / hz), gps_week, 12,
                                  lat, lng, 160.0 + rel)
        if with_pos:
            t, fmt, _ = MSGS["POS"]
            out += HEAD + struct.pack("<B" + "".join(_TYPES[c] for c in fmt), t, us, lat, lng, 160.0 + rel, rel)
        t, fmt, _ = MSGS["BARO"]
        out += HEAD + struct.pack("<B" + "".join(_TYPES[c] for c in fmt), t, us, rel)
        t, fmt, _ = MSGS["ATT"]
        out += HEAD + struct.pack("<B" + "".join(_TYPES[c] for c in fmt), t, us, 1.0, -0.5, 70.0)
    with open(path, "wb") as f:
        f.write(bytes(out))
