"""``harpy demo``: the default recording end to end, as far as the pipeline is built."""

from __future__ import annotations

import sys
from pathlib import Path

import polars as pl

from .info import render, summarize
from .truthwin import truth_windows

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RECORDING = ROOT / "recordings" / "highway.mcap"


def demo(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    log = DEFAULT_RECORDING
    if not log.exists():
        from .sim.recordings import make

        log = make("highway", out / "highway.mcap")
    print(render(summarize(str(log))))
    print()
    w = truth_windows(log, out)
    lanes = w.filter(pl.col("lane") > 0).sort("direction", "lane", "t0_ns")
    print(f"Edie windows from /truth/vehicles ({out / 'truth_windows.parquet'}), 30 s x the observed stretch, per lane:")
    print(f"  {'dir':>3} {'lane':>4} {'t0 s':>6} {'t1 s':>6} {'veh':>4} {'flow veh/h':>10} {'density veh/km':>14} {'speed km/h':>10}  regime")
    t0 = w["t0_ns"].min()
    for r in lanes.iter_rows(named=True):
        regime = "congested" if r["density_vpkm"] > 30 and r["speed_kmh"] < 60 else "free flow" if r["speed_kmh"] > 70 else "-"
        print(f"  {r['direction']:>+3d} {r['lane']:>4d} {(r['t0_ns'] - t0) / 1e9:6.1f} {(r['t1_ns'] - t0) / 1e9:6.1f} "
              f"{r['vehicles']:>4d} {r['flow_vph']:10.0f} {r['density_vpkm']:14.1f} {r['speed_kmh']:10.1f}  {regime}")
    print("\nharpy run (detection, tracking, speeds, windows from video) is not built yet (issue #3).", file=sys.stderr)
    return 0
