import numpy as np
import pytest

from operators.gsd_speed import Config, dir_class
from operators.telemetry import gsd_m_per_px
from schemas.messages import Tracks

from .helpers import ctx

GSD_CASES = [
    # altitude m, focal mm, sensor w x h mm, image w x h px, expected m/px
    (150.0, 12.29, 17.3, 9.73, 1920, 1080, 150 * 17.3 / (12.29 * 1920)),
    (100.0, 8.8, 13.2, 8.8, 4096, 2160, 100 * 8.8 / (8.8 * 2160)),   # height is the worse axis here
    (50.0, 4.5, 6.17, 4.55, 4000, 3000, 50 * 6.17 / (4.5 * 4000)),
]


@pytest.mark.parametrize("alt,f,sw,sh,w,h,expected", GSD_CASES)
def test_paper_gsd_takes_the_worse_axis(alt, f, sw, sh, w, h, expected):
    assert gsd_m_per_px(alt, f, sw, sh, w, h) == pytest.approx(expected)


def tracks(t_s, ids, xs, ys, vx=0.0):
    n = len(ids)
    return Tracks(ctx=ctx(t_s), id=ids, x_m=xs, y_m=ys, vx_mps=np.full(n, vx), vy_mps=np.zeros(n),
                  xyxy=np.zeros((n, 4)), measured=np.ones(n, bool))


def test_speed_over_the_window_direction_and_samples():
    logic = Config(speed_window_s=1.0).build(None)
    out = None
    for k in range(30):
        t = k / 30
        out = logic.on_item(tracks(t, [1, 2], [20.0 * t, 50.0 - 10.0 * t], [0.0, 5.0], vx=0.0))
    tr, samples = out
    assert tr.speed_kmh[0] == pytest.approx(72.0, rel=1e-9) and tr.speed_kmh[1] == pytest.approx(36.0, rel=1e-9)
    assert tr.direction.tolist() == [1, -1]
    assert samples.x_m.tolist() == tr.x_m.tolist() and samples.direction.tolist() == [1, -1]
    assert samples.info["altitude_m"] == 150.0


def test_road_angle_rotates_the_along_axis():
    logic = Config(road_angle_deg=90.0).build(None)
    for k in range(10):
        _, s = logic.on_item(tracks(k * 0.1, [1], [0.0], [2.0 * k]))
    assert s.x_m[0] == pytest.approx(18.0) and s.direction[0] == 1


def test_evicts_tracks_it_no_longer_sees():
    logic = Config(evict_s=1.0).build(None)
    logic.on_item(tracks(0.0, [7], [0.0], [0.0]))
    logic.on_item(tracks(2.0, [8], [0.0], [0.0]))
    assert set(logic.st.hist) == {8}


def test_direction_classes():
    assert dir_class(np.array([0.0, 90.0, 180.0, 270.0, 359.0])) == ["right", "top", "left", "bottom", "right"]
