"""Registration recovers a known drift of the camera, with vehicles moving through the frame."""

import cv2
import numpy as np

from harpy.schemas.geo import Anchor
import pytest

from harpy.operators.stabilise import Config
from harpy.schemas.messages import Frame, GeoFrame

from .helpers import ctx

W, H = 480, 270


def texture(seed=0, w=700, h=450):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (h // 8, w // 8), dtype=np.uint8)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float32)
    img += rng.normal(0, 12, (h, w))
    img = cv2.GaussianBlur(np.clip(img, 0, 255).astype(np.uint8), (3, 3), 0.8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def similarity(scale, angle_deg, tx, ty):
    a = np.radians(angle_deg)
    return np.array([[scale * np.cos(a), -scale * np.sin(a), tx], [scale * np.sin(a), scale * np.cos(a), ty]])


@pytest.mark.parametrize("f", [1, 4])
def test_recovers_drift_scale_and_yaw_with_moving_vehicles(f):
    """At the working width, and on 1920x1080 frames shrunk to it (the halving's pixel centres)."""
    W, H = 480 * f, 270 * f
    world = cv2.resize(texture(), None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC)
    logic = Config(proc_width=480).build(None)
    # camera k sees world through M_k (frame px -> world px); A_ref = M_0^-1 M_k
    M0 = similarity(1.0, 0.0, 100 * f, 80 * f)
    errs = []
    for k in range(25):
        Mk = similarity(1.0 + 0.0008 * k, 0.03 * k, (100 + 0.4 * k) * f, (80 - 0.3 * k) * f)
        frame = cv2.warpAffine(world, Mk, (W, H), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR)
        frame = frame.copy()
        for j in range(3):  # vehicles driving through
            x = int(20 + 12 * k + 90 * j) % 480 * f
            cv2.rectangle(frame, (x, (60 + 60 * j) * f), (x + 22 * f, (68 + 60 * j) * f), (250, 250, 250), -1)
        luma = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if f > 1 else None  # as the decoder gives it
        gf = logic.on_item(GeoFrame(Frame(t_ns=k * 100_000_000, index=k, image=frame, luma=luma),
                                    ctx(k * 0.1, k, W=W, H=H)))[0]
        A = gf.ctx.A_ref
        true = np.linalg.inv(np.vstack([M0, [0, 0, 1]])) @ np.vstack([Mk, [0, 0, 1]])
        corners = np.array([[0, 0], [W, 0], [W, H], [0, H]], float)
        est = corners @ A[:, :2].T + A[:, 2]
        ref = corners @ true[:2, :2].T + true[:2, 2]
        errs.append(np.abs(est - ref).max())
        assert gf.ctx.reg_ok
    assert max(errs) < 0.2, f"worst corner error {max(errs):.3f} px (full resolution)"


def test_snapshot_holds_plain_arrays():
    logic = Config(proc_width=480).build(None)
    img = cv2.warpAffine(texture(), similarity(1, 0, 50, 50), (W, H), flags=cv2.WARP_INVERSE_MAP)
    logic.on_item(GeoFrame(Frame(t_ns=0, index=0, image=img), ctx(0.0, W=W, H=H)))
    snap = logic.snapshot()
    for v in vars(snap).values():
        assert v is None or isinstance(v, (np.ndarray, float, int, str, Anchor))  # the anchor: a frozen dataclass of numbers
    from harpy.streams import state

    assert vars(state.loads(state.dumps(snap))).keys() == vars(snap).keys()


@pytest.mark.parametrize("field, value", [
    ("proc_width", 0), ("proc_width", 100_000), ("proc_width", 480.5), ("corners", -1), ("lk_window", 1000),
    ("lk_levels", -1), ("max_patch_err", 0.0), ("ransac_px", float("nan")), ("min_inliers", 0),
    ("max_features", [1, 2]),
])
def test_config_values_out_of_range_are_one_line_naming_the_key(field, value):
    from harpy.streams.errors import BadInput

    with pytest.raises(BadInput, match=f"^{field} = .*plausible") as e:
        Config(**{field: value})
    assert "\n" not in str(e.value)


def road_image(angle_deg: float, seed: int = 0, w: int = 480, h: int = 270, also: float | None = None) -> np.ndarray:
    """Texture with a road across it: kerbs and dashed lane lines at ``angle_deg`` (counter-clockwise on the
    screen); ``also``: a second road at that angle crossing it."""
    img = texture(seed, w, h).copy()
    _road(img, angle_deg)
    if also is not None:
        _road(img, also)
    return img


def _road(img: np.ndarray, angle_deg: float) -> None:
    h, w = img.shape[:2]
    a = np.radians(angle_deg)
    d, n = np.array([np.cos(a), -np.sin(a)]), np.array([np.sin(a), np.cos(a)])  # along, across (image y is down)
    c = np.array([w / 2, h / 2])
    band = np.array([c + n * o + d * s for o, s in ((-44, -900), (-44, 900), (44, 900), (44, -900))], np.int32)
    cv2.fillPoly(img, [band], (90, 90, 90), cv2.LINE_AA)  # the asphalt
    for off, dashed in ((-40, False), (-14, True), (14, True), (40, False)):
        for s in range(-400, 400, 24 if dashed else 400):
            p0 = c + n * off + d * s
            p1 = p0 + d * (12 if dashed else 800)
            cv2.line(img, tuple(int(v) for v in p0), tuple(int(v) for v in p1), (235, 235, 235), 2, cv2.LINE_AA)


@pytest.mark.parametrize("angle", [35.0, -20.0, 62.0, 12.0])
def test_the_road_frame_turn_is_read_off_the_reference_frames_edges(angle):
    from harpy.operators.stabilise import edge_turn

    gray = cv2.cvtColor(road_image(angle), cv2.COLOR_BGR2GRAY)
    turn, peak = edge_turn(gray)
    want = -angle if abs(angle) <= 45 else 90 - angle  # the smaller turn to either axis (62 -> 28: along y)
    assert turn == pytest.approx(want, abs=1.0) and peak > 2.0


def test_the_turn_is_the_references_measured_given_or_none_and_every_frame_carries_it():
    frames = [road_image(35.0)] * 3
    for cfg, want in ((Config(), -35.0), (Config(turn_deg=0.0), 0.0), (Config(turn_deg=12.5), 12.5),
                      (Config(turn_min_deg=40.0), 0.0)):
        logic = cfg.build(None)
        turns = [logic.on_item(GeoFrame(Frame(t_ns=k * 100_000_000, index=k, image=f), ctx(k * 0.1, k, W=480, H=270)))[0]
                 .ctx.turn_deg for k, f in enumerate(frames)]
        assert turns[0] == pytest.approx(want, abs=1.0) and turns == [turns[0]] * 3
        assert logic.road_frame()["source"] == ("measured" if cfg.turn_deg is None else "config")
    # a road along the image's axis, no road at all, and a diagonal road crossing an aligned one (no turn
    # serves both): no turn (no cost)
    for img in (road_image(0.0), texture(3, 480, 270), road_image(35.0, also=90.0)):
        gf = Config().build(None).on_item(GeoFrame(Frame(t_ns=0, index=0, image=img), ctx(0.0, W=480, H=270)))[0]
        assert gf.ctx.turn_deg == 0.0
    with pytest.raises(Exception, match="turn_deg"):
        Config(turn_deg=60.0)


def test_run_json_warns_where_the_road_the_tracks_drove_lies_off_the_road_frame():
    logic = Config().build(None)
    logic.on_item(GeoFrame(Frame(t_ns=0, index=0, image=road_image(35.0)), ctx(0.0, W=480, H=270)))
    ok = logic.road_frame(34.6)  # the road step's angle (ground frame, y up): the turn lines it up
    assert abs(ok["road_off_axis_deg"]) < 1.0 and "warning" not in ok
    off = logic.road_frame(5.0)  # the traffic drove 5 degrees off the image's x axis: the edges misled the turn
    assert off["road_off_axis_deg"] == pytest.approx(30.0, abs=1.0)
    assert "turn_deg = -5" in off["warning"]
    assert "warning" not in Config(turn_deg=0.0).build(None).road_frame(3.0)
    # edges along the axes (no turn measured) under traffic that drives at 35 degrees: a warning; none
    # where the user turned the road frame off
    flat = Config().build(None)
    flat.on_item(GeoFrame(Frame(t_ns=0, index=0, image=road_image(0.0)), ctx(0.0, W=480, H=270)))
    assert "turn_deg = -35" in flat.road_frame(35.0)["warning"]
    assert "warning" not in Config(turn_deg=0.0).build(None).road_frame(35.0)


def test_the_turn_survives_the_state_a_range_run_and_a_resume_start_from():
    from harpy.streams import state as state_codec

    logic = Config().build(None)
    img = road_image(35.0)
    logic.on_item(GeoFrame(Frame(t_ns=0, index=0, image=img), ctx(0.0, W=480, H=270)))
    back = state_codec.loads(state_codec.dumps(logic.snapshot()))
    gf = Config().build(back).on_item(GeoFrame(Frame(t_ns=10**8, index=1, image=img), ctx(0.1, 1, W=480, H=270)))[0]
    assert gf.ctx.turn_deg == logic.st.turn_deg != 0.0
