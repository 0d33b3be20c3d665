"""Real nadir aerial images of vehicles, with box labels, under licences that allow a shipped model.

The images live outside every git tree, in a data folder (``$HARPY_REAL_DATA``, default
``../data`` beside the repository), one folder per set, one sub-folder per part of a set whose
licence or camera differs, each part laid out as Ultralytics/Roboflow export it::

    ../data/aerial-cars-minsk-kit/
        kit-ais/images/*.png       kit-ais/labels/*.txt        (KIT AIS, CC BY 3.0)
        minsk-drone/images/*.jpg   minsk-drone/labels/*.txt    (Y. Kharuzhy / Minsk OSM, CC BY-SA)
        minsk-oblique/...          (the same source's oblique stills: read only when asked for)
    ../data/cars-overhead-view/
        junkyard/...               (Roboflow "Cars - Overhead View" v3, Public Domain: valid + test)
        junkyard-augmented/...     (its 3x augmented train split: read only when asked for)

A label file has one ``class cx cy w h`` line per box, normalised to the image's size. The set's
README (``../data/README.md``) says where each part comes from, its licence and its counts; the
model card credits them.

``aerial-cars-minsk-kit`` is the original of ``../shared/data/aerial-cars`` (the evaluation set,
a 416 x 416 stretched, augmented Roboflow copy of these very images, every scene in each of its
splits): train on it only with another held-out set, or check on it split by scene
(:func:`scene_of`), never both with ``aerial-cars``.

:func:`iter_images` yields :class:`RealImage` (RGB image, boxes in pixels, classes, ground
resolution or None) in one fixed order (part, then file name). The sets carry no ground
resolution, so ``gsd_m`` is None and :func:`estimate_gsd` measures it from the labelled cars
(a car is taken as 4.5 m long); :func:`to_working_resolution` resamples an image and its boxes
so that its cars come to the detector's 0.2 m/px (a car about 22 x 9 px)::

    >>> from harpy.detector import real
    >>> for r in real.iter_images():                       # doctest: +SKIP
    ...     img, boxes, scale = real.to_working_resolution(r.image, r.boxes, r.gsd_m, r.classes)
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from harpy.streams.errors import BadInput

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
WORKING_GSD_M = 0.2  # the detector's working ground resolution (models/README.md, metadata gsd_m)
CAR_LENGTH_M = 4.5  # a typical car's length, the yardstick for a set whose resolution is not given

# Sets fetched by the data task; each part's vehicle classes and the class that is a car.
SETS = {
    "aerial-cars-minsk-kit": {
        "parts": ("kit-ais", "minsk-drone"),  # the nadir parts, read by default
        "extra_parts": ("minsk-oblique",),  # 5 oblique stills of the same source: only when asked for
        "names": ("car", "truck", "bus", "minibus", "cyclist"),
        "vehicles": (0, 1, 2, 3),  # cyclists are not vehicles to the detector
        "car": 0,
        "shippable": ("kit-ais",),  # parts whose licence allows shipping weights trained on them (minsk: CC BY-SA)
    },
    # "Cars - Overhead View" v3 (Roboflow Universe, Public Domain): a nadir drone video over a car lot,
    # 416 x 416 frames stretched from 16:9 (a pixel covers 16/9 as much ground along x as along y)
    "cars-overhead-view": {
        "parts": ("junkyard",),  # the export's valid + test frames, not augmented
        "extra_parts": ("junkyard-augmented",),  # its 3x augmented train split (flips, quarter turns, +-5 degrees)
        "names": ("car",),
        "vehicles": (0,),
        "car": 0,
        "shippable": ("junkyard", "junkyard-augmented"),
        "pixel_aspect": {"junkyard": 16 / 9},  # the augmented part's quarter turns swap the axes: per image
    },
}
DEFAULT_SET = "aerial-cars-minsk-kit"


def split_part(name: str) -> tuple[str, str]:
    """``SET/PART`` or a bare ``PART`` of the default set, as (set, part).

    >>> split_part("kit-ais"), split_part("cars-overhead-view/junkyard")
    (('aerial-cars-minsk-kit', 'kit-ais'), ('cars-overhead-view', 'junkyard'))
    """
    set_name, _, part = name.rpartition("/")
    return (set_name or DEFAULT_SET), part


def shippable(name: str) -> bool:
    """Whether the licence of part ``name`` (``SET/PART`` or ``PART``) allows shipping weights trained on it."""
    set_name, part = split_part(name)
    return part in SETS.get(set_name, {}).get("shippable", ())


@dataclass(frozen=True)
class RealImage:
    """One labelled still: ``image`` (H, W, 3) RGB uint8; ``boxes`` (n, 4) x0, y0, x1, y1 in pixels;
    ``classes`` (n,) the set's class index; ``gsd_m`` metres per pixel, None where the set does not
    give it; ``name`` ``part/file`` for messages and splits."""

    name: str
    image: np.ndarray
    boxes: np.ndarray
    classes: np.ndarray
    gsd_m: float | None
    pixel_aspect: float = 1.0  # ground size of a pixel along x over along y (1: square; a stretched export: not)


def default_root() -> Path:
    """The data folder: ``$HARPY_REAL_DATA``, or ``../data`` beside the repository."""
    env = os.environ.get("HARPY_REAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "data"


def set_folder(root: Path | None = None, set_name: str = DEFAULT_SET) -> Path:
    """The folder of ``set_name`` under ``root`` (default :func:`default_root`); it may be absent."""
    if set_name not in SETS:
        raise BadInput(f"real image set {set_name!r}: unknown (known: {', '.join(sorted(SETS))})")
    return Path(root if root is not None else default_root()) / set_name


def read_labels(path: Path, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (n, 4) in pixels and classes (n,) from a YOLO label file of a ``w`` x ``h`` image (none if absent)."""
    rows = []
    if path.exists():
        for k, line in enumerate(path.read_text().splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            try:
                c, cx, cy, bw, bh = (float(v) for v in parts[:5])
            except ValueError:
                raise BadInput(f"{path}: line {k}: not 'class cx cy w h'") from None
            if not (bw > 0 and bh > 0 and c >= 0 and c == int(c)):
                raise BadInput(f"{path}: line {k}: class {parts[0]}, size {parts[3]} x {parts[4]}: expected a "
                               "class index >= 0 and a positive width and height")
            rows.append((c, cx, cy, bw, bh))
    a = np.array(rows, float).reshape(-1, 5)
    boxes = np.c_[(a[:, 1] - a[:, 3] / 2) * w, (a[:, 2] - a[:, 4] / 2) * h,
                  (a[:, 1] + a[:, 3] / 2) * w, (a[:, 2] + a[:, 4] / 2) * h]
    boxes = np.clip(boxes, 0, [w, h, w, h])  # a box is the visible part of a vehicle cut by the border
    return boxes, a[:, 0].astype(int)


def iter_images(root: Path | None = None, set_name: str = DEFAULT_SET, parts: tuple[str, ...] | None = None,
                vehicles_only: bool = True) -> Iterator[RealImage]:
    """Yield every labelled image of ``set_name`` in a fixed order: part (as listed in SETS), then file name.

    ``parts`` picks parts (default the set's nadir parts, SETS[...]["parts"]); ``vehicles_only`` drops boxes of classes that
    are not vehicles (the set's cyclists). Raises :class:`BadInput` naming the folder when the set
    is absent, and naming the file when an image is unreadable or a label line malformed.
    """
    folder = set_folder(root, set_name)  # raises on an unknown set
    spec = SETS[set_name]
    if not folder.is_dir():
        raise BadInput(f"{folder}: real image set absent (fetch it as ../data/README.md says, or set HARPY_REAL_DATA)")
    for part in parts or spec["parts"]:
        known = spec["parts"] + spec.get("extra_parts", ())
        if part not in known:
            raise BadInput(f"{set_name}: no part {part!r} (parts: {', '.join(known)})")
        img_dir = folder / part / "images"
        if not img_dir.is_dir():
            raise BadInput(f"{img_dir}: absent (expected images/ and labels/ in YOLO format)")
        for p in sorted(q for q in img_dir.iterdir() if q.suffix.lower() in IMAGE_EXT):
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None:
                raise BadInput(f"{p}: not a readable image")
            h, w = bgr.shape[:2]
            boxes, cls = read_labels(folder / part / "labels" / (p.stem + ".txt"), w, h)
            if vehicles_only:
                keep = np.isin(cls, spec["vehicles"])
                boxes, cls = boxes[keep], cls[keep]
            aspect = spec.get("pixel_aspect", {}).get(part)
            if aspect is None and "pixel_aspect" in spec and len(boxes):  # turned a quarter or not: by the cars
                w_px, h_px = np.median(boxes[:, 2] - boxes[:, 0]), np.median(boxes[:, 3] - boxes[:, 1])
                a0 = next(iter(spec["pixel_aspect"].values()))
                aspect = a0 if h_px >= w_px else 1.0 / a0
            yield RealImage(f"{part}/{p.name}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), boxes, cls, None, aspect or 1.0)


def load(root: Path | None = None, set_name: str = DEFAULT_SET, parts: tuple[str, ...] | None = None
         ) -> Iterator[tuple[np.ndarray, np.ndarray, float | None]]:
    """:func:`iter_images` as plain ``(image RGB uint8, boxes xyxy px, gsd_m or None)`` triples, vehicles only."""
    for r in iter_images(root, set_name, parts):
        yield r.image, r.boxes, r.gsd_m


def scene_of(name: str) -> str:
    """The scene an image belongs to: its part and file stem less a trailing frame number.

    Frames of one video (``DJI_0005-0018``, ``DJI_0005-0019``) or one image sequence (``MOS155``,
    ``MOS156``) are near-duplicates: split training from checking by scene, never by image.

    >>> scene_of("minsk-drone/DJI_0005-0018.jpg"), scene_of("kit-ais/MOS155.png")
    ('minsk-drone/DJI_0005', 'kit-ais/MOS')
    """
    part, _, file = name.rpartition("/")
    stem = re.sub(r"-?\d+$", "", file.rsplit(".", 1)[0])
    return f"{part}/{stem}" if part else stem


def estimate_gsd(boxes: np.ndarray, classes: np.ndarray | None = None, car_class: int = 0,
                 car_length_m: float = CAR_LENGTH_M) -> float | None:
    """Metres per pixel from the labelled cars' size: ``car_length_m`` over the median long side of their boxes.

    Only boxes of ``car_class`` count when ``classes`` is given (buses and trucks are longer).
    An axis-aligned box of a 4.5 x 1.8 m car at any heading has a long side of 4.45-4.85 m, so the
    estimate is within about 8% of the truth for a set of real cars; a longer ``car_length_m``
    (a set of estates and vans) gives a coarser figure. None when there is no car.

    >>> estimate_gsd(np.array([[0, 0, 45, 18], [10, 10, 19, 55.]]))
    0.1
    """
    b = np.asarray(boxes, float).reshape(-1, 4)
    if classes is not None:
        b = b[np.asarray(classes) == car_class]
    long_px = np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])
    long_px = long_px[long_px > 0]
    if long_px.size == 0:
        return None
    return float(car_length_m / np.median(long_px))


def to_working_resolution(image: np.ndarray, boxes: np.ndarray, gsd_m: float | None = None,
                          classes: np.ndarray | None = None, target_gsd_m: float = WORKING_GSD_M,
                          car_class: int = 0, pixel_aspect: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Resample ``image`` and ``boxes`` so that one pixel is ``target_gsd_m`` on the ground.

    ``gsd_m`` is the image's own ground resolution (along y); when None it is measured from the
    labelled cars (:func:`estimate_gsd`, their boxes' x first stretched by ``pixel_aspect``).
    ``pixel_aspect``: a pixel's ground size along x over along y (a 16:9 frame stretched to a
    square: 16/9), so x is resampled by that much more and the result has square pixels. Returns
    (image, boxes, scale), ``scale`` the factor applied along y (``gsd_m / target_gsd_m``: below 1
    shrinks, with area averaging; above 1 enlarges, bilinear). An image with neither a ground
    resolution nor a car is returned as it is (scale 1). Raising ``target_gsd_m`` makes the cars smaller.
    """
    b0 = np.asarray(boxes, float).reshape(-1, 4)
    g = gsd_m if gsd_m is not None else estimate_gsd(b0 * [pixel_aspect, 1, pixel_aspect, 1], classes, car_class)
    if g is None or not np.isfinite(g) or g <= 0:
        return image, b0, 1.0
    scale = g / target_gsd_m
    h, w = image.shape[:2]
    nw, nh = max(1, round(w * scale * pixel_aspect)), max(1, round(h * scale))
    interp = cv2.INTER_AREA if scale * max(1.0, pixel_aspect) < 1 else cv2.INTER_LINEAR  # shrinking both ways: area
    out = cv2.resize(image, (nw, nh), interpolation=interp)
    b = np.asarray(boxes, float).reshape(-1, 4) * [nw / w, nh / h, nw / w, nh / h]  # each axis's exact factor
    return out, b, scale
