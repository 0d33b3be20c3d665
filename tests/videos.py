"""Small videos made with PyAV for the pack tests: H.264 with and without B-frames, H.265, odd sizes, VFR."""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np


def make_video(path, seconds: float, fps: float = 5.0, codec: str = "libx264", bframes: bool = False,
               size=(96, 64), vfr: bool = False) -> list[np.ndarray]:
    """Write an mp4; returns the frames as encoded (BGR), for comparisons."""
    w, h = size
    n = max(2, int(round(seconds * fps)) + 1)
    rng = np.random.default_rng(0)
    base = rng.integers(40, 200, (h // 8 + 2, w // 8 + 2, 3)).astype(np.uint8)
    import cv2

    base = cv2.resize(base, (w + 32, h + 32), interpolation=cv2.INTER_CUBIC)
    out = []
    with av.open(str(path), "w", format="mp4") as c:
        st = c.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.time_base = Fraction(1, 1000)
        opts = {"bf": "2" if bframes else "0", "g": str(max(2, int(fps * 2)))}
        if codec == "libx264":
            opts["x264-params"] = "threads=1" + (":bframes=2:b-adapt=0" if bframes else ":bframes=0")
        else:
            opts["x265-params"] = "log-level=none:pools=1:frame-threads=1" + (":bframes=2" if bframes else ":bframes=0")
        st.options = opts
        t = 0.0
        for k in range(n):
            img = np.ascontiguousarray(base[(k * 2) % 32:(k * 2) % 32 + h, k % 32:k % 32 + w])
            out.append(img)
            fr = av.VideoFrame.from_ndarray(img, format="bgr24")
            fr.pts = int(round(t * 1000))
            fr.time_base = Fraction(1, 1000)
            for p in st.encode(fr):
                c.mux(p)
            t += (1 / fps) * (1.5 if vfr and k % 3 == 0 else 1.0)
        for p in st.encode(None):
            c.mux(p)
    return out
