"""``python -m bench.turn_cost``: what the road frame costs the CNN on a diagonal road.

A 960 x 540 frame of the simulator's highway at ``--road-angle 35`` (1 s simulated into a temporary
folder, seed 21), registered by ``stabilise`` (which measures the turn on it), then our CNN on it
as ``harpy run`` calls it: with the measured turn (the frame turned into the canvas that holds it)
and with none (``turn_deg`` 0, the frame as it is), alternated, CPU time per frame of each and
their ratio, measured in one process. Prints the boxes found each way too.

``python -m bench.turn_cost --picture OUT.png``: instead, the picture of the Tracker section: the
trucks three abreast of the 150 s diagonal bench log (:func:`bench.scenarios.scenario_log`
``highway-35``, simulated once and cached) at 68 s, the CNN's boxes on the frame as it is (red) and
from the frame turned to the road, drawn turned back (yellow), side by side, enlarged 2x.
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from harpy.operators import stabilise
from harpy.operators.onnx_detect import OnnxConfig
from harpy.pipeline import DEFAULT_MODEL
from harpy.schemas import topics
from harpy.schemas.messages import Frame, FrameContext, GeoFrame
from harpy.sim.simulate import SimConfig, simulate
from harpy.streams.reader import LogReader
from harpy.streams.video import VideoDecoder


def first_frame(log: Path, at_s: float = 0.0):
    """The first frame of ``log`` at ``at_s`` s from its first frame or later."""
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    dec, t0 = VideoDecoder(), None
    for m in LogReader(log).messages(topics=[topics.VIDEO]):
        cv = CompressedVideo()
        cv.ParseFromString(m.data)
        for t, bgr in dec.decode(cv.data, m.log_time):
            t0 = t if t0 is None else t0
            if t - t0 >= at_s * 1e9:
                return bgr
    raise SystemExit(f"{log}: no frame at {at_s} s")


def picture(out: Path) -> None:
    import cv2
    import numpy as np

    from bench.scenarios import scenario_log

    img = first_frame(scenario_log("highway-35"), 68.0)
    h, w = img.shape[:2]
    c = FrameContext(t_ns=0, index=0, width=w, height=h, altitude_m=100.0, gsd_m=0.219, fx=1.0, fy=1.0, cx=w / 2,
                     cy=h / 2)  # the run's GSD of that frame (frames.parquet)
    gf = stabilise.Config().build(None).on_item(GeoFrame(Frame(t_ns=0, index=0, image=img), c))[0]
    det = OnnxConfig(model=str(DEFAULT_MODEL)).build()
    scale = det.scale_for(c.gsd_m)
    boxes, _, _ = det.detect(img, scale)
    quads, _, _ = det.detect_turned(img, gf.ctx.turn_deg, scale)
    a, b = img.copy(), img.copy()
    for x0, y0, x1, y1 in boxes:
        cv2.rectangle(a, (int(x0), int(y0)), (int(x1), int(y1)), (0, 0, 255), 1)
    for q in quads:
        cv2.polylines(b, [np.round(q).astype(np.int32)], True, (0, 255, 255), 1)
    x0, y0, x1, y1 = 560, 100, 800, 280  # the trucks
    pa, pb = (cv2.resize(im[y0:y1, x0:x1], None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST) for im in (a, b))
    cv2.putText(pa, "the frame as it is", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    cv2.putText(pb, f"turned {gf.ctx.turn_deg:g} deg to the road", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    cv2.imwrite(str(out), np.hstack([pa, np.full((pa.shape[0], 4, 3), 255, np.uint8), pb]),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{out}: {len(boxes)} boxes as it is, {len(quads)} turned")


def main() -> int:
    if sys.argv[1:2] == ["--picture"]:
        picture(Path(sys.argv[2]))
        return 0
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "h35.mcap"
        cfg = SimConfig(scenario="highway", duration_s=1.0, seed=21, fps=10.0, width=960, height=540, crf=28,
                        road_angle_deg=35.0)
        simulate(log, cfg, progress=False)
        img = first_frame(log)
    h, w = img.shape[:2]
    gsd = 0.2  # the model's own: the frame fed as it is, so only the turn differs
    c = FrameContext(t_ns=0, index=0, width=w, height=h, altitude_m=100.0, gsd_m=gsd, fx=1.0, fy=1.0, cx=w / 2,
                     cy=h / 2)
    gf = stabilise.Config().build(None).on_item(GeoFrame(Frame(t_ns=0, index=0, image=img), c))[0]
    det = OnnxConfig(model=str(DEFAULT_MODEL)).build()
    ways = {"turned": gf, "as it is": GeoFrame(gf.frame, replace(gf.ctx, turn_deg=0.0))}
    cpu = {k: 0.0 for k in ways}
    found = {}
    for k, g in ways.items():
        found[k] = len(det.on_item(g)[1])  # warm
    for _ in range(reps):
        for k, g in ways.items():
            t = time.process_time()
            det.on_item(g)
            cpu[k] += time.process_time() - t
    print(f"960x540 frame of the 35-degree highway, measured turn {gf.ctx.turn_deg:g} degrees, {reps} runs each")
    for k in ways:
        print(f"  {k:<10} {1000 * cpu[k] / reps:6.1f} ms CPU a frame, {found[k]} boxes")
    print(f"  ratio      {cpu['turned'] / cpu['as it is']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
