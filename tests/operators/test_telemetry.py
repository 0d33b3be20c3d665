import json

import numpy as np
import pytest

from operators.telemetry import Config
from schemas import foxglove, topics
from schemas.messages import Frame
from streams.errors import BadInput
from streams.reader import LogMessage

S = 1_000_000_000


def gpi(t_s, alt_m):
    rec = {"relative_alt": None if alt_m is None else int(round(alt_m * 1000))}
    return LogMessage(topics.mavlink_topic("GLOBAL_POSITION_INT"), "mavlink.GLOBAL_POSITION_INT", "json", 1, 0,
                      int(t_s * S), int(t_s * S), json.dumps(rec).encode())


def calib(t_s, w=1920, h=1080, fx=1364.0):
    c = foxglove.Calibration(t_ns=int(t_s * S), width=w, height=h, fx=fx, fy=fx, cx=w / 2, cy=h / 2)
    return LogMessage(topics.CALIBRATION, topics.SCHEMA_CALIBRATION, "protobuf", 2, 0, int(t_s * S), int(t_s * S), c.encode())


def frame(t_s, w=960, h=540):
    return Frame(t_ns=int(t_s * S), index=0, image=np.zeros((h, w, 3), np.uint8))


def test_altitude_is_averaged_and_intrinsics_rescaled():
    logic = Config(altitude_window_s=1.0).build(None)
    logic.on_item(calib(0.0))
    for k, a in enumerate([100.0, 149.0, 151.0, 150.0]):
        logic.on_item(gpi(0.4 * k, a))
    gf = logic.on_item(frame(1.3))[0]
    assert gf.ctx.altitude_m == pytest.approx(150.0)  # only the last second: 149, 151, 150
    assert gf.ctx.fx == pytest.approx(682.0) and gf.ctx.cx == 480.0  # calibration at 1920 wide, frame at 960
    assert gf.ctx.gsd_m == pytest.approx(150.0 / 682.0)


@pytest.mark.parametrize("alt", [0.0, None, -3.0, 99999.0])
def test_absurd_altitude_is_a_clear_error(alt):
    logic = Config().build(None)
    with pytest.raises(BadInput, match=r"/mavlink/GLOBAL_POSITION_INT: absurd relative altitude .* at log time 2\.0+ s"):
        logic.on_item(gpi(2.0, alt))


def test_absurd_altitude_is_fine_when_the_user_gives_it():
    logic = Config(altitude_m=120.0).build(None)
    logic.on_item(calib(0.0))
    logic.on_item(gpi(0.0, 0.0))
    assert logic.on_item(frame(0.5))[0].ctx.altitude_m == 120.0


def test_missing_telemetry_and_intrinsics_are_clear_errors():
    logic = Config().build(None)
    with pytest.raises(BadInput, match="no camera intrinsics"):
        logic.on_item(frame(1.0))
    logic.on_item(calib(0.0))
    with pytest.raises(BadInput, match=r"no altitude within 3.0 s before the frame at log time 1\.0+ s; give --altitude"):
        logic.on_item(frame(1.0))
