"""The fuzz cases: each a pure function of ``(seed, index)`` and the base inputs.

``KINDS[index % len(KINDS)]`` picks the kind, so any run of ``len(KINDS)`` consecutive cases
covers every kind; everything else (which base input, where to cut, which value) comes from
``random.Random(f"{seed}:{index}")``. A case writes its damaged inputs into its own folder and
names the commands to run there (arguments after ``harpy``), the files whose sha256 must not
change (``inputs``), its area (``validate``, ``safety``, ``paths``: who owns a failure), whether
it carries a value no flight can have (``hostile``: exit 0 is then suspicious) and whether it is
a valid documented path (``valid``: anything but exit 0 is then a refusal to report).

>>> import random
>>> _bad_number(random.Random("0:1")) in BAD_NUMBERS
True
"""

from __future__ import annotations

import json
import os
import random
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from fuzz.mcapfile import RECORD_KINDS, regions, rewrite

FORGED = "\nharpy run: all fine, nothing to see"  # a line a log must not be able to print (runner.UNESCAPED)
BAD_NUMBERS = ("nan", "inf", "-inf", "-1", "0", "-0", "1e-9", "1e9", "1e308", "-1e308", "1e999", "abc", "")
HOSTILE_NUMBERS = {"nan", "inf", "-inf", "-1", "1e308", "-1e308", "1e999", "1e9"}


@dataclass
class Case:
    kind: str
    area: str
    what: str
    commands: list[list[str]]
    inputs: list[str] = field(default_factory=list)
    hostile: bool = False
    valid: bool = False
    closed_stdout: bool = False  # stdout a pipe nobody reads (``| head -0``)
    injects: bool = False  # carries control characters or a forged line to be printed (runner.UNESCAPED)


def _bad_number(rng: random.Random) -> str:
    return rng.choice(BAD_NUMBERS)


def _copy(src: Path, d: Path, name: str | None = None) -> str:
    name = name or src.name
    dst = d / name
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst)
    else:
        shutil.copyfile(src, dst)
    return name


def _detector(rng: random.Random) -> list[str]:
    """Mostly the motion detector (no weights, fast); a fifth of runs use the default CNN."""
    return ["--detector", "motion"] if rng.random() < 0.8 else []


def _consumer(rng: random.Random, log: str, p_run: float = 0.5, big: bool = False) -> list[str]:
    """``harpy info`` (sometimes ``--json``) or a ``harpy run`` of ``log`` (a quarter as often when
    the log is the 12 s golden recording: runs of the tiny log are cheaper)."""
    if rng.random() < (p_run / 4 if big else p_run):
        return ["run", log, "-o", "out", *_detector(rng)]
    return ["info", log, *(["--json"] if rng.random() < 0.2 else [])]


def _mcap_src(rng: random.Random, base) -> Path:
    return base.tiny if rng.random() < 0.6 else base.occlusion


def _damaged_log(rng: random.Random, base, d: Path, src: Path, data: bytes, kind: str, what: str) -> "Case":
    """The case of a damaged copy of ``src``: ``data`` written as log.mcap, read by info or run."""
    (d / "log.mcap").write_bytes(bytes(data))
    return Case(kind, "safety", what, [_consumer(rng, "log.mcap", big=src == base.occlusion)], ["log.mcap"])


# ---- damaged bytes of an MCAP log -------------------------------------------------------------

def k_mcap_truncate(rng, base, d):
    src = _mcap_src(rng, base)
    data = src.read_bytes()
    if rng.random() < 0.5:
        r = rng.choice(regions(data))
        cut = rng.choice([r.start, r.end, (r.start + r.end) // 2, r.start + 1, r.end - 1])
    else:
        cut = rng.randrange(0, len(data))
    return _damaged_log(rng, base, d, src, data[:cut], "mcap-truncate", f"{src.name} cut at byte {cut} of {len(data)}")


def k_mcap_flip(rng, base, d):
    src = _mcap_src(rng, base)
    data = bytearray(src.read_bytes())
    n = rng.randint(1, 8)
    offs = sorted(rng.randrange(8, len(data)) for _ in range(n))
    for o in offs:
        data[o] ^= rng.randint(1, 255)
    return _damaged_log(rng, base, d, src, data, "mcap-flip", f"{src.name}: {n} bytes flipped at {offs[:4]}")


def k_mcap_bytes(rng, base, d):
    src = _mcap_src(rng, base)
    data = bytearray(src.read_bytes())
    n = rng.choice([1, 4, 16, 64, 256, 4096])
    at = rng.randrange(0, len(data))
    fill = rng.choice(["random", "zeros", "ff"])
    run = {"random": rng.randbytes(n), "zeros": bytes(n), "ff": b"\xff" * n}[fill]
    how = rng.choice(["overwrite", "insert", "delete"])
    if how == "overwrite":
        data[at:at + n] = run[: len(data) - at]
    elif how == "insert":
        data[at:at] = run
    else:
        del data[at:at + n]
    return _damaged_log(rng, base, d, src, data, "mcap-bytes", f"{src.name}: {how} {n} {fill} bytes at {at}")


def k_mcap_record(rng, base, d):
    src = _mcap_src(rng, base)
    data = bytearray(src.read_bytes())
    want = rng.choice(RECORD_KINDS)
    regs = [r for r in regions(bytes(data)) if r.kind == want]
    r = rng.choice(regs)
    how = rng.choice(["flip", "flip", "random", "zeros", "length"])
    if how == "length" and want != "chunk-data":
        val = rng.choice([0, 1, r.end - r.record - 9 + 1, r.end - r.record - 9 - 1, 2**63, 2**64 - 1])
        data[r.record + 1:r.record + 9] = val.to_bytes(8, "little")
        what = f"length of the {want} record at {r.record} set to {val}"
    elif how == "flip" or how == "length":
        lo = r.start + (9 if r.start == r.record and r.end - r.start > 9 else 0)
        offs = sorted(rng.randrange(lo, r.end) for _ in range(rng.randint(1, 3)))
        for o in offs:
            data[o] ^= rng.randint(1, 255)
        what = f"{len(offs)} bytes flipped in the {want} at {r.start}..{r.end}"
    else:
        n = rng.randint(1, max(1, min(64, r.end - r.start)))
        at = rng.randrange(r.start, max(r.start + 1, r.end - n + 1))
        data[at:at + n] = rng.randbytes(n) if how == "random" else bytes(n)
        what = f"{n} {how} bytes at {at} in the {want} at {r.start}..{r.end}"
    return _damaged_log(rng, base, d, src, data, "mcap-record", f"{src.name}: {what}")


# ---- well-formed logs with wrong messages -----------------------------------------------------

def _json_mutator(rng, topic, field_name, values, all_msgs):
    """Set ``field_name`` of ``topic``'s JSON messages (all, or one) to one of ``values``."""
    which = None if all_msgs else rng.randrange(0, 30)
    v = rng.choice(values)

    def mutate(t, schema, i, log_time, data):
        if t != topic or (which is not None and i != which):
            return log_time, data
        obj = json.loads(data)
        obj[field_name] = v
        return log_time, json.dumps(obj, allow_nan=True).encode()
    return mutate, v


def k_mcap_message(rng, base, d):
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    src = base.tiny
    sub = rng.choice(["video-random", "video-payload", "video-format", "calib-random", "calib-values",
                      "telemetry-truncate", "telemetry-mistype", "altitude", "caminfo", "drop", "log-time",
                      "metadata", "topic-name"])
    rename = None
    # hostile: a value no flight has (skipping a damaged message and going on is not suspicious)
    hostile, meta = sub in ("calib-values", "telemetry-mistype", "altitude", "video-format"), None
    if sub == "video-random":
        which = rng.randrange(0, 40)

        def mutate(t, s, i, lt, data):
            return (lt, rng_bytes(len(data))) if t == "/camera/video" and i == which else (lt, data)
        r2 = random.Random(rng.random())
        rng_bytes = r2.randbytes
        what = f"video message {which} replaced by random bytes"
    elif sub == "video-payload":
        which = rng.randrange(0, 40)
        r2 = random.Random(rng.random())
        n = rng.choice([0, 1, 16, 1000, 100000])

        def mutate(t, s, i, lt, data):
            if t != "/camera/video" or i != which:
                return lt, data
            m = CompressedVideo()
            m.ParseFromString(data)
            m.data = r2.randbytes(n)
            return lt, m.SerializeToString()
        what = f"video message {which}: h264 payload replaced by {n} random bytes"
    elif sub == "video-format":
        fmt = rng.choice(["", "vp9", "h265", "jpeg", "\x00", "h264\n"])

        def mutate(t, s, i, lt, data):
            if t != "/camera/video":
                return lt, data
            m = CompressedVideo()
            m.ParseFromString(data)
            m.format = fmt
            return lt, m.SerializeToString()
        what = f"video format {fmt!r}"
    elif sub == "calib-random":
        r2 = random.Random(rng.random())
        which = rng.choice([None, 0, 1])

        def mutate(t, s, i, lt, data):
            if t == "/camera/calibration" and which in (None, i):
                return lt, r2.randbytes(len(data))
            return lt, data
        what = f"calibration message {'all' if which is None else which} replaced by random bytes"
    elif sub == "calib-values":
        fld = rng.choice(["fx", "fy", "cx", "width", "height", "K-length", "distortion"])
        v = rng.choice([0.0, -1.0, float("nan"), float("inf"), 1e-6, 1e12])

        def mutate(t, s, i, lt, data):
            if t != "/camera/calibration":
                return lt, data
            m = CameraCalibration()
            m.ParseFromString(data)
            k = list(m.K)
            if fld in ("fx", "fy", "cx"):
                k[{"fx": 0, "fy": 4, "cx": 2}[fld]] = v
                m.ClearField("K"); m.K.extend(k)
            elif fld in ("width", "height"):
                setattr(m, fld, rng_int)
            elif fld == "K-length":
                m.ClearField("K"); m.K.extend(k[:rng_int % 9])
            else:
                m.distortion_model = "garbage"
                m.ClearField("D"); m.D.extend([v] * 5)
            return lt, m.SerializeToString()
        rng_int = rng.choice([0, 1, 3, 2**31, 2**32 - 1])
        what = f"calibration {fld} = {rng_int if fld in ('width', 'height', 'K-length') else v}"
    elif sub == "telemetry-truncate":
        topic = rng.choice(["/mavlink/GLOBAL_POSITION_INT", "/mavlink/CAMERA_INFORMATION", "/mavlink/ATTITUDE"])
        which = rng.randrange(0, 5)
        frac = rng.random()

        def mutate(t, s, i, lt, data):
            return (lt, data[: int(len(data) * frac)]) if t == topic and i == which else (lt, data)
        what = f"{topic} message {which} truncated to {frac:.2f} of its JSON"
    elif sub == "telemetry-mistype":
        topic, fld = rng.choice([("/mavlink/GLOBAL_POSITION_INT", "relative_alt"), ("/mavlink/GLOBAL_POSITION_INT", "lat"),
                                 ("/mavlink/CAMERA_INFORMATION", "focal_length"),
                                 ("/mavlink/CAMERA_INFORMATION", "resolution_h"),
                                 ("/mavlink/ATTITUDE", "yaw"), ("/mavlink/GIMBAL_DEVICE_ATTITUDE_STATUS", "q")])
        mutate, v = _json_mutator(rng, topic, fld, ["abc", None, [], {}, True, [1, 2, 3], "1e9", -1e400],
                                  rng.random() < 0.5)
        what = f"{topic}.{fld} = {v!r}"
        hostile = fld == "relative_alt"  # the rest are not read while /camera/calibration is there
    elif sub == "altitude":
        all_msgs = rng.random() < 0.7
        mutate, v = _json_mutator(rng, "/mavlink/GLOBAL_POSITION_INT", "relative_alt",
                                  [float("nan"), 0, -150000, -1, 2**31 - 1, 10**12, 1e300, float("inf"), 500],
                                  all_msgs)
        what = f"GLOBAL_POSITION_INT.relative_alt = {v!r} mm in {'every message' if all_msgs else 'one message'}"
    elif sub == "caminfo":
        fld = rng.choice(["focal_length", "sensor_size_h", "sensor_size_v", "resolution_h", "resolution_v"])
        mutate, v = _json_mutator(rng, "/mavlink/CAMERA_INFORMATION", fld,
                                  [0, -1, -12.3, float("nan"), float("inf"), 1e-6, 1e9], True)

        drop_calib = rng.random() < 0.7  # the calibration wins over CAMERA_INFORMATION: drop it to reach it
        inner = mutate

        def mutate(t, s, i, lt, data):
            if drop_calib and t == "/camera/calibration":
                return None
            return inner(t, s, i, lt, data)
        what = f"CAMERA_INFORMATION.{fld} = {v!r}{' (no /camera/calibration)' if drop_calib else ''}"
        hostile = drop_calib
    elif sub == "drop":
        topics = rng.choice([["/camera/calibration", "/mavlink/CAMERA_INFORMATION"], ["/mavlink/GLOBAL_POSITION_INT"],
                             ["/camera/video"], ["/truth/vehicles"], ["/mavlink/ATTITUDE"]])

        def mutate(t, s, i, lt, data):
            return None if t in topics else (lt, data)
        what = f"no {', '.join(topics)}"
    elif sub == "log-time":
        topic = rng.choice(["/camera/video", "/mavlink/GLOBAL_POSITION_INT", "/camera/calibration"])
        which = rng.randrange(0, 5)
        new = rng.choice([0, 1, 2**63 - 1, 2**64 - 1, 1779999999000000000 - 10**12])

        def mutate(t, s, i, lt, data):
            return (new, data) if t == topic and i == which else (lt, data)
        what = f"{topic} message {which} at log time {new}"
    elif sub == "topic-name":
        old = rng.choice(["/mavlink/HEARTBEAT", "/truth/vehicles", "/mavlink/SYSTEM_TIME"])
        new = old + rng.choice([FORGED, "\x1b[2J\x1b[31m", "\r" + FORGED.strip(), "\x00", "\u202e"])

        def rename(t):
            return new if t == old else t

        def mutate(t, s, i, lt, data):
            return lt, data
        what = f"topic {old} renamed {new!r}"
    else:
        key = rng.choice(["format_version", "flight_start_ns", "clock"])
        val = rng.choice(["", "999", "-1", "abc", "nan", "\x1b[2J" + FORGED, "9" * 40])

        def meta(name, values):
            return {**values, key: val} if name == "harpy.log" else values

        def mutate(t, s, i, lt, data):
            return lt, data
        what = f"metadata harpy.log {key} = {val!r}"
    rewrite(src, d / "log.mcap", mutate, meta, topic=rename)
    injects = sub == "topic-name" or sub == "metadata" and "\x1b" in val
    cmd = _consumer(rng, "log.mcap", p_run=0.4 if injects else 0.8)  # `info` prints every topic and metadata
    return Case("mcap-message", "validate", f"{sub}: {what}", [cmd], ["log.mcap"], hostile=hostile, injects=injects)


# ---- DJI SRT and MAVLink tlog ------------------------------------------------------------------

SRT_KEYS = ("latitude", "longitude", "rel_alt", "abs_alt", "focal_len", "gb_yaw", "gb_pitch", "gb_roll", "iso",
            "fnum", "shutter", "ct")
SRT_VALUES = ("999", "-999", "1e9", "-1e9", "nan", "inf", "abc", "", "1e400", "9" * 400, "0", "-0.0", "1,5", "0x10")


def _mutate_srt(rng, text: str) -> tuple[str, str, bool]:
    import re

    if len(text) < 16:  # an empty sample (broken_empty.SRT): give it some noise instead
        return text + rng.randbytes(rng.randint(1, 64)).decode("latin-1"), "random bytes appended", False
    lines = text.split("\n")
    how = rng.choice(["value", "value", "value-all", "garble-line", "drop-lines", "timecode", "datetime",
                      "framecnt", "binary", "empty", "duplicate"])
    has = {"timecode": "-->", "datetime": "\n20", "framecnt": "FrameCnt"}
    if how in has and has[how] not in text or how == "duplicate" and len(lines) < 12:
        how = "garble-line"  # this variant has no such lines
    hostile = True
    if how in ("value", "value-all"):
        key, val = rng.choice(SRT_KEYS), rng.choice(SRT_VALUES)
        pat = re.compile(rf"({key}\s*:\s*)([^\]\s]*)")
        idx = [i for i, ln in enumerate(lines) if pat.search(ln)]
        pick = idx if how == "value-all" else [rng.choice(idx)] if idx else []
        for i in pick:
            lines[i] = pat.sub(lambda m: m.group(1) + val, lines[i], count=1)
        hostile = bool(pick) and (val not in ("0", "-0.0") or key in ("focal_len",))
        return "\n".join(lines), f"{key}: {val!r} in {len(pick)} entries", hostile
    if how == "garble-line":
        i = rng.randrange(len(lines))
        lines[i] = "".join(chr(rng.randrange(1, 0x2FF)) for _ in range(rng.randint(0, 80)))
        return "\n".join(lines), f"line {i} garbled", False  # a reader may skip a line it cannot parse
    if how == "drop-lines":
        i = rng.randrange(len(lines))
        n = rng.randint(1, 7)
        del lines[i:i + n]
        return "\n".join(lines), f"lines {i}..{i + n} dropped", False
    if how == "timecode":
        idx = [i for i, ln in enumerate(lines) if "-->" in ln]
        i = rng.choice(idx)
        lines[i] = rng.choice(["00:00:99,999 --> 00:00:00,000", "99:99:99,999 --> 99:99:99,999", "-->",
                               "00:00:05,000 --> 00:00:01,000", "00:00:00,000 --> 10000:00:00,000"])
        return "\n".join(lines), f"timecode of line {i} = {lines[i]!r}", hostile
    if how == "datetime":
        idx = [i for i, ln in enumerate(lines) if ln.startswith("20")]
        v = rng.choice(["2026-13-45 25:61:61.000", "0000-00-00 00:00:00.000", "9999-12-31 23:59:59.999",
                        "1970-01-01 00:00:00.000", "abc", "2026-05-28 20:26:40.000.000"])
        for i in (idx if rng.random() < 0.3 else [rng.choice(idx)]):
            lines[i] = v
        return "\n".join(lines), f"datetime {v!r}", hostile
    if how == "framecnt":
        v = rng.choice(["-1", "99999999999999999999", "abc", "nan"])
        i = rng.choice([i for i, ln in enumerate(lines) if "FrameCnt" in ln])
        lines[i] = re.sub(r"FrameCnt: \d+", f"FrameCnt: {v}", lines[i])
        return "\n".join(lines), f"FrameCnt {v!r} on line {i}", False  # the timecode, not FrameCnt, gives the time
    if how == "binary":
        data = bytearray(text.encode())
        for _ in range(rng.randint(1, 20)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        return data.decode("latin-1"), "random bytes flipped", False
    if how == "empty":
        return rng.choice(["", "\n", "1\n", "\ufeff"]), "empty file", False
    i = rng.randrange(0, len(lines) - 6)
    lines[i:i] = lines[i:i + 6] * rng.choice([2, 50])
    return "\n".join(lines), f"entries duplicated at line {i}", False


def _pack_then(rng, args: list[str], d: Path, p_run: float = 0.5) -> list[list[str]]:
    cmds = [["pack", *args, "-o", "packed.mcap"]]
    if rng.random() < p_run:
        cmds.append(["run", "packed.mcap", "-o", "out", *_detector(rng)])
    else:
        cmds.append(["info", "packed.mcap"])
    return cmds


def k_srt(rng, base, d):
    text, what, hostile = _mutate_srt(rng, base.srt.read_text())
    (d / "flight.SRT").write_bytes(text.encode("utf-8", errors="surrogateescape"))
    _copy(base.mp4, d)
    cam = ["--camera", "dji-mavic-3e"] if rng.random() < 0.7 else []
    return Case("srt", "validate", what, _pack_then(rng, ["flight.mp4", "--srt", "flight.SRT", *cam], d),
                ["flight.mp4", "flight.SRT"], hostile=hostile)


def k_srt_real(rng, base, d):
    _copy(base.mp4, d)
    if not base.real_srts:
        _copy(base.srt, d, "real.SRT")
        what = "(no ../shared samples) the exported SRT"
    else:
        src = rng.choice(base.real_srts)
        text = src.read_bytes().decode("utf-8", errors="surrogateescape")
        what = src.name
        if rng.random() < 0.5:
            text, w, _ = _mutate_srt(rng, text)
            what += f": {w}"
        (d / "real.SRT").write_bytes(text.encode("utf-8", errors="surrogateescape"))
    extra = rng.choice([[], ["--camera", "dji-mavic-3e"], ["--offset=0"], ["--start", "2020-01-01T00:00:00Z"],
                        ["--altitude", "100"]])
    return Case("srt-real", "validate" if ":" in what else "paths", what, _pack_then(rng, ["flight.mp4", "--srt", "real.SRT", *extra], d, 0.3),
                ["flight.mp4", "real.SRT"])


def _mutate_bytes(rng, data: bytes) -> tuple[bytes, str]:
    data = bytearray(data)
    how = rng.choice(["flip", "flip", "truncate", "random", "duplicate", "zeros"])
    if how == "flip":
        n = rng.randint(1, 16)
        for _ in range(n):
            data[rng.randrange(len(data))] ^= rng.randint(1, 255)
        return bytes(data), f"{n} bytes flipped"
    if how == "truncate":
        cut = rng.randrange(len(data))
        return bytes(data[:cut]), f"cut at {cut}"
    at, n = rng.randrange(len(data)), rng.choice([8, 64, 1024])
    if how == "random":
        data[at:at + n] = rng.randbytes(n)
    elif how == "zeros":
        data[at:at + n] = bytes(n)
    else:
        data[at:at] = data[at:at + n] * 3
    return bytes(data), f"{how} {n} bytes at {at}"


def k_tlog(rng, base, d):
    data, what = _mutate_bytes(rng, base.tlog.read_bytes())
    (d / "flight.tlog").write_bytes(data)
    _copy(base.mp4, d)
    extra = rng.choice([[], [], ["--camera", "dji-mavic-3e"], ["--altitude", "150"]])
    return Case("tlog", "validate", what, _pack_then(rng, ["flight.mp4", "--tlog", "flight.tlog", *extra], d),
                ["flight.mp4", "flight.tlog"])


def k_tlog_real(rng, base, d):
    _copy(base.mp4, d)
    src = base.real_tlogs[0] if base.real_tlogs else base.tlog
    data = src.read_bytes()
    what = src.name if base.real_tlogs else "(no ../shared tlog) the exported tlog"
    if rng.random() < 0.7:
        data, w = _mutate_bytes(rng, data)
        what += f": {w}"
    (d / "real.tlog").write_bytes(data)
    off = rng.choice(["0", "100", "700.5", "1376", "5000", "-5", "nan"])
    cam = ["--camera", "dji-mavic-3e"] if rng.random() < 0.7 else []
    return Case("tlog-real", "validate" if ":" in what or off in ("nan", "-5") else "paths", f"{what}, --offset {off}",
                _pack_then(rng, ["flight.mp4", "--tlog", "real.tlog", f"--offset={off}", *cam], d, 0.3),
                ["flight.mp4", "real.tlog"], hostile=off in ("nan", "-5"))


# ---- configs and command-line values -----------------------------------------------------------

FIELDS = {
    "telemetry": ["altitude_m", "fx_px", "altitude_window_s", "min_altitude_m", "max_altitude_m", "max_age_s"],
    "stabilise": ["proc_width", "corners", "lk_window", "lk_levels", "max_patch_err", "ransac_px", "min_inliers",
                  "max_features"],
    "detect-motion": ["proc_gsd_m", "threshold", "threshold_low", "tau_s", "init_s", "init_frames", "min_area_m2",
                      "max_area_m2", "vehicle_width_m"],
    "detect-cnn": ["score_threshold", "nms_iou", "tile_px", "tile_overlap", "contained", "threads"],
    "kalman": ["min_iou", "max_gate_m", "accel_sigma", "meas_sigma_m", "min_hits", "max_coast_s", "coast_per_hit_s",
               "init_speed_sigma", "dup_overlap", "part_inside", "established_s", "axis_m"],
    "gsd_speed": ["speed_window_s", "max_window_s", "min_travel_m", "min_span_s", "evict_s"],
    "road": ["road_angle_deg", "learn_s", "max_learn_s", "min_moving_tracks", "teach_kmh", "teach_window_s", "teach_m",
             "straightness", "centreline_degree", "grid_m", "margin_m", "reach_m", "min_samples", "min_cross_passes",
             "pass_m", "decide_s", "min_measured", "min_track_s", "direction_min_m", "lane_bin_m", "min_lane_gap_m",
             "max_lane_offset_m", "min_lane_samples", "edge_margin_m", "evict_s"],
    "run": ["window_s", "cell_m", "x_range_m", "fd"],
}
ZERO_OK = {"cell_m", "tile_px", "road_angle_deg", "contained", "score_threshold", "min_iou", "lk_levels",
           "max_lane_offset_m", "min_inliers", "threshold", "threshold_low", "init_s", "direction_min_m",
           "min_altitude_m", "min_area_m2", "dup_overlap", "part_inside", "tile_overlap", "established_s",
           "coast_per_hit_s", "min_span_s", "min_travel_m", "learn_s", "max_learn_s", "teach_kmh", "teach_m", "straightness",
           "centreline_degree", "margin_m", "reach_m", "pass_m", "decide_s", "min_measured", "min_track_s",
           "edge_margin_m", "axis_m"}
NEG_OK = {"road_angle_deg"}
CFG_VALUES = ("nan", "inf", "-inf", "0", "-1", "1e-9", "1e9", "0.001", '"abc"', "[1, 2]", "true", "{}",
              "-0.0", "1e300", "3")


def _cfg_value(rng, name: str) -> tuple[str, bool]:
    v = rng.choice(CFG_VALUES)
    if name == "x_range_m":
        v = rng.choice(["[1]", "[50, -50]", "[0, 0]", '["a", "b"]', "[nan, 1]", "[-1e9, 1e9]", "[-1e-9, 1e-9]", "5"])
        return v, True
    if name == "fd":
        v = rng.choice(['"yes"', "1", "0", "nan", "false"])
        return v, v not in ("false",)
    if v == "0":
        return v, name not in ZERO_OK
    if v in ("-1", "-0.0"):
        return v, name not in NEG_OK and v == "-1"
    if v in ("3", "0.001"):
        return v, False  # odd but possibly meant
    return v, True


def k_config(rng, base, d):
    det = _detector(rng)
    detect_fields = FIELDS["detect-motion" if det else "detect-cnn"]
    sections: dict[str, list[str]] = {}
    whats, hostile = [], False
    for _ in range(rng.randint(1, 3)):
        how = rng.choice(["value", "value", "value", "typo", "unknown-section", "wrong-type", "syntax"])
        sec = rng.choice(["telemetry", "stabilise", "detect", "kalman", "gsd_speed", "road", "run"])
        names = detect_fields if sec == "detect" else FIELDS[sec]
        if how == "value":
            name = rng.choice(names)
            v, h = _cfg_value(rng, name)
            sections.setdefault(sec, []).append(f"{name} = {v}")
            whats.append(f"[{sec}] {name} = {v}")
            hostile |= h
        elif how == "typo":
            name = rng.choice(names)
            i = rng.randrange(len(name))
            typo = name[:i] + name[i + 1:] if rng.random() < 0.5 else name[:i] + name[i] + name[i:]
            sections.setdefault(sec, []).append(f"{typo} = 1.0")
            whats.append(f"[{sec}] {typo} (typo)")
            hostile = True
        elif how == "unknown-section":
            s2 = rng.choice(["tracker", "Kalman", "detect.extra", "run ", "\u00e9t\u00e9"])
            sections.setdefault(json.dumps(s2) if not s2.isidentifier() else s2, []).append("x = 1")
            whats.append(f"[{s2}]")
            hostile = True
        elif how == "wrong-type":
            v = rng.choice(["3", '"abc"', "[1, 2]"])
            sections.setdefault("__top__", []).append(f"{sec} = {v}")
            whats.append(f"{sec} not a table")
            hostile = True
        else:
            sections.setdefault("__raw__", []).append(rng.choice(["[kalman", "max_coast_s = ", "= 3", "[[run]]\nx=1",
                                                                  "\x00\x01", "a = 1\na = 2"]))
            whats.append("bad TOML")
            hostile = True
    text = []
    text += sections.pop("__top__", [])
    raw = sections.pop("__raw__", [])
    for sec, lines in sections.items():
        text.append(f"[{sec}]")
        text += lines
    text += raw
    (d / "cfg.toml").write_text("\n".join(text) + "\n")
    return Case("config", "validate", "; ".join(whats), [["run", "tiny.mcap", "-o", "out", "--config", "cfg.toml", *det]],
                [_copy(base.tiny, d), "cfg.toml"], hostile=hostile)


def k_cli(rng, base, d):
    v = _bad_number(rng)
    hostile = v in HOSTILE_NUMBERS
    cmd = rng.choice(["run", "run", "run", "pack", "pack", "simulate", "fd", "eval", "info", "pipe"])
    if cmd == "pipe":
        for src, name in ((base.run, "run"), (base.tiny, None)):
            _copy(src, d, name)
        argv = rng.choice([["info", "tiny.mcap"], ["info", "tiny.mcap", "--json"], ["fd", "run", "--boot=5"],
                           ["eval", "run", "--truth", "tiny.mcap", "--json"], ["eval", "run", "--truth", "tiny.mcap"]])
        return Case("cli", "validate", f"{' '.join(argv)} | head -0", [argv], ["tiny.mcap"], closed_stdout=True)
    if cmd == "run":
        flag = rng.choice(["--start", "--end", "--altitude"])
        extra = rng.choice([[], [], ["--start=1"], ["--end=3"]]) if flag == "--altitude" else []
        if flag == "--end" and v in ("0", "-0", "1e-9"):
            hostile = True
        argv = ["run", _copy(base.tiny, d), "-o", "out", f"{flag}={v}", *extra, *_detector(rng)]
        inputs = ["tiny.mcap"]
    elif cmd == "pack":
        for src in (base.mp4, base.tlog, base.srt):
            _copy(src, d)
        flag = rng.choice(["--offset", "--altitude", "--focal-mm", "--sensor-mm", "--start", "--camera"])
        if flag == "--sensor-mm":
            v = rng.choice(["0x0", "-1x2", "nanxnan", "infx1", "1e9x1e9", "abc", "17.3", "17.3x9.73x1", "1e-9x1e-9"])
            hostile = v not in ("abc", "17.3", "17.3x9.73x1")
            flag_args = ["--focal-mm=12.29", f"--sensor-mm={v}"]
        elif flag == "--focal-mm":
            flag_args = [f"--focal-mm={v}", "--sensor-mm=17.3x9.73"]
        elif flag == "--start":
            v = rng.choice(["nan", "2026-99-99", "9999-12-31T23:59:59", "0000", "", "1970-01-01T00:00:00",
                            "0001-01-01T00:00:00", "2026-05-28T20:26:40+99:00", "tomorrow"])
            hostile = v not in ("1970-01-01T00:00:00",)
            flag_args = [f"--start={v}"]
        elif flag == "--camera":
            v = rng.choice(["", "nope", "dji-mavic-3e\n", "../etc/passwd", "DJI-MAVIC-3E"])
            flag_args = [f"--camera={v}"]
            hostile = False
        else:
            flag_args = [f"{flag}={v}"]
        telem = ["--srt", "flight.SRT"] if rng.random() < 0.5 else ["--tlog", "flight.tlog"]
        argv = ["pack", "flight.mp4", *telem, *flag_args, "-o", "packed.mcap"]
        inputs = ["flight.mp4", "flight.tlog", "flight.SRT"]
    elif cmd == "simulate":
        flag = rng.choice(["--duration", "--fps", "--seed", "--altitude", "--resolution", "--crf"])
        if flag == "--resolution":
            v = rng.choice(["0x0", "-320x180", "1x1", "100000x100000", "320x", "x", "320x180x3", "nanxnan", "3x3"])
            hostile = v not in ("320x", "x", "320x180x3")
        if flag == "--seed":
            hostile = False
        argv = ["simulate", "sim.mcap", "--duration=2", "--resolution=160x90", "--fps=5", f"{flag}={v}"]
        inputs = []
    elif cmd == "fd":
        flag = rng.choice(["--boot", "--boot", "--model", "--flow"])
        if flag == "--boot":
            v = rng.choice(["-1", "0", "nan", "1e9", "1000000000", "abc", "99999999999999999999"])
            hostile = v in ("-1", "1000000000", "99999999999999999999")
        elif flag == "--model":
            v = rng.choice(["", "GREENSHIELDS", "nope", "all,s3"])
            hostile = False
        else:
            v = rng.choice(["nope", "", "t0_ns", "direction"])
            hostile = False
        argv = ["fd", _copy(base.run, d, "run"), f"{flag}={v}"]
        inputs = []
    elif cmd == "eval":
        argv = ["eval", _copy(base.run, d, "run"), "--truth", rng.choice(["nope.mcap", "run", "run/run.json"])]
        inputs = []
        hostile = False
        v = argv[-1]
    else:
        v = rng.choice(["nope.mcap", ".", "/dev/null", "empty.mcap", "-"])
        if v == "empty.mcap":
            (d / v).write_bytes(b"")
        argv = ["info", v]
        inputs = []
        hostile = False
    return Case("cli", "validate", f"{cmd} {v!r}", [argv], inputs, hostile=hostile)


# ---- where the output goes ---------------------------------------------------------------------

def k_output(rng, base, d):
    how = rng.choice(["run-o-input", "run-o-folder-of-input", "run-o-file", "run-o-fifo", "run-in-out",
                      "run-o-symlink", "pack-o-video", "pack-o-telemetry", "pack-o-fifo", "pack-o-dir",
                      "pack-o-input-folder", "simulate-export-clash"])
    det = ["--detector", "motion"]
    if how == "run-o-input":
        return Case("output", "safety", how, [["run", _copy(base.tiny, d), "-o", "tiny.mcap", *det]], ["tiny.mcap"])
    if how == "run-o-folder-of-input":
        where = rng.choice([".", "logs"])
        log = _copy(base.tiny, d, "logs/tiny.mcap") if where == "logs" else _copy(base.tiny, d)
        (d / "notes.txt").write_text("someone's notes\n")
        return Case("output", "safety", f"{how} ({where})", [["run", log, "-o", where, *det]], [log, "notes.txt"])
    if how == "run-o-file":
        (d / "report.txt").write_text("an existing file\n")
        return Case("output", "safety", how, [["run", _copy(base.tiny, d), "-o", "report.txt", *det]],
                    ["tiny.mcap", "report.txt"])
    if how == "run-o-fifo":
        os.mkfifo(d / "pipe")
        return Case("output", "safety", how, [["run", _copy(base.tiny, d), "-o", "pipe", *det]], ["tiny.mcap"])
    if how == "run-in-out":
        _copy(base.run, d, "out")
        return Case("output", "safety", how, [["run", "out/harpy.mcap", "-o", "out", *det]], ["out/harpy.mcap"])
    if how == "run-o-symlink":
        _copy(base.tiny, d, "data/tiny.mcap")
        os.symlink("data", d / "out")
        return Case("output", "safety", how, [["run", "data/tiny.mcap", "-o", "out", *det]], ["data/tiny.mcap"])
    files = [_copy(base.mp4, d), _copy(base.tlog, d), _copy(base.srt, d)]
    telem = ["--tlog", "flight.tlog"]
    if how == "pack-o-video":
        return Case("output", "safety", how, [["pack", "flight.mp4", *telem, "-o", "flight.mp4"]], files)
    if how == "pack-o-telemetry":
        which = rng.choice(["flight.tlog", "flight.SRT"])
        t = ["--tlog", "flight.tlog"] if which.endswith("tlog") else ["--srt", "flight.SRT", "--camera", "dji-mavic-3e"]
        return Case("output", "safety", f"{how} ({which})", [["pack", "flight.mp4", *t, "-o", which]], files)
    if how == "pack-o-fifo":
        os.mkfifo(d / "pipe.mcap")
        return Case("output", "safety", how, [["pack", "flight.mp4", *telem, "-o", "pipe.mcap"]], files)
    if how == "pack-o-dir":
        (d / "outdir").mkdir()
        return Case("output", "safety", how, [["pack", "flight.mp4", *telem, "-o", "outdir"]], files)
    if how == "pack-o-input-folder":
        return Case("output", "safety", how, [["pack", "flight.mp4", *telem, "-o", "."]], files)
    # the log and its own exported video at one path: a clash between two outputs, no input involved
    return Case("output", "safety", "simulate-export-clash", [["simulate", "export/flight.mp4", "--duration=2",
                                                               "--resolution=160x90", "--fps=5", "--export-dir", "export"]],
                [])


# ---- fd and eval on foreign tables ----------------------------------------------------------------

def _foreign_table(rng, path: Path, like: Path | None) -> str:
    import polars as pl

    how = rng.choice(["random", "text", "empty", "other-columns", "strings", "truncated", "nan-values", "no-rows",
                      "mcap"])
    if how == "random":
        path.write_bytes(rng.randbytes(rng.choice([0, 10, 1000])))
    elif how == "text":
        path.write_text("this is not a table\n")
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "mcap":
        path.write_bytes(Path(like.parent.parent / "tiny.mcap").read_bytes() if like else b"")
    elif like is not None and like.exists():
        df = pl.read_parquet(like)
        if how == "other-columns":
            df = pl.DataFrame({"a": [1, 2, 3], "b": ["x", "y", "z"]})
        elif how == "strings":
            df = df.with_columns([pl.col(c).cast(pl.Utf8) for c in df.columns[: max(1, len(df.columns) // 2)]])
        elif how == "truncated":
            df.write_parquet(path)
            data = path.read_bytes()
            path.write_bytes(data[: len(data) // 2])
            return how
        elif how == "nan-values":
            num = [c for c, t in df.schema.items() if t in (pl.Float64, pl.Float32)]
            vals = [float("nan"), float("inf"), -1.0, 1e300]
            df = df.with_columns([pl.lit(rng.choice(vals)).alias(c) for c in num])
        else:
            df = df.head(0)
        if path.suffix == ".csv":
            df.write_csv(path)
        else:
            df.write_parquet(path)
    else:
        path.write_bytes(b"PAR1")
    return how


TABLES = ("windows", "tracks", "vehicles", "frames", "crossings", "detections")


FD_TABLE_FAULTS = ("empty-cell", "n/a", "text-cell", "semicolon-decimal-comma", "unused-text-column", "nan-negative",
                   "short-row", "mph", "parquet-text-cell", "tab", "header-only", "bom-crlf", "one-density", "few-rows")


def _fd_table(rng, d: Path) -> tuple[str, str]:
    """A table of flow q, density k and speed v with one of issue 15's bad inputs (``FD_TABLE_FAULTS``)."""
    import polars as pl

    how = rng.choice(FD_TABLE_FAULTS)
    n = 4 if how == "few-rows" else rng.choice([30, 400])
    k = [round(rng.uniform(2, 120), 2) for _ in range(n)]
    if how == "one-density":
        k = [25.0] * n
    v = [round(max(1.0, 105 / (1 + (x / 30) ** 2.5) ** 0.8 + rng.gauss(0, 3)), 2) for x in k]
    if how == "mph":
        k, v = [round(x * 1.609344, 2) for x in k], [round(x / 1.609344, 2) for x in v]
    q = [round(a * b, 1) for a, b in zip(k, v)]
    rows = [[str(a), str(b), str(c)] for a, b, c in zip(q, k, v)]
    head, sep = ["q", "k", "v"], ","
    i = rng.randrange(n)
    if how == "empty-cell":
        rows[i][rng.randrange(3)] = ""
    elif how == "n/a":
        rows[i][rng.randrange(3)] = rng.choice(["n/a", "NA", "-", "?"])
    elif how == "text-cell":
        rows[i][rng.randrange(3)] = rng.choice(["fast", "1.2.3", "1e999", "0x10", "--5"])
    elif how == "semicolon-decimal-comma":
        sep, rows = ";", [[c.replace(".", ",") for c in r] for r in rows]
    elif how == "unused-text-column":
        head, rows = head + ["site"], [r + [rng.choice(["A", "B 1", ""])] for r in rows]
    elif how == "nan-negative":
        rows[i][rng.randrange(3)] = rng.choice(["nan", "inf", "-5", "-inf"])
    elif how == "short-row":
        rows[i] = rows[i][:rng.choice([1, 2])]
    elif how == "tab":
        sep = "\t"
    elif how == "header-only":
        rows = []
    if how == "parquet-text-cell":
        rows[i][rng.randrange(3)] = "x"
        pl.DataFrame({h: [r[j] for r in rows] for j, h in enumerate(head)}).write_parquet(d / "t.parquet")
        return "t.parquet", how
    text = "\n".join(sep.join(r) for r in [head] + rows) + "\n"
    if how == "bom-crlf":
        (d / "t.csv").write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    else:
        (d / "t.csv").write_text(text)
    return "t.csv", how


def k_fd_foreign(rng, base, d):
    _copy(base.run, d, "run")
    _copy(base.tiny, d)
    target = rng.choice(["file-parquet", "file-csv", "folder", "folder", "missing-table", "mcap", "empty-dir", "table",
                         "table"])
    if target == "table":
        src, how = _fd_table(rng, d)
        extra = rng.choice([[], ["--boot=5"], ["--boot=-5"], ["--units=us"], ["--units=si", "--speed-unit=mph"],
                            ["--lanes=0"], ["--lanes=3"], ["--json"], ["--block=q"], ["--block-rows=0"],
                            ["--model=s3_joint"], ["--unweighted"]])
        cols = ["--flow", "q", "--density", "k", "--speed", "v"]
        return Case("fd-foreign", "safety", f"table: {how} {' '.join(extra)}".strip(),
                    [["fd", src, *cols, "--boot=3", *extra]], ["tiny.mcap"])
    if target in ("file-parquet", "file-csv"):
        p = d / ("t.parquet" if target == "file-parquet" else "t.csv")
        how = _foreign_table(rng, p, d / "run" / "windows.parquet")
        src = p.name
    elif target == "folder":
        how = _foreign_table(rng, d / "run" / "windows.parquet.new", d / "run" / "windows.parquet")
        os.replace(d / "run" / "windows.parquet.new", d / "run" / "windows.parquet")
        src = "run"
    elif target == "missing-table":
        (d / "run" / "windows.parquet").unlink(missing_ok=True)
        how, src = "no windows.parquet", "run"
    elif target == "mcap":
        how, src = "a log", "tiny.mcap"
    else:
        (d / "empty").mkdir()
        how, src = "empty folder", "empty"
    extra = rng.choice([[], [], ["--boot=5"], ["--model=triangular"], ["--unweighted"]])
    return Case("fd-foreign", "safety", f"{target}: {how}", [["fd", src, *extra]], ["tiny.mcap"])


def k_eval_foreign(rng, base, d):
    _copy(base.run, d, "run")
    _copy(base.tiny, d)
    what = rng.choice(["table", "table", "table", "run.json", "truth"])
    if what == "table":
        t = rng.choice(TABLES)
        p = d / "run" / f"{t}.parquet"
        if rng.random() < 0.2:
            other = rng.choice([x for x in TABLES if x != t])
            shutil.copyfile(d / "run" / f"{other}.parquet", p) if (d / "run" / f"{other}.parquet").exists() else None
            how = f"{t}.parquet is {other}.parquet"
        elif rng.random() < 0.15:
            p.unlink(missing_ok=True)
            how = f"{t}.parquet missing"
        else:
            tmp = p.with_suffix(".new")
            how = f"{t}.parquet: " + _foreign_table(rng, tmp, p)
            os.replace(tmp, p)
    elif what == "run.json":
        p = d / "run" / "run.json"
        v = rng.choice(["garbage", "{}", "[]", "null", '{"status": "running"}', "truncated", '{"config": 3}'])
        if v == "truncated":
            data = p.read_bytes() if p.exists() else b""
            p.write_bytes(data[: len(data) // 2])
        else:
            p.write_text(v)
        how = f"run.json = {v}"
    else:
        t = rng.choice(["occlusion", "random", "truncated"])
        if t == "occlusion":
            _copy(base.occlusion, d, "truth.mcap")
        elif t == "random":
            (d / "truth.mcap").write_bytes(rng.randbytes(5000))
        else:
            data = base.tiny.read_bytes()
            (d / "truth.mcap").write_bytes(data[: rng.randrange(len(data))])
        how = f"truth: {t}"
        return Case("eval-foreign", "safety", how, [["eval", "run", "--truth", "truth.mcap", "--json"]], ["tiny.mcap"])
    return Case("eval-foreign", "safety", how, [["eval", "run", "--truth", "tiny.mcap", *(["--json"] if rng.random() < 0.5 else [])]],
                ["tiny.mcap"])


# ---- ONNX model metadata ---------------------------------------------------------------------

def k_onnx_meta(rng, base, d):
    import onnx

    from fuzz.runner import harpy_root

    m = onnx.load(str(harpy_root() / "models" / "harpy-vehicles.onnx"))
    key = rng.choice(["names", "stride", "gsd_m", "score_threshold", "end2end"])
    val = rng.choice({"names": ["", "garbage", "[]", "{}", "['car']*1000", "{0: 'car', 99: 'x'}", "[1, 2]",
                                "__import__('os')"],
                      "stride": ["0", "-32", "abc", "1e9", "nan", "1"],
                      "gsd_m": ["0", "-0.2", "nan", "1e-9", "1e9", "inf", "abc"],
                      "score_threshold": ["nan", "-1", "2", "abc", "inf"],
                      "end2end": ["maybe", "False", "", "1"]}[key])
    props = {p.key: p.value for p in m.metadata_props}
    props[key] = val
    del m.metadata_props[:]
    for k, v in props.items():
        e = m.metadata_props.add()
        e.key, e.value = k, v
    onnx.save(m, str(d / "model.onnx"))
    return Case("onnx-meta", "validate", f"{key} = {val!r}",
                [["run", _copy(base.tiny, d), "-o", "out", "--detector", "model.onnx"]], ["tiny.mcap", "model.onnx"],
                hostile=val not in ("False", "1", "[1, 2]") and key != "end2end")


# ---- documented paths that must work -------------------------------------------------------------

def k_paths(rng, base, d):
    how = rng.choice(["srt-camera", "srt-no-camera", "tlog-camera", "tlog", "start-end", "start-end", "altitude",
                      "pack-altitude"])
    det = ["--detector", "motion"]
    if how.startswith("srt") or how.startswith("tlog") or how == "pack-altitude":
        files = [_copy(base.mp4, d), _copy(base.tlog, d), _copy(base.srt, d)]
        t = ["--srt", "flight.SRT"] if how.startswith("srt") else ["--tlog", "flight.tlog"]
        extra = ["--camera", "dji-mavic-3e"] if how in ("srt-camera", "tlog-camera") else []
        if how == "pack-altitude":
            extra = ["--altitude", "150"]
        cmds = [["pack", "flight.mp4", *t, *extra, "-o", "packed.mcap"], ["run", "packed.mcap", "-o", "out", *det]]
        return Case("paths", "paths", how, cmds, files, valid=True)
    if how == "start-end":
        s = rng.choice([0.5, 1.0, 2.0])
        e = rng.choice([3.0, 4.0])
        cmds = [["run", _copy(base.tiny, d), "-o", "out", f"--start={s}", f"--end={e}", *det]]
        return Case("paths", "paths", f"--start {s} --end {e}", cmds, ["tiny.mcap"], valid=True)
    cmds = [["run", _copy(base.tiny, d), "-o", "out", "--altitude=150", *det]]
    return Case("paths", "paths", "--altitude 150", cmds, ["tiny.mcap"], valid=True)


KINDS = {
    "mcap-truncate": k_mcap_truncate, "mcap-flip": k_mcap_flip, "mcap-bytes": k_mcap_bytes,
    "mcap-record": k_mcap_record, "mcap-message": k_mcap_message, "srt": k_srt, "srt-real": k_srt_real,
    "tlog": k_tlog, "tlog-real": k_tlog_real, "config": k_config, "cli": k_cli, "output": k_output,
    "fd-foreign": k_fd_foreign, "eval-foreign": k_eval_foreign, "onnx-meta": k_onnx_meta, "paths": k_paths,
}
ORDER = tuple(KINDS)


def make_case(seed: int, index: int, base, d: Path) -> Case:
    """Write case ``index`` of ``seed`` into the empty folder ``d`` and describe it."""
    kind = ORDER[index % len(ORDER)]
    rng = random.Random(f"{seed}:{index}")
    return KINDS[kind](rng, base, d)
