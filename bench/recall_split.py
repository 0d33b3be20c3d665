"""Detection recall of runs against the simulator's traffic and its parked cars apart.

``python -m bench.recall_split LOG RUN [RUN ...]``: ``harpy eval``'s detection keys score every vehicle of
the truth, parked cars included; this scores the same detections (``RUN/detections.parquet``, over the
run's time range) against the traffic alone (``TruthFrame.traffic``), and gives the parked cars' recall
as the rest (found in all less found in the traffic, over the parked boxes; matching is per set, so
it is near, not exact). For ``harpy adapt``'s figures in models/README.md.
"""

from __future__ import annotations

import sys

import polars as pl


def main(argv=None) -> int:
    from harpy.evaluate import detection_metrics, load_truth

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2:
        print("usage: python -m bench.recall_split LOG RUN [RUN ...]", file=sys.stderr)
        return 2
    truth = load_truth(argv[0])
    for run in argv[1:]:
        dets = pl.read_parquet(f"{run}/detections.parquet")
        lo, hi = dets["t_ns"].min(), dets["t_ns"].max()
        tr = {t: f for t, f in truth.items() if lo <= t <= hi}
        a = detection_metrics(dets, tr)
        b = detection_metrics(dets, {t: f.traffic() for t, f in tr.items()})
        n_p = a["truth_boxes"] - b["truth_boxes"]
        parked = (a["recall"] * a["truth_boxes"] - b["recall"] * b["truth_boxes"]) / max(1, n_p)
        print(f"{run}: all {a['truth_boxes']} boxes recall {a['recall']:.1f}%, AP50 {a['ap50']:.1f}%; traffic "
              f"{b['truth_boxes']} recall {b['recall']:.1f}%; parked {n_p} recall {parked:.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
