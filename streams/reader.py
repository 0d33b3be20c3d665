"""Read a Harpy log in one total order, complete or damaged.

Messages come out ordered by (log_time, channel id, sequence), with the file offset as the last
tie-break, whatever order the chunks lie in the file. Chunk CRCs are always checked.

* A complete file is read through its chunk index: chunks are loaded lazily, merged by a heap,
  and only the chunks overlapping the requested time range are read.
* A file whose summary cannot be read (truncated, killed writer) is read linearly: every
  complete chunk before the damage is delivered in order, then :class:`LogDamaged` says where
  the damage is. Messages that arrive after later ones were already delivered (chunks written
  out of time order, which Harpy's writers never do) are counted in ``late`` and not delivered.

>>> r = LogReader("recordings/highway-short.mcap")          # doctest: +SKIP
>>> for m in r.messages(topics={"/camera/video"}): ...       # doctest: +SKIP
"""

from __future__ import annotations

import heapq
import os
import struct
from dataclasses import dataclass
from typing import Iterable, Iterator

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

from .errors import LogDamaged

_READ_ERRORS = (McapError, EOFError, struct.error, ValueError, MemoryError, KeyError, OSError)
_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class LogMessage:
    """One message of a log, with its channel's topic and schema resolved."""

    topic: str
    schema_name: str
    message_encoding: str
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes

    @property
    def key(self) -> tuple[int, int, int]:
        """The total replay order: (log_time, channel id, sequence)."""
        return (self.log_time, self.channel_id, self.sequence)


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


class LogReader:
    """Reader of one MCAP file. ``complete`` tells whether its summary could be read."""

    def __init__(self, path: str | os.PathLike):
        self.path = str(path)
        self.size = os.path.getsize(self.path)
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.statistics: Statistics | None = None
        self.complete = False
        self.summary_problem: str | None = None
        self.late = 0
        self._chunk_indexes = []
        self._schemas_seen: dict[int, Schema] = {}
        with open(self.path, "rb") as f:
            head = f.read(len(_MAGIC))
        if head != _MAGIC:
            raise LogDamaged(self.path, 0, self.size, "not an MCAP file (bad magic)", 0, None)
        self._read_summary()

    # -- summary -------------------------------------------------------------------------------
    def _read_summary(self) -> None:
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f, validate_crcs=True, record_size_limit=self.size)
                summary = reader.get_summary()
                if summary is None:
                    self.summary_problem = "no summary section"
                    return
                self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except _READ_ERRORS as e:
            self.summary_problem = f"summary unreadable: {type(e).__name__}"
            return
        for cid, ch in summary.channels.items():
            sch = summary.schemas.get(ch.schema_id)
            self._add_channel(ch, sch)
        self.statistics = summary.statistics
        self._chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
        self.complete = True

    def _add_channel(self, ch: Channel, sch: Schema | None) -> None:
        self.channels[ch.id] = ChannelInfo(
            id=ch.id, topic=ch.topic, message_encoding=ch.message_encoding,
            schema_name=sch.name if sch else "", schema_encoding=sch.encoding if sch else "",
            schema_data=bytes(sch.data) if sch else b"")

    def _msg(self, rec: Message) -> LogMessage:
        ch = self.channels[rec.channel_id]
        return LogMessage(ch.topic, ch.schema_name, ch.message_encoding, rec.channel_id, rec.sequence,
                          rec.log_time, rec.publish_time, bytes(rec.data))

    @property
    def start_time(self) -> int | None:
        if self.statistics and self.statistics.message_count:
            return self.statistics.message_start_time
        return None

    @property
    def end_time(self) -> int | None:
        if self.statistics and self.statistics.message_count:
            return self.statistics.message_end_time
        return None

    # -- messages ------------------------------------------------------------------------------
    def messages(self, start_ns: int | None = None, end_ns: int | None = None,
                 topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Messages with ``start_ns <= log_time < end_ns`` (None: unbounded), in total order.

        Raises :class:`LogDamaged` after the last readable message of a damaged file.
        """
        wanted = set(topics) if topics is not None else None
        if self.complete and self._chunk_indexes:
            yield from self._indexed(start_ns, end_ns, wanted)
        else:
            yield from self._linear(start_ns, end_ns, wanted)

    def _keep(self, rec: Message, start_ns, end_ns, wanted) -> bool:
        if start_ns is not None and rec.log_time < start_ns:
            return False
        if end_ns is not None and rec.log_time >= end_ns:
            return False
        return wanted is None or self.channels[rec.channel_id].topic in wanted

    def _indexed(self, start_ns, end_ns, wanted) -> Iterator[LogMessage]:
        chunks = [c for c in self._chunk_indexes
                  if (end_ns is None or c.message_start_time < end_ns)
                  and (start_ns is None or c.message_end_time >= start_ns)]
        if wanted is not None:
            ids = {cid for cid, ch in self.channels.items() if ch.topic in wanted}
            chunks = [c for c in chunks if not c.message_index_offsets or ids & set(c.message_index_offsets)]
        heap: list = []
        count, last = 0, None
        i = 0
        with open(self.path, "rb") as f:
            while heap or i < len(chunks):
                if i < len(chunks) and (not heap or chunks[i].message_start_time <= heap[0][0]):
                    ci = chunks[i]
                    i += 1
                    try:
                        f.seek(ci.chunk_start_offset + 1 + 8)
                        chunk = Chunk.read(ReadDataStream(f))
                        records = breakup_chunk(chunk, validate_crc=True)
                    except _READ_ERRORS as e:
                        while heap:
                            m = heapq.heappop(heap)[-1]
                            count += 1
                            last = m.log_time
                            yield m
                        raise LogDamaged(self.path, ci.chunk_start_offset, self.size,
                                         f"chunk unreadable: {type(e).__name__}", count, last) from None
                    for j, rec in enumerate(records):
                        if isinstance(rec, Message) and self._keep(rec, start_ns, end_ns, wanted):
                            heapq.heappush(heap, (rec.log_time, rec.channel_id, rec.sequence,
                                                  ci.chunk_start_offset, j, self._msg(rec)))
                else:
                    m = heapq.heappop(heap)[-1]
                    count += 1
                    last = m.log_time
                    yield m

    def _linear(self, start_ns, end_ns, wanted) -> Iterator[LogMessage]:
        heap: list = []
        count, last_key, last_time = 0, None, None
        offset = len(_MAGIC)
        problem = None
        data_end = False

        def pop_until(limit):
            nonlocal count, last_key, last_time
            while heap and (limit is None or heap[0][0] < limit):
                item = heapq.heappop(heap)
                m = item[-1]
                count += 1
                last_key, last_time = item[:3], m.log_time
                yield m

        def push(rec, off, j):
            key = (rec.log_time, rec.channel_id, rec.sequence)
            if last_key is not None and key < last_key:
                self.late += 1
                return
            heapq.heappush(heap, (*key, off, j, self._msg(rec)))

        with open(self.path, "rb") as f:
            stream = StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True,
                                  record_size_limit=self.size)
            records = stream.records
            while True:
                offset = f.tell()
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except _READ_ERRORS as e:
                    problem = (offset, f"{'truncated' if f.tell() >= self.size else 'corrupt'} record: {type(e).__name__}")
                    break
                if isinstance(rec, Schema):
                    self._schemas_seen[rec.id] = rec
                elif isinstance(rec, Channel):
                    if rec.id not in self.channels:
                        self._add_channel(rec, self._schemas_seen.get(rec.schema_id))
                elif isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except _READ_ERRORS as e:
                        problem = (offset, f"chunk unreadable: {type(e).__name__}")
                        break
                    yield from pop_until(rec.message_start_time)
                    for j, r in enumerate(inner):
                        if isinstance(r, Schema):
                            self._schemas_seen[r.id] = r
                        elif isinstance(r, Channel) and r.id not in self.channels:
                            self._add_channel(r, self._schemas_seen.get(r.schema_id))
                        elif isinstance(r, Message) and self._keep(r, start_ns, end_ns, wanted):
                            push(r, offset, j)
                elif isinstance(rec, Message):
                    if self._keep(rec, start_ns, end_ns, wanted):
                        push(rec, offset, 0)
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, (DataEnd, Footer)):
                    data_end = True
                    break
        yield from pop_until(None)
        if problem is None and not self.complete:
            problem = (offset, "summary section unreadable" if data_end else "file ends inside the data section")
        if problem is not None:
            raise LogDamaged(self.path, problem[0], self.size, problem[1], count, last_time)


def read_all(path: str | os.PathLike, topics: Iterable[str] | None = None) -> list[LogMessage]:
    """Every message of a small, complete log (tests and tools; raises LogDamaged on damage)."""
    return list(LogReader(path).messages(topics=topics))
