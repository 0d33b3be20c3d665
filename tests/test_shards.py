"""``harpy run --shards`` (harpy/shards.py): one flight in time shards on the batch's Dask cluster,
joined at the seams. A 30 s 640x360 flight with 10 s Edie windows in 2 shards (the seam at 20 s)
against the sequential run: the same files and columns, one id for a vehicle across the seam,
the same counts, windows within 0.5%; the same bytes on 1 or 2 workers; bad values in one line."""

from __future__ import annotations

import json

import polars as pl
import pytest

pytest.importorskip("distributed", reason="harpy run --shards needs the batch extra (pip install -e '.[test]' has it)")

from harpy import shards  # noqa: E402
from harpy.cli import main  # noqa: E402

SEAM_S = 20.0


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """The log, its sequential run and its run in 2 shards on 2 workers."""
    from harpy.sim.simulate import SimConfig, simulate

    d = tmp_path_factory.mktemp("shards")
    log = d / "flight.mcap"
    simulate(log, SimConfig(scenario="highway", duration_s=30.0, seed=5, fps=10.0, width=640, height=360), progress=False)
    cfg = d / "w10.toml"
    cfg.write_text("[run]\nwindow_s = 10.0\n")
    assert main(["run", str(log), "-o", str(d / "seq"), "--config", str(cfg)]) == 0
    assert main(["run", str(log), "-o", str(d / "sh"), "--config", str(cfg), "--shards", "2", "--workers", "2"]) == 0
    return d, log, cfg


def test_the_files_and_columns_of_a_plain_run(flight):
    d, _, _ = flight
    seq, sh = d / "seq", d / "sh"
    assert sorted(p.name for p in seq.iterdir()) == sorted(p.name for p in sh.iterdir())
    for p in seq.glob("*.parquet"):
        a, b = pl.read_parquet(p), pl.read_parquet(sh / p.name)
        assert a.schema == b.schema, p.name
    rec = json.loads((sh / "run.json").read_text())
    assert rec["status"] == "ok" and rec["shards"]["count"] == 2 and rec["shards"]["seams_s"] == [SEAM_S]
    assert rec["shards"]["warmup_s"] == 10.0 and rec["shards"]["joined_at_seams"][0] > 0
    assert rec["frames"] == json.loads((seq / "run.json").read_text())["frames"]
    assert rec["road_frame"] == json.loads((seq / "run.json").read_text())["road_frame"]  # the flight's first frame's
    assert not (d / "sh.partial").exists()
    # frames renumbered to the flight's index
    assert pl.read_parquet(sh / "frames.parquet")["frame"].to_list() == pl.read_parquet(seq / "frames.parquet")["frame"].to_list()


def test_a_vehicle_crossing_the_seam_keeps_one_id(flight):
    """Every sequential track seen on both sides of the seam is one sharded track there too (its rows
    matched by frame and ground position), and no sharded track holds two sequential ones."""
    d, log, _ = flight
    seq, sh = pl.read_parquet(d / "seq" / "tracks.parquet"), pl.read_parquet(d / "sh" / "tracks.parquet")
    t0 = json.loads((d / "seq" / "run.json").read_text())["first_frame_ns"]
    seam_ns = t0 + int(SEAM_S * 1e9)
    near = seq.join(sh, on="t_ns", suffix="_b").filter(
        ((pl.col("x_m") - pl.col("x_m_b")) ** 2 + (pl.col("y_m") - pl.col("y_m_b")) ** 2) < 0.5 ** 2)
    spans = seq.group_by("track_id").agg((pl.col("t_ns") < seam_ns).any().alias("before"),
                                         (pl.col("t_ns") >= seam_ns).any().alias("after"))
    crossing = spans.filter(pl.col("before") & pl.col("after"))["track_id"].to_list()
    assert len(crossing) >= 3  # the test means something: vehicles are in view at the seam
    ids = near.filter(pl.col("track_id").is_in(crossing)).group_by("track_id").agg(pl.col("track_id_b").unique())
    assert len(ids) == len(crossing)
    for row in ids.iter_rows(named=True):
        assert len(row["track_id_b"]) == 1, f"sequential track {row['track_id']} became {row['track_id_b']}"
    assert near.group_by("track_id_b").agg(pl.col("track_id").n_unique().alias("n"))["n"].max() == 1


def test_counts_windows_and_fd_agree_with_the_sequential_run(flight):
    d, _, _ = flight
    figs = shards.figures(d / "seq", d / "sh")
    for k in ("crossings pass", "crossings inflow", "crossings outflow", "vehicles counted", "windows"):
        a, b = figs[k]
        assert a > 0 and a == b, k
    for k in ("window density veh/km", "window flow veh/h"):
        a, b = figs[k]
        assert b == pytest.approx(a, rel=0.005), k
    seq_rec, sh_rec = (json.loads((d / r / "run.json").read_text()) for r in ("seq", "sh"))
    assert sh_rec["tracks_left_out"] == seq_rec["tracks_left_out"]
    assert sh_rec["road"]["angle_deg"] == seq_rec["road"]["angle_deg"]
    assert sh_rec["x_range_m"] == seq_rec["x_range_m"]


def test_the_same_bytes_on_one_worker(flight):
    """Deterministic: the same log, configuration and shards give the same bytes, whatever the workers."""
    d, log, cfg = flight
    assert main(["run", str(log), "-o", str(d / "sh1"), "--config", str(cfg), "--shards", "2", "--workers", "1"]) == 0
    names = sorted(p.name for p in (d / "sh").iterdir())
    assert names == sorted(p.name for p in (d / "sh1").iterdir())
    for name in names:
        assert (d / "sh" / name).read_bytes() == (d / "sh1" / name).read_bytes(), name


@pytest.mark.parametrize("args, code, says", [
    (["--shards", "0"], 2, "--shards = 0"),
    (["--shards", "2", "--warmup-s", "-1"], 2, "--warmup-s = -1"),
    (["--shards", "2", "--start", "5"], 2, "--shards with --start"),
    (["--workers", "2"], 2, "--workers without --shards"),
    (["--shards", "9"], 1, "hold 3 Edie window(s)"),
])
def test_a_bad_value_is_one_line(flight, tmp_path, capsys, args, code, says):
    d, log, cfg = flight
    assert main(["run", str(log), "-o", str(tmp_path / "o"), "--config", str(cfg), *args]) == code
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


def test_seams_lie_on_the_window_grid():
    assert shards.seams(600.0, 2, 30.0) == [300.0]
    assert shards.seams(599.9, 4, 30.0) == [150.0, 300.0, 450.0]
    assert shards.seams(45.0, 1, 30.0) == []
    with pytest.raises(Exception, match="--shards 3"):
        shards.seams(45.0, 3, 30.0)


def test_renumbering_joins_and_orders_by_first_sample():
    # shard 0: tracks 1 (first at 10) and 2 (at 5); shard 1: 7 new (at 30), 8 continues 1
    assert shards.renumber([{1: 10, 2: 5}, {7: 30, 8: 31}], [{8: 1}]) == [{1: 2, 2: 1}, {7: 3, 8: 2}]
    # a chain across two seams keeps the first piece's number
    assert shards.renumber([{4: 0}, {5: 20}, {6: 40}], [{5: 4}, {6: 5}]) == [{4: 1}, {5: 1}, {6: 1}]


def test_vehicles_folded_from_tracks_are_the_track_outputs_vehicles(flight):
    """The fold that makes a sharded run's vehicles.parquet, on the sequential run's tracks, gives the
    sequential run's own vehicles.parquet: the same rows in the same order (floats to 1e-9)."""
    import numpy as np

    from harpy.schemas import geo

    d, _, _ = flight
    seq = d / "seq"
    g = json.loads((seq / "run.json").read_text())["geo"]
    anchor = geo.Anchor(lat_deg=g["anchor"]["lat_deg"], lon_deg=g["anchor"]["lon_deg"], bearing_deg=g["bearing_deg"])
    want = pl.read_parquet(seq / "vehicles.parquet")
    cols = [c for c in want.columns if c not in shards._derived(want.columns)]
    # a vehicle's row is written once it is unseen for the longer of 5 s and the tracker's reid_s
    wait = max(5.0, json.loads((seq / "run.json").read_text())["config"]["kalman"]["reid_s"])
    got = shards.vehicles_from_tracks(pl.read_parquet(seq / "tracks.parquet"),
                                      pl.read_parquet(seq / "frames.parquet")["t_ns"].to_numpy(), wait, anchor, cols)
    want = want.select(cols)
    assert got.schema == want.schema and got["track_id"].to_list() == want["track_id"].to_list()
    for c in cols:
        if got[c].dtype.is_float():
            assert np.allclose(got[c].fill_null(np.nan).to_numpy(), want[c].fill_null(np.nan).to_numpy(), rtol=1e-9,
                               equal_nan=True), c
        else:
            assert got[c].equals(want[c]), c
