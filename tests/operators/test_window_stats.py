"""Edie's generalised definitions, driven directly with hand-written trajectories."""

from harpy.streams import state as state_codec  # snapshots are plain data: no pickle

import numpy as np
import pytest

from harpy.operators.window_stats import EdieConfig as Config
from harpy.schemas.messages import TableRows, VehicleSamples

S = 1_000_000_000


def samples(tracks, t_end_s, dt_s=0.1):
    """tracks: id -> (x0 at t=0, speed m/s, direction, lane, t_from_s, t_to_s). One VehicleSamples per tick."""
    out = []
    for k in range(int(round(t_end_s / dt_s)) + 1):
        t = k * dt_s
        ids, xs, ds, ls = [], [], [], []
        for vid, (x0, v, d, lane, ta, tb) in sorted(tracks.items()):
            if ta <= t + 1e-9 <= tb + 1e-9:
                ids.append(vid); xs.append(x0 + d * v * t); ds.append(d); ls.append(lane)
        out.append(VehicleSamples(t_ns=int(round(t * S)), id=ids, x_m=xs, direction=ds, lane=ls))
    return out


def run(cfg, items, split_at=None):
    logic = cfg.build(None)
    rows = []
    for i, it in enumerate(items):
        if split_at is not None and i == split_at:
            logic = cfg.build(state_codec.loads(state_codec.dumps(logic.snapshot())))
        rows += logic.on_item(it)
    rows += logic.on_eof()
    return rows


def table(rows):
    import polars as pl

    return pl.concat([pl.DataFrame(r.columns) for r in rows if isinstance(r, TableRows)])


def test_one_vehicle_through_one_window_is_exact():
    cfg = Config(x_range_m=(0.0, 100.0), window_s=10.0, origin_ns=0)
    w = table(run(cfg, samples({1: (-10.0, 20.0, 1, 1, 0, 12)}, 12.0)))
    first = w.filter((w["t0_ns"] == 0) & (w["lane"] == 1)).row(0, named=True)
    assert first["distance_veh_m"] == pytest.approx(100.0)
    assert first["time_veh_s"] == pytest.approx(5.0)
    assert first["flow_vph"] == pytest.approx(360.0)       # 100 m / (100 m x 10 s) -> 1/10 veh/s
    assert first["density_vpkm"] == pytest.approx(5.0)     # 5 s / (100 m x 10 s) -> 0.005 veh/m
    assert first["speed_kmh"] == pytest.approx(72.0)
    assert first["vehicles"] == 1 and first["complete"]


def test_segments_are_split_at_window_and_cell_borders():
    cfg = Config(x_range_m=(0.0, 100.0), cell_m=50.0, window_s=2.0, origin_ns=0)
    # 25 m/s from x=0: reaches x=50 at t=2 s (the window border) and x=100 at t=4 s
    w = table(run(cfg, samples({7: (0.0, 25.0, 1, 2, 0, 5)}, 5.0, dt_s=0.3)))
    lane = w.filter(w["lane"] == 2).sort("t0_ns", "x0_m")
    got = {(r["t0_ns"] // S, r["x0_m"]): (round(r["distance_veh_m"], 6), round(r["time_veh_s"], 6))
           for r in lane.iter_rows(named=True) if r["time_veh_s"] > 0}
    assert got == {(0, 0.0): (50.0, 2.0), (2, 50.0): (50.0, 2.0)}


def test_lane_rows_add_up_to_the_direction_row():
    cfg = Config(x_range_m=(0.0, 100.0), window_s=10.0, origin_ns=0)
    w = table(run(cfg, samples({1: (0.0, 10.0, 1, 1, 0, 12), 2: (20.0, 5.0, 1, 2, 0, 12), 3: (100.0, 10.0, -1, 1, 0, 12)}, 12.0)))
    first = w.filter(w["t0_ns"] == 0)
    lanes = first.filter((first["direction"] == 1) & (first["lane"] > 0))
    total = first.filter((first["direction"] == 1) & (first["lane"] == 0)).row(0, named=True)
    assert total["density_vpkm"] == pytest.approx(lanes["density_vpkm"].sum())
    assert total["flow_vph"] == pytest.approx(lanes["flow_vph"].sum())
    assert total["vehicles"] == 2
    west = first.filter((first["direction"] == -1) & (first["lane"] == 0)).row(0, named=True)
    assert west["speed_kmh"] == pytest.approx(36.0)


def test_gaps_longer_than_max_gap_are_not_bridged():
    cfg = Config(x_range_m=(0.0, 1000.0), window_s=100.0, origin_ns=0, max_gap_s=1.0)
    items = samples({1: (0.0, 10.0, 1, 1, 0, 20)}, 20.0, dt_s=0.5)
    items = [it for it in items if not (5 * S < it.t_ns < 8 * S)]  # the vehicle is lost for 3 s
    w = table(run(cfg, items))
    r = w.filter(w["lane"] == 1).row(0, named=True)
    assert r["time_veh_s"] == pytest.approx(20.0 - 3.0)
    assert r["distance_veh_m"] == pytest.approx(170.0)


def test_empty_windows_are_reported_with_zero_flow():
    cfg = Config(x_range_m=(0.0, 100.0), window_s=5.0, origin_ns=0)
    items = samples({1: (0.0, 50.0, 1, 1, 0, 2)}, 2.0) + [VehicleSamples(t_ns=k * S, id=[], x_m=[], direction=[], lane=[])
                                                          for k in range(3, 21)]
    w = table(run(cfg, items))
    w = w.filter(w["lane"] == 1)
    assert len(w) == 4 and w["flow_vph"][1:].to_list() == [0.0, 0.0, 0.0]
    assert np.isnan(w["speed_kmh"][1])


@pytest.mark.parametrize("split_at", [1, 37, 61, 119])
def test_snapshot_and_resume_equals_an_uninterrupted_run(split_at):
    cfg = Config(x_range_m=(-50.0, 150.0), cell_m=40.0, window_s=3.0, origin_ns=0)
    tracks = {i: (-60.0 + 7 * i, 8.0 + i, 1 if i % 2 else -1, 1 + i % 3, 0.3 * i, 9.0 + i % 4) for i in range(1, 12)}
    items = samples(tracks, 12.0)
    assert run(cfg, items) == run(cfg, items, split_at=split_at)


def test_bad_config():
    with pytest.raises(ValueError, match="increasing"):
        Config(x_range_m=(10.0, 0.0))


@pytest.mark.parametrize("kw, needle", [
    (dict(x_range_m=(0.0, 100.0), window_s=1e-9), "window_s = 1e-09"),
    (dict(x_range_m=(0.0, 100.0), window_s=float("nan")), "window_s = nan"),
    (dict(x_range_m=(0.0, 100.0), cell_m=0.001), "cell_m = 0.001"),
    (dict(x_range_m=(0.0, 10_000.0), cell_m=1.0), "cell_m = 1.0: 10000 m of road would be 10000 cells"),
    (dict(x_range_m=(100.0, 0.0)), "x_range_m = [100.0, 0.0]: not increasing"),
    (dict(x_range_m=(-1e6, 1e6)), "x_range_m = [-1000000.0, 1000000.0]"),
    (dict(x_range_m=(0.0, float("inf"))), "x_range_m = [0.0, inf]"),
    (dict(x_range_m=(0.0, 100.0), max_gap_s=-1.0), "max_gap_s = -1.0"),
])
def test_the_step_config_bounds_windows_and_cells(kw, needle):
    from harpy.operators.window_stats import Config as StepConfig
    from harpy.streams.errors import BadInput

    with pytest.raises(BadInput) as e:
        StepConfig(**kw)
    assert str(e.value).startswith(needle) and "\n" not in str(e.value), str(e.value)


def test_a_jump_of_the_log_time_is_an_error_not_a_billion_empty_windows():
    from harpy.streams.errors import BadInput

    logic = Config(x_range_m=(0.0, 100.0), window_s=1.0, origin_ns=0).build(None)
    one = dict(id=np.array([1]), direction=np.array([1], np.int8), lane=np.array([0], np.int8))
    logic.on_item(VehicleSamples(t_ns=0, x_m=np.array([10.0]), **one))
    with pytest.raises(BadInput, match="samples jump .* ahead"):
        logic.on_item(VehicleSamples(t_ns=10**18, x_m=np.array([20.0]), **one))


def _jittered(x_of_t, d, t_end_s, sigma_m, seed, dt_s=0.1):
    """One vehicle (id 1, lane 1) at x_of_t(t) plus Gaussian measurement noise of sigma_m."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(round(t_end_s / dt_s)) + 1):
        t = k * dt_s
        out.append(VehicleSamples(t_ns=int(round(t * S)), id=[1], x_m=[x_of_t(t) + rng.normal(0, sigma_m)],
                                  direction=[d], lane=[1]))
    return out


@pytest.mark.parametrize("d", [1, -1])
def test_a_standing_vehicles_jitter_is_not_travel(d):
    # a queued car measured at 10 Hz with 0.3 m of noise: |dx| summed would be ~34 m a second of travel
    # (flow ~1,200 veh/h in a 100 m window); Edie's distance is what it drove, about nothing
    cfg = Config(x_range_m=(0.0, 100.0), window_s=10.0, origin_ns=0)
    w = table(run(cfg, _jittered(lambda t: 50.0, d, 10.0, 0.3, seed=3)))
    row = w.filter((w["t0_ns"] == 0) & (w["lane"] == 1)).row(0, named=True)
    assert row["time_veh_s"] == pytest.approx(10.0, abs=0.11)
    assert row["distance_veh_m"] < 1.5        # at most a few sigma of net displacement, not ~340 m
    assert row["speed_kmh"] < 0.6 and row["flow_vph"] < 6


def test_a_crawling_vehicles_distance_is_its_travel_not_its_noise():
    # 1 m/s for 10 s under 0.3 m of noise: 10 m travelled (|dx| summed gave about 35 m)
    cfg = Config(x_range_m=(0.0, 100.0), window_s=10.0, origin_ns=0)
    w = table(run(cfg, _jittered(lambda t: 40.0 - t, -1, 10.0, 0.3, seed=4)))
    row = w.filter((w["t0_ns"] == 0) & (w["lane"] == 1)).row(0, named=True)
    assert row["distance_veh_m"] == pytest.approx(10.0, abs=1.5)
