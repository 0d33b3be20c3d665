"""The ONNX detector on models made here with the onnx helper API, whose outputs are known."""

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper  # noqa: E402

from harpy.operators.onnx_detect import OnnxConfig, nms  # noqa: E402
from harpy.streams.errors import BadInput  # noqa: E402


def constant_model(path, out: np.ndarray, meta: dict | None = None, size=64):
    """A model whose output is ``out`` whatever the image (plus 0 x the image's mean, to use the input)."""
    dims = [1, 3, size, size] if size else [1, 3, "height", "width"]  # size None: any H, W
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, dims)
    outp = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))
    nodes = [
        helper.make_node("Constant", [], ["c"], value=helper.make_tensor("cv", TensorProto.FLOAT, out.shape, out.ravel())),
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Constant", [], ["z"], value=helper.make_tensor("zv", TensorProto.FLOAT, [], [0.0])),
        helper.make_node("Mul", ["m", "z"], ["mz"]),
        helper.make_node("Add", ["c", "mz"], ["output0"]),
    ]
    g = helper.make_graph(nodes, "g", [inp], [outp])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    for k, v in (meta or {}).items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(path))
    return path


COCO = {"names": str({i: f"class{i}" for i in range(80)}), "stride": "32"}
IMG = np.zeros((64, 128, 3), np.uint8)  # letterboxed into 64x64: scale 0.5, 16 px of padding top and bottom


def expected(cx, cy, w, h, pad_y=16, r=0.5):
    return [(cx - w / 2) / r, (cy - h / 2 - pad_y) / r, (cx + w / 2) / r, (cy + h / 2 - pad_y) / r]


def test_ultralytics_yolov8_layout(tmp_path):
    out = np.zeros((1, 84, 3), np.float32)
    out[0, :4, 0] = [32, 32, 16, 8]; out[0, 4 + 2, 0] = 0.9    # a car
    out[0, :4, 1] = [33, 32, 16, 8]; out[0, 4 + 2, 1] = 0.6    # the same car again: suppressed
    out[0, :4, 2] = [10, 30, 6, 6]; out[0, 4 + 0, 2] = 0.95    # a person: not a vehicle
    det = OnnxConfig(str(constant_model(tmp_path / "v8.onnx", out, COCO))).build()
    assert det.layout == "yolov8"
    boxes, scores, cls = det.infer(IMG)
    assert boxes.tolist() == [expected(32, 32, 16, 8)] and scores.tolist() == pytest.approx([0.9]) and cls.tolist() == [0]


def test_yolov5_and_yolox_layouts_are_told_apart_by_the_metadata(tmp_path):
    out = np.zeros((1, 2, 85), np.float32)
    out[0, 0, :5] = [32, 24, 20, 10, 0.8]; out[0, 0, 5 + 7] = 0.9   # a truck, score 0.72
    out[0, 1, :5] = [40, 40, 4, 4, 0.2]; out[0, 1, 5 + 2] = 0.9     # below the threshold
    v5 = OnnxConfig(str(constant_model(tmp_path / "v5.onnx", out, COCO))).build()
    assert v5.layout == "yolov5"
    boxes, scores, cls = v5.infer(IMG)
    assert boxes.tolist() == [expected(32, 24, 20, 10)] and scores[0] == pytest.approx(0.72) and cls.tolist() == [2]
    yx = OnnxConfig(str(constant_model(tmp_path / "yolox.onnx", out))).build()
    assert yx.layout == "yolox"
    boxes, _, _ = yx.infer(IMG)  # top-left letterbox: no vertical padding
    assert boxes.tolist() == [expected(32, 24, 20, 10, pad_y=0)]


def test_nms_free_end2end_layout(tmp_path):
    out = np.array([[[24, 28, 40, 36, 0.9, 0], [0, 0, 2, 2, 0.1, 0]]], np.float32)
    det = OnnxConfig(str(constant_model(tmp_path / "e2e.onnx", out))).build()
    assert det.layout == "end2end"
    boxes, scores, _ = det.infer(IMG)
    assert boxes.tolist() == [expected(32, 32, 16, 8)]


def test_sliced_inference_merges_tile_borders(tmp_path):
    # every tile sees a box in its centre; on a 96-px frame cut into 64-px tiles with overlap, the
    # boxes of neighbouring tiles at the same place merge into one
    out = np.zeros((1, 5, 1), np.float32)
    out[0, :, 0] = [32, 32, 16, 16, 0.9]
    one = constant_model(tmp_path / "one.onnx", out, {"names": "{0: 'vehicle'}"})
    det = OnnxConfig(str(one), tile_px=64, tile_overlap=0.5).build()
    boxes, _, _ = det.detect(np.zeros((64, 96, 3), np.uint8))
    assert sorted(b[0] for b in boxes.tolist()) == [24.0, 56.0]  # tiles at x = 0, 32: two distinct places
    # tiles 2 px apart see "the same" vehicle 2 px apart: one box after the merge
    det2 = OnnxConfig(str(one), tile_px=64, tile_overlap=0.9).build()
    b2, _, _ = det2.detect(np.zeros((64, 66, 3), np.uint8))
    assert len(b2) == 1


def test_bad_models_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(BadInput, match="junk.onnx: not a loadable ONNX model"):
        OnnxConfig(str(junk)).build()
    with pytest.raises(BadInput, match="no such model file"):
        OnnxConfig(str(tmp_path / "missing.onnx")).build()
    weird = constant_model(tmp_path / "weird.onnx", np.zeros((1, 10), np.float32))
    with pytest.raises(BadInput, match="weird.onnx: output shape .* not a YOLO detection layout"):
        OnnxConfig(str(weird)).build()


def test_runs_are_identical(tmp_path):
    out = np.random.default_rng(0).uniform(0, 64, (1, 84, 50)).astype(np.float32)
    out[0, 4:] = np.random.default_rng(1).uniform(0, 1, (80, 50))
    p = constant_model(tmp_path / "r.onnx", out, COCO)
    a = OnnxConfig(str(p), threads=1).build().infer(IMG)
    b = OnnxConfig(str(p), threads=2).build().infer(IMG)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30]], float)
    assert nms(boxes, np.array([0.5, 0.9, 0.3]), 0.5).tolist() == [1, 2]


def _gf(img, gsd):
    from harpy.schemas.messages import Frame, GeoFrame
    from tests.operators.helpers import ctx

    h, w = img.shape[:2]
    c = ctx(0.0, gsd=gsd, W=w, H=h)
    return GeoFrame(frame=Frame(t_ns=0, index=0, image=img), ctx=c)


def test_free_size_model_sees_frames_at_its_working_ground_resolution(tmp_path):
    # our own model's kind: any H, W; metadata gsd_m = 0.2 m/px, classes named after harpy's
    out = np.array([[[10, 10, 30, 20, 0.9, 1], [40, 8, 60, 16, 0.8, 2], [0, 0, 4, 4, 0.1, 0]]], np.float32)
    meta = {"names": "['car', 'van', 'truck', 'bus']", "gsd_m": "0.2", "stride": "32", "score_threshold": "0.5"}
    p = constant_model(tmp_path / "free.onnx", out, meta, size=None)
    det = OnnxConfig(str(p)).build()
    assert det.dynamic and det.score_threshold == 0.5
    # a frame at 0.1 m/px is resampled by 0.5, so model pixels are 2 frame pixels
    img = np.zeros((200, 300, 3), np.uint8)
    res = det.on_item(_gf(img, 0.1))[1]
    assert np.allclose(res.xyxy, [[20, 20, 60, 40], [80, 16, 120, 32]])
    assert res.cls.tolist() == [1, 2]  # van, truck: the model's names mapped onto harpy's classes
    assert det._letterbox(img, det.scale_for(0.1))[0].shape == (1, 3, 128, 160)  # 100 x 150 padded to stride 32
    # its own threshold is overridden by the configuration's
    assert len(OnnxConfig(str(p), score_threshold=0.05).build().on_item(_gf(img, 0.1))[1].xyxy) == 3
    # no usable ground resolution: the frame as it is
    assert np.allclose(det.on_item(_gf(img, float("nan")))[1].xyxy[0], [10, 10, 30, 20])


def test_the_rear_of_a_truck_found_twice_is_dropped_but_not_a_car_beside_it():
    from harpy.operators.onnx_detect import contained

    truck = [100, 50, 180, 62]           # 80 x 12 px, along x
    rear = [101, 51, 125, 61]            # inside it, on its long axis
    car_beside = [120, 60, 142, 70]      # overlaps its edge only
    square = [300, 300, 340, 340]        # a box with no long axis
    inside_square = [305, 305, 315, 315]
    m = contained(np.array([truck, rear, car_beside, square, inside_square], float), 0.8)
    assert m.tolist() == [False, True, False, False, False]


# metadata a model file carries: each malformed value is one line naming the file and the key
BAD_META = [
    ({"names": "{}"}, "names = '{}'"),
    ({"names": "[[1, 2"}, "names = '[[1, 2'"),
    ({"names": "42"}, "names = '42'"),
    ({"names": "{1: 'car', 5: 'bus'}"}, "class indices"),
    ({"names": "['car']", "stride": "0"}, "stride = 0"),
    ({"names": "['car']", "stride": "abc"}, "stride = 'abc'"),
    ({"names": "['car']", "stride": "1e9"}, "stride = 1000000000"),
    ({"names": "['car']", "gsd_m": "-1"}, "gsd_m = -1.0"),
    ({"names": "['car']", "gsd_m": "nan"}, "gsd_m = nan"),
    ({"names": "['car']", "score_threshold": "-1"}, "score_threshold = -1.0"),
    ({"names": "['car']", "score_threshold": "high"}, "score_threshold = 'high'"),
    ({"names": "['car']", "end2end": "maybe"}, "end2end = 'maybe'"),
]


@pytest.mark.parametrize("meta, needle", BAD_META, ids=[m[1] for m in BAD_META])
def test_malformed_model_metadata_is_one_line_naming_file_and_key(tmp_path, meta, needle):
    p = constant_model(tmp_path / "m.onnx", np.zeros((1, 5, 6), np.float32), meta, size=None)
    with pytest.raises(BadInput) as e:
        OnnxConfig(model=str(p)).build()
    msg = str(e.value)
    assert msg.startswith(str(p)) and "metadata" in msg and needle in msg and "\n" not in msg, msg


def test_a_frame_resampled_past_the_size_bound_is_refused_not_allocated(tmp_path):
    p = constant_model(tmp_path / "m.onnx", np.zeros((1, 5, 6), np.float32),
                       {"names": "['car']", "end2end": "True", "gsd_m": "0.01"}, size=None)
    det = OnnxConfig(model=str(p)).build()
    with pytest.raises(BadInput, match="would be 64000x32000 px"):
        det.detect(np.zeros((320, 640, 3), np.uint8), det.scale_for(1.0))


@pytest.mark.parametrize("field, value", [("score_threshold", -1.0), ("nms_iou", 0.0), ("tile_px", 8), ("threads", 0),
                                          ("tile_overlap", 1.0), ("model", 3)])
def test_onnx_config_values_are_checked_on_construction(field, value):
    with pytest.raises(BadInput, match=f"^{field} = "):
        OnnxConfig(**{"model": "m.onnx", field: value})


FREE = {"names": "['car', 'van', 'truck', 'bus']", "gsd_m": "0.2", "stride": "32", "end2end": "True",
        "score_threshold": "0.5"}


def test_a_padded_frame_maps_its_boxes_back_exactly(tmp_path):
    # model pixels: the image starts at (pad, pad); a frame at 0.1 m/px is resampled by 0.5
    pad = 32
    out = np.array([[[10 + pad, 10 + pad, 30 + pad, 20 + pad, 0.9, 0],    # a car: back to (20, 20)-(60, 40)
                     [pad - 20, 40, pad - 2, 50, 0.9, 0],                   # wholly in the left margin: dropped
                     [pad - 6, 60, pad + 10, 70, 0.8, 1],                   # across the edge, centre inside: clipped
                     [pad - 14, 80, pad + 4, 90, 0.8, 1]]], np.float32)    # across the edge, centre in the margin
    p = constant_model(tmp_path / "free.onnx", out, FREE, size=None)
    img = np.zeros((200, 300, 3), np.uint8)
    det = OnnxConfig(str(p), pad_px=pad).build()
    x, r, dx, dy = det._letterbox(img, det.scale_for(0.1))
    assert (dx, dy, r) == (pad, pad, 0.5) and x.shape == (1, 3, 192, 224)  # 100+64 x 150+64 up to stride 32
    res = det.on_item(_gf(img, 0.1))[1]
    assert res.xyxy.tolist() == [[20.0, 20.0, 60.0, 40.0], [0.0, (60 - pad) * 2.0, 20.0, (70 - pad) * 2.0]]
    # no margin: the same network output is read from the input's corner
    assert OnnxConfig(str(p)).build()._letterbox(img, 0.5)[2:] == (0, 0)


def test_a_stretched_still_is_resampled_per_axis_and_mapped_back(tmp_path):
    out = np.array([[[10, 10, 30, 20, 0.9, 0]]], np.float32)
    det = OnnxConfig(str(constant_model(tmp_path / "free.onnx", out, FREE, size=None)), pad_px=8).build()
    img = np.zeros((100, 100, 3), np.uint8)
    x, r, _, _ = det._letterbox(img, (0.5, 2.0))
    assert x.shape == (1, 3, 224, 96) and r.tolist() == [0.5, 2.0, 0.5, 2.0]  # 50+16 x 200+16 up to stride 32
    b, _, _ = det.detect(img, (0.5, 2.0))
    assert b.tolist() == [[(10 - 8) / 0.5, (10 - 8) / 2.0, (30 - 8) / 0.5, (20 - 8) / 2.0]]


@pytest.mark.parametrize("fill", ["grey", "mean", "reflect"])
def test_the_margin_is_filled_as_asked(tmp_path, fill):
    out = np.array([[[10, 10, 30, 20, 0.9, 0]]], np.float32)
    det = OnnxConfig(str(constant_model(tmp_path / "f.onnx", out, FREE, size=None)), pad_px=4, pad_fill=fill).build()
    img = np.zeros((24, 24, 3), np.uint8)
    img[:, :12] = (0, 100, 200)   # BGR: left half one colour, right half black
    img[0, 0] = (10, 20, 30)
    x, _, _, _ = det._letterbox(img)
    rgb = (x[0].transpose(1, 2, 0) * 255).round().astype(int)  # the input is RGB
    assert rgb.shape == (32, 32, 3) and rgb[4:28, 4:28].tolist() == img[..., ::-1].tolist()
    want = {"grey": [114, 114, 114], "mean": [round(x) for x in img.reshape(-1, 3).mean(0)[::-1]],
            "reflect": img[1, 1, ::-1].tolist()}[fill]  # mirrored about the first row and column
    assert rgb[3, 3].tolist() == want


def test_a_fixed_size_model_pads_inside_its_input(tmp_path):
    out = np.zeros((1, 84, 1), np.float32)
    out[0, :4, 0] = [32, 32, 16, 8]; out[0, 4 + 2, 0] = 0.9
    det = OnnxConfig(str(constant_model(tmp_path / "v8.onnx", out, COCO)), pad_px=8).build()
    boxes, _, _ = det.infer(IMG)  # 128x64 into 48 px wide: r = 0.375, image at (8, 20)
    r, dy = 48 / 128, (64 - 24) // 2
    assert boxes.tolist() == [[(24 - 8) / r, (28 - dy) / r, (40 - 8) / r, (36 - dy) / r]]
    with pytest.raises(BadInput, match="pad_px = 32 leaves nothing"):
        OnnxConfig(str(constant_model(tmp_path / "v8.onnx", out, COCO)), pad_px=32).build().infer(IMG)


def test_flipped_passes_are_mirrored_back_and_fused(tmp_path):
    # the network answers the same model pixels whatever it sees: in the unflipped frame the passes'
    # boxes are mirror images; those that overlap fuse into one, scored by their sum over the passes
    out = np.array([[[10, 10, 30, 20, 0.9, 0]]], np.float32)
    p = constant_model(tmp_path / "f.onnx", out, FREE, size=None)
    img = np.zeros((64, 40, 3), np.uint8)
    b, s, _ = OnnxConfig(str(p), flips="h", nms_iou=0.1).build().detect(img)
    assert b.tolist() == [[10.0, 10.0, 30.0, 20.0]] and s.tolist() == pytest.approx([0.9])  # symmetric about x = 20
    # top-bottom mirrors do not overlap: two clusters of two passes out of four, each half the score...
    b, s, _ = OnnxConfig(str(p), flips="hv", score_threshold=0.4).build().detect(img)
    assert sorted(b.tolist()) == [[10.0, 10.0, 30.0, 20.0], [10.0, 44.0, 30.0, 54.0]] and s.tolist() == pytest.approx([0.45] * 2)
    # ...so under the model's threshold (0.5) both go
    assert len(OnnxConfig(str(p), flips="hv").build().detect(img)[0]) == 0


def test_fusion_averages_by_score_and_takes_one_box_a_pass():
    from harpy.operators.onnx_detect import fuse

    boxes = np.array([[0, 0, 10, 10], [2, 0, 12, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.3, 0.6, 0.8])
    b, s, c = fuse(boxes, scores, np.zeros(4, np.int8), 2, 0.5)
    # the two strongest of the cluster fuse (0.9 at x 0, 0.6 at x 1); the third, weakest, is a duplicate
    assert np.allclose(b, [[0.4, 0, 10.4, 10], [50, 50, 60, 60]])
    assert s.tolist() == pytest.approx([0.75, 0.4])


@pytest.mark.parametrize("field, value", [("pad_px", -1), ("pad_px", 1000), ("pad_fill", "zeros"), ("flips", "x")])
def test_padding_and_flip_fields_are_checked(field, value):
    with pytest.raises(BadInput, match=f"^{field} = "):
        OnnxConfig(**{"model": "m.onnx", field: value})


@pytest.mark.parametrize("fill", ["grey", "mean", "reflect"])
@pytest.mark.parametrize("pad", [0, 4])
@pytest.mark.parametrize("size", [None, 64])
def test_the_reused_input_holds_the_bytes_of_a_fresh_canvas(tmp_path, fill, pad, size):
    """The input written into this thread's buffer is bit for bit the planes of the canvas OpenCV
    builds (what the network saw before the buffer), frame after frame of the same geometry, after
    a frame of another size, and where the margin's colour changes (mean)."""
    import cv2

    out = np.array([[[10, 10, 30, 20, 0.9, 0]]], np.float32)
    meta = FREE if size is None else {k: v for k, v in FREE.items() if k != "gsd_m"}
    det = OnnxConfig(str(constant_model(tmp_path / "m.onnx", out, meta, size=size)), pad_px=pad, pad_fill=fill).build()
    rng = np.random.default_rng(0)
    shapes = [(50, 70), (50, 70), (33, 90), (50, 70), (1, 9)]
    for k, (h, w) in enumerate(shapes):
        img = rng.integers(0, 256, (h, w, 3), np.uint8)
        x, r, dx, dy = det._letterbox(img, 0.75 if size is None else 1.0)
        x = x.copy()
        if size is None:
            nw, nh = max(1, round(w * 0.75)), max(1, round(h * 0.75))
            ph, pw = x.shape[2:]
        else:
            nw, nh, ph, pw = max(1, round(w * r)), max(1, round(h * r)), size, size
        src = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
        want = det._planar_rgb(det._canvas(src, dy, dx, ph, pw))
        assert x.dtype == want.dtype and x.shape == want.shape and x.tobytes() == want.tobytes(), (k, h, w)


def test_the_shipped_models_bits_do_not_depend_on_how_the_session_runs(occlusion_short):
    """Our session (2 threads that sleep between runs) gives the network outputs, bit for bit, of
    sessions whose threads spin (ONNX Runtime's default) and of 1 and 4 threads, on frames of a
    recording at their working ground resolution."""
    import onnxruntime as ort

    from harpy.pipeline import DEFAULT_MODEL
    from harpy.schemas import topics
    from harpy.streams.reader import LogReader
    from harpy.streams.runtime import Runtime, Step
    from harpy.schemas.messages import Frame

    frames = []
    Runtime([Step("f", (Frame,), fn=lambda fr: (frames.append(fr.image), [])[1])], lambda _: None).run(
        LogReader(occlusion_short), stop_after=400)
    assert len(frames) >= 3
    det = OnnxConfig(str(DEFAULT_MODEL)).build()
    xs = [det._letterbox(img, 0.75)[0].copy() for img in frames[:3]]
    ours = [det.sess.run(None, {det.input_name: x})[0] for x in xs]
    for threads, spin in ((2, "1"), (1, "1"), (4, "0")):
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.add_session_config_entry("session.intra_op.allow_spinning", spin)
        other = ort.InferenceSession(str(DEFAULT_MODEL), so, providers=["CPUExecutionProvider"])
        for x, a in zip(xs, ours):
            assert other.run(None, {det.input_name: x})[0].tobytes() == a.tobytes(), (threads, spin)


def test_a_still_smaller_than_the_graphs_top_k_is_padded_not_a_failure():
    # our model keeps its 512 best cells at stride 4: a 64 x 64 input has 256, and ONNX Runtime's TopK
    # failed with an error that blamed the metadata (harpy eval --images --gsd auto's first rounds)
    from pathlib import Path
    model = Path(__file__).resolve().parents[2] / "models" / "harpy-vehicles.onnx"
    det = OnnxConfig(str(model)).build()
    img = np.full((40, 60, 3), 128, np.uint8)
    assert det._letterbox(img)[0].shape[2:] == (96, 96)  # 512 cells of 4 x 4 px at least, in steps of 32
    boxes = det.detect(img)
    assert boxes is not None
    det.detect_auto(np.full((300, 500, 3), 128, np.uint8))  # enlarges from small steps: no failure either


def test_a_frame_turned_to_the_road_gives_tight_road_boxes_and_the_frame_boxes_round_them(tmp_path):
    from dataclasses import replace
    # the model's boxes are in the turned canvas: a 300 x 200 frame turned by 30 degrees clockwise on the
    # screen (turn_deg -30) fills a canvas of 360 x 324 px; at gsd NaN the canvas is fed as it is
    out = np.array([[[150, 150, 190, 166, 0.9, 0],    # a 40 x 16 px car near the middle: kept
                     [2, 2, 20, 10, 0.9, 0]]], np.float32)  # the canvas's corner, off the frame: dropped
    p = constant_model(tmp_path / "free.onnx", out, FREE, size=None)
    det = OnnxConfig(str(p)).build()
    gf = _gf(np.zeros((200, 300, 3), np.uint8), float("nan"))
    gf = type(gf)(gf.frame, replace(gf.ctx, turn_deg=-30.0))
    res = det.on_item(gf)[1]
    assert len(res) == 1 and res.xyxy_road is not None
    w, h = res.xyxy_road[0, 2:] - res.xyxy_road[0, :2]
    assert (w, h) == (pytest.approx(40.0), pytest.approx(16.0))  # the road frame holds the box as the network drew it
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    fw, fh = res.xyxy[0, 2:] - res.xyxy[0, :2]
    assert (fw, fh) == (pytest.approx(40 * c + 16 * s), pytest.approx(40 * s + 16 * c))  # the frame box holds it turned
    assert np.allclose(res.xyxy, res.xyxy_ref)  # identity registration
    # the box's centre, through the road frame's map back to the frame, is the frame box's centre
    road = gf.ctx.turned()
    rc = (res.xyxy_road[0, :2] + res.xyxy_road[0, 2:]) / 2
    assert np.allclose(road.ref_to_frame(rc[None])[0], (res.xyxy[0, :2] + res.xyxy[0, 2:]) / 2)
    # no turn: the frame as before, and no road boxes
    assert det.on_item(_gf(np.zeros((200, 300, 3), np.uint8), float("nan")))[1].xyxy_road is None
