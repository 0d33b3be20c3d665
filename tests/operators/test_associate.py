import numpy as np
import pytest

from harpy.operators.associate import associate_distance, associate_iou, iou_batch

CASES = [
    # (a, b, expected IoU)
    ([0, 0, 10, 10], [0, 0, 10, 10], 1.0),
    ([0, 0, 10, 10], [5, 0, 15, 10], 50 / 150),
    ([0, 0, 10, 10], [10, 10, 20, 20], 0.0),
    ([0, 0, 10, 10], [2, 2, 4, 4], 4 / 100),
]


@pytest.mark.parametrize("a,b,expected", CASES)
def test_iou_table(a, b, expected):
    assert iou_batch(np.array([a], float), np.array([b], float))[0, 0] == pytest.approx(expected)


def test_hungarian_takes_the_global_optimum_not_the_greedy_one():
    tracks = np.array([[0, 0, 10, 10], [6, 0, 16, 10]], float)
    dets = np.array([[4, 0, 14, 10], [-2, 0, 8, 10]], float)
    # greedy would give det 0 to track 0 (IoU .43) and leave track 1 with nothing good
    m, ud, ut = associate_iou(tracks, dets, 0.1)
    assert sorted(map(tuple, m.tolist())) == [(0, 1), (1, 0)]


def test_far_apart_boxes_never_match():
    m, ud, ut = associate_iou(np.array([[0, 0, 10, 10]], float), np.array([[50, 50, 60, 60]], float), 0.0001)
    assert len(m) == 0 and ud.tolist() == [0] and ut.tolist() == [0]
    S_inv = np.linalg.inv(np.eye(2) * 4.0)[None]
    m, ud, ut = associate_distance(np.array([[0.0, 0.0]]), S_inv, np.array([[3.0, 0.0], [20.0, 0.0]]), 16.0, 8.0)
    assert m.tolist() == [[0, 0]] and ud.tolist() == [1]
    m, _, _ = associate_distance(np.array([[0.0, 0.0]]), np.linalg.inv(np.eye(2) * 100.0)[None],
                                 np.array([[9.0, 0.0]]), 16.0, 8.0)
    assert len(m) == 0  # inside the chi2 gate but beyond max_gate_m


def test_empty_inputs():
    m, ud, ut = associate_iou(np.zeros((0, 4)), np.array([[0, 0, 1, 1]], float), 0.3)
    assert len(m) == 0 and ud.tolist() == [0] and len(ut) == 0


@pytest.mark.parametrize("n", [5, 20, 120])  # 5 x 5 and 20 x 20: the full matrix; 120 x 120: the overlapping pairs
def test_the_pairs_route_is_the_full_matrix_assignment(n, monkeypatch):
    from harpy.operators import associate
    from harpy.operators.associate import assign

    rng = np.random.default_rng(n)
    c = rng.uniform(0, 600, (n, 2))
    a = np.concatenate([c - 10, c + 10], 1)
    b = a + rng.normal(0, 6, a.shape)
    iou = iou_batch(a, b)
    want = assign(1.0 - iou, iou >= 0.15)
    for dense in (0, 10 ** 9):  # the pairs route, the full matrix
        monkeypatch.setattr(associate, "DENSE_PAIRS", dense)
        assert associate_iou(a, b, 0.15)[0].tolist() == want.tolist()


def test_first_tracks_take_their_boxes_before_the_others():
    a = np.array([[0, 0, 10, 10], [4, 0, 14, 10]], float)  # track 1 sits on the box; track 0 overlaps it less
    b = np.array([[4, 0, 14, 10]], float)
    assert associate_iou(a, b, 0.15)[0].tolist() == [[1, 0]]
    m, ud, ut = associate_iou(a, b, 0.15, first=np.array([True, False]))
    assert m.tolist() == [[0, 0]] and ud.tolist() == [] and ut.tolist() == [1]
    m, _, _ = associate_iou(a, b, 0.0, first=np.array([True, False]))  # the full-matrix route too
    assert m.tolist() == [[0, 0]]
