"""The replay runtime: one log, one total order, a chain of operators, sinks for what comes out.

An operator is a :class:`Step`. A stateless step wraps a pure function ``item -> list``; a
stateful step wraps a frozen config whose ``build(state)`` returns a logic with ``on_item``,
``on_eof`` and ``snapshot`` (STYLE.md). Each step receives only the item types it
``accepts``; everything else passes it by untouched, so steps compose in a flat list.

Items entering the chain are the log's messages (:class:`~streams.reader.LogMessage`) and, for
every video channel, the decoded frames (:class:`~schemas.messages.Frame`): frames are decoded
once, here, and shared by every step. Items leaving the chain that are
:class:`~schemas.messages.McapOut` or :class:`~schemas.messages.TableRows` go to the sinks; the
rest is dropped.

The replay order is one total order, :func:`replay_key`: by log time, and at equal log time
every telemetry or calibration message before the video (then by channel and sequence). A
frame whose packet was logged at time t therefore sees every message with log time <= t:
``harpy pack`` writes the first calibration and altitude at the first frame's log time, and
those must reach the telemetry step before that frame does.

A run can stop after any message and give a :class:`RunState`; a new runtime built from that
state continues exactly where the first stopped (the video decoder restarts at the last
keyframe and skips the frames already delivered).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol

from harpy.schemas import topics
from harpy.schemas.foxglove import ImagePacket, VideoPacket
from harpy.schemas.messages import Frame, McapOut, TableRows

from . import state as state_codec
from .errors import BadInput, HarpyError, LogDamaged, UnknownTopic, fmt_time
from .reader import LogMessage, LogReader
from .tables import TableWriter
from .validate import at
from .video import VideoDecoder, is_keyframe
from .writer import LogWriter


FRAME_TOPICS = (topics.VIDEO, topics.IMAGE)


def replay_key(m: LogMessage) -> tuple[int, int, int, int]:
    """The runtime's total order: (log_time, 1 for a video or image message else 0, channel id, sequence).

    At equal log time the telemetry goes first, so that a frame sees every message logged at or
    before its own time, whatever the channel ids (``harpy pack`` adds the video channel first).

    >>> from streams.reader import LogMessage
    >>> v = LogMessage("/camera/video", "", "", 1, 0, 5, 5, b"")
    >>> c = LogMessage("/camera/calibration", "", "", 2, 0, 5, 5, b"")
    >>> sorted([v, c], key=replay_key)[0].topic
    '/camera/calibration'
    """
    return (m.log_time, int(m.topic in FRAME_TOPICS), m.channel_id, m.sequence)


def _telemetry_first(messages: Iterable[LogMessage]) -> Iterable[LogMessage]:
    """The reader's (log_time, channel, sequence) order re-sorted into :func:`replay_key` order.

    Holds back only the video and image messages of the current log time (a few at most) and
    lets them go once a later log time comes, so memory stays flat. On damage, what was held
    back goes through before the error does."""
    held: list[LogMessage] = []
    try:
        for m in messages:
            if held and m.log_time != held[0].log_time:
                yield from held
                held = []
            if m.topic in FRAME_TOPICS:
                held.append(m)
            else:
                yield m
    except LogDamaged:
        yield from held
        raise
    yield from held


class Logic(Protocol):
    def on_item(self, item) -> list: ...
    def on_eof(self) -> list: ...
    def snapshot(self) -> Any: ...


@dataclass(frozen=True)
class Step:
    """One operator in the chain. Give ``fn`` (stateless) or ``config`` (stateful, ``config.build(state)``)."""

    name: str
    accepts: tuple[type, ...]
    fn: Callable[[Any], Iterable] | None = None
    config: Any = None

    def __post_init__(self):
        if (self.fn is None) == (self.config is None):
            raise ValueError(f"step {self.name}: give exactly one of fn (stateless) or config (stateful)")


@dataclass
class RunState:
    """Where a replay stopped: the last message delivered (its :func:`replay_key`), each step's
    snapshot, the decoders' restart points, the frames delivered and the unknown topics seen so far.

    ``dumps()`` writes it as plain data (:mod:`streams.state`: JSON and .npy arrays, dataclasses
    from an allow-list); ``loads()`` reads only that and never runs what it reads.
    """

    position: tuple[int, int, int, int] | None
    steps: dict[str, Any]
    keyframe_time: dict[str, int]
    frames: int
    unknown: dict[str, str] = field(default_factory=dict)

    def dumps(self) -> bytes:
        return state_codec.dumps({"position": self.position, "steps": dict(self.steps),
                                  "keyframe_time": dict(self.keyframe_time), "frames": int(self.frames),
                                  "unknown": dict(self.unknown)}, where="run state")

    @staticmethod
    def loads(raw: bytes) -> "RunState":
        d = state_codec.loads(raw)
        keys = {"position", "steps", "keyframe_time", "frames", "unknown"}
        if not isinstance(d, dict) or set(d) != keys:
            raise state_codec.StateError("not a Harpy run state (its fields are not those of a RunState)")
        pos = d["position"]
        if not (pos is None or (isinstance(pos, tuple) and len(pos) == 4 and all(isinstance(x, int) for x in pos))):
            raise state_codec.StateError("run state damaged: position is not a replay_key (log_time, frame or not, channel, sequence)")
        if not (isinstance(d["steps"], dict) and isinstance(d["keyframe_time"], dict)
                and isinstance(d["frames"], int) and isinstance(d["unknown"], dict)):
            raise state_codec.StateError("run state damaged: fields of the wrong kind")
        return RunState(pos, d["steps"], d["keyframe_time"], d["frames"], d["unknown"])


class Sinks:
    """Routes outputs: McapOut to one MCAP file, TableRows to one parquet file per table.

    With ``spool=True`` (``harpy run``) the MCAP messages first go, in order, to an append-only
    spool file in the folder and are written into the MCAP at :meth:`close`: the same calls in the
    same order, so the same bytes. That makes the sinks checkpointable: :meth:`checkpoint` gives
    the spool's length and each table's parts (plain data), :meth:`restore` cuts everything
    written after it, and a resumed run writes exactly what an uninterrupted one writes.
    """

    SPOOL = ".harpy.mcap.spool"

    def __init__(self, out_dir: str | os.PathLike, mcap_name: str = "harpy.mcap", spool: bool = False,
                 _restore: dict | None = None):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._mcap_name = mcap_name
        self._tables: dict[str, TableWriter] = {}
        self._spool = None
        self._mcap: LogWriter | None = None
        self._chan: dict[str, int] = {}
        if not spool:
            self._mcap = LogWriter(self.dir / mcap_name)
            return
        path = self.dir / self.SPOOL
        if _restore is None:
            self._spool = open(path, "wb")
            return
        self._spool = open(path, "r+b")
        self._spool.truncate(int(_restore["spool_bytes"]))
        self._spool.seek(0, os.SEEK_END)
        self._chan = {t: i for i, t in enumerate(_restore["channels"])}
        for name, st in sorted(_restore["tables"].items()):
            self._tables[name] = TableWriter.restore(self.dir / f"{name}.parquet", st)
        for p in self.dir.glob(".*.parts"):  # tables first written after the checkpoint
            if p.name[1:-len(".parts")] not in self._tables:
                shutil.rmtree(p)

    @classmethod
    def restore(cls, out_dir: str | os.PathLike, state: dict, mcap_name: str = "harpy.mcap") -> "Sinks":
        """Spooled sinks as they were at :meth:`checkpoint` (what was written after it is dropped)."""
        return cls(out_dir, mcap_name, spool=True, _restore=state)

    def _spool_write(self, kind: bytes, *parts: bytes) -> None:
        self._spool.write(kind + b"".join(parts))

    def __call__(self, item) -> None:
        if isinstance(item, McapOut):
            if self._spool is None:
                if not self._mcap.has_channel(item.topic):
                    self._mcap.add_channel(item.topic, item.schema_name, item.schema_encoding, item.schema_data,
                                           item.message_encoding)
                self._mcap.write(item.topic, item.log_time, item.data)
                return
            cid = self._chan.get(item.topic)
            if cid is None:
                cid = self._chan[item.topic] = len(self._chan)
                head = json.dumps([item.topic, item.schema_name, item.schema_encoding, item.message_encoding]).encode()
                self._spool_write(b"C", struct.pack("<I", len(head)), head, struct.pack("<I", len(item.schema_data)),
                                  item.schema_data)
            self._spool_write(b"M", struct.pack("<IQI", cid, int(item.log_time), len(item.data)), item.data)
        elif isinstance(item, TableRows):
            if item.table not in self._tables:
                self._tables[item.table] = TableWriter(self.dir / f"{item.table}.parquet")
            self._tables[item.table].append(item.columns)

    def metadata(self, name: str, data: dict) -> None:
        if self._spool is None:
            self._mcap.metadata(name, data)
        else:
            doc = json.dumps([name, {str(k): str(v) for k, v in data.items()}]).encode()
            self._spool_write(b"X", struct.pack("<I", len(doc)), doc)

    def checkpoint(self) -> dict:
        """Everything so far made durable; the plain-data state :meth:`restore` continues from."""
        if self._spool is None:
            raise ValueError("only spooled sinks (Sinks(..., spool=True)) can be checkpointed")
        self._spool.flush()
        os.fsync(self._spool.fileno())
        return {"spool_bytes": self._spool.tell(), "channels": list(self._chan),
                "tables": {name: t.checkpoint() for name, t in sorted(self._tables.items())}}

    def _unspool(self) -> LogWriter:
        self._spool.flush()
        self._spool.close()
        path = self.dir / self.SPOOL
        w = LogWriter(self.dir / self._mcap_name)
        topics_by_id: list[str] = []
        with open(path, "rb") as f:
            while kind := f.read(1):
                if kind == b"M":
                    cid, t, n = struct.unpack("<IQI", f.read(16))
                    w.write(topics_by_id[cid], t, f.read(n))
                elif kind == b"C":
                    (n,) = struct.unpack("<I", f.read(4))
                    topic, sname, senc, menc = json.loads(f.read(n))
                    (n,) = struct.unpack("<I", f.read(4))
                    w.add_channel(topic, sname, senc, f.read(n), menc)
                    topics_by_id.append(topic)
                elif kind == b"X":
                    (n,) = struct.unpack("<I", f.read(4))
                    name, data = json.loads(f.read(n))
                    w.metadata(name, data)
                else:
                    raise HarpyError(f"{path}: spool damaged (record kind {kind!r})")
        path.unlink()
        return w

    def close(self, derive=None) -> list[Path]:
        """Finish harpy.mcap and every table; ``derive``: :meth:`TableWriter.close`'s, for every table."""
        mcap = self._mcap if self._spool is None else self._unspool()
        paths = [mcap.finish()]
        paths += [t.close(derive=derive) for _, t in sorted(self._tables.items())]
        return paths


FRAMES_AHEAD = 0  # frames a decode thread may have ready beyond the one the chain is on (0: no thread)


@dataclass(frozen=True)
class _Decoded:
    """What decoding one video or image message gave: whether it is a keyframe, its pictures
    ``(t_ns, bgr, luma or None)``, or the error to raise in its place."""

    keyframe: bool
    pictures: list
    error: HarpyError | None = None


_END = object()


class _Ahead:
    """The log's messages in their order as ``(message, decoded)``, read and decoded by a thread of
    their own while the chain works on earlier ones: ``decoded`` is ``decode(m)`` for a video or
    image message of the expected schema, else None. FFmpeg, zstd and OpenCV release the GIL, so
    the decode of frame n + 1 runs beside the CNN on frame n.

    Bounded: at most ``frames`` decoded messages (each one frame: no B-frames) wait beyond the one
    the consumer holds, and at most :attr:`MAX_ITEMS` messages in all. The order is the reader's;
    an error while reading (a damaged log) comes out where it happened, after every message before
    it, and a decode error is the message's own ``decoded.error``, raised by the consumer in the
    replay's order: what the chain sees and raises is what the in-line loop gives.
    :meth:`close` stops the thread (a run that stops early, or fails)."""

    MAX_ITEMS = 256

    def __init__(self, messages: Iterable[LogMessage], decode: Callable[[LogMessage], _Decoded], frames: int):
        import queue
        import threading

        self._q: queue.Queue = queue.Queue(self.MAX_ITEMS)
        self._frames = threading.Semaphore(frames)
        self._stop = threading.Event()
        self._messages, self._decode = messages, decode
        self._thread = threading.Thread(target=self._produce, name="harpy-decode", daemon=True)
        self._thread.start()

    def _wait(self, acquire: Callable[..., bool]) -> bool:
        while not self._stop.is_set():
            if acquire(timeout=0.1):
                return True
        return False

    def _put(self, item) -> bool:
        import queue

        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                pass
        return False

    def _produce(self) -> None:
        try:
            for m in self._messages:
                got = None
                if m.topic in FRAME_TOPICS and topics.expected_schema(m.topic) == (m.schema_name, m.message_encoding):
                    if not self._wait(self._frames.acquire):
                        return
                    got = self._decode(m)
                if not self._put((m, got)):
                    return
            self._put(_END)
        except BaseException as e:  # noqa: BLE001 - carried to the consumer and raised there, in order
            self._put(e)
        finally:
            close = getattr(self._messages, "close", None)
            if close is not None:
                close()

    def __iter__(self):
        while True:
            item = self._q.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            if item[1] is not None:
                self._frames.release()
            yield item

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


class Runtime:
    """Feeds a log through ``steps``; outputs go to ``sink`` (a callable, e.g. :class:`Sinks`).

    ``frames_ahead``: video frames decoded ahead of the chain by a thread of its own (:class:`_Ahead`;
    0, the default: decoded in line, one at a time). Outputs, order and errors are the same either
    way; on two shared cores under load the thread gained nothing measurable (README, speed figures)."""

    def __init__(self, steps: list[Step], sink: Callable[[Any], None], state: RunState | None = None,
                 frames_ahead: int = FRAMES_AHEAD):
        names = [s.name for s in steps]
        if len(set(names)) != len(names):
            raise ValueError(f"step names must be unique, got {names}")
        self.steps = steps
        self.sink = sink
        snap = state.steps if state else {}
        self._logic = [None if s.fn else s.config.build(snap.get(s.name)) for s in steps]
        self.position = state.position if state else None
        self.keyframe_time: dict[str, int] = dict(state.keyframe_time) if state else {}
        self.frames = state.frames if state else 0
        self.unknown: dict[str, str] = dict(state.unknown) if state else {}
        self._decoders: dict[str, VideoDecoder] = {}
        self.source = ""
        self._frame_size: dict[str, tuple[int, int]] = {}
        self.frames_ahead = int(frames_ahead)

    # -- the chain -----------------------------------------------------------------------------
    def _push(self, item, i: int = 0) -> None:
        while i < len(self.steps):
            step = self.steps[i]
            if isinstance(item, step.accepts):
                logic = self._logic[i]
                outs = step.fn(item) if logic is None else logic.on_item(item)
                for out in outs:
                    self._push(out, i + 1)
                return
            i += 1
        self.sink(item)

    def _eof(self) -> None:
        for i, logic in enumerate(self._logic):
            if logic is not None:
                for out in logic.on_eof():
                    self._push(out, i + 1)

    def logic(self, name: str):
        """The live logic of the stateful step ``name`` (for what a run reports at its end)."""
        for s, lg in zip(self.steps, self._logic):
            if s.name == name:
                return lg
        raise KeyError(name)

    def snapshot(self) -> RunState:
        return RunState(
            position=self.position,
            steps={s.name: lg.snapshot() for s, lg in zip(self.steps, self._logic) if lg is not None},
            keyframe_time=dict(self.keyframe_time), frames=self.frames, unknown=dict(self.unknown))

    # -- the log -------------------------------------------------------------------------------
    def _check_topic(self, m: LogMessage) -> bool:
        expected = topics.expected_schema(m.topic)
        if expected is None:
            self.unknown.setdefault(m.topic, m.schema_name)
            return False
        if (m.schema_name, m.message_encoding) != expected:
            raise UnknownTopic(
                f"{self.source}: {m.topic}: schema {m.schema_name!r} ({m.message_encoding}) where "
                f"{expected[0]!r} ({expected[1]}) is expected, at log time {fmt_time(m.log_time)}")
        return True

    def _decode(self, m: LogMessage) -> _Decoded:
        """The pictures of one video or image message, or the error decoding it gave (raised by
        :meth:`_frames`, in the replay's order). Only this touches the decoders: with ``frames_ahead``
        it runs in the decode thread, a few frames ahead of the chain."""
        keyframe = False
        try:
            if m.topic == topics.VIDEO:  # decode-order packets: PyAV may hand back an earlier picture
                pkt = VideoPacket.decode(m.data, at(m), m.log_time)
                dec = self._decoders.get(m.topic)
                if dec is None:
                    dec = self._decoders[m.topic] = VideoDecoder(pkt.fmt, m.topic, self.source)
                keyframe = is_keyframe(pkt.data, "h264" if pkt.fmt == "h264" else "h265")
                # presentation time (log time is decode order)
                return _Decoded(keyframe, dec.pictures(pkt.data, pkt.t_ns))
            import cv2
            import numpy as np

            pkt = ImagePacket.decode(m.data, at(m))  # still images
            img = cv2.imdecode(np.frombuffer(pkt.data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise BadInput(f"{self.source}: {m.topic}: undecodable {pkt.fmt} image at log time {fmt_time(m.log_time)}")
            return _Decoded(False, [(m.log_time, img, None)])
        except HarpyError as e:
            return _Decoded(keyframe, [], e)

    def _frames(self, m: LogMessage, deliver: bool, got: _Decoded | None = None) -> list[Frame]:
        got = self._decode(m) if got is None else got
        if got.keyframe:
            self.keyframe_time[m.topic] = m.log_time
        if got.error is not None:
            raise got.error
        decoded = got.pictures
        out = []
        for t, img, _ in decoded:
            size = self._frame_size.setdefault(m.topic, img.shape[:2])
            if img.shape[:2] != size:  # registration, detection and the GSD all assume one frame size
                raise BadInput(f"{self.source}: {m.topic}: frame of {img.shape[1]}x{img.shape[0]} px at log time "
                               f"{fmt_time(t)}; the log's first frame is {size[1]}x{size[0]} px")
        if deliver:
            for t, img, luma in decoded:
                out.append(Frame(t_ns=t, index=self.frames, image=img, topic=m.topic, luma=luma))
                self.frames += 1
        return out

    def run(self, reader: LogReader, start_ns: int | None = None, end_ns: int | None = None,
            stop_after: int | None = None, checkpoint: Callable[[LogMessage], None] | None = None) -> RunState | None:
        """Replay ``reader`` from ``start_ns`` to ``end_ns`` (absolute log times, ns).

        With ``stop_after=N`` the replay stops after N delivered messages and returns the state to
        resume from (outputs so far are already in the sink); otherwise it runs to the end, flushes
        every stateful step and returns None. ``checkpoint(m)`` is called after each delivered message
        (the runtime's :meth:`snapshot` then resumes right after ``m``). A damaged log raises :class:`LogDamaged` after every
        message before the damage has gone through the chain and the steps have been flushed.
        """
        self.source = reader.path
        read_from = start_ns
        if self.position is not None:
            # restart the decoders at the keyframe before the resume point
            kf = min(self.keyframe_time.values(), default=self.position[0])
            read_from = min(kf, self.position[0])
        elif start_ns is not None:
            read_from = _keyframe_before(reader, start_ns)
        delivered = 0
        messages = _telemetry_first(reader.messages(start_ns=read_from, end_ns=end_ns))
        ahead = _Ahead(messages, self._decode, self.frames_ahead) if self.frames_ahead > 0 else None
        try:
            for m, got in (ahead if ahead is not None else ((m, None) for m in messages)):
                key = replay_key(m)
                deliver = (self.position is None or key > self.position) and (start_ns is None or m.log_time >= start_ns)
                if not self._check_topic(m):
                    continue
                if m.topic in FRAME_TOPICS:
                    for fr in self._frames(m, deliver, got):
                        self._push(fr)
                if not deliver:
                    continue
                self._push(m)
                self.position = key
                delivered += 1
                if checkpoint is not None:
                    checkpoint(m)
                if stop_after is not None and delivered >= stop_after:
                    return self.snapshot()
        except LogDamaged:
            self._eof()
            raise
        except HarpyError as e:
            # an operator's error: name the file, keep the one line
            if not str(e).startswith(self.source):
                raise type(e)(f"{self.source}: {e}") from None
            raise
        finally:
            if ahead is not None:
                ahead.close()
        self._eof()
        return None


def _keyframe_before(reader: LogReader, start_ns: int, lookback_s: float = 30.0) -> int:
    """Log time of the last video keyframe at or before ``start_ns`` (or ``start_ns`` if none)."""
    best = start_ns
    lo = max(0, start_ns - int(lookback_s * 1e9))
    try:
        for m in reader.messages(start_ns=lo, end_ns=start_ns + 1, topics={topics.VIDEO}):
            pkt = VideoPacket.decode(m.data, at(m))
            if is_keyframe(pkt.data, "h264" if pkt.fmt == "h264" else "h265"):
                best = m.log_time
    except LogDamaged:  # the keyframes that could be read; the run itself reports the damage
        pass
    return best
