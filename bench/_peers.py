"""One peer tracker on the bench's detections, run inside that peer's own environment.

``python _peers.py NAME DETS.npz FRAMES FPS OUT.npz`` (called by :mod:`bench.trackers`): reads the
boxes (``b{k}`` (N, 4) xyxy px, ``s{k}`` (N,) scores), feeds them frame by frame to the peer and
writes ``r{k}`` (M, 5) rows of (id, x0, y0, x1, y1), ``seconds`` and ``cpu_seconds``, the wall and
the CPU time (``time.process_time``: this process, all its threads) spent in the peer's update alone. Imports only numpy and the peer: it runs in an environment without Harpy.

Every peer keeps a lost track for 1 s (``lost_track_buffer`` 30 is 1 s at any rate in trackers and
supervision; ``hit_counter_max`` / ``max_age`` FPS frames in norfair / sort; norfair's
initialisation delay 3 frames, its default being half a second here) and otherwise its defaults.
"""

import sys
import time

import numpy as np


def _sv(b, s):
    import supervision as sv

    return sv.Detections(xyxy=b.astype(np.float32).reshape(-1, 4), confidence=s.astype(np.float32),
                         class_id=np.zeros(len(b), int))


def make(name: str, fps: float):
    """(update(boxes, scores) -> rows (M, 5)) for peer ``name``."""
    buf = int(round(fps))  # 1 s of frames
    if name in ("trackers_sort", "trackers_bytetrack", "sv_bytetrack"):
        lost = 30  # frames at 30 fps, scaled by frame_rate inside: 1 s
    if name in ("trackers_sort", "trackers_bytetrack"):
        import trackers

        cls = trackers.SORTTracker if name == "trackers_sort" else trackers.ByteTrackTracker
        t = cls(lost_track_buffer=lost, frame_rate=fps)

        def update(b, s):
            out = t.update(_sv(b, s))
            ok = out.tracker_id >= 0
            return np.concatenate([out.tracker_id[ok, None], out.xyxy[ok]], 1)
        return update
    if name == "sv_bytetrack":
        import supervision as sv

        t = sv.ByteTrack(lost_track_buffer=lost, frame_rate=fps)

        def update(b, s):
            out = t.update_with_detections(_sv(b, s))
            return np.concatenate([out.tracker_id[:, None], out.xyxy], 1)
        return update
    if name == "norfair":
        from norfair import Detection, Tracker

        t = Tracker(distance_function="iou", distance_threshold=0.7, hit_counter_max=buf, initialization_delay=3)

        def update(b, s):
            objs = t.update([Detection(points=bb.reshape(2, 2), scores=np.array([sc, sc])) for bb, sc in zip(b, s)])
            return np.array([[o.id, *o.estimate.reshape(4)] for o in objs], float).reshape(-1, 5)
        return update
    if name == "sort":
        from sort_tracker import Sort

        t = Sort(max_age=buf, min_hits=3, iou_threshold=0.3)

        def update(b, s):
            out = t.update(np.concatenate([b, s[:, None]], 1) if len(b) else np.empty((0, 5)))
            # rows x0, y0, x1, y1, id (abewley) or x0, y0, x1, y1, score, id (this packaging): the id is last
            return np.concatenate([out[:, -1:], out[:, :4]], 1) if len(out) else np.zeros((0, 5))
        return update
    raise SystemExit(f"_peers.py: unknown tracker {name!r}")


def main() -> int:
    name, dets, frames, fps, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
    z = np.load(dets)
    update = make(name, fps)
    spent, cpu, res = 0.0, 0.0, {}
    for k in range(frames):
        b, s = z[f"b{k}"].astype(float), z[f"s{k}"].astype(float)
        t0, c0 = time.perf_counter(), time.process_time()
        r = update(b, s)
        cpu += time.process_time() - c0
        spent += time.perf_counter() - t0
        res[f"r{k}"] = np.asarray(r, float).reshape(-1, 5)
    np.savez(out, seconds=spent, cpu_seconds=cpu, **res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
