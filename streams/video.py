"""H.264/H.265 Annex B through PyAV (FFmpeg): the encoder the simulator uses, the decoder replay uses.

Both are deterministic: libx264 runs with a fixed thread count and no B-frames, every IDR
carries its SPS/PPS (what Foxglove needs to start playback anywhere), and decoding is
bit-exact across runs. Frames are BGR ``uint8`` arrays; the colour conversion is OpenCV's
I420 path in both directions (one path, kept).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import av
import cv2
import numpy as np

from .errors import BadInput, fmt_time

_H264_IDR = 5
_H264_SPS = 7


def nal_types(data: bytes, fmt: str = "h264") -> list[int]:
    """NAL unit types in an Annex B access unit (start codes 00 00 01 / 00 00 00 01)."""
    out = []
    i, n = 0, len(data)
    while True:
        j = data.find(b"\x00\x00\x01", i)
        if j < 0 or j + 3 >= n:
            break
        b = data[j + 3]
        out.append(b & 0x1F if fmt == "h264" else (b >> 1) & 0x3F)
        i = j + 3
    return out


def is_keyframe(data: bytes, fmt: str = "h264") -> bool:
    """True if the access unit is an IDR (H.264) or IRAP (H.265) picture a decoder can start at."""
    types = nal_types(data, fmt)
    if fmt == "h264":
        return _H264_IDR in types
    return any(16 <= t <= 21 for t in types)


def bgr_to_i420(bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420)


def i420_to_bgr(yuv: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(yuv, cv2.COLOR_YUV2BGR_I420)


@dataclass(frozen=True)
class EncoderConfig:
    """libx264 settings. ``crf``: lower is better quality and bigger files (18-28 usual);
    ``keyint_s``: seconds between IDR frames (seek granularity of the log);
    ``threads``: fixed so that the bytes do not depend on the machine."""

    fps: float
    width: int
    height: int
    crf: int = 23
    preset: str = "veryfast"
    keyint_s: float = 2.0
    threads: int = 2


class H264Encoder:
    """Encode BGR frames to Annex B access units, one per frame, in display order (no B-frames).

    ``encode(bgr, index)`` returns the packets that came out, as ``(index, bytes)``; call
    ``flush()`` at the end for the frames still in the encoder's lookahead.
    """

    def __init__(self, cfg: EncoderConfig):
        if cfg.width % 2 or cfg.height % 2:
            raise BadInput(f"video size must be even for yuv420p, got {cfg.width}x{cfg.height}")
        self.cfg = cfg
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width, ctx.height = cfg.width, cfg.height
        ctx.pix_fmt = "yuv420p"
        ctx.time_base = Fraction(1, 1000)
        ctx.framerate = Fraction(cfg.fps).limit_denominator(1001)
        keyint = max(1, round(cfg.keyint_s * cfg.fps))
        ctx.options = {
            "preset": cfg.preset, "crf": str(cfg.crf), "bf": "0", "threads": str(cfg.threads),
            "x264-params": f"repeat-headers=1:keyint={keyint}:min-keyint={keyint}:scenecut=0:bframes=0",
        }
        ctx.open()
        self._ctx = ctx

    def _out(self, packets) -> list[tuple[int, bytes]]:
        return [(int(p.pts), bytes(p)) for p in packets]

    def encode(self, bgr: np.ndarray, index: int) -> list[tuple[int, bytes]]:
        h, w = bgr.shape[:2]
        if (w, h) != (self.cfg.width, self.cfg.height):
            raise BadInput(f"frame {index} is {w}x{h}, the encoder was opened for {self.cfg.width}x{self.cfg.height}")
        frame = av.VideoFrame.from_ndarray(bgr_to_i420(bgr), format="yuv420p")
        frame.pts = index
        return self._out(self._ctx.encode(frame))

    def flush(self) -> list[tuple[int, bytes]]:
        return self._out(self._ctx.encode(None))


class VideoDecoder:
    """Decode one video channel's access units to BGR frames.

    ``decode(data, t_ns)`` returns the frames that came out as ``(t_ns, bgr)``; with no
    B-frames each packet gives its own frame at once. ``pictures`` gives ``(t_ns, bgr, luma)``:
    the luma plane too, a view into the decoded picture, so that registration needs no colour
    conversion. Raises :class:`BadInput` naming the
    topic and log time on a packet FFmpeg cannot decode.
    """

    def __init__(self, fmt: str = "h264", topic: str = "/camera/video", source: str = ""):
        if fmt not in ("h264", "h265", "hevc"):
            raise BadInput(f"{source}: {topic}: unsupported video format {fmt!r} (h264 or h265)")
        self.fmt, self.topic, self.source = fmt, topic, source
        self._ctx = av.CodecContext.create("hevc" if fmt in ("h265", "hevc") else "h264", "r")
        self._ctx.thread_type = "NONE"
        self._started = False

    def decode(self, data: bytes, t_ns: int) -> list[tuple[int, np.ndarray]]:
        return [(t, bgr) for t, bgr, _ in self.pictures(data, t_ns)]

    def pictures(self, data: bytes, t_ns: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
        if not self._started:
            if not is_keyframe(data, "h264" if self.fmt == "h264" else "h265"):
                return []  # a decoder can only start at a keyframe: skip what precedes it
            self._started = True
        pkt = av.Packet(data)
        pkt.pts = t_ns
        try:
            frames = self._ctx.decode(pkt)
        except av.error.FFmpegError as e:
            raise BadInput(f"{self.source}: {self.topic}: undecodable video packet at log time {fmt_time(t_ns)}: {e}") from None
        return [_picture(fr) for fr in frames]

    def flush(self) -> list[tuple[int, np.ndarray]]:
        if not self._started:
            return []
        try:
            frames = self._ctx.decode(None)
        except av.error.FFmpegError:
            return []
        return [(t, bgr) for t, bgr, _ in map(_picture, frames)]


def _picture(fr) -> tuple[int, np.ndarray, np.ndarray]:
    yuv = fr.to_ndarray(format="yuv420p")
    return int(fr.pts), i420_to_bgr(yuv), yuv[: fr.height]
