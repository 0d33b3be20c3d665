"""The tracker driven with hand-written detection sequences (ground metres, 10 fps)."""

from harpy.streams import state as state_codec  # snapshots are plain data: no pickle

import numpy as np
import pytest

from harpy.operators.kalman import Config

from .helpers import ctx, dets_at


def drive(cfg, frames, split_at=None):
    logic = cfg.build(None)
    out = []
    for i, d in enumerate(frames):
        if split_at == i:
            logic = cfg.build(state_codec.loads(state_codec.dumps(logic.snapshot())))
        out.append(logic.on_item(d)[1])
    return out


def straight(speed=25.0, n=40, dt=0.1, y=0.0, x0=-40.0, hide=()):
    return [dets_at(k * dt, [] if k in hide else [(x0 + speed * k * dt, y)], index=k) for k in range(n)]


def test_confirmed_after_min_hits_and_one_id():
    tr = drive(Config(min_hits=3), straight())
    assert [len(t) for t in tr[:4]] == [0, 0, 1, 1]
    ids = {int(i) for t in tr for i in t.id}
    assert ids == {1}
    last = tr[-1]
    assert last.vx_mps[0] == pytest.approx(25.0, abs=0.3) and abs(last.vy_mps[0]) < 0.3


def test_occlusion_keeps_the_id_and_coasts():
    hidden = set(range(15, 27))  # 1.2 s under a tree
    tr = drive(Config(max_coast_s=2.0), straight(hide=hidden))
    ids = [t.id.tolist() for t in tr[3:]]
    assert all(i == [1] for i in ids)
    coasting = [bool(t.measured[0]) for t in tr[15:27]]
    assert not any(coasting)
    # the coasted position follows the motion
    assert tr[20].x_m[0] == pytest.approx(-40.0 + 25.0 * 2.0, abs=0.5)


def test_track_is_dropped_after_max_coast_and_a_new_id_starts():
    hidden = set(range(10, 40))
    frames = straight(n=60, hide=hidden)
    tr = drive(Config(max_coast_s=1.0), frames)
    assert len(tr[25]) == 0  # dropped 1 s after the last detection
    assert {int(i) for t in tr[43:] for i in t.id} == {2}


def test_tentative_track_that_misses_is_dropped():
    frames = [dets_at(0.0, [(0, 0)]), dets_at(0.1, []), dets_at(0.2, [(50, 0)]), dets_at(0.3, [(50, 0)]),
              dets_at(0.4, [(50, 0)])]
    tr = drive(Config(min_hits=3), frames)
    assert tr[-1].id.tolist() == [2]  # the clutter detection (id 1) never became a track; ids come from the state


def test_side_by_side_vehicles_keep_their_ids():
    frames = [dets_at(k * 0.1, [(-30 + 30 * k * 0.1, -3.6), (-28 + 29 * k * 0.1, 0.0)], index=k) for k in range(50)]
    tr = drive(Config(), frames)
    first = dict(zip(tr[5].id.tolist(), tr[5].y_m.round().tolist()))
    last = dict(zip(tr[-1].id.tolist(), tr[-1].y_m.round().tolist()))
    assert first == last


def test_stopped_vehicle_stays_put():
    frames = [dets_at(k * 0.1, [(10.0 if k > 20 else 10.0 - 2.0 * (20 - k) * 0.1, 0.0)], index=k) for k in range(60)]
    tr = drive(Config(), frames)
    assert abs(tr[-1].vx_mps[0]) < 0.3 and tr[-1].x_m[0] == pytest.approx(10.0, abs=0.2)


@pytest.mark.parametrize("split_at", [2, 13, 21])
def test_snapshot_resume_equals_uninterrupted(split_at):
    frames = straight(hide=set(range(15, 20)))
    a = drive(Config(), frames)
    b = drive(Config(), frames, split_at=split_at)
    for x, y in zip(a, b):
        assert np.array_equal(x.id, y.id) and np.array_equal(x.x_m, y.x_m) and np.array_equal(x.measured, y.measured)


def test_a_flickering_detection_does_not_linger_but_a_long_track_coasts_fully():
    # a static false detection seen for 3 frames, then gone: confirmed, coasts 3 x 0.1 s, dropped
    flicker = [dets_at(k * 0.1, [(0.0, 0.0)] if k < 3 else [], index=k) for k in range(20)]
    tr = drive(Config(min_hits=3, coast_per_hit_s=0.1, max_coast_s=2.5), flicker)
    alive = [len(t) for t in tr]
    assert alive[2] == 1 and sum(alive) <= 1 + 3 and alive[-1] == 0
    # a vehicle followed for 3 s, then hidden for 2 s: coasts through and keeps its id
    tr = drive(Config(coast_per_hit_s=0.1, max_coast_s=2.5), straight(speed=10.0, n=60, hide=set(range(30, 50))))
    assert all(t.id.tolist() == [1] for t in tr[3:])


def _with_part(d, part_m=(2.5, 1.6), offset_m=-0.9):
    """A detection of part of each vehicle as well (a truck's rear found besides the whole)."""
    c = d.ctx
    g = c.ref_to_ground(0.5 * (d.xyxy_ref[:, :2] + d.xyxy_ref[:, 2:])) + [offset_m, 0.0]
    half = np.array(part_m) / c.gsd_ref_m / 2
    ref = c.ground_to_ref(g)
    part = np.concatenate([ref - half, ref + half], 1)
    box = np.concatenate([d.xyxy_ref, part])
    return type(d)(ctx=c, xyxy=box, xyxy_ref=box, score=np.ones(len(box)), cls=np.zeros(len(box)))


def test_a_vehicle_found_twice_is_one_track():
    tr = drive(Config(), [_with_part(d) for d in straight()])
    assert all(t.id.tolist() == [1] for t in tr[3:])
    # without the rule both boxes become tracks
    tr = drive(Config(dup_overlap=1.01), [_with_part(d) for d in straight()])
    assert len(tr[-1]) == 2



def _split(d, gap_m=1.6, gsd=0.1):
    """Each vehicle seen as its two ends, with a gantry's width hidden in the middle."""
    c = d.ctx
    boxes = []
    for x0, y0, x1, y1 in d.xyxy_ref:
        mid = 0.5 * (x0 + x1)
        half_gap = gap_m / gsd / 2
        boxes += [[x0, y0, mid - half_gap, y1], [mid + half_gap, y0, x1, y1]]
    box = np.array(boxes, float).reshape(-1, 4)
    return type(d)(ctx=c, xyxy=box, xyxy_ref=box, score=np.ones(len(box)), cls=np.zeros(len(box)))


def test_a_vehicle_cut_in_two_by_a_gantry_keeps_its_track_and_length():
    frames = [_split(d) if 15 <= k < 30 else d for k, d in enumerate(straight(speed=5.0))]
    tr = drive(Config(), frames)
    assert all(t.id.tolist() == [1] for t in tr[3:])
    length_px = tr[29].xyxy[0, 2] - tr[29].xyxy[0, 0]
    assert length_px > 0.85 * 45  # the union of its parts, not one part (4.5 m at 0.1 m/px)
    assert tr[29].vx_mps[0] == pytest.approx(5.0, abs=0.3)


def test_a_coast_that_drifts_onto_another_vehicle_does_not_take_its_track():
    # vehicle A (the older track) drives at 5 m/s and vanishes at x = 0 (under a bridge, say), so its
    # track coasts on; vehicle B, tracked for 2 s, stands 5 m ahead: the coast reaches it and must
    # not take its id
    frames = []
    for k in range(60):
        cars = [(-10.0 + 0.5 * k, 0.0)] if k < 20 else []  # A
        if k >= 3:
            cars.append((5.0, 0.0))  # B
        frames.append(dets_at(k * 0.1, cars, index=k))
    tr = drive(Config(max_coast_s=2.5), frames)
    b = [int(t.id[np.argmin(np.abs(t.x_m - 5.0))]) for t in tr[6:]]
    assert set(b) == {2}


@pytest.mark.parametrize("field, value", [
    ("min_iou", -0.1), ("min_iou", 1.5), ("chi2_gate", 0.0), ("max_gate_m", float("inf")), ("accel_sigma", -1.0),
    ("meas_sigma_m", float("nan")), ("min_hits", 0), ("min_hits", 2.5), ("max_coast_s", -1.0), ("max_coast_s", 1e9),
    ("coast_per_hit_s", "0.1"), ("init_speed_sigma", 0.0), ("dup_overlap", 0.0), ("part_inside", 3.0),
    ("established_s", -1.0),
])
def test_config_values_out_of_range_are_one_line_naming_the_key(field, value):
    from harpy.streams.errors import BadInput

    with pytest.raises(BadInput, match=f"^{field} = .*plausible") as e:
        Config(**{field: value})
    assert "\n" not in str(e.value)


def _truck_and_car(missed=()):
    """40 frames of a road at 35 degrees: a truck at 15 m/s (an axis-aligned box of 11.3 x 8.9 m; its
    detection missing in the frames ``missed``), and from frame 15 a car beside it, 3.6 m to its left."""
    a = np.radians(35.0)
    along, left = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    frames = []
    for k in range(40):
        truck = -20 * along + 15.0 * k * 0.1 * along
        d = dets_at(k * 0.1, [] if k in missed else [truck], size_m=(11.3, 8.9), index=k)
        if k >= 15:  # the car comes out from under a tree beside the truck
            d = _merged(d, dets_at(k * 0.1, [truck + 3.6 * left], size_m=(4.7, 4.1), index=k))
        frames.append(d)
    return frames


def test_a_car_beside_a_truck_on_a_diagonal_road_is_its_own_vehicle():
    # a road at 35 degrees: a truck's axis-aligned box (11.3 x 8.9 m) holds most of the box of a car
    # driving beside it in the next lane (3.6 m to its left); the car is not a part of the truck
    frames = _truck_and_car()
    tr = drive(Config(), frames)
    assert len(tr[-1]) == 2 and len({int(i) for t in tr for i in t.id}) == 2
    assert tr[-1].xyxy[0, 2] - tr[-1].xyxy[0, 0] < 1.05 * 113  # the truck's box, not the union with the car
    # without the axis test and the footprints the car's detections went into the truck's box
    old = drive(Config(axis_m=0.0, footprint_deg=90.0), frames)
    assert len(old[-1]) == 1
    # the footprints alone keep them apart: the car's footprint lies beside the truck's
    assert len(drive(Config(axis_m=0.0), frames)[-1]) == 2


def _scored(d, scores):
    import dataclasses

    return dataclasses.replace(d, score=np.asarray(scores, float))


def test_a_low_score_box_starts_no_track_but_keeps_one_measured():
    """ByteTrack's second pass: boxes under high_score only confirm a track by overlap; with
    low_starts off they start none."""
    cfg = Config(high_score=0.5, low_starts=False)
    clutter = [_scored(dets_at(k * 0.1, [(0.0, 0.0)]), [0.3]) for k in range(10)]
    assert all(len(t) == 0 for t in drive(cfg, clutter))  # a standing low-score box: never a track
    # low_starts (the default): it starts one as a confident box would, on the same frame
    born = [len(t) for t in drive(Config(high_score=0.5), clutter)]
    assert born == [len(t) for t in drive(Config(high_score=0.0), clutter)] and born[-1] == 1
    frames = straight(n=20)
    for k in range(10, 14):  # the car's score drops (partly hidden) and its box slips 1.5 m: IoU 0.5
        frames[k] = _scored(dets_at(k * 0.1, [(-40.0 + 2.5 * k + 1.5, 0.0)], index=k), [0.3])
    tr = drive(cfg, frames)
    assert all(t.id.tolist() == [1] and t.measured.all() for t in tr[10:14])
    tr = drive(Config(high_score=0.5, low_min_iou=0.6), frames)
    assert not any(t.measured.any() for t in tr[10:14]) and tr[-1].id.tolist() == [1]


def test_a_low_score_box_is_not_matched_by_distance():
    """After a gap, the distance stage takes a confident box only: clutter 3 m off the prediction is left."""
    frames = straight(n=30, hide=set(range(15, 19)))
    for k in range(15, 19):
        x = -40.0 + 25.0 * k * 0.1
        frames[k] = _scored(dets_at(k * 0.1, [(x, 1.9)], index=k), [0.3])  # 1.9 m to the side: no overlap
    coasting = [bool(t.measured[0]) for t in drive(Config(high_score=0.5), frames)[15:19]]
    assert coasting == [False] * 4  # the track coasted past the clutter
    taken = [bool(t.measured[0]) for t in drive(Config(high_score=0.0), frames)[15:19]]
    assert any(taken)  # every box confident: the distance stage takes the clutter (the old behaviour)


def test_a_coast_ends_as_its_box_leaves_the_image():
    """coast_in_image: a vehicle not detected while its box is mostly outside has left; the centre rule
    alone kept it until its centre crossed the edge."""
    n = 100  # 10 m/s to the right, 1000 px wide at 0.1 m/px: the right edge is x = 50 m; seen up to 45 m
    frames = [dets_at(k * 0.1, [(-40.0 + k, 0.0)] if -40.0 + k < 46.0 else [], index=k) for k in range(n)]
    def last_seen(cfg):
        return max(k for k, t in enumerate(drive(cfg, frames)) if len(t))
    assert last_seen(Config(coast_in_image=0.8)) < last_seen(Config(coast_in_image=0.0))


def test_far_size_ratio_keeps_the_distance_stage_to_boxes_of_the_track_size():
    frames = straight(n=30, hide=set(range(15, 19)))
    k = 19
    frames[k] = dets_at(k * 0.1, [(-40.0 + 25.0 * k * 0.1, 1.2)], size_m=(1.0, 0.5), index=k)  # a small box beside
    assert drive(Config(far_size_ratio=2.0), frames)[k].measured.tolist() == [False]
    assert drive(Config(far_size_ratio=0.0), frames)[k].measured.tolist() == [True]


def _merged(*ds):
    b = np.concatenate([d.xyxy_ref for d in ds])
    return type(ds[0])(ctx=ds[0].ctx, xyxy=b, xyxy_ref=b, score=np.concatenate([d.score for d in ds]), cls=np.zeros(len(b)))


def test_a_held_track_takes_its_box_before_a_tentative_one_born_beside_it():
    """ByteTrack's order (``confirmed_first``): a box 2 m ahead of a followed car, where a tentative
    track was born on a second box the frame before, overlaps that track more (IoU 1 against 0.38)
    but is the followed car's; matched jointly, the tentative track took it and the car's track coasted
    (on the highway recording such a coast ran on at the old speed and entered the statistics)."""
    x = [-40.0 + 2.5 * k for k in range(30)]
    frames = straight(n=30)
    frames[15] = _merged(dets_at(1.5, [(x[15], 0.0)], index=15), dets_at(1.5, [(x[15] + 4.5, 0.0)], index=15))
    frames[16] = dets_at(1.6, [(x[16] + 2.0, 0.0)], index=16)
    tr = drive(Config(), frames)
    assert all(t.id.tolist() == [1] and t.measured.all() for t in tr[3:])
    tr = drive(Config(confirmed_first=False), frames)
    assert tr[16].id.tolist() == [1] and not tr[16].measured[0]


def test_a_low_score_part_of_a_vehicle_is_part_of_its_box_not_a_new_track():
    """A vehicle cut in two by a gantry whose rear half scores low (``low_parts``): the low half is a
    part of the track's measured box as a confident one is, not a box that starts a track (with
    ``low_starts`` it became a second vehicle, and the track's length halved)."""
    frames = [_scored(_split(d), [0.9, 0.3]) if 15 <= k < 30 else d for k, d in enumerate(straight(speed=5.0))]
    tr = drive(Config(), frames)
    assert all(t.id.tolist() == [1] for t in tr[3:])
    assert tr[29].xyxy[0, 2] - tr[29].xyxy[0, 0] > 0.85 * 45
    tr = drive(Config(low_parts=False), frames)
    assert len(tr[29]) == 2 and tr[29].xyxy[0, 2] - tr[29].xyxy[0, 0] < 0.5 * 45


def test_a_held_track_missed_for_a_frame_does_not_take_the_box_of_the_vehicle_beside_it_on_a_diagonal_road():
    # a road at 35 degrees: a truck (12 x 2.5 m, an axis-aligned box of 11.3 x 8.9 m) followed from the
    # start; a car comes out from under a tree in the next lane (3.6 m to its left) at frame 15, and the
    # truck's detection is missed at frame 16. Their axis-aligned boxes overlap (IoU 0.3), so the held
    # truck track took the car's box first and the car's new track died; their footprints do not
    frames = _truck_and_car(missed=(16,))
    tr = drive(Config(), frames)
    assert len(tr[-1]) == 2 and len({int(i) for t in tr for i in t.id}) == 2
    assert not tr[16].measured[0] and len(tr[17]) == 2  # the truck coasts; the car is confirmed on its third box
    old = drive(Config(footprint_deg=90.0), frames)
    assert old[16].measured[0] and len(old[19]) == 1  # the truck measured on the car's box; the car not yet a track


def test_footprints_of_diagonal_boxes():
    from harpy.operators.associate import footprint_overlap, footprints
    a = np.radians(35.0)
    u = np.array([[np.cos(a), np.sin(a)]])
    L, w = footprints(np.array([[0.0, 0.0, 4.72, 4.05]]), u, 0.4)  # a 4.5 x 1.8 m car turned 35 degrees, in m
    assert abs(L[0] - 4.5) < 0.15 and abs(w[0] - 1.8) < 0.1
    box = np.array([[0.0, 0.0, 4.72, 4.05]])
    side = box + np.array([-np.sin(a), np.cos(a), -np.sin(a), np.cos(a)]) * 3.5  # the next lane
    behind = box - np.array([np.cos(a), np.sin(a), np.cos(a), np.sin(a)]) * 6.5  # nose to tail
    for other in (side, behind):
        inter, _, _ = footprint_overlap(box, other, u, 0.35)
        assert inter[0] == 0.0
    inter, aa, ab = footprint_overlap(box, box, u, 0.35)
    assert inter[0] == aa[0] == ab[0]


def _in_road_frame(vehicles, n_frames=30, turn_deg=-35.0):
    """Vehicles at 12 m/s on a road at 35 degrees, as the detector gives them from the frame turned to the
    road: tight road-frame boxes, and the loose reference boxes round them. ``vehicles``: (metres to the
    left of the middle lane, (length, width) m, first frame seen) each."""
    from dataclasses import replace

    from harpy.schemas.messages import Detections

    a = np.radians(35.0)
    along, left = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    frames, truth = [], []
    for k in range(n_frames):
        c = replace(ctx(k * 0.1, k), turn_deg=turn_deg)
        seen = [v for v in vehicles if k >= v[2]]
        g = np.array([-15 * along + 12.0 * k * 0.1 * along + off * left for off, _, _ in seen]).reshape(-1, 2)
        ref = c.ground_to_ref(g)
        road = ref @ c.turn().T + (np.array([c.cx, c.cy]) - c.turn() @ [c.cx, c.cy])
        half = np.array([size for _, size, _ in seen]).reshape(-1, 2) / 0.1 / 2
        tight = np.concatenate([road - half, road + half], 1)
        spread = np.abs(half @ np.abs(c.turn()))  # road-frame half sizes through the inverse turn: the loose box's
        loose = np.concatenate([ref - spread, ref + spread], 1)
        frames.append(Detections(ctx=c, xyxy=loose, xyxy_ref=loose, score=np.ones(len(g)), cls=np.full(len(g), 2),
                                 xyxy_road=tight))
        truth.append(g)
    return frames, truth


def test_the_tracker_works_in_the_road_frame_and_answers_in_the_runs_ground_frame():
    frames, truth = _in_road_frame([(-3.6, (12.0, 2.5), 0), (0.0, (12.0, 2.5), 0), (3.6, (12.0, 2.5), 0)])
    tr = drive(Config(), frames)
    last = tr[-1]
    assert len(last) == 3 and len({int(i) for t in tr for i in t.id}) == 3
    order = np.argsort(last.id)
    assert np.allclose(np.c_[last.x_m, last.y_m][order], truth[-1], atol=0.15)
    a = np.radians(35.0)
    assert np.allclose(np.c_[last.vx_mps, last.vy_mps], [12 * np.cos(a), 12 * np.sin(a)], atol=0.5)
    # its frame boxes hold the turned trucks, as the detector's frame boxes do
    assert np.allclose(last.xyxy[order], frames[-1].xyxy, atol=3.0)


def test_in_the_road_frame_a_car_beside_a_truck_is_not_a_part_of_it():
    # from frame 15 a car drives 3.6 m to the left of a truck: in the reference frame its loose box lies
    # mostly inside the truck's, in the road frame the two tight boxes do not touch
    from dataclasses import replace

    frames, _ = _in_road_frame([(0.0, (12.0, 2.5), 0), (3.6, (4.5, 1.8), 15)], n_frames=40)
    bare = Config(footprint_deg=90.0, axis_m=0.0)  # neither the footprints nor the axis test
    assert len(drive(bare, frames)[-1]) == 2
    assert len(drive(bare, [replace(d, xyxy_road=None) for d in frames])[-1]) == 1  # the car taken for a part
