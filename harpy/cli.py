"""The ``harpy`` command line (PRODUCT.md). Errors are one line on stderr and a non-zero exit."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from streams.errors import HarpyError

NOT_BUILT = {
    "pack": "packing real drone video and flight logs is not built yet (issue #4)",
    "run": "the vision pipeline (stabilise, detect, associate, kalman, gsd_speed, window_stats) is not built yet (issue #3)",
    "fd": "fundamental-diagram fitting is not built yet (issue #3)",
    "eval": "evaluation against the truth is not built yet (issue #3)",
}


def _resolution(s: str) -> tuple[int, int]:
    try:
        w, h = s.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 1920x1080, got {s!r}") from None


def _parser() -> argparse.ArgumentParser:
    from harpy import __version__
    from harpy.sim.scenario import SCENARIOS

    p = argparse.ArgumentParser(prog="harpy", description="Traffic science from drone footage: trajectories, "
                                "Edie windows and the fundamental diagram from recorded flight logs (MCAP).")
    p.add_argument("--version", action="version", version=f"harpy {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate a drone filming a road, with ground truth, into an MCAP log",
                       description="Simulate a drone hovering over a two-way road: IDM traffic through a bottleneck, "
                       "a drifting camera, rendered top-down frames encoded with libx264, MAVLink telemetry and "
                       "/truth/vehicles. Same arguments, byte-identical file.")
    s.add_argument("out", metavar="OUT.mcap")
    s.add_argument("--scenario", default="highway", choices=sorted(SCENARIOS), help="scenario name (default highway)")
    s.add_argument("--duration", type=float, default=150.0, help="recording length, s (default 150)")
    s.add_argument("--seed", type=int, default=0, help="seed of traffic, flight and noise (default 0)")
    s.add_argument("--fps", type=float, default=30.0, help="video frame rate, frames/s (default 30)")
    s.add_argument("--resolution", type=_resolution, default=(1920, 1080), help="frame size WxH, px (default 1920x1080)")
    s.add_argument("--altitude", type=float, default=None, help="hover altitude above ground, m (default: the scenario's)")
    s.add_argument("--crf", type=int, default=23, help="libx264 constant rate factor: lower = better and bigger (default 23)")
    s.add_argument("--export-dir", default=None, help="also write flight.mp4/.tlog/.SRT as a drone would (issue #4)")

    i = sub.add_parser("info", help="topics, counts, video, camera and altitude of a log, and whether it is complete",
                       description="Show what a log holds: topics with schemas, counts and rates, duration, frame size "
                       "and rate, B-frames, camera intrinsics, altitude range (m) and ground sample distance; says "
                       "whether the file is complete and where it is damaged.")
    i.add_argument("log", metavar="LOG.mcap")
    i.add_argument("--json", action="store_true", help="print one JSON object")

    k = sub.add_parser("pack", help="pack drone video and a flight log into a Harpy log (not built yet)")
    k.add_argument("video", metavar="VIDEO")
    k.add_argument("-o", dest="out", required=True, metavar="OUT.mcap")
    g = k.add_mutually_exclusive_group()
    g.add_argument("--tlog"); g.add_argument("--dataflash"); g.add_argument("--srt")
    k.add_argument("--camera"); k.add_argument("--focal-mm", type=float); k.add_argument("--sensor-mm")
    k.add_argument("--altitude", type=float)
    g2 = k.add_mutually_exclusive_group()
    g2.add_argument("--start"); g2.add_argument("--offset", type=float)

    r = sub.add_parser("run", help="replay a log through the pipeline into an output folder (not built yet)")
    r.add_argument("log", metavar="LOG.mcap")
    r.add_argument("-o", dest="out", required=True, metavar="DIR")
    r.add_argument("--config"); r.add_argument("--detector"); r.add_argument("--start", type=float)
    r.add_argument("--end", type=float)

    f = sub.add_parser("fd", help="fit fundamental diagrams to windows or a table (not built yet)")
    f.add_argument("source", metavar="DIR|TABLE")
    f.add_argument("--model", default="all"); f.add_argument("--flow"); f.add_argument("--density")
    f.add_argument("--speed")

    e = sub.add_parser("eval", help="score a run against the simulator's truth (not built yet)")
    e.add_argument("dir", metavar="DIR")
    e.add_argument("--truth", required=True, metavar="LOG.mcap")
    e.add_argument("--json", action="store_true")

    d = sub.add_parser("demo", help="the default recording end to end: info, truth windows (and the pipeline, when built)")
    d.add_argument("-o", dest="out", default="demo", metavar="DIR", help="output folder (default ./demo)")
    return p


def _simulate(a) -> int:
    from harpy.sim.simulate import SimConfig, simulate

    if a.export_dir:
        raise HarpyError("harpy simulate: --export-dir (flight.mp4/.tlog/.SRT) is not built yet (issue #4)")
    w, h = a.resolution
    res = simulate(a.out, SimConfig(scenario=a.scenario, duration_s=a.duration, seed=a.seed, fps=a.fps, width=w,
                                    height=h, altitude_m=a.altitude, crf=a.crf))
    print(f"{a.out}: {res['frames']} frames, {res['vehicles_seen']} vehicles seen, rendered and encoded in "
          f"{res['render_s']:.1f} s ({res['frames'] / max(res['render_s'], 1e-9):.1f} fps)")
    return 0


def _info(a) -> int:
    from harpy.info import render, summarize, to_json

    info = summarize(a.log)
    print(to_json(info) if a.json else render(info))
    return 0 if info["complete"] else 3


def _demo(a) -> int:
    from harpy.demo import demo

    return demo(Path(a.out))


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.cmd in NOT_BUILT:
            print(f"harpy {args.cmd}: {NOT_BUILT[args.cmd]}", file=sys.stderr)
            return 2
        return {"simulate": _simulate, "info": _info, "demo": _demo}[args.cmd](args)
    except HarpyError as e:
        print(f"harpy {args.cmd}: {e}", file=sys.stderr)
        return 1
    except FileNotFoundError as e:
        print(f"harpy {args.cmd}: {e.filename}: no such file", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"harpy {args.cmd}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
