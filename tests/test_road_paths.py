"""The road learned from real pipeline runs: a diagonal road, and clutter beside an urban street.

Small simulated flights through `harpy simulate`, `harpy run` and `harpy eval`: the learned axis,
lanes and stretch in run.json, and the figures of a road at 35 degrees against the same flight
along the image's x axis (issue 11: a diagonal road gives the aligned road's figures).
"""

import json

import pytest

from harpy.sim.simulate import SimConfig, simulate

from .test_paths import figures, harpy


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """Runs of one highway flight (25 s, 640x360, 10 fps) filmed along the road and at 35 degrees."""
    d = tmp_path_factory.mktemp("road")
    (d / "run.toml").write_text("[run]\nfd = false\n")
    out = {}
    for angle in (0.0, 35.0):
        log = d / f"a{angle:.0f}.mcap"
        simulate(log, SimConfig(scenario="highway", duration_s=25.0, seed=4, fps=10.0, width=640, height=360,
                                road_angle_deg=angle), progress=False)
        harpy("run", log, "-o", d / f"r{angle:.0f}", "--config", d / "run.toml")
        out[angle] = (json.loads((d / f"r{angle:.0f}" / "run.json").read_text()), figures(d / f"r{angle:.0f}", log))
    return out


def test_the_road_axis_and_lanes_are_learned_at_any_angle(pair):
    for angle, (rec, _) in pair.items():
        road = rec["road"]
        assert road["learned"] and road["angle_source"] == "inferred"
        assert road["angle_deg"] == pytest.approx(angle, abs=2.0)  # the drone's yaw drifts a little
        assert len(road["lanes"]["+1"]) == len(road["lanes"]["-1"]) == 3
        assert rec["x_range_m"] == road["x_range_m"] and rec["x_range_m"][1] - rec["x_range_m"][0] > 50
        # the detector and the tracker worked in the frame turned to the road, measured on the first frame
        assert rec["road_frame"]["source"] == "measured"
        assert rec["road_frame"]["turn_deg"] == (pytest.approx(-angle, abs=2.0) if angle else 0.0)


def test_a_diagonal_road_gives_the_figures_of_an_aligned_one(pair):
    (_, a), (_, b) = pair[0.0], pair[35.0]
    assert b["speed"]["accuracy_pct"] == pytest.approx(a["speed"]["accuracy_pct"], abs=1.5)
    # a short flight: the two differ by chance by a few points; before the tracker's axis test the
    # diagonal one lost 10 points of IDF1 (cars beside trucks merged), which this catches
    assert b["tracking"]["idf1"] >= a["tracking"]["idf1"] - 3.0
    for fig in (a, b):
        assert fig["counts"]["error_pct"] <= 6.0 and fig["statistics"]["not_road_pct"] <= 5.0
