import math

import numpy as np
import pytest

from harpy.operators import gsd_speed, kalman, road
from harpy.operators.junction import Config
from harpy.schemas.messages import TableRows, Tracks
from harpy.streams import state as state_codec

from .helpers import dets_at
from .test_road import frame, road_traffic

CENTRE = (6.0, -4.0)
LANE_M = 1.8  # each direction's lane centre from the arm's axis
R_M = 80.0    # where vehicles come into and leave the view, from the centre


def _unit(deg):
    return np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])


def _polyline(points, speed_mps, t0_s, fps):
    """Positions and velocities every 1/fps s along a polyline driven at constant speed from t0_s."""
    p = np.asarray(points, float)
    seg = np.hypot(*np.diff(p, axis=0).T)
    s = np.r_[0.0, np.cumsum(seg)]
    k0 = math.ceil(t0_s * fps - 1e-9)
    ts = np.arange(k0, k0 + int((s[-1] / speed_mps) * fps)) / fps
    d = (ts - t0_s) * speed_mps
    x, y = np.interp(d, s, p[:, 0]), np.interp(d, s, p[:, 1])
    i = np.clip(np.searchsorted(s, d, side="right") - 1, 0, len(seg) - 1)
    v = np.diff(p, axis=0)[i] / seg[i][:, None] * speed_mps
    return ts, x, y, v[:, 0], v[:, 1]


def intersection_path(b_in, b_out, c=CENTRE):
    """A vehicle from the arm at bearing ``b_in`` to the arm at ``b_out`` (right-hand traffic), turning
    on a quadratic curve within 10 m of the centre."""
    c = np.array(c)
    ui, uo = _unit(b_in), _unit(b_out)
    ni, no = np.array([-ui[1], ui[0]]), np.array([-uo[1], uo[0]])
    a, b = c + 10 * ui + LANE_M * ni, c + 10 * uo - LANE_M * no
    curve = [(1 - q) ** 2 * a + 2 * q * (1 - q) * c + q * q * b for q in np.linspace(0, 1, 21)]
    return [c + R_M * ui + LANE_M * ni, *curve, c + R_M * uo - LANE_M * no]


def roundabout_path(b_in, b_out, c=CENTRE, radius=20.0):
    """A vehicle from arm ``b_in`` round a circle of ``radius`` (counterclockwise) to arm ``b_out``."""
    c = np.array(c)
    ui, uo = _unit(b_in), _unit(b_out)
    ni, no = np.array([-ui[1], ui[0]]), np.array([-uo[1], uo[0]])
    r_in = math.sqrt(radius ** 2 - LANE_M ** 2)
    a0 = b_in + math.degrees(math.asin(LANE_M / radius))   # where it joins the circle
    a1 = b_out - math.degrees(math.asin(LANE_M / radius))  # where it leaves it
    sweep = (a1 - a0) % 360.0
    ring = [c + radius * _unit(a0 + sweep * q) for q in np.linspace(0, 1, max(3, int(sweep / 2)))]
    return [c + R_M * ui + LANE_M * ni, c + r_in * ui + LANE_M * ni, *ring, c + r_in * uo - LANE_M * no,
            c + R_M * uo - LANE_M * no]


def junction_traffic(bearings, volumes, path, seconds=150.0, fps=10, speed=10.0, arm_offset_s=0.3):
    """Frames of vehicles (Tracks, all in the statistics) between the arms at ``bearings``:
    ``volumes[i][j]`` vehicles from arm i to arm j, each origin arm's vehicles 2.5 s apart (its
    destinations in turn), from t = 0, arm i's ``arm_offset_s`` i later; returns the frames and the true (from, to) of each id."""
    per_t: dict[int, list] = {}
    truth = {}
    for i in range(len(bearings)):
        order = [j for j in range(len(bearings)) for _ in range(volumes[i][j])]
        # interleave the destinations deterministically: every arm's vehicles spread over the run
        order = [order[k] for k in np.argsort([(n * 7919) % len(order) for n in range(len(order))], kind="stable")]
        for n, j in enumerate(order):
            vid = 100 * (i + 1) + n
            truth[vid] = (i + 1, j + 1)
            ts, x, y, vx, vy = _polyline(path(bearings[i], bearings[j]), speed, 2.5 * n + arm_offset_s * i, fps)
            for k, t in enumerate(ts):
                per_t.setdefault(int(round(t * fps)), []).append((vid, x[k], y[k], vx[k], vy[k]))
    frames = []
    for k in range(int(seconds * fps)):
        rows = sorted(per_t.get(k, []))
        tr = frame(k / fps, [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows],
                   [r[3] for r in rows], [r[4] for r in rows])
        frames.append(Tracks(**{**tr.__dict__, "road": np.zeros(len(rows), np.int8)}))
    return frames, truth


def run(cfg, items, logic=None):
    logic = logic or cfg.build(None)
    out = []
    for it in items:
        out += logic.on_item(it)
    return logic, out + logic.on_eof()


def table(out, name):
    rows = [o for o in out if isinstance(o, TableRows) and o.table == name]
    if not rows:
        return {}
    return {k: np.concatenate([np.asarray(r.columns[k]) for r in rows]) for k in rows[0].columns}


def turn_matrix(out, n):
    t = table(out, "turns")
    m = np.zeros((n + 1, n + 1), int)
    for f, to, c in zip(t["from_arm"].tolist(), t["to_arm"].tolist(), t["count"].tolist()):
        m[f, to] += c
    return m


INTERSECTION = [20.0, 100.0, 200.0, 290.0]  # not square: a skewed crossroads
VOLUMES4 = [[0, 5, 9, 3], [4, 0, 6, 8], [11, 2, 0, 5], [3, 7, 4, 0]]
ROUNDABOUT = [0.0, 120.0, 225.0]
VOLUMES3 = [[0, 9, 6], [5, 0, 10], [8, 4, 0]]
T_JUNCTION = [0.0, 90.0, 180.0]  # a main road and a side street
VOLUMES_T = [[0, 4, 12], [6, 0, 5], [13, 3, 0]]
CASES = [(INTERSECTION, VOLUMES4, intersection_path), (ROUNDABOUT, VOLUMES3, roundabout_path),
         (T_JUNCTION, VOLUMES_T, intersection_path)]


def jitter(frames, sd_m, seed=0):
    """The frames with every position off by a Gaussian error of ``sd_m`` (a tracker's jitter)."""
    rng = np.random.default_rng(seed)
    return [Tracks(**{**f.__dict__, "x_m": f.x_m + rng.normal(0, sd_m, len(f)),
                      "y_m": f.y_m + rng.normal(0, sd_m, len(f))}) for f in frames]


@pytest.mark.parametrize("sd_m", [0.0, 0.3])
@pytest.mark.parametrize("bearings,volumes,path", CASES, ids=["intersection", "roundabout", "t-junction"])
def test_arms_are_learned_and_turning_counts_are_exact(bearings, volumes, path, sd_m):
    frames, truth = junction_traffic(bearings, volumes, path)
    logic, out = run(Config(), jitter(frames, sd_m) if sd_m else frames)
    rec = logic.record()
    assert rec["junction"] and rec["centre_source"] == "learned"
    assert rec["centre_m"] == pytest.approx(CENTRE, abs=1.0)
    got = np.array([a["bearing_deg"] for a in rec["arms"]])
    assert len(got) == len(bearings)
    # learned arm k is the true arm nearest its bearing (arms are numbered by bearing from 0: one near 0 may be last)
    diff = np.abs((got[:, None] - np.array(bearings)[None] + 180) % 360 - 180)
    true_of = diff.argmin(1)
    assert sorted(true_of.tolist()) == list(range(len(bearings))) and diff.min(1).max() < 2.0
    n = len(bearings)
    m = turn_matrix(out, n)
    want = np.zeros((n + 1, n + 1), int)
    want[np.ix_(true_of + 1, true_of + 1)] = np.array(volumes)[np.ix_(true_of, true_of)]
    assert (m == want).all()  # and nothing of unknown origin or destination (arm 0)
    # per arm the vehicles entering and leaving, in run.json, are the matrix' sums
    assert [a["entered"] for a in rec["arms"]] == want[1:, 1:].sum(1).tolist()
    assert [a["left"] for a in rec["arms"]] == want[1:, 1:].sum(0).tolist()
    mv = table(out, "movements")
    for vid, frm, to, ev, arm in zip(mv["track_id"].tolist(), mv["from_arm"].tolist(), mv["to_arm"].tolist(),
                                     mv["event"].tolist(), mv["arm"].tolist()):
        assert (true_of[frm - 1] + 1, true_of[to - 1] + 1) == truth[vid] and arm == (frm if ev == "in" else to)
    assert len(mv["track_id"]) == 2 * sum(map(sum, volumes))  # each vehicle in once and out once
    if not sd_m:
        assert np.allclose(mv["speed_kmh"], 36.0)


def test_turns_come_per_window_and_every_vehicle_once():
    frames, _ = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    _, out = run(Config(window_s=60.0), frames)
    t = table(out, "turns")
    starts = sorted(set(t["t0_ns"].tolist()))
    assert starts == [0, 60_000_000_000, 120_000_000_000]
    assert (np.diff(t["t0_ns"]) >= 0).all() and (t["t1_ns"] - t["t0_ns"] == 60_000_000_000).all()
    assert turn_matrix(out, 4)[1:, 1:].tolist() == VOLUMES4
    _, whole = run(Config(window_s=0.0), frames)
    w = table(whole, "turns")
    assert set(w["t0_ns"].tolist()) == {0} and turn_matrix(whole, 4)[1:, 1:].tolist() == VOLUMES4


def test_given_arms_count_the_same():
    frames, _ = junction_traffic(ROUNDABOUT, VOLUMES3, roundabout_path)
    logic, out = run(Config(approaches_deg=(0.0, 120.0, 225.0), centre_m=CENTRE), frames)
    assert logic.record()["centre_source"] == "config"
    assert turn_matrix(out, 3)[1:, 1:].tolist() == VOLUMES3


def test_a_vehicle_standing_on_a_gate_crosses_it_once():
    # given arms (east, north) at the origin; a vehicle drives in from the east, stands 20 s with its
    # centre on the gate line (30 m), jittering 0.4 m either way, then turns north and leaves
    rng = np.random.default_rng(3)
    xs = list(np.arange(80.0, 30.0, -1.0)) + list(30.0 + rng.uniform(-0.4, 0.4, 200)) + list(np.arange(30.0, 0.0, -1.0))
    path = [(x, 1.8) for x in xs] + [(-1.8, y) for y in np.arange(0.0, 80.0, 1.0)]
    frames = [Tracks(**{**frame(k / 10, [7], [x], [y], 0.0, 0.0).__dict__, "road": np.zeros(1, np.int8)})
              for k, (x, y) in enumerate(path)]
    _, out = run(Config(approaches_deg=(0.0, 90.0), centre_m=(0.0, 0.0)), frames)
    mv = table(out, "movements")
    assert mv["event"].tolist() == ["in", "out"] and mv["arm"].tolist() == [1, 2]
    assert turn_matrix(out, 2).tolist() == [[0, 0, 0], [0, 0, 1], [0, 0, 0]]


def test_a_queue_jittering_across_a_gate_line_is_counted_once():
    # as above, but the box of the vehicle standing on the gate jitters 2.5 m either way (a queue's
    # boxes merging and splitting), more than the hysteresis: its to and fro nets out, one entry
    rng = np.random.default_rng(4)
    xs = list(np.arange(80.0, 30.0, -1.0)) + list(30.0 + rng.uniform(-2.5, 2.5, 200)) + list(np.arange(30.0, 0.0, -1.0))
    path = [(x, 1.8) for x in xs] + [(-1.8, y) for y in np.arange(0.0, 80.0, 1.0)]
    frames = [Tracks(**{**frame(k / 10, [7], [x], [y], 0.0, 0.0).__dict__, "road": np.zeros(1, np.int8)})
              for k, (x, y) in enumerate(path)]
    logic, out = run(Config(approaches_deg=(0.0, 90.0), centre_m=(0.0, 0.0)), frames)
    mv = table(out, "movements")
    assert mv["event"].tolist() == ["in", "out"] and mv["arm"].tolist() == [1, 2]
    assert mv["t_ns"][0] > 250 * 100_000_000  # the entry for good, after the standing
    assert [(a["entered"], a["left"]) for a in logic.record()["arms"]] == [(1, 0), (0, 1)]


def test_a_vehicle_left_out_at_one_gate_counts_at_every_gate_it_crossed():
    # the road step left out each vehicle's samples near one arm (its carriageway not learned there yet):
    # a vehicle in the statistics elsewhere still crossed that gate
    frames, _ = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    u = _unit(INTERSECTION[0])
    frames = [Tracks(**{**f.__dict__, "road": (((f.x_m - CENTRE[0]) * u[0] + (f.y_m - CENTRE[1]) * u[1]) > 20.0)
                        .astype(np.int8)}) for f in frames]
    _, out = run(Config(), frames)
    assert turn_matrix(out, 4)[1:, 1:].tolist() == VOLUMES4


def test_arms_are_learned_from_moving_tracks_left_out_of_the_statistics():
    # every vehicle to or from arm 4 left out of the statistics (say, a cross street whose carriageway the
    # road step has not learned): its arm is found all the same (the gates are where they should be), and
    # none of them counted
    frames, truth = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    four = np.array([vid for vid, (f, to) in truth.items() if 4 in (f, to)])
    frames = [Tracks(**{**f.__dict__, "road": np.isin(f.id, four).astype(np.int8)}) for f in frames]
    logic, out = run(Config(), frames)
    rec = logic.record()
    assert len(rec["arms"]) == 4
    assert np.abs(np.array([a["bearing_deg"] for a in rec["arms"]]) - INTERSECTION).max() < 2.0
    want = np.array(VOLUMES4)
    want[3], want[:, 3] = 0, 0
    assert turn_matrix(out, 4)[1:, 1:].tolist() == want.tolist()


def test_learning_goes_on_until_a_third_arm_is_driven():
    # arms 3 and 4 get traffic only from 100 s (a signal's long red, a quiet side street): at learn_s
    # (90 s) two arms are found, and the junction is decided when a third is, not declared none
    early = [[0, 12, 0, 0], [12, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]
    late = [[0, 0, 9, 3], [0, 0, 6, 8], [11, 2, 0, 5], [3, 7, 4, 0]]
    a, _ = junction_traffic(INTERSECTION, early, intersection_path, seconds=200.0)
    b, _ = junction_traffic(INTERSECTION, late, intersection_path, seconds=100.0)
    frames = []
    for k, f in enumerate(a):
        g = b[k - 1000] if k >= 1000 else frame(0.0, [], [], [], [], [])
        ids = np.r_[f.id, g.id + 10_000]
        o = np.argsort(ids, kind="stable")
        cat = lambda n: np.r_[getattr(f, n), getattr(g, n)][o]  # noqa: E731
        tr = frame(k / 10, ids[o], cat("x_m"), cat("y_m"), cat("vx_mps"), cat("vy_mps"))
        frames.append(Tracks(**{**tr.__dict__, "road": np.zeros(len(ids), np.int8)}))
    logic, out = run(Config(), frames)
    rec = logic.record()
    # decided once a third arm is found (the fourth may come too late: README, what is left)
    assert rec["junction"] and len(rec["arms"]) >= 3
    assert [round(a["bearing_deg"]) for a in rec["arms"][:2]] == [20, 100]
    m = turn_matrix(out, len(rec["arms"]))
    assert m[1, 2] == 12 and m[2, 1] == 12  # the early vehicles, held while learning, counted all the same
    logic, _ = run(Config(max_learn_s=90.0), frames)  # not allowed to learn longer: 2 arms at 90 s
    assert logic.record()["junction"] is False


def test_frames_without_a_track_in_the_statistics_are_no_junction():
    # empty frames, and frames whose every track is left out (a fuzzed log's run found this)
    empty = [frame(k / 10, [], [], [], [], []) for k in range(50)]
    out_only = [Tracks(**{**frame(k / 10, [1], [float(k)], [0.0], 10.0, 0.0).__dict__, "road": np.ones(1, np.int8)})
                for k in range(50)]
    for frames in (empty, out_only):
        logic, out = run(Config(), frames)
        assert all(isinstance(o, Tracks) for o in out) and logic.record()["junction"] is False


def test_samples_left_out_of_the_statistics_are_not_counted():
    frames, truth = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    out_ids = {vid for vid, (f, _) in truth.items() if f == 1}  # every vehicle from arm 1 left out (say, off the road)
    frames = [Tracks(**{**f.__dict__, "road": np.isin(f.id, list(out_ids)).astype(np.int8)}) for f in frames]
    _, out = run(Config(), frames)
    m = turn_matrix(out, 4)
    want = np.array(VOLUMES4)
    want[0] = 0
    assert (m[1:, 1:] == want).all()


def test_a_straight_road_is_no_junction_and_passes_unchanged():
    items = road_traffic(35.0, seconds=80.0)
    rl = road.Config().build(None)
    trs = [o for it in items for o in rl.on_item(it) if isinstance(o, Tracks)]
    trs += [o for o in rl.on_eof() if isinstance(o, Tracks)]
    logic, out = run(Config(), trs)
    assert [o for o in out if not isinstance(o, Tracks)] == []  # no movements, no turns
    assert all(a is b for a, b in zip(out, trs)) and len(out) == len(trs)  # the same Tracks, untouched
    rec = logic.record()
    assert rec["junction"] is False and "parallel" in rec["why_not"]
    _, off = run(Config(mode="off"), trs)
    assert Config(mode="off").build(None).record() is None and len(off) == len(trs)


@pytest.mark.parametrize("bearings,volumes,path", CASES[:2], ids=["intersection", "roundabout"])
def test_through_the_road_step_the_counts_stay_exact(bearings, volumes, path):
    # the road step learns a junction's roads (an axis each) from its traffic; the gates are out on
    # the arms, and every vehicle still counts
    frames, _ = junction_traffic(bearings, volumes, path)
    bare = [Tracks(**{**f.__dict__, "road": None}) for f in frames]
    rl = road.Config().build(None)
    trs = [o for it in bare for o in rl.on_item(it) if isinstance(o, Tracks)]
    trs += [o for o in rl.on_eof() if isinstance(o, Tracks)]
    _, out = run(Config(), trs)
    assert turn_matrix(out, len(bearings))[1:, 1:].tolist() == volumes


@pytest.mark.parametrize("bearings,volumes,axes", [(T_JUNCTION, VOLUMES_T, (0.0, 90.0)), (INTERSECTION, VOLUMES4, (20.0, 105.0))],
                         ids=["t-junction", "intersection"])
def test_the_road_step_learns_a_junction_s_roads_and_leaves_none_of_its_traffic_out(bearings, volumes, axes):
    # one axis for a junction left turning and cross traffic off its carriageway (its lanes learned
    # from every road's samples); a road per heading (the skewed crossroads' cross street bends 10
    # degrees at the centre: its axis is the mean of its arms') keeps all of it in
    frames, _ = junction_traffic(bearings, volumes, intersection_path)
    bare = [Tracks(**{**f.__dict__, "road": None}) for f in frames]
    rl = road.Config().build(None)
    trs = [o for it in bare for o in rl.on_item(it) if isinstance(o, Tracks)]
    trs += [o for o in rl.on_eof() if isinstance(o, Tracks)]
    rec = rl.record()
    got = [rec["angle_deg"]] + [r["angle_deg"] for r in rec["roads"]]
    assert len(got) == 2
    assert max(min(abs((g - a + 90) % 180 - 90) for g in got) for a in axes) < 6.0, got
    assert all(sorted(r["lanes"]) == ["+1", "-1"] for r in [rec] + rec["roads"])  # each road both ways
    assert sum(int((t.road != 0).sum()) for t in trs) == 0
    # the one-axis step (no other road) left some of it out
    rl = road.Config(min_road_tracks=10_000).build(None)
    trs = [o for it in bare for o in rl.on_item(it) if isinstance(o, Tracks)]
    assert "roads" not in rl.record() and sum(int((t.road != 0).sum()) for t in trs) > 50


def lost_in_the_box(frames, gap_s=0.6, junk=False, coast=False, fps=10):
    """Every vehicle's track lost ``gap_s`` where it passes nearest the centre, found again as a new
    track (id + 50,000); ``coast``: the lost track coasts on (not measured) along its last velocity
    for the gap; ``junk``: a track standing 1 m from where each was lost, born 0.2 s after and
    measured till the end of the gap + 5 s (a stop line's stripes)."""
    near: dict[int, tuple] = {}
    for k, f in enumerate(frames):
        d = np.hypot(f.x_m - CENTRE[0], f.y_m - CENTRE[1])
        for vid, dd in zip(f.id.tolist(), d.tolist()):
            if vid not in near or dd < near[vid][0]:
                near[vid] = (dd, k)
    lo = {vid: k - int(gap_s * fps / 2) for vid, (_, k) in near.items()}
    hi = {vid: k + int(gap_s * fps / 2) for vid, (_, k) in near.items()}
    last: dict[int, tuple] = {}
    extra: dict[int, list] = {}
    out = []
    for k, f in enumerate(frames):
        rows = []
        for i, vid in enumerate(f.id.tolist()):
            row = [vid, f.x_m[i], f.y_m[i], f.vx_mps[i], f.vy_mps[i], True]
            if k < lo[vid]:
                last[vid] = (k, *row[1:5])
            elif k < hi[vid]:
                if k == lo[vid] and junk:
                    for j in range(k + 2, hi[vid] + 50):
                        extra.setdefault(j, []).append([vid + 90_000, last[vid][1] + 1.0, last[vid][2], 0.0, 0.0, True])
                if not coast:
                    continue
                k0, x0, y0, vx, vy = last[vid]
                row = [vid, x0 + vx * (k - k0) / fps, y0 + vy * (k - k0) / fps, vx, vy, False]
            else:
                row[0] = vid + 50_000
            rows.append(row)
        rows = sorted(rows + extra.get(k, []))
        tr = frame(k / fps, *[[r[j] for r in rows] for j in range(5)], measured=[r[5] for r in rows])
        out.append(Tracks(**{**tr.__dict__, "road": np.zeros(len(rows), np.int8)}))
    return out


@pytest.mark.parametrize("coast,junk", [(False, False), (True, False), (False, True)],
                         ids=["gone", "coasting", "junk-beside"])
def test_a_vehicle_lost_in_the_box_is_one_vehicle(coast, junk):
    # the detector loses turning vehicles in the box: the track that entered ends, a new one born
    # inside leaves; linked, each vehicle counts once with its arms (unlinked: every one half a
    # movement, in and nowhere, nowhere and out). A thing standing on the crossing beside where a
    # vehicle was lost (born after, nearer than its new track) continues none
    # (a T junction, every movement at once; on the skewed crossroads' twelve movements at once,
    # a vehicle in the box every 0.6 s with no signal to part them, 16 of 67 link to another's track)
    frames, truth = junction_traffic(T_JUNCTION, VOLUMES_T, intersection_path)
    frames = lost_in_the_box(frames, coast=coast, junk=junk)
    cfg = Config(mode="on", approaches_deg=tuple(T_JUNCTION), centre_m=CENTRE)
    _, out = run(cfg, frames)
    assert turn_matrix(out, 3)[1:, 1:].tolist() == VOLUMES_T
    assert turn_matrix(out, 3).sum() == len(truth)  # each vehicle once, no half movements
    mv = table(out, "movements")
    for vid, (frm, to) in truth.items():
        rows = mv["vehicle_id"] == vid
        assert sorted(set(mv["track_id"][rows].tolist())) == [vid, vid + 50_000]
        assert set(mv["from_arm"][rows].tolist()) == {frm} and set(mv["to_arm"][rows].tolist()) == {to}
    # link_s = 0: no links, the old halves
    _, out = run(Config(mode="on", approaches_deg=tuple(T_JUNCTION), centre_m=CENTRE, link_s=0.0), frames)
    m = turn_matrix(out, 3)
    assert m[1:, 1:].sum() == 0 and m[1:, 0].sum() == m[0, 1:].sum() == len(truth)


def found_late(frames, seen_m=22.0, on_the_way_out=False):
    """The frames with every vehicle's samples dropped until it first comes within ``seen_m`` of the
    centre (the detector first finds it inside its arm's gate); ``on_the_way_out``: until it is
    ``seen_m`` from the centre again after passing it (found on its exit arm, driving out)."""
    seen: set = set()
    passed: set = set()
    out = []
    for f in frames:
        d = np.hypot(f.x_m - CENTRE[0], f.y_m - CENTRE[1])
        passed |= set(f.id[d <= 10.0].tolist())
        if on_the_way_out:
            seen |= {v for v, dd in zip(f.id.tolist(), d.tolist()) if v in passed and dd >= seen_m}
        else:
            seen |= set(f.id[d <= seen_m].tolist())
        m = np.isin(f.id, list(seen))
        out.append(Tracks(**{k: (v[m] if isinstance(v, np.ndarray) and v.shape[:1] == (len(f),) else v)
                             for k, v in f.__dict__.items()}))
    return out


def test_a_vehicle_first_found_inside_its_arm_s_gate_entered_by_that_arm():
    # the detector finds two thirds of the moving vehicles in the box: a vehicle first found between
    # its arm's box and gate, driving in along it, came by that arm (before: a movement from nowhere);
    # one first found just beyond its exit arm's gate, driving out, left by that arm
    frames, _ = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    cfg = Config(mode="on", approaches_deg=tuple(INTERSECTION), centre_m=CENTRE)
    logic, out = run(cfg, found_late(frames))
    m = turn_matrix(out, 4)
    assert m[1:, 1:].tolist() == VOLUMES4 and m[0].sum() == m[:, 0].sum() == 0
    assert [a["entered"] for a in logic.record()["arms"]] == [sum(r) for r in VOLUMES4]
    mv = table(out, "movements")
    assert np.all(mv["speed_kmh"][mv["event"] == "in"] == pytest.approx(36.0))  # the speed it was found at
    # found in the box (nearer the centre than born_from_m): which arm it came by is not known
    want_out = np.array(VOLUMES4).sum(0).tolist()
    m = turn_matrix(run(cfg, found_late(frames, seen_m=10.0))[1], 4)
    assert m[1:].sum() == 0 and m[0, 1:].tolist() == want_out
    # found inside a gate driving out along that arm (on its exit lane): it entered by none
    m = turn_matrix(run(cfg, found_late(frames, seen_m=20.0, on_the_way_out=True))[1], 4)
    assert m[1:].sum() == 0 and m[0, 1:].tolist() == want_out
    # first found just beyond its exit arm's gate, driving out: it left by that arm (before: no row at all)
    logic, out = run(cfg, found_late(frames, seen_m=32.0, on_the_way_out=True))
    m = turn_matrix(out, 4)
    assert m[1:].sum() == 0 and m[0, 1:].tolist() == want_out
    assert [a["left"] for a in logic.record()["arms"]] == want_out
    m = turn_matrix(run(Config(mode="on", approaches_deg=tuple(INTERSECTION), centre_m=CENTRE, born_beyond_m=0.0),
                        found_late(frames, seen_m=32.0, on_the_way_out=True))[1], 4)
    assert m.sum() == 0


def test_a_vehicle_inside_a_gate_when_filming_began_is_not_counted_entering():
    # in view inside its arm's gate in the first frames, it may have crossed the gate before the
    # first frame (the truth has no crossing of it either): not counted entering
    frames, _ = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    u = _unit(INTERSECTION[0])
    start = np.array(CENTRE) + 20.0 * u + LANE_M * np.array([-u[1], u[0]])  # 20 m out on arm 1's way in
    first = []
    for k, f in enumerate(frames[:25]):  # driving in at 10 m/s, lost at the centre
        p = start - 1.0 * k * u
        g = frame(k / 10, np.r_[1, f.id], np.r_[p[0], f.x_m], np.r_[p[1], f.y_m], np.r_[-10 * u[0], f.vx_mps],
                  np.r_[-10 * u[1], f.vy_mps])
        first.append(Tracks(**{**g.__dict__, "road": np.zeros(len(g), np.int8)}))
    kw = dict(mode="on", approaches_deg=tuple(INTERSECTION), centre_m=CENTRE)
    m = turn_matrix(run(Config(**kw), first + frames[25:])[1], 4)
    assert m[1:, 1:].tolist() == VOLUMES4 and m[1, 0] == 0
    m = turn_matrix(run(Config(**kw, born_after_s=0.0), first + frames[25:])[1], 4)
    assert m[1:, 1:].tolist() == VOLUMES4 and m[1, 0] == 1  # counted, were it first seen later


def test_a_track_found_again_is_not_continued():
    # a vehicle whose track misses a second and is measured again is not lost: a track born beside
    # it meanwhile (a fragment of it) does not take its crossings
    frames, truth = junction_traffic(INTERSECTION, VOLUMES4, intersection_path)
    cfg = Config(mode="on", approaches_deg=tuple(INTERSECTION), centre_m=CENTRE)
    base = turn_matrix(run(cfg, frames)[1], 4)
    assert base[1:, 1:].tolist() == VOLUMES4
    out = []
    for k, f in enumerate(frames):
        d = np.hypot(f.x_m - CENTRE[0], f.y_m - CENTRE[1])
        meas = ~((d < 6.0) & (k % 20 < 10))  # unmeasured for a second near the centre, now and then
        ids, xs, ys = f.id.tolist(), f.x_m.tolist(), f.y_m.tolist()
        frag = [(vid + 70_000, x + 2.0, y) for vid, x, y, dd in zip(ids, xs, ys, d) if dd < 6.0 and k % 20 >= 10]
        rows = sorted([(v, x, y, True) for v, x, y in frag] + [(v, x, y, bool(m)) for v, x, y, m in zip(ids, xs, ys, meas)])
        tr = frame(k / 10, [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows], 0.0, 0.0,
                   measured=[r[3] for r in rows])
        out.append(Tracks(**{**tr.__dict__, "road": np.zeros(len(rows), np.int8)}))
    assert turn_matrix(run(cfg, out)[1], 4).tolist() == base.tolist()


def test_a_run_resumed_from_a_snapshot_gives_the_same_output():
    frames, _ = junction_traffic(ROUNDABOUT, VOLUMES3, roundabout_path)
    cfg = Config(window_s=60.0)
    _, whole = run(cfg, frames)
    for cut in (300, 900):  # while learning, and after
        logic = cfg.build(None)
        first = [o for it in frames[:cut] for o in logic.on_item(it)]
        resumed = cfg.build(state_codec.loads(state_codec.dumps(logic.snapshot())))
        _, rest = run(cfg, frames[cut:], resumed)
        got = first + rest
        for name in ("movements", "turns"):
            a, b = table(whole, name), table(got, name)
            assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), name


def circle_speeds(radius_m=20.0, speed_mps=8.0, **speed_cfg):
    """The tracker and gsd_speed on a vehicle going round a circle at constant speed, 30 fps: the
    speeds once the track is confirmed and its window full, and the Kalman velocities' magnitudes."""
    kl, gl = kalman.Config().build(None), gsd_speed.Config(**speed_cfg).build(None)
    speeds, kv = [], []
    for k in range(300):
        t = k / 30
        a = speed_mps / radius_m * t
        for o in kl.on_item(dets_at(t, [(radius_m * math.cos(a), radius_m * math.sin(a))], index=k)):
            if isinstance(o, Tracks):
                kv += np.hypot(o.vx_mps, o.vy_mps).tolist()
                speeds += [s for g in gl.on_item(o) if isinstance(g, Tracks) for s in g.speed_kmh.tolist()]
    assert len(speeds) > 200
    return np.array(speeds[90:]) / (speed_mps * 3.6), np.array(kv[90:]) / speed_mps


@pytest.mark.parametrize("radius,speed", [(20.0, 8.0), (20.0, 4.0), (50.0, 8.0), (10.0, 4.0)])
def test_speed_on_a_circle_is_the_vehicles_speed(radius, speed):
    # the speed is the path through three chords of the window, not its one chord, which on a 20 m
    # circle at 28.8 km/h (the window widened to 2 s, 16 m of arc) was 2.3% short; what is left is
    # the filtered track's circle, a little wider than the vehicle's
    ratio, kalman_ratio = circle_speeds(radius, speed)
    assert np.abs(kalman_ratio - 1).max() < 1e-4  # the filter's velocity is right on the circle
    assert np.abs(ratio - 1).max() < 0.005 and np.ptp(ratio) < 0.002


def test_speed_on_a_tight_right_turn_is_within_one_percent():
    # the crossroads' right turn: radius 6.65 m at 13 km/h, a 3 s window over 90 degrees of arc
    # (its chord 10% short of the arc)
    ratio, _ = circle_speeds(6.65, 3.6)
    assert np.abs(ratio - 1).max() < 0.01


def test_one_chord_is_the_old_speed_and_short_on_a_circle():
    ratio, _ = circle_speeds(speed_pieces=1)
    assert ratio.mean() == pytest.approx(1 - 0.023, abs=0.001)


@pytest.mark.parametrize("field,value", [("mode", "sometimes"), ("gate_m", 0.0), ("min_arm_sep_deg", 1.0),
                                         ("window_s", -5.0), ("approaches_deg", (0.0, 2.0))])
def test_config_errors_are_one_line_naming_the_key(field, value):
    from harpy.streams.errors import BadInput

    kw = {field: value}
    if field == "approaches_deg":
        kw["centre_m"] = (0.0, 0.0)
    with pytest.raises(BadInput, match=field) as e:
        Config(**kw)
    assert "\n" not in str(e.value)
    with pytest.raises(BadInput, match="centre_m"):
        Config(approaches_deg=(0.0, 90.0, 180.0))


def test_a_junction_section_in_the_run_config_is_checked_naming_file_and_key(tmp_path):
    from harpy.pipeline import load_config
    from harpy.streams.errors import BadInput

    p = tmp_path / "cfg.toml"
    p.write_text('[junction]\nmode = "on"\napproaches_deg = [0, 90, 180]\ncentre_m = [1.5, -2]\ngate_m = 25\n')
    cfg = load_config(str(p), detector="motion")
    assert cfg.junction == Config(mode="on", approaches_deg=(0, 90, 180), centre_m=(1.5, -2), gate_m=25)
    p.write_text('[junction]\ngate_half_m = -1\n')
    with pytest.raises(BadInput, match=r"cfg.toml: \[junction\] gate_half_m") as e:
        load_config(str(p), detector="motion")
    assert "\n" not in str(e.value)


def test_harpy_run_writes_movements_and_turns_at_given_arms(occlusion_short, tmp_path):
    # a road through the view made a two-arm "junction" by hand: each vehicle in at one gate, out at the other
    import dataclasses

    import polars as pl

    from harpy.pipeline import RunConfig
    from harpy.pipeline import run as harpy_run

    cfg = RunConfig(fd=False)
    cfg = dataclasses.replace(cfg, junction=Config(mode="on", approaches_deg=(0.0, 180.0), centre_m=(0.0, 0.0),
                                                   gate_m=20.0, window_s=5.0))
    rec = harpy_run(occlusion_short, tmp_path / "o", cfg, start_s=2.0, end_s=12.0)
    mv = pl.read_parquet(tmp_path / "o" / "movements.parquet")
    turns = pl.read_parquet(tmp_path / "o" / "turns.parquet")
    # (every *_ns time also as seconds from the first frame and UTC: harpy/times.py)
    assert mv.columns == ["track_id", "vehicle_id", "t_ns", "t_s", "t_utc", "arm", "bearing_deg", "event", "speed_kmh", "x_m", "y_m",
                          "from_arm", "to_arm"]
    assert turns.columns == ["t0_ns", "t0_s", "t0_utc", "t1_ns", "t1_s", "t1_utc", "from_arm", "to_arm", "count"]
    lo, hi = rec["range_ns"]
    assert mv["t_ns"].min() >= lo and mv["t_ns"].max() < hi and turns["t0_ns"].min() == lo
    tracks = pl.read_parquet(tmp_path / "o" / "tracks.parquet")
    kept = set(tracks.filter(pl.col("left_out") == "")["track_id"].to_list())
    assert set(mv["track_id"].to_list()) <= kept and len(mv) > 0
    # through traffic only: 1 -> 2 (the +x way) or 2 -> 1, never a turn back
    whole = mv.filter((pl.col("from_arm") > 0) & (pl.col("to_arm") > 0))
    assert (whole["from_arm"] != whole["to_arm"]).all()
    assert rec["junction"]["junction"] and [a["bearing_deg"] for a in rec["junction"]["arms"]] == [0.0, 180.0]
    # run.json's totals are the range's: the crossings in movements.parquet, the vehicles in turns.parquet
    for a in rec["junction"]["arms"]:
        assert a["entered"] == len(mv.filter((pl.col("arm") == a["arm"]) & (pl.col("event") == "in")))
        assert a["left"] == len(mv.filter((pl.col("arm") == a["arm"]) & (pl.col("event") == "out")))
    assert rec["junction"]["vehicles_counted"] == turns["count"].sum()


def test_harpy_run_resumed_writes_the_same_junction_tables(occlusion_short, tmp_path, monkeypatch):
    import dataclasses
    import hashlib

    import harpy.pipeline as pipeline

    cfg = dataclasses.replace(pipeline.RunConfig(fd=False), junction=Config(
        mode="on", approaches_deg=(0.0, 180.0), centre_m=(0.0, 0.0), gate_m=20.0, window_s=2.0))
    pipeline.run(occlusion_short, tmp_path / "whole", cfg, end_s=7.0, checkpoint_s=1.0)

    class Interrupt(BaseException):
        pass

    orig, n = pipeline._write_checkpoint, [0]

    def then_stop(stage, data):
        orig(stage, data)
        n[0] += 1
        if n[0] == 4:
            raise Interrupt

    monkeypatch.setattr(pipeline, "_write_checkpoint", then_stop)
    with pytest.raises(Interrupt):
        pipeline.run(occlusion_short, tmp_path / "out", cfg, end_s=7.0, checkpoint_s=1.0)
    monkeypatch.setattr(pipeline, "_write_checkpoint", orig)
    pipeline.run(occlusion_short, tmp_path / "out", cfg, end_s=7.0, checkpoint_s=1.0, resume=True)
    import polars as pl

    mv = pl.read_parquet(tmp_path / "whole" / "movements.parquet")
    assert len(mv)  # crossings to resume through
    first_cp = pl.read_parquet(tmp_path / "whole" / "tracks.parquet")["t_ns"].min() + 4_000_000_000
    assert (mv["t_ns"] > first_cp).any()  # some written after the interruption's checkpoint
    for name in ("movements.parquet", "turns.parquet", "run.json"):
        a, b = ((tmp_path / d / name).read_bytes() for d in ("whole", "out"))
        assert hashlib.sha256(a).digest() == hashlib.sha256(b).digest(), name


def test_the_road_step_with_a_junction_s_roads_resumes_to_the_same_output():
    # the road step's state with several roads (and candidates, lanes learned later) through the run-state codec
    frames, _ = junction_traffic(T_JUNCTION, VOLUMES_T, intersection_path, seconds=60.0)
    bare = [Tracks(**{**f.__dict__, "road": None}) for f in frames]
    cfg = road.Config()
    whole = cfg.build(None)
    a = [o for it in bare for o in whole.on_item(it)] + whole.on_eof()
    assert whole.record()["roads"]
    logic = cfg.build(None)
    b = [o for it in bare[:400] for o in logic.on_item(it)]  # after the roads were learned
    assert logic.st.roads
    logic = cfg.build(state_codec.loads(state_codec.dumps(logic.snapshot())))
    b += [o for it in bare[400:] for o in logic.on_item(it)] + logic.on_eof()
    ta, tb = [t for t in a if isinstance(t, Tracks)], [t for t in b if isinstance(t, Tracks)]
    assert [t.road.tolist() + t.lane.tolist() for t in ta] == [t.road.tolist() + t.lane.tolist() for t in tb]
    assert logic.record() == whole.record()


def test_a_track_found_inside_while_the_lost_one_still_coasts_is_not_a_second_entry():
    # the tracker coasts a lost vehicle's track (unmeasured) 3 s; a short track found meanwhile
    # 22 m out drives in and ends before it: it may continue the coasting track, so its entry is
    # not inferred (the coasting track's own entry counts, once)
    frames, truth = junction_traffic(T_JUNCTION, VOLUMES_T, intersection_path)
    lost: dict[int, tuple] = {}
    out = []
    for k, f in enumerate(frames):
        d = np.hypot(f.x_m - CENTRE[0], f.y_m - CENTRE[1])
        rows = []
        for i, vid in enumerate(f.id.tolist()):
            if vid not in lost and d[i] <= 25.0:
                lost[vid] = (k, f.x_m[i], f.y_m[i])
            if vid not in lost:
                rows.append((vid, f.x_m[i], f.y_m[i], f.vx_mps[i], f.vy_mps[i], True))
            elif k - lost[vid][0] < 30:  # the lost track coasting where it was lost
                rows.append((vid, lost[vid][1], lost[vid][2], 0.0, 0.0, False))
            if vid in lost and 2 <= k - lost[vid][0] < 9:  # found again 1-7 m on, for 0.7 s
                rows.append((vid + 50_000, f.x_m[i], f.y_m[i], f.vx_mps[i], f.vy_mps[i], True))
        rows.sort()
        tr = frame(k / 10, *[[r[j] for r in rows] for j in range(5)], measured=[r[5] for r in rows])
        out.append(Tracks(**{**tr.__dict__, "road": np.zeros(len(rows), np.int8)}))
    logic, res = run(Config(mode="on", approaches_deg=tuple(T_JUNCTION), centre_m=CENTRE), out)
    assert [a["entered"] for a in logic.record()["arms"]] == [sum(r) for r in VOLUMES_T]
    m = turn_matrix(res, 3)
    assert m[1:, 0].tolist() == [sum(r) for r in VOLUMES_T] and m[0].sum() == 0
