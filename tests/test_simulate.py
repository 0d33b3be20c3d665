"""The simulator: deterministic bytes, consistent truth, realistic telemetry, a jam that comes and goes."""

import hashlib

import numpy as np
import polars as pl
import pytest

from harpy.cameras import CAMERAS
from harpy.info import summarize
from harpy.sim.scenario import SCENARIOS, get
from harpy.sim.simulate import SimConfig, simulate
from harpy.sim.traffic import Traffic
from harpy.truthwin import truth_windows
from schemas import foxglove, mavlink, topics, truth
from streams.errors import BadInput
from streams.reader import read_all

INPUT_TOPICS = {topics.VIDEO, topics.CALIBRATION, topics.TRUTH} | {
    topics.mavlink_topic(n) for n in ("GLOBAL_POSITION_INT", "ATTITUDE", "CAMERA_INFORMATION",
                                      "GIMBAL_DEVICE_ATTITUDE_STATUS", "HEARTBEAT", "SYSTEM_TIME")}


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_same_arguments_same_bytes_other_seed_other_bytes(tmp_path, small_log):
    cfg = SimConfig(scenario="highway", duration_s=6.0, seed=5, fps=10.0, width=320, height=180)
    simulate(tmp_path / "again.mcap", cfg, progress=False)
    assert _sha(small_log) == _sha(tmp_path / "again.mcap")
    other = tmp_path / "other.mcap"
    simulate(other, SimConfig(**{**cfg.__dict__, "seed": 6}), progress=False)
    assert _sha(other) != _sha(small_log)


def test_info_shows_topics_counts_altitude_and_camera(small_log):
    info = summarize(str(small_log))
    assert info["complete"] and info["damage"] is None
    counts = {t["topic"]: t["messages"] for t in info["topics"]}
    assert set(counts) == INPUT_TOPICS
    assert counts[topics.VIDEO] == counts[topics.TRUTH] == 60
    assert all(t["status"] == "ok" for t in info["topics"])
    rates = {t["topic"]: t["rate_hz"] for t in info["topics"]}
    assert rates[topics.mavlink_topic("GLOBAL_POSITION_INT")] == pytest.approx(10.0)
    assert info["video"]["width"] == 320 and info["video"]["b_frames"] is False
    assert info["video"]["fps"] == pytest.approx(10.0)
    assert 140 < info["altitude_m"]["min"] < info["altitude_m"]["max"] < 160
    cam = info["camera"]["camera_information"]
    assert cam["focal_length_mm"] == pytest.approx(CAMERAS["dji-mavic-3e"].focal_mm, rel=1e-6)
    assert 200 < info["ground"]["footprint_m"][0] < 230  # the paper: ~130 m at 150 m; a 4/3 sensor sees more


def test_calibration_matches_the_camera_table(small_log):
    cal = foxglove.Calibration.decode(read_all(small_log, topics={topics.CALIBRATION})[0].data)
    fx, fy, cx, cy = CAMERAS["dji-mavic-3e"].intrinsics(320, 180)
    assert (cal.width, cal.height) == (320, 180)
    assert cal.fx == pytest.approx(fx) and cal.cy == pytest.approx(cy)


def test_truth_is_consistent(small_log):
    frames = [truth.TruthFrame.decode(m.data) for m in read_all(small_log, topics={topics.TRUTH})]
    videos = [m.log_time for m in read_all(small_log, topics={topics.VIDEO})]
    assert [f.t_ns for f in frames] == videos  # one truth message per frame, same stamp
    for f in frames:
        assert np.all((f.visible >= 0) & (f.visible <= 1))
        assert np.all(f.box_px[:, 0] <= f.box_px[:, 2]) and np.all(f.box_px[:, 2] <= 320)
        assert np.all(np.isin(f.direction, [-1, 1])) and np.all((f.lane >= 1) & (f.lane <= 3))
        seen = f.visible > 0
        # a visible vehicle's box is about its length over the GSD (0.66 m/px at 320 px)
        long_side = np.maximum(f.box_px[seen, 2] - f.box_px[seen, 0], f.box_px[seen, 3] - f.box_px[seen, 1])
        full = f.visible[seen] == 1
        assert np.all(np.abs(long_side[full] * 0.66 - f.length_m[seen][full]) < 0.3 * f.length_m[seen][full] + 1.5)
    # speed agrees with the motion of the ground position
    a, b = frames[10], frames[11]
    common, ia, ib = np.intersect1d(a.id, b.id, return_indices=True)
    dx = np.abs(b.x_m[ib] - a.x_m[ia]) / ((b.t_ns - a.t_ns) / 1e9)
    assert np.allclose(dx, 0.5 * (a.speed_mps[ia] + b.speed_mps[ib]), atol=0.3)


def test_telemetry_is_realistic(small_log):
    gpi = [mavlink.decode(m.data) for m in read_all(small_log, topics={topics.mavlink_topic("GLOBAL_POSITION_INT")})]
    alt = np.array([g["relative_alt"] for g in gpi]) / 1000
    assert 0.05 < np.std(np.diff(alt)) < 1.0  # barometer noise, no jumps
    assert abs(gpi[0]["lat"] / 1e7 - 35.148) < 0.001
    gim = [mavlink.decode(m.data) for m in read_all(small_log, topics={topics.mavlink_topic("GIMBAL_DEVICE_ATTITUDE_STATUS")})]
    w, x, y, z = gim[0]["q"]
    pitch = np.degrees(np.arcsin(2 * (w * y - z * x)))
    assert pitch == pytest.approx(-90.0, abs=1.0)  # nadir, with a little wobble


def test_scenarios_exist_and_bad_arguments_are_refused():
    assert {"highway", "low-altitude", "high-altitude", "occlusion"} <= set(SCENARIOS)
    with pytest.raises(ValueError, match="unknown scenario 'moon'"):
        get("moon")
    for bad, msg in ((dict(duration_s=0), "--duration"), (dict(fps=0.5), "--fps"), (dict(width=321), "--resolution"),
                     (dict(altitude_m=5.0), "--altitude")):
        with pytest.raises(BadInput, match=msg):
            SimConfig(**bad).check()


def test_traffic_model_is_physical():
    tr = Traffic(get("highway"), seed=3)
    tr.warm_up()
    changes = 0
    min_gap = np.inf
    while tr.t < 80:
        lanes = tr.veh.lane.copy(), tr.veh.id.copy()
        tr.step()
        v = tr.veh
        assert np.all(v.v >= 0)
        common, ia, ib = np.intersect1d(lanes[1], v.id, return_indices=True)
        changes += int(np.sum(lanes[0][ia] != v.lane[ib]))
        for d in (1, -1):
            for ln in (1, 2, 3):
                m = (v.dirn == d) & (np.round(v.y) == ln) & (np.abs(v.y - ln) < 0.05)
                s, L = v.s[m], v.length[m]
                o = np.argsort(s)
                if len(s) > 1:
                    min_gap = min(min_gap, np.min(np.diff(s[o]) - 0.5 * (L[o][1:] + L[o][:-1])))
    assert changes > 20  # lane changes happen (merging at the incident, overtaking)
    assert min_gap > -1.0  # no vehicle drives through another (lane changes may cut in tight)


def test_default_scenario_truth_has_free_flow_and_congested_windows(highway, tmp_path):
    """Edie's definitions over 30 s windows of the default recording's truth show both regimes."""
    w = truth_windows(highway, tmp_path)
    lanes = w.filter((pl.col("lane") > 0) & pl.col("complete"))
    free = lanes.filter((pl.col("speed_kmh") > 80) & (pl.col("density_vpkm") < 20))
    jam = lanes.filter((pl.col("speed_kmh") < 30) & (pl.col("density_vpkm") > 40))
    print("\nfree-flow windows (density veh/km, speed km/h):",
          [(round(r["density_vpkm"], 1), round(r["speed_kmh"], 1)) for r in free.iter_rows(named=True)])
    print("congested windows (density veh/km, speed km/h):",
          [(round(r["density_vpkm"], 1), round(r["speed_kmh"], 1)) for r in jam.iter_rows(named=True)])
    assert len(free) >= 3 and len(jam) >= 3
    # the same direction crosses both regimes in one recording
    east = w.filter((pl.col("direction") == 1) & (pl.col("lane") == 0)).sort("t0_ns")["speed_kmh"].to_list()
    print("eastbound speed per window (km/h):", [round(v, 1) for v in east])
    assert east[0] > 60 and min(east) < 25 and east[-1] > 80
