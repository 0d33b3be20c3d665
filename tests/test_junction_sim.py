"""The simulated junction (harpy simulate --scenario junction): routes, paths, signals, its truth, and a
short flight through harpy run and harpy eval's junction section."""

import math

import numpy as np
import pytest

from harpy.sim.junction import LEFT, RIGHT, ROUTE_NAMES, THROUGH, JunctionTraffic, arm_of_route
from harpy.sim.scenario import get
from harpy.sim.simulate import SimConfig, simulate
from harpy.sim.traffic import AMBER_DECEL
from harpy.schemas import topics, truth
from harpy.streams.reader import LogReader, read_all


def _wrap(d):
    return (d + 180.0) % 360.0 - 180.0


def test_paths_run_from_their_arm_to_the_arm_of_their_route_smoothly():
    tr = JunctionTraffic(get("junction"), seed=0)
    seen = set()
    for p in tr.geo.paths:
        seen.add((p.frm, p.route))
        assert p.to == arm_of_route(p.frm, p.route)
        turn = {THROUGH: 0.0, LEFT: 90.0, RIGHT: -90.0}[p.route]
        head0, head1 = math.degrees(p.yaw[0]), math.degrees(p.yaw[-1])
        assert abs(_wrap(head0 - (90.0 * (p.frm - 1) + 180.0))) < 1e-6  # driving in, towards the centre
        assert abs(_wrap(head1 - 90.0 * (p.to - 1))) < 1e-6              # driving out, away from it
        assert abs((head1 - head0) - turn) < 1e-6                          # unwrapped: the turn's sign and size
        step = np.hypot(np.diff(p.x), np.diff(p.y))
        assert step.max() < 0.11 and abs(step.sum() - p.length) < 1e-6    # no jumps
        # the heading is the path's tangent
        tang = np.degrees(np.arctan2(np.diff(p.y), np.diff(p.x)))
        assert np.abs(_wrap(tang - np.degrees(p.yaw[1:]))).max() < 1.0
        # right-hand traffic: the inbound lane on the right of the arm's axis, seen driving in
        inward = np.array([-math.cos(p.yaw[0]), -math.sin(p.yaw[0])])  # from the centre outwards along the arm
        x0, y0, _ = p.at(np.array([0.0]))
        assert inward[0] * y0[0] - inward[1] * x0[0] > 0  # left of the outward axis = right of the driver coming in
    assert len(seen) == 12  # 4 arms x through, left, right
    # a left turn goes to the arm clockwise next to it (counterclockwise numbering: arm - 1), a right to arm + 1
    assert [arm_of_route(3, r) for r in (THROUGH, LEFT, RIGHT)] == [1, 2, 4]
    assert [arm_of_route(1, r) for r in (THROUGH, LEFT, RIGHT)] == [3, 4, 2]


def test_routes_in_the_scenario_s_shares_no_collisions_red_is_obeyed_turns_are_slow():
    sc = get("junction")
    jn = sc.junction
    tr = JunctionTraffic(sc, seed=3)
    geo = tr.geo
    route_of: dict[int, int] = {}
    crossings = []
    prev_front = {}
    closest = np.inf
    arc_excess = 0.0
    while tr.t < 300:
        tr.step()
        v = tr.veh
        for i, k in zip(v.id.tolist(), v.path.tolist()):
            route_of.setdefault(i, k)
        x, y, _ = tr.place(v)
        if len(v) > 1:
            D = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
            np.fill_diagonal(D, np.inf)
            closest = min(closest, float(D.min()))
        front = v.s + 0.5 * v.length
        for i, k, f, sp in zip(v.id.tolist(), v.path.tolist(), front.tolist(), v.v.tolist()):
            stop = geo.paths[k].stop_s
            if prev_front.get(i, -1.0) < stop <= f:
                crossings.append((tr.t, geo.paths[k].frm))
            prev_front[i] = f
        for k, s_, sp in zip(v.path.tolist(), v.s.tolist(), v.v.tolist()):
            a0, a1, r = geo.paths[k].arc
            if a0 <= s_ <= a1:
                arc_excess = max(arc_excess, sp - math.sqrt(jn.lateral_acc * r))
    # the routes in the scenario's shares (binomial, 4 sigma)
    for a in range(1, 5):
        mine = [geo.paths[k].route for k in route_of.values() if geo.paths[k].frm == a]
        n = len(mine)
        assert n > 0.8 * jn.demand_vph[a - 1] * (300 + sc.warmup_s) / 3600
        for r, share in enumerate(jn.turn_shares[a - 1]):
            got = mine.count(r) / n
            assert abs(got - share) < 4 * math.sqrt(share * (1 - share) / n) + 0.01, (a, ROUTE_NAMES[r], got, share)
    assert closest > 2.8  # no two vehicles ever on top of each other (neighbouring lanes are 3.3 m apart)
    assert arc_excess < 0.3  # m/s over the arc's speed
    # a stop line is crossed only at green, or in the amber time after it (a driver too close to stop)
    amber_s = (sc.v0_car_kmh / 3.6 * 1.2) / (2 * AMBER_DECEL) + 1.0
    for t, a in crossings:
        assert jn.green(a, t) or jn.green(a, t - amber_s), (t, a)
    assert len(crossings) > 0.7 * sum(jn.demand_vph) * 300 / 3600


@pytest.fixture(scope="module")
def junction_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("junction") / "junction.mcap"
    simulate(out, SimConfig(scenario="junction", duration_s=40.0, seed=11, fps=10.0, width=640, height=360), progress=False)
    return out


def test_truth_says_each_vehicle_s_route_and_heading(junction_log):
    frames = [truth.TruthFrame.decode(m.data) for m in read_all(junction_log, topics={topics.TRUTH})]
    ch = {c.topic: c for c in LogReader(junction_log).channels.values()}
    assert b'"from_arm"' in ch[topics.TRUTH].schema_data and b'"yaw_deg"' in ch[topics.TRUTH].schema_data
    coming = going = 0
    routes = set()
    for tf in frames:
        tr = tf.traffic()
        assert (tr.from_arm >= 1).all() and (tr.to_arm >= 1).all() and (tr.from_arm != tr.to_arm).all()
        routes |= set(zip(tr.from_arm.tolist(), tr.to_arm.tolist()))
        r = np.hypot(tr.x_m, tr.y_m)
        far = r > 25.0  # on an arm, out of the box: driving in on its from-arm or out on its to-arm
        bearing = np.degrees(np.arctan2(tr.y_m, tr.x_m))
        inward = np.cos(np.radians(tr.yaw_deg - (bearing + 180.0)))
        assert (np.abs(inward[far]) > 0.95).all()  # along the arm (a lane 5.45 m off its axis: 12.6 deg at 25 m), one way or the other
        cin, cout = far & (inward > 0), far & (inward < 0)
        assert (np.abs(_wrap(bearing[cin] - 90.0 * (tr.from_arm[cin] - 1))) < 15).all()
        assert (np.abs(_wrap(bearing[cout] - 90.0 * (tr.to_arm[cout] - 1))) < 15).all()
        coming += int(cin.sum())
        going += int(cout.sum())
    assert coming > 1500 and going > 500  # samples (vehicles leave at speed, they queue coming in)
    assert len(routes) >= 8  # most of the 12 movements in 40 s
    # the motorway's logs keep their schema: no junction columns
    assert b"from_arm" not in truth.schema_bytes(parked=True) and b"from_arm" not in truth.SCHEMA_BYTES


def test_a_short_junction_flight_through_run_and_eval(junction_log, tmp_path):
    """harpy run finds the crossroads' four arms; harpy eval's junction section scores it against the truth."""
    from harpy.evaluate import evaluate, render
    from harpy.pipeline import RunConfig, run

    import dataclasses

    from harpy.operators import junction

    out = tmp_path / "run"
    # gates at 20 m: a 40 s flight at 640x360 sees the cross street's vehicles for about 10 m before 30 m
    run(junction_log, out, dataclasses.replace(RunConfig(), junction=junction.Config(gate_m=20.0)), progress=False)
    res = evaluate(out, junction_log)
    jn = res["junction"]
    print(render(res))
    assert jn["found"] and sorted(jn["arms"].values()) == [1, 2, 3, 4]  # four arms, each a true one
    assert jn["truth_routes_agree_pct"] == 100.0  # the truth's from/to arms are where its vehicles crossed
    e, o = jn["entered"], jn["left"]
    assert e["truth"] >= 15 and o["truth"] >= 15
    # tolerances of today's chain (README, the junction's figures: 21 of 22 in, 14 of 15 out, each arm
    # within 1, turning matrix error 36.4%; one road axis gave 18 of 22 and 12 of 15): per arm within
    # 2 vehicles, in all within 15%, the turning matrix within 55%
    for k, a in jn["per_arm"].items():
        assert abs(a["entered"][1] - a["entered"][0]) <= 2 and abs(a["left"][1] - a["left"][0]) <= 2, (k, a)
    assert e["abs_error_pct"] <= 15.0 and o["abs_error_pct"] <= 15.0
    assert jn["turns"]["matrix_error_pct"] <= 55.0
    sp = jn["speed"]
    assert sp["box"]["samples"] > 50 and sp["outside"]["samples"] > 200
    assert sp["outside"]["accuracy_pct"] >= 90.0 and sp["box"]["accuracy_pct"] >= 80.0


def test_same_seed_same_traffic_other_seed_other_traffic():
    def state(seed):
        tr = JunctionTraffic(get("junction"), seed=seed)
        tr.warm_up()
        while tr.t < 20:
            tr.step()
        return np.concatenate([tr.veh.id, tr.veh.path, tr.veh.s, tr.veh.v])
    a, b, c = state(5), state(5), state(6)
    assert np.array_equal(a, b) and (len(a) != len(c) or not np.array_equal(a, c))
