"""Real labelled nadir stills (harpy/detector/real.py): reading, GSD from car sizes, resampling to 0.2 m/px."""

import cv2
import numpy as np
import pytest

from harpy.detector import real
from harpy.streams.errors import BadInput

SET = real.set_folder()


def _write_set(root, part_files):
    """A tiny set in the layout real.py reads: {part: {stem: (image BGR, label text)}}."""
    folder = root / real.DEFAULT_SET
    for part, files in part_files.items():
        (folder / part / "images").mkdir(parents=True)
        (folder / part / "labels").mkdir(parents=True)
        for stem, (img, text) in files.items():
            cv2.imwrite(str(folder / part / "images" / f"{stem}.png"), img)
            (folder / part / "labels" / f"{stem}.txt").write_text(text)
    return folder


def test_reads_yolo_labels_in_pixels_rgb_in_fixed_order(tmp_path):
    img = np.zeros((100, 200, 3), np.uint8)
    img[:, :, 0] = 255  # blue in BGR: must come back as RGB (0, 0, 255)
    files = {"b": (img, "0 0.5 0.5 0.1 0.2\n4 0.2 0.2 0.05 0.05\n"), "a": (img, "2 0.25 0.5 0.5 1.0\n")}
    _write_set(tmp_path, {"minsk-drone": files, "kit-ais": {"z": (img, "")}})
    got = list(real.iter_images(tmp_path))
    assert [r.name for r in got] == ["kit-ais/z.png", "minsk-drone/a.png", "minsk-drone/b.png"]
    assert got[0].boxes.shape == (0, 4)
    assert tuple(got[1].image[0, 0]) == (0, 0, 255) and got[1].image.dtype == np.uint8
    np.testing.assert_allclose(got[1].boxes, [[0, 0, 100, 100]])
    np.testing.assert_allclose(got[2].boxes, [[90, 40, 110, 60]])  # the cyclist (class 4) dropped
    assert got[2].classes.tolist() == [0] and got[2].gsd_m is None
    assert len(list(real.iter_images(tmp_path, vehicles_only=False))[2].boxes) == 2
    triples = list(real.load(tmp_path, parts=("minsk-drone",)))
    assert len(triples) == 2 and len(triples[0]) == 3


@pytest.mark.parametrize("text, msg", [("0 0.5 x 0.1 0.1", "line 1: not 'class cx cy w h'"),
                                       ("0 0.5 0.5 0 0.1", "line 1: class 0, size 0 x 0.1")])
def test_a_bad_label_line_names_the_file_and_line(tmp_path, text, msg):
    _write_set(tmp_path, {"kit-ais": {"a": (np.zeros((8, 8, 3), np.uint8), text)}, "minsk-drone": {}})
    with pytest.raises(BadInput, match=msg) as e:
        list(real.iter_images(tmp_path))
    assert "a.txt" in str(e.value)


def test_absent_set_unknown_set_and_part_are_one_line_errors(tmp_path):
    with pytest.raises(BadInput, match="real image set absent"):
        next(real.iter_images(tmp_path))
    with pytest.raises(BadInput, match="unknown"):
        real.set_folder(tmp_path, "visdrone")
    _write_set(tmp_path, {"kit-ais": {}})
    assert list(real.iter_images(tmp_path, parts=("kit-ais",))) == []
    with pytest.raises(BadInput, match="no part 'x'"):
        next(real.iter_images(tmp_path, parts=("x",)))


def test_scenes_group_the_frames_of_one_video_or_sequence():
    names = ["kit-ais/MOS155.png", "kit-ais/MOS74.png", "kit-ais/MunichStreet02-MOS74.png",
             "minsk-drone/DJI-00760-00001.jpg", "minsk-drone/DJI_0005-0018.jpg", "minsk-drone/DJI_0005-0204.jpg"]
    assert [real.scene_of(n) for n in names] == ["kit-ais/MOS", "kit-ais/MOS", "kit-ais/MunichStreet02-MOS",
                                                 "minsk-drone/DJI-00760", "minsk-drone/DJI_0005",
                                                 "minsk-drone/DJI_0005"]


def test_gsd_from_car_sizes_uses_cars_only_and_the_median():
    cars = np.array([[0, 0, 45, 18], [0, 0, 18, 45], [0, 0, 50, 20]], float)  # long sides 45, 45, 50 px
    assert real.estimate_gsd(cars) == pytest.approx(0.1)
    bus = np.array([[0, 0, 120, 25]], float)
    both = np.r_[cars, bus, bus, bus, bus]
    assert real.estimate_gsd(both, np.array([0, 0, 0, 2, 2, 2, 2])) == pytest.approx(0.1)
    assert real.estimate_gsd(np.zeros((0, 4))) is None
    assert real.estimate_gsd(bus, np.array([2])) is None


def test_resampling_brings_cars_to_the_working_size():
    img = np.zeros((400, 600, 3), np.uint8)
    boxes = np.array([[100, 100, 190, 136], [300, 200, 336, 290]], float)  # 90 px cars: 0.05 m/px
    out, b, scale = real.to_working_resolution(img, boxes)
    assert scale == pytest.approx(0.25) and out.shape == (100, 150, 3)
    np.testing.assert_allclose(b[0], [25, 25, 47.5, 34])
    out2, b2, s2 = real.to_working_resolution(img, boxes, gsd_m=0.4)  # a given GSD wins over the cars
    assert s2 == pytest.approx(2.0) and out2.shape == (800, 1200, 3)
    np.testing.assert_allclose(b2, boxes * 2)
    same, b3, s3 = real.to_working_resolution(img, np.zeros((0, 4)))
    assert s3 == 1.0 and same is img and b3.shape == (0, 4)


@pytest.mark.skipif(not SET.is_dir(), reason=f"{SET} is absent: fetch it as ../data/README.md says "
                                             "(or point HARPY_REAL_DATA at the data folder)")
def test_the_fetched_set_reads_and_resamples_to_working_size():
    n_img, n_box, car_px = 0, 0, []
    names = []
    for r in real.iter_images():
        h, w = r.image.shape[:2]
        assert r.image.dtype == np.uint8 and r.image.shape[2] == 3
        assert (r.boxes[:, 2] > r.boxes[:, 0]).all() and (r.boxes[:, 3] > r.boxes[:, 1]).all()
        assert r.boxes.min() >= 0 and (r.boxes[:, [0, 2]] <= w).all() and (r.boxes[:, [1, 3]] <= h).all()
        img, b, scale = real.to_working_resolution(r.image, r.boxes, r.gsd_m, r.classes)
        cars = b[r.classes == 0]
        car_px.append(np.median(np.maximum(cars[:, 2] - cars[:, 0], cars[:, 3] - cars[:, 1])))
        n_img, n_box = n_img + 1, n_box + len(r.boxes)
        names.append(r.name)
    assert names == sorted(names, key=lambda s: (s.split("/")[0] != "kit-ais", s))
    assert n_img == 117 and n_box == 3489  # ../data/README.md's counts
    assert len({real.scene_of(n) for n in names}) == 7
    assert np.median(car_px) == pytest.approx(real.CAR_LENGTH_M / real.WORKING_GSD_M, rel=0.03)


def test_a_stretched_export_is_resampled_to_square_pixels_along_each_axis():
    img = np.zeros((416, 416, 3), np.uint8)
    # cars 1.8 x 4.5 m along y at 0.05 m/px along y, squeezed along x by 16/9 (a 16:9 frame stretched square)
    w = 36 / (16 / 9)
    boxes = np.array([[100, 100, 100 + w, 190], [200, 50, 200 + w, 140]], float)
    out, b, scale = real.to_working_resolution(img, boxes, pixel_aspect=16 / 9)
    assert scale == pytest.approx(0.25)  # along y, from the cars' length
    assert out.shape == (104, round(416 * 0.25 * 16 / 9), 3)
    wh = np.c_[b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]]
    np.testing.assert_allclose(wh, [[9, 22.5]] * 2, rtol=0.02)  # 1.8 x 4.5 m at 0.2 m/px: square pixels again
    _, b1, s1 = real.to_working_resolution(img, boxes)  # as if square: the cars come out too thin
    assert s1 == pytest.approx(0.25) and (b1[:, 2] - b1[:, 0]).max() < 6


def test_parts_of_other_sets_are_named_set_slash_part_with_their_licence_and_aspect(tmp_path):
    folder = tmp_path / "cars-overhead-view"
    for part, (bw, bh) in (("junkyard", (20, 90)), ("junkyard-augmented", (90, 20))):  # the second turned a quarter
        (folder / part / "images").mkdir(parents=True)
        (folder / part / "labels").mkdir(parents=True)
        cv2.imwrite(str(folder / part / "images" / "cars1.png"), np.zeros((416, 416, 3), np.uint8))
        (folder / part / "labels" / "cars1.txt").write_text(f"0 0.5 0.5 {bw / 416:.6f} {bh / 416:.6f}\n")
    assert real.split_part("cars-overhead-view/junkyard") == ("cars-overhead-view", "junkyard")
    assert real.split_part("kit-ais") == (real.DEFAULT_SET, "kit-ais")
    assert real.shippable("kit-ais") and real.shippable("cars-overhead-view/junkyard")
    assert not real.shippable("minsk-drone") and not real.shippable("nope/junkyard")
    (a,) = real.iter_images(tmp_path, "cars-overhead-view")  # the default part alone
    assert a.name == "junkyard/cars1.png" and a.pixel_aspect == pytest.approx(16 / 9)
    (t,) = real.iter_images(tmp_path, "cars-overhead-view", parts=("junkyard-augmented",))
    assert t.pixel_aspect == pytest.approx(9 / 16)  # cars along x: the squeeze is along y
    with pytest.raises(BadInput, match="no part"):
        list(real.iter_images(tmp_path, "cars-overhead-view", parts=("kit-ais",)))
