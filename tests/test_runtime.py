"""The replay runtime: total order, frames decoded once, snapshot/resume, time ranges, damage, memory."""

import tracemalloc
from dataclasses import dataclass, field

import numpy as np
import polars as pl
import pytest

from harpy.truthwin import truth_chain
from harpy.schemas import topics
from harpy.schemas.messages import Frame, TableRows
from harpy.streams.errors import LogDamaged, UnknownTopic
from harpy.streams.reader import LogMessage, LogReader, read_all
from harpy.streams import state as state_codec
from harpy.streams.runtime import RunState, Runtime, Sinks, Step, replay_key
from harpy.streams.writer import LogWriter

from .conftest import truncated_copy


@dataclass
class FrameStatsState:
    frames: int = 0
    sum_mean: float = 0.0


state_codec.register(FrameStatsState)  # a test operator's state: allowed in run states by name


@dataclass(frozen=True)
class FrameStats:
    """Test operator: per-frame mean intensity and a running average (stateful)."""

    def build(self, state):
        return _FrameStatsLogic(state or FrameStatsState())


@dataclass
class _FrameStatsLogic:
    st: FrameStatsState
    seen: list = field(default_factory=list)

    def on_item(self, fr: Frame):
        m = float(fr.image.mean())
        self.st.frames += 1
        self.st.sum_mean += m
        return [fr, TableRows("frame_stats", {"t_ns": [fr.t_ns], "index": [fr.index], "mean": [m],
                                              "running": [self.st.sum_mean / self.st.frames]})]

    def on_eof(self):
        return [TableRows("frame_stats_total", {"frames": [self.st.frames]})]

    def snapshot(self):
        return FrameStatsState(self.st.frames, self.st.sum_mean)


def chain(log_info_range=(-80.0, 80.0)):
    return [Step("frame_stats", (Frame,), config=FrameStats())] + truth_chain(log_info_range, window_s=3.0)


def outputs(items):
    return [x for x in items if isinstance(x, TableRows)]


def collect(log, steps, **kw):
    out = []
    rt = Runtime(steps, out.append)
    rt.run(LogReader(log), **kw)
    return out, rt


def test_frames_are_decoded_once_and_shared(occlusion_short):
    seen = []
    steps = [Step("a", (Frame,), fn=lambda fr: (seen.append(("a", id(fr))), [fr])[1]),
             Step("b", (Frame,), fn=lambda fr: (seen.append(("b", id(fr))), [])[1])]
    _, rt = collect(occlusion_short, steps)
    a = [i for k, i in seen if k == "a"]
    b = [i for k, i in seen if k == "b"]
    assert a == b and len(a) == rt.frames == len(read_all(occlusion_short, topics={topics.VIDEO}))


def test_items_reach_the_chain_in_total_order(occlusion_short):
    keys = []
    _, _ = collect(occlusion_short, [Step("k", (LogMessage,), fn=lambda m: (keys.append(replay_key(m)), [])[1])])
    assert keys == sorted(keys) and len(keys) == len(read_all(occlusion_short))


def _equal_time_log(path, n=4):
    """Video channel first (as pack writes it); a calibration and a 'late' telemetry message at every frame's log time."""
    import cv2

    from harpy.schemas.foxglove import Calibration, ImagePacket

    with LogWriter(path) as w:
        w.add_protobuf_channel(topics.IMAGE, topics.SCHEMA_IMAGE)
        w.add_protobuf_channel(topics.CALIBRATION, topics.SCHEMA_CALIBRATION)
        for k in range(n):
            t = 1_000_000_000 * (k + 1)
            ok, png = cv2.imencode(".png", np.full((8, 8, 3), k, np.uint8))
            w.write(topics.IMAGE, t, ImagePacket(t_ns=t, data=png.tobytes(), fmt="png").encode())
            w.write(topics.CALIBRATION, t, Calibration(t_ns=t, width=8, height=8, fx=4.0, fy=4.0, cx=4.0, cy=4.0).encode())


def test_a_frame_sees_every_message_logged_at_its_own_time(tmp_path):
    """At equal log time the telemetry goes first although the video channel has the lower id."""
    p = tmp_path / "eq.mcap"
    _equal_time_log(p)
    seen = []
    steps = [Step("s", (LogMessage, Frame), fn=lambda x: (seen.append(
        ("frame" if isinstance(x, Frame) else x.topic, x.t_ns if isinstance(x, Frame) else x.log_time)), [])[1])]
    collect(p, steps)
    cal = [t for k, t in seen if k == topics.CALIBRATION]
    for i, (kind, t) in enumerate(seen):
        if kind == "frame":
            assert t in cal[: sum(1 for k, _ in seen[:i] if k == topics.CALIBRATION)], f"frame at {t} before its calibration"
    # and a resume at every position gives the same sequence
    for stop in range(1, 8):
        first, rest = [], []
        st = Runtime([Step("s", (LogMessage, Frame), fn=lambda x: (first.append(replay_key(x) if isinstance(x, LogMessage)
                                                                                else ("f", x.index)), [])[1])],
                     lambda _: None).run(LogReader(p), stop_after=stop)
        Runtime([Step("s", (LogMessage, Frame), fn=lambda x: (rest.append(replay_key(x) if isinstance(x, LogMessage)
                                                                          else ("f", x.index)), [])[1])],
                lambda _: None, state=RunState.loads(st.dumps())).run(LogReader(p))
        whole = []
        Runtime([Step("s", (LogMessage, Frame), fn=lambda x: (whole.append(replay_key(x) if isinstance(x, LogMessage)
                                                                           else ("f", x.index)), [])[1])],
                lambda _: None).run(LogReader(p))
        assert first + rest == whole, stop


@pytest.mark.parametrize("stop_after", [1, 40, 333, 700])
def test_resume_from_snapshot_equals_uninterrupted_run(occlusion_short, stop_after):
    full, _ = collect(occlusion_short, chain())
    first = []
    rt = Runtime(chain(), first.append)
    state = rt.run(LogReader(occlusion_short), stop_after=stop_after)
    assert isinstance(state, RunState)
    restored = RunState.loads(state.dumps())
    rest = []
    Runtime(chain(), rest.append, state=restored).run(LogReader(occlusion_short))
    assert outputs(first) + outputs(rest) == outputs(full)
    assert any(isinstance(x, TableRows) and x.table == "truth_windows" for x in full)


def test_time_range_starts_at_the_exact_frame(occlusion_short):
    r = LogReader(occlusion_short)
    t0 = r.start_time
    start, end = t0 + 4_550_000_000, t0 + 8_000_000_000  # between two keyframes (every 2 s)
    out, rt = collect(occlusion_short, [Step("frame_stats", (Frame,), config=FrameStats())], start_ns=start, end_ns=end)
    rows = pl.concat([pl.DataFrame(x.columns) for x in out if isinstance(x, TableRows) and x.table == "frame_stats"])
    video_times = [m.log_time for m in read_all(occlusion_short, topics={topics.VIDEO}) if start <= m.log_time < end]
    assert rows["t_ns"].to_list() == video_times
    # the same frames, bit for bit, as a replay of the whole log
    full, _ = collect(occlusion_short, [Step("frame_stats", (Frame,), config=FrameStats())])
    whole = pl.concat([pl.DataFrame(x.columns) for x in full if isinstance(x, TableRows) and x.table == "frame_stats"])
    sub = whole.filter(pl.col("t_ns").is_in(video_times))
    assert rows["mean"].to_list() == sub["mean"].to_list()


def test_unknown_topic_is_reported_and_wrong_schema_refused(tmp_path, occlusion_short):
    p = tmp_path / "extra.mcap"
    with LogWriter(p) as w:
        w.add_json_channel("/weird/thing", "acme.Thing", b"{}")
        w.add_json_channel(topics.TRUTH, topics.SCHEMA_TRUTH, b"{}")
        w.write("/weird/thing", 10, b"{}")
    _, rt = collect(p, [])
    assert rt.unknown == {"/weird/thing": "acme.Thing"}
    q = tmp_path / "wrong.mcap"
    with LogWriter(q) as w:
        w.add_json_channel(topics.VIDEO, "acme.Video", b"{}")
        w.write(topics.VIDEO, 1_500_000_000, b"{}")
    with pytest.raises(UnknownTopic, match=r"wrong.mcap: /camera/video: schema 'acme.Video' \(json\) where "
                                           r"'foxglove.CompressedVideo' \(protobuf\) is expected, at log time 1.5"):
        collect(q, [])


def test_damaged_log_keeps_every_output_before_the_cut(occlusion_short, tmp_path):
    cut = truncated_copy(occlusion_short, tmp_path / "cut.mcap", 0.6)
    out_dir = tmp_path / "out"
    sinks = Sinks(out_dir)
    rt = Runtime(chain(), sinks)
    with pytest.raises(LogDamaged) as e:
        rt.run(LogReader(cut))
    sinks.close()
    stats = pl.read_parquet(out_dir / "frame_stats.parquet")
    assert len(stats) == rt.frames > 0
    assert stats["t_ns"].max() <= e.value.last_log_time
    assert (out_dir / "truth_windows.parquet").exists() and (out_dir / "harpy.mcap").exists()


def test_memory_stays_flat_over_a_long_log(tmp_path_factory):
    """A 10-minute log does not take more memory to replay than its first minute."""
    from harpy.sim.simulate import SimConfig, simulate

    log = tmp_path_factory.mktemp("long") / "long.mcap"
    simulate(log, SimConfig(scenario="highway", duration_s=600.0, seed=2, fps=5.0, width=128, height=72), progress=False)
    t0 = LogReader(log).start_time

    def peak(end_s):
        out_dir = tmp_path_factory.mktemp("out")
        sinks = Sinks(out_dir)
        rt = Runtime(chain((-90.0, 90.0)), sinks)
        tracemalloc.start()
        rt.run(LogReader(log), end_ns=t0 + int(end_s * 1e9))
        sinks.close()
        _, p = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return p, rt.frames

    short, n_short = peak(60.0)
    long, n_long = peak(700.0)
    assert n_long > 9 * n_short
    assert long < 1.3 * short + 2_000_000, f"peak {long / 1e6:.1f} MB over 10 min vs {short / 1e6:.1f} MB over 1 min"


def test_still_images_become_frames(tmp_path):
    import cv2

    from harpy.schemas.foxglove import ImagePacket

    p = tmp_path / "stills.mcap"
    imgs = [np.full((40, 60, 3), 30 * k, np.uint8) for k in range(3)]
    with LogWriter(p) as w:
        w.add_protobuf_channel(topics.IMAGE, topics.SCHEMA_IMAGE)
        for k, img in enumerate(imgs):
            ok, png = cv2.imencode(".png", img)
            w.write(topics.IMAGE, 1000 + k, ImagePacket(t_ns=1000 + k, data=png.tobytes(), fmt="png").encode())
    got = []
    collect(p, [Step("f", (Frame,), fn=lambda fr: (got.append(fr), [])[1])])
    assert [f.t_ns for f in got] == [1000, 1001, 1002] and [f.index for f in got] == [0, 1, 2]
    assert all(np.array_equal(f.image, i) for f, i in zip(got, imgs))


def test_a_frame_of_another_size_is_a_clear_error(tmp_path):
    import cv2

    from harpy.schemas.foxglove import ImagePacket
    from harpy.streams.errors import BadInput

    p = tmp_path / "sizes.mcap"
    with LogWriter(p) as w:
        w.add_protobuf_channel(topics.IMAGE, topics.SCHEMA_IMAGE)
        for k, shape in enumerate([(40, 60, 3), (40, 60, 3), (48, 64, 3)]):
            ok, png = cv2.imencode(".png", np.zeros(shape, np.uint8))
            w.write(topics.IMAGE, 1_000_000_000 * (k + 1), ImagePacket(t_ns=1_000_000_000 * (k + 1), data=png.tobytes(),
                                                                      fmt="png").encode())
    got = []
    with pytest.raises(BadInput, match=r"sizes.mcap: /camera/image: frame of 64x48 px at log time .*first frame is 60x40"):
        collect(p, [Step("f", (Frame,), fn=lambda fr: (got.append(fr), [])[1])])
    assert len(got) == 2  # what came before is kept


# -- frames decoded ahead by a thread (Runtime(frames_ahead=N), streams.runtime._Ahead) -------------
def _seen(log, frames_ahead, steps=(), **kw):
    """Every item the chain sees, in order (replay keys; frames by time, index and pixel sum), its
    outputs, and the error the run ended with (type and text)."""
    seen = []

    def note(x):
        seen.append(("m", replay_key(x)) if isinstance(x, LogMessage)
                    else ("f", x.t_ns, x.index, int(x.image.sum()), None if x.luma is None else int(x.luma.sum())))
        return [x]
    out = []
    rt = Runtime([Step("note", (LogMessage, Frame), fn=note), *steps], out.append, frames_ahead=frames_ahead)
    err = None
    try:
        rt.run(LogReader(log), **kw)
    except Exception as e:  # noqa: BLE001 - compared across the two ways
        err = (type(e).__name__, str(e))
    return seen, outputs(out), err, rt


@pytest.mark.parametrize("ahead", [1, 2, 8])
def test_decoding_ahead_changes_nothing(occlusion_short, ahead):
    inline = _seen(occlusion_short, 0, chain())
    got = _seen(occlusion_short, ahead, chain())
    assert got[0] == inline[0] and got[1] == inline[1] and got[2] is inline[2] is None
    assert got[3].frames == inline[3].frames > 0 and got[3].keyframe_time == inline[3].keyframe_time
    # a range run (decoded from the keyframe before the start) and a stop then resume
    t0 = LogReader(occlusion_short).start_time
    kw = dict(start_ns=t0 + 4_550_000_000, end_ns=t0 + 8_000_000_000)
    assert _seen(occlusion_short, ahead, **kw)[:3] == _seen(occlusion_short, 0, **kw)[:3]
    assert _seen(occlusion_short, ahead, stop_after=333)[:3] == _seen(occlusion_short, 0, stop_after=333)[:3]


def test_decoding_ahead_reports_damage_where_it_is(occlusion_short, tmp_path):
    cut = truncated_copy(occlusion_short, tmp_path / "cut.mcap", 0.6)
    inline, got = _seen(cut, 0, chain()), _seen(cut, 2, chain())
    assert got[2][0] == "LogDamaged" and got[2] == inline[2]
    assert got[0] == inline[0] and got[1] == inline[1] and len(got[0]) > 100


def _with_garbage_packet(src, dst, nth):
    """``src`` with its ``nth`` video packet replaced by an access unit of garbage NAL units."""
    from harpy.schemas.foxglove import VideoPacket

    r = LogReader(src)
    k = 0
    with LogWriter(dst) as w:
        for ch in r.channels.values():
            w.add_channel(ch.topic, ch.schema_name, ch.schema_encoding, ch.schema_data, ch.message_encoding)
        for m in r.messages():
            data = m.data
            if m.topic == topics.VIDEO:
                if k == nth:
                    pkt = VideoPacket.decode(m.data)
                    data = VideoPacket(t_ns=pkt.t_ns, data=b"\x00\x00\x00\x01\x65" + bytes(range(256)) * 4
                                       + b"\x00\x00\x00\x01\x41" + b"\xff" * 64, fmt=pkt.fmt).encode()
                k += 1
            w.write(m.topic, m.log_time, data, m.publish_time)
    return dst


def test_decoding_ahead_reports_a_corrupt_packet_as_in_line(occlusion_short, tmp_path):
    bad = _with_garbage_packet(occlusion_short, tmp_path / "bad.mcap", 37)
    inline, got = _seen(bad, 0, chain()), _seen(bad, 2, chain())
    assert inline[2][0] == "BadInput" and "bad.mcap: /camera/video: undecodable video packet at log time" in inline[2][1]
    assert got[2] == inline[2] and got[0] == inline[0] and got[1] == inline[1]
    assert sum(1 for x in got[0] if x[0] == "f") == 37  # every frame before it went through the chain


def test_decoding_ahead_is_bounded_and_stops_with_the_run(occlusion_short):
    import threading
    import time

    ahead, pushed, most = 2, [0], [0]
    rt = Runtime([Step("slow", (Frame,), fn=lambda fr: (pushed.__setitem__(0, pushed[0] + 1), time.sleep(0.002), [])[2])],
                 lambda _: None, frames_ahead=ahead)
    decode = rt._decode

    def counted(m):  # decodes begun beyond the frames the chain has taken
        most[0] = max(most[0], counted.n - pushed[0])
        counted.n += 1
        return decode(m)
    counted.n = 0
    rt._decode = counted
    rt.run(LogReader(occlusion_short), stop_after=400)
    assert 0 < most[0] <= ahead  # it ran ahead, and never further than asked
    assert not any(t.name == "harpy-decode" for t in threading.enumerate())  # stopped with the run
