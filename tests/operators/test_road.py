import math

import numpy as np
import pytest

from harpy.operators.road import OFF_CARRIAGEWAY, PASSED_THROUGH, Config, inside
from harpy.schemas.messages import RoadModel, Tracks, VehicleSamples
from harpy.streams import state as state_codec

from .helpers import ctx

GSD = 0.3  # the helpers' 1000 x 600 px frame: 300 m x 180 m of ground, x -150..150, y -90..90


def frame(t_s, ids, xs, ys, vx, vy, speed=None, measured=None):
    n = len(ids)
    vx, vy = np.broadcast_to(np.asarray(vx, float), (n,)), np.broadcast_to(np.asarray(vy, float), (n,))
    sp = np.hypot(vx, vy) * 3.6 if speed is None else np.asarray(speed, float)
    return Tracks(ctx=ctx(t_s, gsd=GSD), id=np.array(ids, np.int64), x_m=np.array(xs, float), y_m=np.array(ys, float),
                  vx_mps=vx.copy(), vy_mps=vy.copy(), xyxy=np.zeros((n, 4)),
                  measured=np.ones(n, bool) if measured is None else np.asarray(measured, bool),
                  speed_kmh=sp, heading_deg=np.degrees(np.arctan2(vy, vx)) % 360)


def road_traffic(angle_deg=0.0, seconds=40.0, fps=10, lanes=(-9.0, -5.4, -1.8), extra=None, curve=0.0, until=None):
    """Vehicles on a two-way road through the origin at ``angle_deg``: in each +1 lane at ``lanes``
    (offsets across the axis) a vehicle every 2 s at 25 m/s, and the mirrored lanes the other way;
    ``extra(t)`` adds (ids, x, y, vx, vy) of other tracks; ``curve``: across offset c u^2 of a
    curved road (the vehicles follow it); ``until``: {lane index: time} after which no +1 vehicle
    enters that lane."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    items = []
    for k in range(int(seconds * fps)):
        t = k / fps
        ids, xs, ys, vxs, vys = [], [], [], [], []
        for li, off in enumerate(lanes):
            for d in (1, -1):
                o = off if d > 0 else -off
                for j in range(int(t // 2) + 1):
                    if until and d > 0 and li in until and 2 * j > until[li]:
                        continue
                    u = d * (-140 + 25 * (t - 2 * j))  # entered 2 j s ago
                    if abs(u) > 140:
                        continue
                    across = o + curve * u * u
                    du = d * 25.0
                    dc = 2 * curve * u * du
                    ids.append(1000 * (li + 1) + (500 if d < 0 else 0) + j)
                    xs.append(u * c - across * s)
                    ys.append(u * s + across * c)
                    vxs.append(du * c - dc * s)
                    vys.append(du * s + dc * c)
        if extra is not None:
            e = extra(t)
            ids += e[0]; xs += e[1]; ys += e[2]; vxs += e[3]; vys += e[4]  # noqa: E702
        order = np.argsort(ids, kind="stable")
        pick = lambda v: [v[i] for i in order]  # noqa: E731
        items.append(frame(t, pick(ids), pick(xs), pick(ys), pick(vxs), pick(vys)))
    return items


def run(cfg, items):
    logic = cfg.build(None)
    out = []
    for it in items:
        out += logic.on_item(it)
    return logic, out + logic.on_eof()


def split(out):
    return ([o for o in out if isinstance(o, Tracks)], [o for o in out if isinstance(o, VehicleSamples)],
            [o for o in out if isinstance(o, RoadModel)])


@pytest.mark.parametrize("angle", [0.0, 35.0, -60.0, 90.0])
def test_the_road_axis_lanes_and_directions_are_learned_from_the_traffic(angle):
    logic, out = run(Config(), road_traffic(angle))
    trs, samples, models = split(out)
    assert len(models) == 1 and models[0].learned
    assert models[0].angle_deg == pytest.approx(angle, abs=0.05)
    rec = logic.record()
    assert rec["angle_source"] == "inferred" and rec["learned"]
    assert rec["lanes"]["+1"] == pytest.approx([-9.0, -5.4, -1.8], abs=0.2)  # lane 1 is the outermost
    assert rec["lanes"]["-1"] == pytest.approx([9.0, 5.4, 1.8], abs=0.2)
    last = trs[-1]
    got = {int(i): (int(d), int(ln)) for i, d, ln in zip(last.id, last.direction, last.lane)}
    assert got[1000 + 19] == (1, 1) and got[3000 + 19] == (1, 3) and got[2500 + 19] == (-1, 2)
    a = math.radians(angle)
    assert np.allclose(last.along_m, last.x_m * math.cos(a) + last.y_m * math.sin(a), atol=0.1)
    assert not last.road.any()  # every vehicle of the road is in the statistics


def test_everything_is_held_back_while_learning_then_sent_once_in_order():
    items = road_traffic(0.0, seconds=30.0)
    logic = Config(learn_s=20.0).build(None)
    firsts = [k for k, it in enumerate(items) if logic.on_item(it)]
    assert firsts[0] == 200  # 20 s at 10 fps (then each frame decide_s late)
    _, out = run(Config(learn_s=20.0), items)
    trs, samples, models = split(out)
    assert isinstance(out[0], RoadModel)  # before the first samples
    assert [t.ctx.t_ns for t in trs] == [it.ctx.t_ns for it in items] == [s.t_ns for s in samples]


def test_standing_clutter_off_the_road_is_left_out_and_a_queue_on_it_stays():
    def extra(t):
        # a rooftop unit 30 m off the road, a parked car 3 m beside the kerb lane, a pedestrian on the
        # pavement (5 km/h), and a queue standing in lane 2 of the +1 direction from 25 s
        ids = [1, 2, 3]
        xs = [20.0, -40.0, -60.0 + 1.4 * t]
        ys = [-40.0, -12.0, -14.0]
        vx, vy = [0.0, 0.0, 1.4], [0.0, 0.0, 0.0]
        if t >= 25:
            ids += [4, 5]
            xs += [60.0, 52.0]
            ys += [-5.4, -5.4]
            vx += [-0.05, 0.0]  # a standing vehicle's filtered velocity jitters round 0
            vy += [0.0, 0.0]
        return ids, xs, ys, vx, vy
    # upstream of the queue nobody enters lane 2 after 14 s, so no vehicle drives through it
    logic, out = run(Config(), road_traffic(0.0, seconds=40.0, extra=extra, until={1: 14.0}))
    trs, samples, _ = split(out)
    last = trs[-1]
    road = dict(zip(last.id.tolist(), last.road.tolist()))
    assert road[1] == road[2] == road[3] == OFF_CARRIAGEWAY
    assert road[4] == road[5] == 0 and road[1000 + 19] == 0
    ids = set(np.concatenate([s.id for s in samples]).tolist())
    assert not ids & {1, 2, 3} and {4, 5} <= ids
    # the standing queue has the direction and number of its lane (its velocity is 0: no sign of its own)
    assert dict(zip(last.id.tolist(), last.lane.tolist()))[4] == 2
    assert dict(zip(last.id.tolist(), last.direction.tolist()))[4] == 1


def test_a_standing_track_that_traffic_drives_through_is_not_a_vehicle():
    def extra(t):  # a sign gantry's panel over lane 3 of the +1 direction, found as a vehicle from 22 s
        return ([7], [30.0], [-1.8], [0.0], [0.0]) if t >= 22 else ([], [], [], [], [])
    _, out = run(Config(decide_s=2.0), road_traffic(0.0, seconds=40.0, extra=extra))
    trs, samples, _ = split(out)
    seen = [dict(zip(t.id.tolist(), t.road.tolist())).get(7) for t in trs]
    assert set(v for v in seen if v is not None) == {PASSED_THROUGH}  # its first frames too (decide_s)
    assert 7 not in set(np.concatenate([s.id for s in samples]).tolist())


def test_brief_and_flickering_standing_tracks_are_left_out():
    from harpy.operators.road import BRIEF, INTERMITTENT

    items = road_traffic(0.0, seconds=40.0, until={1: 14.0})
    out_items = []
    for k, it in enumerate(items):
        t = k / 10
        ids, xs, ys = it.id.tolist(), it.x_m.tolist(), it.y_m.tolist()
        meas = it.measured.tolist()
        extra = []
        if 25.0 <= t < 25.5:  # a fragment on lane 2, half a second long
            extra.append((8, 40.0, -5.4, True))
        if t >= 24.0:  # a shadow on lane 2, found in one frame of three
            extra.append((9, 70.0, -5.4, k % 3 == 0))
        if t >= 24.0:  # a vehicle waiting on lane 2, found in every frame
            extra.append((10, 60.0, -5.4, True))
        for vid, x, y, m in extra:
            ids.append(vid); xs.append(x); ys.append(y); meas.append(m)  # noqa: E702
        n = len(ids)
        out_items.append(frame(t, ids, xs, ys, np.r_[it.vx_mps, np.zeros(n - len(it))], np.zeros(n),
                               speed=np.r_[it.speed_kmh, np.zeros(n - len(it))], measured=meas))
    _, out = run(Config(), out_items)
    why = {}
    for t in split(out)[0]:
        for vid, r in zip(t.id.tolist(), t.road.tolist()):
            if vid in (8, 9, 10):
                why.setdefault(vid, set()).add(r)
    assert why == {8: {BRIEF}, 9: {INTERMITTENT}, 10: {0}}


def _with(items, extra_at):
    """``items`` with the tracks ``extra_at(k, t)`` gives ([(id, x, y, vx, measured)]) added to frame k."""
    out_items = []
    for k, it in enumerate(items):
        t = k / 10
        ids, xs, ys, vxs, meas = it.id.tolist(), it.x_m.tolist(), it.y_m.tolist(), it.vx_mps.tolist(), it.measured.tolist()
        for vid, x, y, vx, m in extra_at(k, t):
            ids.append(vid); xs.append(x); ys.append(y); vxs.append(vx); meas.append(m)  # noqa: E702
        out_items.append(frame(t, ids, xs, ys, vxs, np.zeros(len(ids)), measured=meas))
    return out_items


def _reasons(out, ids):
    why = {}
    for t in split(out)[0]:
        for vid, r in zip(t.id.tolist(), t.road.tolist()):
            if vid in ids:
                why.setdefault(vid, []).append(r)
    return why


def test_a_short_track_that_never_drove_is_in_only_when_found_throughout():
    from harpy.operators.road import UNCONFIRMED

    def extra(k, t):
        e = []
        if 25.0 <= t < 26.5:  # 1.5 s on lane 2, found in every other frame: a flicker or a fragment
            e.append((8, 40.0 + 1.0 * (t - 25), -5.4, 1.0, k % 2 == 0))
        if 25.0 <= t < 26.5:  # 1.5 s, found in every frame: a vehicle seen briefly stays in
            e.append((9, 80.0, -5.4, 0.0, True))
        if 25.0 <= t < 26.5:  # 1.5 s, found in every other frame, but 30 m across the view: a vehicle
            e.append((12, 0.0 + 20.0 * (t - 25), -5.4, 20.0, k % 2 == 0))
        return e

    _, out = run(Config(), _with(road_traffic(0.0, seconds=40.0, until={1: 14.0}), extra))
    why = _reasons(out, {8, 9, 12})
    assert set(why[8]) == {UNCONFIRMED} and set(why[9]) == {0} and set(why[12]) == {0}
    # off: both in
    _, out = run(Config(confirm_measured=0.0), _with(road_traffic(0.0, seconds=40.0, until={1: 14.0}), extra))
    assert set(_reasons(out, {8})[8]) == {0}


def test_where_a_flicker_stood_a_standing_track_found_later_is_that_clutter_again():
    from harpy.operators.road import INTERMITTENT

    def extra(k, t):
        e = []
        if 24.0 <= t < 28.0:  # a crossing's stripes on lane 2, found in one frame of three
            e.append((14, 70.0, -5.4, 0.0, k % 3 == 0))
        if 32.0 <= t < 38.0:  # found there again, now in every frame, nobody driving through it
            e.append((15, 70.3, -5.4, 0.0, True))
        if 32.0 <= t < 38.0:  # a vehicle waiting 20 m behind, found in every frame: in
            e.append((16, 50.0, -5.4, 0.0, True))
        return e

    _, out = run(Config(), _with(road_traffic(0.0, seconds=40.0, until={1: 14.0}), extra))
    why = _reasons(out, {14, 15, 16})
    assert set(why[14]) == {INTERMITTENT} and set(why[15]) == {PASSED_THROUGH} and set(why[16]) == {0}


def test_a_thing_beside_the_road_that_a_coast_carries_onto_it_stays_out_until_it_drives():
    def extra(k, t):
        if t < 24.0:  # a thing standing on the pavement 12 m off the axis, found in every frame
            return [(11, -40.0, -12.0, 0.0, True)]
        if t < 26.0:  # then a coast that drifts onto lane 2, missed
            return [(11, -40.0, -12.0 + 3.3 * (t - 24.0), 0.0, False)]
        if t < 33.0:  # standing there, coasting
            return [(11, -40.0, -5.4, 0.0, False)]
        return [(11, -40.0 + 20.0 * (t - 33.0), -5.4, 20.0, True)]  # then it drives off along lane 2

    _, out = run(Config(), _with(road_traffic(0.0, seconds=40.0, until={1: 14.0}), extra))
    trs = split(out)[0]
    seen = [(t.ctx.t_ns / 1e9 - trs[0].ctx.t_ns / 1e9, dict(zip(t.id.tolist(), t.road.tolist()))[11])
            for t in trs if 11 in t.id.tolist()]
    # on the carriageway from about 26 s, coasting: still out (decide_s = 4 s ahead it has not driven yet)
    assert {r for s, r in seen if 24.0 <= s < 28.5} == {OFF_CARRIAGEWAY}
    assert {r for s, r in seen if 31.0 < s < 38.0} == {0}  # it drove off from there: a vehicle leaving the kerb


def test_a_box_no_vehicle_fills_is_left_out():
    from harpy.operators.road import OVERSIZE

    items = road_traffic(0.0, seconds=30.0)
    for it in items:  # vehicle-sized boxes, 4.5 x 1.8 m at the helpers' 0.3 m/px
        c = it.ctx.ground_to_ref(np.stack([it.x_m, it.y_m], 1))
        object.__setattr__(it, "xyxy", np.concatenate([c - [7.5, 3.0], c + [7.5, 3.0]], 1))
    stripes = [frame(k / 10, [5], [15.0], [-5.4], 0.0, 0.0) for k in range(300)]
    for it, z in zip(items, stripes):  # a crossing's stripes over both lanes of +1: a 3 x 12 m box
        c = z.ctx.ground_to_ref(np.array([[15.0, -5.4]]))
        zb = np.concatenate([c - [5.0, 20.0], c + [5.0, 20.0]], 1)
        object.__setattr__(it, "id", np.r_[it.id, 5])
        for f, v in (("x_m", 15.0), ("y_m", -5.4), ("vx_mps", 0.0), ("vy_mps", 0.0), ("speed_kmh", 0.0), ("heading_deg", 0.0)):
            object.__setattr__(it, f, np.r_[getattr(it, f), v])
        object.__setattr__(it, "measured", np.r_[it.measured, True])
        object.__setattr__(it, "xyxy", np.concatenate([it.xyxy, zb]))
    _, out = run(Config(pass_m=0.0), items)
    last = split(out)[0][-1]
    road = dict(zip(last.id.tolist(), last.road.tolist()))
    assert road[5] == OVERSIZE and road[1000 + 14] == 0


def test_a_given_carriageway_polygon_decides_in_metres_or_reference_pixels():
    def extra(t):
        return [1, 2], [0.0, 0.0], [-40.0, -14.0], [0.0, 0.0], [0.0, 0.0]  # off the lanes, inside the polygon
    poly_m = ((-150.0, -20.0), (150.0, -20.0), (150.0, 20.0), (-150.0, 20.0))
    c = ctx(0.0, gsd=GSD)
    poly_px = tuple(map(tuple, c.ground_to_ref(np.array(poly_m)).tolist()))
    for cfg in (Config(carriageway_m=poly_m), Config(carriageway_px=poly_px)):
        logic, out = run(cfg, road_traffic(0.0, seconds=25.0, extra=extra))
        last = split(out)[0][-1]
        road = dict(zip(last.id.tolist(), last.road.tolist()))
        assert road[1] == OFF_CARRIAGEWAY and road[2] == 0
        assert logic.record()["carriageway"].startswith("given")


def test_without_moving_traffic_nothing_is_learned_or_left_out():
    items = [frame(k / 10, [1, 2], [0.0, 50.0], [-40.0, 3.0], 0.0, 0.0) for k in range(200)]
    logic, out = run(Config(learn_s=5.0, max_learn_s=10.0), items)
    trs, samples, models = split(out)
    assert not models[0].learned and models[0].angle_deg == 0.0
    assert not any(t.road.any() for t in trs) and all(len(s.id) == 2 for s in samples)
    assert "tracks drove" in logic.record()["why_not"]


def test_the_stretch_is_where_the_whole_carriageway_is_in_view():
    _, out = run(Config(edge_margin_m=15.0), road_traffic(0.0))
    assert split(out)[2][0].x_range_m == pytest.approx((-135.0, 135.0), abs=0.5)  # 300 m view less 15 m each end
    _, out = run(Config(edge_margin_m=15.0), road_traffic(35.0))
    x0, x1 = split(out)[2][0].x_range_m
    # the band's edges (+-10.6 m across: the outer lanes and max_lane_offset_m) leave the 300 x 180 m
    # view through its top and bottom at 35 deg: the edge at +10.6 m at u = (90 - 10.6 cos a) / sin a
    a = math.radians(35)
    assert x1 - x0 == pytest.approx(2 * ((90 - 10.6 * math.cos(a)) / math.sin(a) - 15), abs=1.0)


def test_a_carriageway_wider_than_the_view_gets_the_stretch_of_its_centre_line():
    import harpy.operators.road as road_mod

    items = road_traffic(0.0, seconds=25.0)
    small = [Tracks(**{**{f: getattr(it, f) for f in ("id", "x_m", "y_m", "vx_mps", "vy_mps", "xyxy", "measured",
                                                      "speed_kmh", "heading_deg")}, "ctx": ctx(it.ctx.t_ns / 1e9, gsd=0.025)})
             for it in items]  # a 25 x 15 m view: the band of +-10.6 m does not fit its height
    logic, out = run(road_mod.Config(edge_margin_m=2.0), small)
    rec = logic.record()
    assert rec["x_range_m"] == pytest.approx([-10.5, 10.5], abs=0.3) and "wider than the view" in rec["note"]


def test_a_curved_road_keeps_its_lanes():
    logic, out = run(Config(), road_traffic(0.0, curve=0.0005))  # 10 m of bend over 140 m
    rec = logic.record()
    assert rec["centreline"][0] == pytest.approx(0.0005, rel=0.05)
    assert rec["lanes"]["+1"] == pytest.approx([-9.0, -5.4, -1.8], abs=0.25)
    last = split(out)[0][-1]
    assert (last.lane > 0).all()


def test_a_run_resumed_from_a_snapshot_gives_the_same_output():
    items = road_traffic(0.0, seconds=30.0)
    _, whole = run(Config(), items)
    logic = Config().build(None)
    out = []
    for it in items[:150]:  # mid-learning
        out += logic.on_item(it)
    logic = Config().build(state_codec.loads(state_codec.dumps(logic.snapshot())))
    for it in items[150:]:
        out += logic.on_item(it)
    out += logic.on_eof()
    a, b = split(whole), split(out)
    assert [t.road.tolist() + t.lane.tolist() for t in a[0]] == [t.road.tolist() + t.lane.tolist() for t in b[0]]
    assert [s.x_m.tolist() for s in a[1]] == [s.x_m.tolist() for s in b[1]]


def test_inside_follows_the_even_odd_rule():
    square = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    assert inside(square, np.array([1.0, 5.0, 3.9]), np.array([1.0, 1.0, 3.9])).tolist() == [True, False, True]


@pytest.mark.parametrize("field, value", [
    ("road_angle_deg", 720.0), ("learn_s", -1.0), ("teach_m", -1.0), ("centreline_degree", 5), ("grid_m", 0.0),
    ("carriageway_m", [[0, 0], [1, 1]]), ("carriageway_m", [1, 2, 3]), ("min_lane_gap_m", -2.6), ("exclude_off_road", 1),
])
def test_config_values_out_of_range_are_one_line_naming_the_key(field, value):
    from harpy.streams.errors import BadInput

    with pytest.raises(BadInput, match=f"{field}") as e:
        Config(**{field: value})
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("angle,measurable", [(0.0, True), (90.0, True), (20.0, True), (45.0, False)])
def test_the_boxes_length_and_width_along_and_across_the_road(angle, measurable):
    """A 4.5 x 1.8 m vehicle's axis-aligned box at the road's angle gives back its length and width
    (within 30 degrees of an image axis; nearer 45 the box cannot tell them apart: NaN); a coasting
    track's box and a box cut by the frame's edge give NaN too."""
    items = road_traffic(angle, seconds=25.0)
    a = math.radians(angle)
    c, s = abs(math.cos(a)), abs(math.sin(a))
    ex, ey = 4.5 * c + 1.8 * s, 4.5 * s + 1.8 * c  # the footprint's axis-aligned extents, m
    W, H = 1000, 600
    last = items[-1]
    cx, cy = W / 2, H / 2
    boxes = np.tile([cx - ex / GSD / 2, cy - ey / GSD / 2, cx + ex / GSD / 2, cy + ey / GSD / 2], (3, 1))
    boxes[2, 0] = 0.0  # cut by the left edge
    probe = Tracks(ctx=ctx(last.ctx.t_ns / 1e9 + 0.1, gsd=GSD), id=np.array([1, 2, 3]), x_m=np.zeros(3), y_m=np.zeros(3),
                   vx_mps=np.zeros(3), vy_mps=np.zeros(3), xyxy=boxes, measured=np.array([True, False, True]),
                   speed_kmh=np.zeros(3), heading_deg=np.zeros(3))
    _, out = run(Config(), items + [probe])
    trs, _, _ = split(out)
    got = trs[-1]
    assert got.id.tolist() == [1, 2, 3]
    if measurable:
        assert got.length_m[0] == pytest.approx(4.5, abs=0.01) and got.width_m[0] == pytest.approx(1.8, abs=0.01)
    else:
        assert np.isnan(got.length_m[0]) and np.isnan(got.width_m[0])
    assert np.isnan(got.length_m[1:]).all() and np.isnan(got.width_m[1:]).all()


def test_lanes_never_exceed_the_lanes_learned_per_direction():
    """Every lane number is 1..(the lanes learned for its direction), or 0: on no known lane."""
    def extra(t):  # a vehicle driving between the lanes and one beyond the outer lane
        return [1, 2], [-140 + 20 * t, 140 - 20 * t], [-3.6, -13.0], [20.0, -20.0], [0.0, 0.0]
    logic, out = run(Config(), road_traffic(0.0, seconds=30.0, extra=extra))
    trs, _, _ = split(out)
    rec = logic.record()
    n = {1: len(rec["lanes"]["+1"]), -1: len(rec["lanes"]["-1"])}
    for tr in trs:
        for d, ln in zip(tr.direction.tolist(), tr.lane.tolist()):
            assert 0 <= ln <= n[d]
    lanes = {int(i): int(ln) for tr in trs for i, ln in zip(tr.id, tr.lane)}
    assert lanes[1] == 0 and lanes[2] == 0  # between lanes, and off the outer one: no known lane


@pytest.mark.parametrize("angle,curve", [(0.0, 0.0), (35.0, 0.0), (0.0, 0.0005)])
def test_one_road_is_one_road(angle, curve):
    # a road through the view, straight or curving 16 degrees over it, with a pedestrian crossing it
    # and lane changes: no other road is learned (the junction's roads: tests/operators/test_junction.py)
    def extra(t):
        return [1, 2], [-40.0, 10.0 + 3.0 * t], [-20.0 + 1.4 * t, 3.0 * t], [0.0, 3.0], [1.4, 3.0]
    logic, out = run(Config(), road_traffic(angle, seconds=60.0, curve=curve, extra=extra))
    rec = logic.record()
    assert rec["learned"] and "roads" not in rec and logic.st.roads == []


@pytest.mark.parametrize("angle", [35.0, 45.0])
def test_the_road_frames_tight_boxes_give_length_and_width_on_a_diagonal_road(angle):
    """Where the tracker worked in the road frame (``Tracks.road_wh_m``: the box along the turned axes),
    a 4.5 x 1.8 m vehicle on a road at 35 or 45 degrees gives its length and width, which its loose
    axis-aligned box cannot (the test above: NaN at 45); a 30 m box is one no vehicle fills."""
    from dataclasses import replace

    items = road_traffic(angle, seconds=25.0)
    last = items[-1]
    c = replace(ctx(last.ctx.t_ns / 1e9 + 0.1, gsd=GSD), turn_deg=-angle)  # the road frame lines the road up
    W, H = 1000, 600
    box = np.array([W / 2 - 20, H / 2 - 20, W / 2 + 20, H / 2 + 20])  # the loose frame box: inside the frame
    probe = Tracks(ctx=c, id=np.array([1, 2]), x_m=np.zeros(2), y_m=np.zeros(2), vx_mps=np.zeros(2), vy_mps=np.zeros(2),
                   xyxy=np.tile(box, (2, 1)), measured=np.ones(2, bool), speed_kmh=np.zeros(2), heading_deg=np.zeros(2),
                   road_wh_m=np.array([[4.5, 1.8], [30.0, 2.5]]))
    _, out = run(Config(), items + [probe])
    trs, _, _ = split(out)
    got = trs[-1]
    assert got.length_m[0] == pytest.approx(4.5, abs=0.2) and got.width_m[0] == pytest.approx(1.8, abs=0.2)
    assert got.length_m[1] == pytest.approx(30.0, abs=0.5)
    logic = Config().build(None)
    for it in items:
        logic.on_item(it)
    ex, ey, a, _, _ = logic._extents(probe)
    assert logic._oversize(ex, ey, np.zeros(2), np.zeros(2), a).tolist() == [False, True]  # 30 m: no vehicle


@pytest.mark.parametrize("offset,joins", [(-9.0, True), (-16.0, False)])
def test_a_lane_first_driven_after_learning_widens_the_band_only_beside_the_road(offset, joins):
    # one road, its lanes learned in the first 20 s; from 30 s vehicles drive a lane nobody drove
    # then (empty, or at red while the road was learned: the crossroads' outer lanes). Beside the
    # road's lanes (-9 m: one lane out) it is carriageway once min_lane_tracks vehicles drove it,
    # its lane number 0 (lanes are frozen); 16 m out (past a pavement: a tracker sliding along a
    # roof's panels moves like traffic too) it stays off the carriageway
    def extra(t):
        js = [j for j in range(int(t // 2) + 1) if 2 * j >= 30 and abs(-140 + 25 * (t - 2 * j)) <= 140]
        return ([9000 + j for j in js], [-140 + 25 * (t - 2 * j) for j in js], [offset] * len(js), [25.0] * len(js),
                [0.0] * len(js))
    logic, out = run(Config(), road_traffic(0.0, seconds=80.0, lanes=(-5.4, -1.8), extra=extra))
    trs, _, _ = split(out)
    rec = logic.record()
    assert rec["lanes"]["+1"] == pytest.approx([-5.4, -1.8], abs=0.2) and "roads" not in rec  # lanes frozen
    late = [(r, ln) for tr in trs if tr.ctx.t_ns >= 50e9 for i, r, ln in zip(tr.id.tolist(), tr.road.tolist(), tr.lane.tolist())
            if i >= 9000]
    assert late and all(ln == 0 for _, ln in late)
    kept = np.mean([r == 0 for r, _ in late])
    assert kept == 1.0 if joins else kept == 0.0
