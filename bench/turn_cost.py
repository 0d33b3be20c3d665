"""``python -m bench.turn_cost``: what the road frame costs the CNN on a diagonal road.

A 960 x 540 frame of the simulator's highway at ``--road-angle 35`` (1 s simulated into a temporary
folder, seed 21), registered by ``stabilise`` (which measures the turn on it), then our CNN on it
as ``harpy run`` calls it: with the measured turn (the frame turned into the canvas that holds it)
and with none (``turn_deg`` 0, the frame as it is), alternated, CPU time per frame of each and
their ratio, measured in one process. Prints the boxes found each way too.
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


def first_frame(log: Path):
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    dec = VideoDecoder()
    for m in LogReader(log).messages(topics=[topics.VIDEO]):
        cv = CompressedVideo()
        cv.ParseFromString(m.data)
        for _, bgr in dec.decode(cv.data, m.log_time):
            return bgr
    raise SystemExit(f"{log}: no frame")


def main() -> int:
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
