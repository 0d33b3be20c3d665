"""`python -m bench.trackers`: Harpy's row on a small recording, with its CPU time beside the wall time."""

import json

from bench import trackers


def test_harpy_row_has_cpu_and_wall_speed(occlusion_short, capsys):
    assert trackers.main(["--log", str(occlusion_short), "--only", "harpy", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)["results"]["harpy"]
    assert r["cpu_s"] > 0 and r["wall_s"] > 0
    frames = r["fps"] * r["wall_s"]
    assert abs(r["cpu_fps"] * r["cpu_s"] - frames) < 1e-6 * frames
    assert 0 <= r["idf1"] <= 100 and r["id_switches"] >= 0
    assert trackers.main(["--log", str(occlusion_short), "--only", "harpy"]) == 0
    head = capsys.readouterr().out.split("\n")[1]
    assert "frames per CPU-second" in head and "frames/s (wall)" in head


def test_the_speed_figures_are_frames_over_seconds():
    assert trackers._speed(300, 2.0, 0.5) == {"fps": 150.0, "cpu_fps": 600.0, "wall_s": 2.0, "cpu_s": 0.5}
