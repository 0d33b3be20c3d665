"""Train Harpy's own vehicle detector and export it to ONNX (``make model``; needs the ``train`` extra).

The model (:class:`Net`) is a compact anchor-free detector in the manner of CenterNet / TTFNet,
for top-down vehicles at the working ground resolution (``synth.WORK_GSD_M``, 0.2 m/px, where a
car is about 22 x 9 px): a plain VGG-like backbone to stride 16, a two-step feature pyramid back
to stride 4, and three heads at stride 4:

* ``heat``: one vehicle-centre heatmap (focal loss on elliptic Gaussians, as TTFNet);
* ``box``: distances from the cell centre to the four box edges (GIoU loss on every cell of the
  Gaussian's core, weighted by it: many supervised cells per vehicle, so it learns quickly);
* ``cls``: car / van / truck / bus (cross-entropy, only on images whose classes are known).

Decoding is part of the exported graph: 3 x 3 peak picking, top-K, gather. The ONNX file
takes (1, 3, H, W) RGB in [0, 1] of any H, W divisible by 32 and returns (1, K, 6) rows
``x0, y0, x1, y1, score, class`` (the ``end2end`` layout of :mod:`operators.onnx_detect`);
its metadata carry ``names``, ``gsd_m`` (the ground resolution to resample frames to) and
``stride``.

Training data, each batch drawn from three sources in shares given on the command line:

* :mod:`harpy.detector.synth` renders (seed ``--seed``), the rest of each batch, and with
  ``--plain N`` as many again with the vehicles drawn plain, as the highway scenarios draw them
  (synth v4 draws every vehicle in detail);
* the real road images of ``../shared/data/vehicles-oblique-ccby`` (train split only, CC BY 4.0,
  credited in the model card), shrunk so that their vehicles come near the working size
  (``--real-frac``);
* real nadir stills read by :mod:`harpy.detector.real` (``--nadir-frac``, parts ``--nadir-parts``,
  by default ``kit-ais`` alone: KIT AIS, CC BY 3.0), resampled to the working resolution from
  their cars' size (:func:`harpy.detector.real.to_working_resolution`), then cut into crops at
  random places with scale jitter, quarter turns, flips and colour jitter; where a crop runs
  past the image the rest is the grey (114) that ``operators.onnx_detect`` pads frames and tiles
  with (``pad_px``), so the model sees image borders as inference shows them. The set's
  Minsk part (CC BY-SA) is not for training: the licence of the weights would be unsettled.
  ``--nadir-export``, ``--nadir-shade``, ``--nadir-hard`` give shares of these crops other looks
  (:class:`NadirLooks`: squeezed, shrunk and JPEG'd like a dataset export; shaded; centred on the
  init model's false detections), and ``--nadir-noise``, ``--nadir-rotate``, ``--nadir-cutout``,
  ``--nadir-exposure``, ``--nadir-hue`` what an export or a user's pipeline does to a still
  (salt-and-pepper specks, small rotations with black corners and boxes redrawn round the turned
  ones, black squares, exposure shifts, a colour cast); off by default, drawing nothing.
  ``--nadir-rotate-box`` says what a turned crop's boxes are: round the turned boxes (default),
  round the turned cars (:func:`car_corners`), or no box loss at all.

``../shared/data/aerial-cars`` is never read here: it is the real-image evaluation set (and a
copy of the same originals, so the KIT AIS scenes in it are trained-on once ``kit-ais`` is).

``--init`` starts from earlier weights instead of random ones: a ``.pt`` state dict written by a
run of this module, or an ONNX file it exported (:func:`load_onnx`: the BatchNorm folded into
each convolution at export is unfolded again, with statistics measured on training batches, so
the net computes exactly what the file does and trains as a net whose BatchNorm it never lost).

Reproducible: the same seed, arguments, initial weights and thread count give the same weights
on one machine (torch deterministic algorithms, data order and augmentation from the seed).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from dataclasses import dataclass
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from harpy.streams.errors import BadInput

from . import real as real_images
from . import synth

ROOT = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("HARPY_SHARED") or ROOT.parent / "shared")  # ../shared beside the checkout, as tests/conftest.py
OBLIQUE = SHARED / "data" / "vehicles-oblique-ccby"
CROP = 256
STRIDE = 4
NAMES = ["car", "van", "truck", "bus"]
PAD_GREY = 114  # what operators.onnx_detect fills its margin with (pad_fill grey)
# the real nadir sets' class names (car truck bus minibus; cyclists are dropped by the loader) as ours
NAME_CLASS = {"car": 0, "van": 1, "minibus": 1, "truck": 2, "bus": 3}
PIPELINE_LOOKS = ("noise", "rotate", "cutout", "exposure", "hue")  # NadirLooks' export-pipeline fields, in its order


def conv(cin, cout, s=1, d=1):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, s, d, dilation=d, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Net(nn.Module):
    def __init__(self, c=(16, 32, 48, 64), head=24):
        super().__init__()
        c1, c2, c3, c4 = c
        self.s2 = conv(3, c1, 2)
        self.s4 = conv(c1, c2, 2)
        self.s8 = nn.Sequential(conv(c2, c3, 2), conv(c3, c3))
        self.s16 = nn.Sequential(conv(c3, c4, 2), conv(c4, c4), conv(c4, c4, d=2))
        self.lat16 = nn.Conv2d(c4, c3, 1)
        self.f8 = conv(c3, c3)
        self.lat8 = nn.Conv2d(c3, c2, 1)
        self.f4 = conv(c2, head)
        self.heat = nn.Conv2d(head, 1, 1)
        self.box = nn.Conv2d(head, 4, 1)
        self.cls = nn.Conv2d(head, len(NAMES), 1)
        nn.init.constant_(self.heat.bias, -4.6)

    def forward(self, x):
        x4 = self.s4(self.s2(x))
        x8 = self.s8(x4)
        x16 = self.s16(x8)
        f8 = self.f8(x8 + F.interpolate(self.lat16(x16), scale_factor=2.0, mode="nearest"))
        f4 = self.f4(x4 + F.interpolate(self.lat8(f8), scale_factor=2.0, mode="nearest"))
        return self.heat(f4), self.box(f4), self.cls(f4)


class Exported(nn.Module):
    """The net with its decoding: (1, 3, H, W) RGB 0-1 -> (1, K, 6) x0, y0, x1, y1, score, class."""

    def __init__(self, net: Net, k: int = 512):
        super().__init__()
        self.net, self.k = net, k

    def forward(self, x):
        hm, box, cls = self.net(x)
        heat = torch.sigmoid(hm)
        peak = F.max_pool2d(heat, 3, 1, 1)
        heat = heat * (peak == heat).to(heat.dtype)
        w = heat.shape[3]
        scores, idx = torch.topk(heat.flatten(1), self.k)
        ys = torch.div(idx, w, rounding_mode="floor").to(x.dtype)
        xs = (idx - torch.div(idx, w, rounding_mode="floor") * w).to(x.dtype)
        d = torch.gather(box.flatten(2), 2, idx[:, None, :].expand(-1, 4, -1))
        d = STRIDE * torch.exp(d.clamp(-6.0, 6.0))
        cx, cy = (xs + 0.5) * STRIDE, (ys + 0.5) * STRIDE
        c = torch.gather(cls.flatten(2), 2, idx[:, None, :].expand(-1, len(NAMES), -1)).argmax(1).to(x.dtype)
        return torch.stack([cx - d[:, 0], cy - d[:, 1], cx + d[:, 2], cy + d[:, 3], scores, c], -1)


# -- data -------------------------------------------------------------------------------------------
def _synth_one(args):
    seed, i, detail = args if len(args) == 3 else (*args, True)
    s = synth.sample(seed, i, detail=detail)
    return s["image"], np.c_[s["boxes"], s["visible"], s["cls"]].astype(np.float32)


def synth_set(seed: int, n: int, cache: Path, detail: bool = True) -> list:
    """``n`` renders of ``seed`` (``detail`` False: vehicles drawn plain), rendered once and cached in ``cache``."""
    f = cache / f"synth-v{synth.VERSION}-{seed}-{n}{'' if detail else '-plain'}.npz"
    if f.exists():
        z = np.load(f)
        images = z["images"]  # read once: each z["images"] reads the whole array again (n copies would not fit)
        return [(images[i], z[f"l{i}"]) for i in range(n)]
    with Pool(2) as pool:
        out = pool.map(_synth_one, [(seed, i, detail) for i in range(n)], chunksize=16)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, images=np.stack([o[0] for o in out]), **{f"l{i}": o[1] for i, o in enumerate(out)})
    return out


def oblique_set(split: str = "train") -> list:
    """The CC BY road images at half size, boxes xyxy px, visible 1, class unknown (-1)."""
    out = []
    for img_path in sorted(glob.glob(str(OBLIQUE / split / "images" / "*"))):
        lab = Path(img_path.replace("/images/", "/labels/")).with_suffix(".txt")
        img = cv2.imread(img_path, cv2.IMREAD_COLOR)
        if img is None or not lab.exists():
            continue
        img = cv2.resize(img, (320, 320), interpolation=cv2.INTER_AREA)
        rows = [list(map(float, ln.split()[:5])) for ln in lab.read_text().splitlines() if ln.strip()]
        a = np.array(rows, np.float32).reshape(-1, 5)
        b = np.c_[(a[:, 1] - a[:, 3] / 2) * 320, (a[:, 2] - a[:, 4] / 2) * 320, (a[:, 1] + a[:, 3] / 2) * 320,
                  (a[:, 2] + a[:, 4] / 2) * 320, np.ones(len(a)), -np.ones(len(a))].astype(np.float32)
        out.append((img, b))
    return out


def nadir_set(parts: tuple[str, ...] = ("kit-ais",), root: Path | None = None) -> list:
    """Real nadir stills at the working resolution (BGR), boxes xyxy px, visible 1, our class.

    Each image is resampled so that its cars are at ``synth.WORK_GSD_M`` (ground resolution from
    the labelled cars' median length, :func:`harpy.detector.real.estimate_gsd`). Raises
    :class:`streams.errors.BadInput` naming the folder when the set is absent."""
    out = []
    for part in parts:
        set_name, name = real_images.split_part(part)
        names = real_images.SETS[set_name]["names"] if set_name in real_images.SETS else ()
        for r in real_images.iter_images(root, set_name, parts=(name,)):
            img, boxes, _ = real_images.to_working_resolution(r.image, r.boxes, r.gsd_m, r.classes,
                                                              target_gsd_m=synth.WORK_GSD_M, pixel_aspect=r.pixel_aspect)
            cls = np.array([NAME_CLASS.get(names[int(c)], 0) for c in r.classes], np.float32)
            lab = np.c_[boxes, np.ones(len(boxes)), cls].astype(np.float32).reshape(-1, 6)
            out.append((np.ascontiguousarray(img[..., ::-1]), lab))
    return out


@dataclass(frozen=True)
class NadirLooks:
    """Extra looks of the real nadir crops, each a fraction of them (0: off, and no random number drawn,
    so a run without them draws the crops of the earlier trainer).

    ``export``: the crop as a dataset export and our resampling leave a still (what the
    ``aerial-cars`` stills look like once ``--gsd`` has resampled them): squeezed along one axis
    against the other by up to 25% (a 16:9 or 4:3 frame stretched to a square, resampled back with
    one pooled per-axis figure that does not fit every source), shrunk to 0.25-0.5 m/px along each
    axis on its own, JPEG-compressed there (quality 50-95), then resampled back to the working
    resolution (bilinear). ``shade``: a shadow (a dark band or blob, brightness x0.35-0.7) over
    part of the crop, cars included: shaded and dark cars. ``hard``: the crop centred on a false
    detection of the init model in the still (a hard negative: roofs, markings, kerbs), mined once
    at the start (:func:`mine_false_detections`).

    Then what a dataset export or a user's own pipeline does to a real still, after the crop and
    its colour jitter (:func:`_pipeline_look`, in this order): ``rotate``: turned by up to 10
    degrees about the crop's centre, the corners black or grey (a rotation of the whole frame),
    each box redrawn as the axis-aligned box round its turned box (as Roboflow redraws them: a car
    turned 7 degrees gets a box about 30% wider); ``exposure``: brightness shifted and contrast
    scaled by up to 25% each; ``hue``: a colour cast (each channel's gain 0.85-1.15, as a
    video's purple or a camera's white balance); ``cutout``: two to ten black squares of 8-16
    px (a vehicle over half under them is ignored, neither vehicle nor background); ``noise``:
    salt-and-pepper specks on 0.3-2% of the pixels of the crop shrunk by 0.6-0.9 and enlarged back
    (the specks of a 416 px export, resampled up by ``--gsd``)."""

    export: float = 0.0
    shade: float = 0.0
    hard: float = 0.0
    # what an export or a user's pipeline does to a real still (Roboflow's augmented train split of
    # aerial-cars: :func:`_pipeline_look`); each a fraction of the crops, 0 off and drawing nothing
    noise: float = 0.0
    rotate: float = 0.0
    cutout: float = 0.0
    exposure: float = 0.0
    hue: float = 0.0
    rotate_box: str = "turned"  # a turned crop's boxes: round the turned boxes, round the turned cars, or no box loss

    def any(self) -> bool:
        return any(v > 0 for v in (self.export, self.shade, self.hard, *self.pipeline()))

    def pipeline(self) -> tuple[float, ...]:
        return self.noise, self.rotate, self.cutout, self.exposure, self.hue


def _export_look(rng, img):
    """``img`` shrunk along each axis to 0.25-0.5 m/px (from the working 0.2), JPEG there, enlarged back."""
    h, w = img.shape[:2]
    fx, fy = (synth.WORK_GSD_M / rng.uniform(0.25, 0.5) for _ in range(2))
    small = cv2.resize(img, (max(8, round(w * fx)), max(8, round(h * fy))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, int(rng.uniform(50, 95))])
    return cv2.resize(cv2.imdecode(buf, cv2.IMREAD_COLOR), (w, h), interpolation=cv2.INTER_LINEAR)


def _shade(rng, img):
    """A soft shadow over part of ``img``: a band (a building's) or an ellipse (a tree's), x0.35-0.7."""
    h, w = img.shape[:2]
    mask = np.zeros((h, w), np.float32)
    if rng.random() < 0.5:
        a = rng.uniform(0, np.pi)
        n = np.array([np.cos(a), np.sin(a)])
        d = (np.mgrid[0:h, 0:w][::-1].transpose(1, 2, 0) - [w / 2, h / 2]) @ n
        off = rng.uniform(-0.3, 0.3) * w
        mask[d > off] = 1.0
    else:
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        ax = (int(rng.uniform(0.1, 0.4) * w), int(rng.uniform(0.1, 0.4) * h))
        cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
    mask = cv2.GaussianBlur(mask, (0, 0), rng.uniform(1, 6))
    k = rng.uniform(0.35, 0.7)
    out = img.astype(np.float32) * (1 - mask[..., None] * (1 - k))
    out[..., 0] *= 1 + 0.08 * mask  # shade is a little bluer than sunlight
    return np.clip(out, 0, 255).astype(np.uint8)


ROTATE_BOXES = ("turned", "car", "none")  # --nadir-rotate-box: what a turned crop's boxes are (NadirLooks.rotate_box)
CAR_ASPECT = 0.5  # width over length of a labelled car's box when the car lies along an image axis (KIT AIS: 11.5 / 22.5 px)


def car_corners(img, lab, aspect: float = CAR_ASPECT) -> np.ndarray:
    """The four corners (n, 4, 2) of each labelled car as the rectangle it is, not its axis-aligned box.

    A box whose short side is at most ``aspect`` of its long side holds a car along an image axis:
    the rectangle is the box. A squarer box holds a car turned by ``a`` off the box's long axis,
    with ``tan a = (t - aspect) / (1 - t * aspect)`` (``t`` the box's short over long side: the
    box of an ``L`` x ``aspect * L`` rectangle turned by ``a``), length ``L = long / (cos a +
    aspect * sin a)``; which diagonal (``+a`` or ``-a``) is read from the image: the sign of the
    structure tensor's ``sum(gx * gy)`` over the box (a car's long edges dominate it). Where that
    sign is unclear (under a tenth of the gradient energy) the rectangle is the box, as before."""
    b = np.asarray(lab, np.float32)[:, :4]
    box = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], 1).astype(np.float64)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32) if img.ndim == 3 else img.astype(np.float32)
    gx, gy = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    hh, ww = grey.shape
    for i, (x0, y0, x1, y1) in enumerate(b):
        w, h = x1 - x0, y1 - y0
        long_, short = max(w, h), min(w, h)
        if long_ <= 0 or short / long_ <= aspect:
            continue
        t = short / long_
        a = np.arctan2(t - aspect, 1 - t * aspect)
        ix0, iy0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
        ix1, iy1 = min(ww, int(np.ceil(x1))), min(hh, int(np.ceil(y1)))
        if ix1 - ix0 < 3 or iy1 - iy0 < 3:
            continue
        px, py = gx[iy0:iy1, ix0:ix1].astype(np.float64), gy[iy0:iy1, ix0:ix1].astype(np.float64)
        s, energy = (px * py).sum(), (px * px + py * py).sum()
        if energy <= 0 or abs(s) < 0.1 * energy:
            continue
        # the car's heading phi: a or -a off x when the box is wider than tall, 90 -+ a off x when taller;
        # edges along phi give gx * gy of the sign of -sin(2 phi)
        base = 0.0 if w >= h else np.pi / 2
        phi = next(p for p in (base + a, base - a) if np.sign(-np.sin(2 * p)) == np.sign(s))
        length = long_ / (np.cos(a) + aspect * np.sin(a))
        d = np.array([np.cos(phi), np.sin(phi)]) * length / 2
        n = np.array([-np.sin(phi), np.cos(phi)]) * aspect * length / 2
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        box[i] = [c - d - n, c + d - n, c + d + n, c - d + n]
    return box


def _rotate_look(rng, img, lab, box: str = "turned"):
    """``img`` turned by up to 10 degrees about its centre, corners black or grey; boxes: ``box`` "turned" (or
    "none") the boxes round the turned boxes, "car" the boxes round the turned cars (:func:`car_corners`)."""
    h, w = img.shape[:2]
    R = cv2.getRotationMatrix2D((w / 2, h / 2), float(rng.uniform(-10, 10)), 1.0)
    fill = (0, 0, 0) if rng.random() < 0.7 else (PAD_GREY,) * 3
    out = cv2.warpAffine(img, R, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
    return out, _boxes_after(lab, R, car_corners(img, lab) if box == "car" and len(lab) else None)


def _exposure_look(rng, img):
    """Brightness shifted by up to +-25% of full scale and contrast scaled by 0.75-1.25 about mid-grey."""
    g = rng.uniform(0.75, 1.25)
    b = rng.uniform(-0.25, 0.25) * 255
    return np.clip((img.astype(np.float32) - 128) * g + 128 + b, 0, 255).astype(np.uint8)


def _hue_look(rng, img):
    """A colour cast: each channel's gain 0.85-1.15 (a purple video, a camera's white balance)."""
    return np.clip(img.astype(np.float32) * rng.uniform(0.85, 1.15, 3), 0, 255).astype(np.uint8)


def _cutout_look(rng, img, lab):
    """Two to ten black squares of 8-16 px (a car is 22 x 9: as the export's squares look once resampled); a vehicle
    over half under them is ignored (visible 0.3)."""
    h, w = img.shape[:2]
    out = img.copy()
    mask = np.zeros((h, w), bool)
    for _ in range(int(rng.integers(2, 11))):
        s = int(rng.integers(8, 17))
        x, y = int(rng.integers(0, w - s + 1)), int(rng.integers(0, h - s + 1))
        mask[y:y + s, x:x + s] = True
    out[mask] = 0
    lab = lab.copy()
    for r in lab:
        x0, y0, x1, y1 = (int(round(v)) for v in r[:4])
        if x1 > x0 and y1 > y0 and mask[y0:y1, x0:x1].mean() > 0.5:
            r[4] = min(r[4], 0.3)
    return out, lab


def _noise_look(rng, img):
    """Salt-and-pepper specks on 0.3-2% of the pixels of ``img`` shrunk by 0.6-0.9, enlarged back (bilinear)."""
    h, w = img.shape[:2]
    f = rng.uniform(0.6, 0.9)
    small = cv2.resize(img, (max(8, round(w * f)), max(8, round(h * f))), interpolation=cv2.INTER_AREA)
    hit = rng.random(small.shape[:2]) < rng.uniform(0.003, 0.02)
    salt = rng.random(small.shape[:2]) < 0.5
    small[hit & salt] = 255
    small[hit & ~salt] = 0
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _pipeline_look(rng, looks, img, lab, info: dict | None = None):
    """:class:`NadirLooks`' export-pipeline looks on a crop, each with its own probability (none drawn when 0);
    ``info["rotated"]`` says whether the crop was turned."""
    if looks.rotate > 0 and rng.random() < looks.rotate:
        img, lab = _rotate_look(rng, img, lab, looks.rotate_box)
        if info is not None:
            info["rotated"] = True
    if looks.exposure > 0 and rng.random() < looks.exposure:
        img = _exposure_look(rng, img)
    if looks.hue > 0 and rng.random() < looks.hue:
        img = _hue_look(rng, img)
    if looks.cutout > 0 and rng.random() < looks.cutout:
        img, lab = _cutout_look(rng, img, lab)
    if looks.noise > 0 and rng.random() < looks.noise:
        img = _noise_look(rng, img)
    return img, lab


def mine_false_detections(model: Path, nadir_data: list, iou: float = 0.2) -> list:
    """Per still of ``nadir_data`` (at the working resolution), the centres (k, 2) of ``model``'s
    detections that overlap no labelled vehicle (IoU under ``iou``): the hard negatives of :class:`NadirLooks`."""
    from harpy.operators.onnx_detect import OnnxConfig

    det = OnnxConfig(str(model), threads=1).build()
    out = []
    for img, lab in nadir_data:
        boxes, _, _ = det.detect(img, 1.0)
        if len(boxes) and len(lab):
            t = lab[:, :4]
            x0 = np.maximum(boxes[:, None, 0], t[None, :, 0]); y0 = np.maximum(boxes[:, None, 1], t[None, :, 1])
            x1 = np.minimum(boxes[:, None, 2], t[None, :, 2]); y1 = np.minimum(boxes[:, None, 3], t[None, :, 3])
            inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
            area = lambda b: (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
            ious = inter / (area(boxes)[:, None] + area(t)[None, :] - inter + 1e-9)
            boxes = boxes[ious.max(1) < iou]
        out.append(np.c_[(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2].reshape(-1, 2))
    return out


def augment_nadir(rng, img, lab, scale_range=(0.85, 1.2), looks: NadirLooks = NadirLooks(), hard=None,
                  info: dict | None = None):
    """A CROP x CROP crop of a large real still: centred on a random vehicle (half the time) or
    anywhere, scaled, turned by quarter turns, flipped; past the image's edge the padding grey.
    Colours jittered as the renders are (:func:`harpy.detector.synth._photometric`, without its
    dusk), four times in five, the margin left grey. ``looks``: :class:`NadirLooks` (``hard``:
    the still's mined false detections, centres (k, 2)); ``info``: a dict told ``rotated`` (:func:`_pipeline_look`)."""
    h, w = img.shape[:2]
    if looks.hard > 0 and hard is not None and len(hard) and rng.random() < looks.hard:
        cx, cy = hard[rng.integers(len(hard))] + rng.uniform(-0.3, 0.3, 2) * CROP
    elif len(lab) and rng.random() < 0.5:
        b = lab[rng.integers(len(lab))]
        cx, cy = (b[0] + b[2]) / 2 + rng.uniform(-0.4, 0.4) * CROP, (b[1] + b[3]) / 2 + rng.uniform(-0.4, 0.4) * CROP
    else:
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    s = rng.uniform(*scale_range)
    k = int(rng.integers(4))
    M = cv2.getRotationMatrix2D((float(cx), float(cy)), 90 * k, s)
    M[:, 2] += (CROP / 2 - cx, CROP / 2 - cy)
    if rng.random() < 0.5:
        M[0] = -M[0]; M[0, 2] += CROP
    export = looks.export > 0 and rng.random() < looks.export
    if export:  # one axis squeezed against the other, about the crop's centre
        a = float(np.exp(rng.uniform(-0.25, 0.25)))
        S = np.diag([a ** 0.5, a ** -0.5])
        M = np.c_[S @ M[:, :2], S @ (M[:, 2] - CROP / 2) + CROP / 2]
    out = cv2.warpAffine(img, M, (CROP, CROP), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(PAD_GREY,) * 3)
    if export:
        out = _export_look(rng, out)
    if looks.shade > 0 and rng.random() < looks.shade:
        out = _shade(rng, out)
    if rng.random() < 0.8:
        inside = cv2.warpAffine(np.ones(img.shape[:2], np.uint8), M, (CROP, CROP), flags=cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out = synth._photometric(rng, out)
        out[inside == 0] = PAD_GREY  # the margin stays the grey inference pads with, whatever the jitter
    lab = _boxes_after(lab, M)
    if any(v > 0 for v in looks.pipeline()):
        out, lab = _pipeline_look(rng, looks, out, lab, info)
    return out, lab


def _boxes_after(lab, M, corners=None):
    """Labels moved by the affine ``M`` into a CROP x CROP crop: clipped; a vehicle mostly cut off
    (under 60% inside) is ignored (visible 0.3), not a negative; one wholly outside is dropped.
    ``corners`` (n, 4, 2): each vehicle's outline to move (default its box's corners)."""
    b = lab[:, :4]
    if corners is None:
        corners = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], 1)
    corners = corners @ M[:, :2].T + M[:, 2]
    nb = np.c_[corners.min(1), corners.max(1)]
    area = (nb[:, 2] - nb[:, 0]) * (nb[:, 3] - nb[:, 1])
    cl = np.clip(nb, 0, CROP)
    inside = (cl[:, 2] - cl[:, 0]) * (cl[:, 3] - cl[:, 1]) / np.maximum(area, 1e-6)
    vis = lab[:, 4] * np.where(inside > 0.6, 1.0, 0.3 * (inside > 0))
    return np.c_[cl, vis, lab[:, 5]].astype(np.float32).reshape(-1, 6)


def augment(rng, img, lab, scale_range, pad_px: int = 0, pad_frac: float = 0.0):
    """Random scale, rotation by quarter turns, flips and a CROP x CROP crop; boxes follow.

    With ``pad_frac`` > 0, that fraction of the crops get a grey (114) margin of ``pad_px`` all
    round, as ``operators.onnx_detect`` pads an image or tile with ``pad_px``: the network learns
    that a vehicle cut by an image's edge, next to grey, is still a vehicle. 0 (the default)
    draws no extra random number, so a default run gives the same crops as before."""
    s = rng.uniform(*scale_range)
    h, w = img.shape[:2]
    k = int(rng.integers(4))
    M = cv2.getRotationMatrix2D((w / 2, h / 2), 90 * k, s)
    tx, ty = rng.uniform(-0.25, 0.25, 2) * CROP * s
    M[:, 2] += (CROP / 2 - w / 2 + tx, CROP / 2 - h / 2 + ty)
    if rng.random() < 0.5:
        M[0] = -M[0]; M[0, 2] += CROP
    out = cv2.warpAffine(img, M, (CROP, CROP), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    lo, hi = 0, CROP
    if pad_frac > 0 and rng.random() < pad_frac:
        lo, hi = pad_px, CROP - pad_px
        inner = out[lo:hi, lo:hi].copy()
        out[:] = 114
        out[lo:hi, lo:hi] = inner
    b = lab[:, :4]
    corners = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], 1) @ M[:, :2].T + M[:, 2]
    nb = np.c_[corners.min(1), corners.max(1)]
    area = (nb[:, 2] - nb[:, 0]) * (nb[:, 3] - nb[:, 1])
    cl = np.clip(nb, lo, hi)
    inside = (cl[:, 2] - cl[:, 0]) * (cl[:, 3] - cl[:, 1]) / np.maximum(area, 1e-6)
    vis = lab[:, 4] * np.where(inside > 0.6, 1.0, 0.3 * (inside > 0))  # mostly cut off: ignored, not negative
    return out, np.c_[cl, vis, lab[:, 5]].astype(np.float32)


def targets(lab):
    """Heatmap, its weight (0 over ignored vehicles), box targets + weights, class targets at stride 4."""
    g = CROP // STRIDE
    heat = np.zeros((g, g), np.float32)
    ign = np.zeros((g, g), bool)
    boxw = np.zeros((g, g), np.float32)
    boxt = np.zeros((4, g, g), np.float32)
    clst = np.full((g, g), -1, np.int64)
    yy, xx = np.mgrid[0:g, 0:g].astype(np.float32)
    cxs, cys = (xx + 0.5) * STRIDE, (yy + 0.5) * STRIDE
    areas = (lab[:, 2] - lab[:, 0]) * (lab[:, 3] - lab[:, 1])
    for r in lab[np.argsort(-areas)]:  # small boxes last: they win the cells they share
        x0, y0, x1, y1, vis, c = r
        bw, bh = x1 - x0, y1 - y0
        if bw < 2 or bh < 2:
            continue
        cx, cy = (x0 + x1) / 2 / STRIDE, (y0 + y1) / 2 / STRIDE
        sx, sy = max(0.5, 0.54 * bw / STRIDE / 6 * 2), max(0.5, 0.54 * bh / STRIDE / 6 * 2)
        gk = np.exp(-((xx + 0.5 - cx) ** 2 / (2 * sx * sx) + (yy + 0.5 - cy) ** 2 / (2 * sy * sy)))
        if vis < 0.5:
            ign |= gk > 0.05
            continue
        heat = np.maximum(heat, gk)
        py, px = min(g - 1, int(cy)), min(g - 1, int(cx))
        heat[py, px] = 1.0  # the cell holding the centre is the peak
        core = (gk > 0.3) & (cxs > x0) & (cxs < x1) & (cys > y0) & (cys < y1)
        core[py, px] = True
        gk[py, px] = 1.0
        boxw[core] = gk[core]
        boxt[:, core] = np.stack([cxs[core] - x0, cys[core] - y0, x1 - cxs[core], y1 - cys[core]])
        if c >= 0:
            clst[core & (gk > 0.5)] = int(c)
            clst[py, px] = int(c)
    hw = np.where(ign & (heat < 0.99), 0.0, 1.0).astype(np.float32)
    return heat, hw, boxt, boxw, clst


def batch(rng, synth_data, real_data, n, real_frac, nadir_data=(), nadir_frac=0.0, pad_px: int = 0, pad_frac: float = 0.0,
          nadir_box_weight: float = 1.0, looks: NadirLooks = NadirLooks(), hard=None):
    """``n`` crops: real nadir stills with probability ``nadir_frac``, oblique road images with
    ``real_frac``, renders otherwise (with no nadir data the draws are those of the earlier
    two-source trainer, so its runs stay reproducible); ``pad_px``, ``pad_frac``: :func:`augment`'s
    margin for the renders and the oblique images (the nadir crops have theirs wherever they run
    past their still). ``nadir_box_weight`` scales the box loss of the nadir crops (0: they train
    the heatmap and class only, the boxes keep the renders' fit); ``looks``, ``hard``: :func:`augment_nadir`'s
    (``hard`` a list parallel to ``nadir_data``)."""
    xs, H, HW, BT, BW, CT = [], [], [], [], [], []
    for _ in range(n):
        box_w = 1.0
        if nadir_data and rng.random() < nadir_frac:
            k = rng.integers(len(nadir_data))
            img, lab = nadir_data[k]
            info = {}
            img, lab = augment_nadir(rng, img, lab, looks=looks, hard=hard[k] if hard is not None else None, info=info)
            box_w = 0.0 if info.get("rotated") and looks.rotate_box == "none" else nadir_box_weight
        elif real_data and rng.random() < real_frac / (1.0 - nadir_frac if nadir_data else 1.0):
            img, lab = real_data[rng.integers(len(real_data))]
            img, lab = augment(rng, img, lab, (0.35, 0.8), pad_px, pad_frac)
        else:
            img, lab = synth_data[rng.integers(len(synth_data))]
            img, lab = augment(rng, img, lab, (0.8, 1.25), pad_px, pad_frac)
        h, hw, bt, bw, ct = targets(lab)
        bw = bw * np.float32(box_w)
        xs.append(img[..., ::-1].transpose(2, 0, 1)); H.append(h); HW.append(hw); BT.append(bt); BW.append(bw); CT.append(ct)
    x = torch.from_numpy(np.ascontiguousarray(np.stack(xs))).float() / 255.0
    return x, *(torch.from_numpy(np.stack(a)) for a in (H, HW, BT, BW, CT))


# -- losses -----------------------------------------------------------------------------------------
def focal(pred_logit, gt, weight):
    p = torch.sigmoid(pred_logit).clamp(1e-4, 1 - 1e-4)
    pos = gt.ge(0.99).float()
    pos_l = -torch.log(p) * (1 - p) ** 2 * pos
    neg_l = -torch.log(1 - p) * p ** 2 * (1 - gt) ** 4 * (1 - pos) * weight
    return (pos_l.sum() + neg_l.sum()) / pos.sum().clamp(min=1.0)


def giou_loss(pred, tgt, w):
    m = w > 0
    if not m.any():
        return pred.sum() * 0
    p = STRIDE * torch.exp(pred.clamp(-6, 6)).permute(0, 2, 3, 1)[m]
    t = tgt.permute(0, 2, 3, 1)[m]
    ww = w[m]
    ap = (p[:, 0] + p[:, 2]) * (p[:, 1] + p[:, 3])
    at = (t[:, 0] + t[:, 2]) * (t[:, 1] + t[:, 3])
    iw = torch.minimum(p[:, 0], t[:, 0]) + torch.minimum(p[:, 2], t[:, 2])
    ih = torch.minimum(p[:, 1], t[:, 1]) + torch.minimum(p[:, 3], t[:, 3])
    inter = iw * ih
    union = ap + at - inter
    ew = torch.maximum(p[:, 0], t[:, 0]) + torch.maximum(p[:, 2], t[:, 2])
    eh = torch.maximum(p[:, 1], t[:, 1]) + torch.maximum(p[:, 3], t[:, 3])
    enc = ew * eh
    giou = inter / union - (enc - union) / enc
    return ((1 - giou) * ww).sum() / ww.sum()


# -- export -----------------------------------------------------------------------------------------
def fuse(net: Net) -> Net:
    """Fold every BatchNorm into its convolution (eval mode), for a smaller, faster graph."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for mod in net.modules():
        if isinstance(mod, nn.Sequential):
            for i in range(len(mod) - 1):
                if isinstance(mod[i], nn.Conv2d) and isinstance(mod[i + 1], nn.BatchNorm2d):
                    mod[i] = fuse_conv_bn_eval(mod[i], mod[i + 1])
                    mod[i + 1] = nn.Identity()
    return net


def load_onnx(net: Net, path: Path, batches) -> Net:
    """Load the weights of an ONNX file that :func:`export` wrote into ``net`` (a fresh :class:`Net`), unfolding BatchNorm.

    The file holds each convolution with its BatchNorm folded in (weight ``W``, bias ``b``).
    Each convolution gets ``W`` back; its BatchNorm is set so that it computes ``z + b`` in both
    modes: the mean ``m`` and variance ``v`` of the convolution's output ``z`` over ``batches``
    (image tensors; the net run in eval mode, where it is already exact) become the running
    statistics, the scale ``sqrt(v + eps)`` and the shift ``b + m``. So eval mode gives the
    file's outputs exactly, and training mode (batch statistics) nearly, from the first step.
    """
    import onnx
    from onnx import numpy_helper

    m = onnx.load(str(path))
    init = {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}
    mods = dict(net.named_modules())
    bns = {}
    for name, mod in mods.items():
        if isinstance(mod, nn.Conv2d):
            w, b = init.get(f"net.{name}.weight"), init.get(f"net.{name}.bias")
            if w is None or b is None or tuple(w.shape) != tuple(mod.weight.shape):
                raise BadInput(f"{path}: no weights for {name} of shape {tuple(mod.weight.shape)}: not a model "
                               "this trainer exported (or one of another architecture)")
            with torch.no_grad():
                mod.weight.copy_(torch.from_numpy(w.copy()))
                if mod.bias is not None:
                    mod.bias.copy_(torch.from_numpy(b.copy()))
                    continue
                parent, _, idx = name.rpartition(".")
                bn = mods[parent][int(idx) + 1]
                bn.running_mean.zero_(); bn.running_var.fill_(1.0 - bn.eps); bn.weight.fill_(1.0)
                bn.bias.copy_(torch.from_numpy(b.copy()))
            bns[bn] = [0.0, 0.0, 0]

    def hook(bn, inp, _out):
        z = inp[0].detach().double()
        acc = bns[bn]
        acc[0] = acc[0] + z.sum((0, 2, 3)); acc[1] = acc[1] + (z * z).sum((0, 2, 3)); acc[2] += z.numel() // z.shape[1]

    handles = [bn.register_forward_hook(hook) for bn in bns]
    net.eval()
    with torch.no_grad():
        for x in batches:
            net(x)
    for h in handles:
        h.remove()
    with torch.no_grad():
        for bn, (s1, s2, n) in bns.items():
            mean = s1 / n
            var = (s2 / n - mean * mean).clamp(min=0)
            bn.running_mean.copy_(mean.float()); bn.running_var.copy_(var.float())
            bn.weight.copy_(torch.sqrt(var + bn.eps).float()); bn.bias.add_(mean.float())
    return net


def export(net: Net, path: Path, meta: dict) -> None:
    net = fuse(net.eval())
    model = Exported(net).eval()
    x = torch.zeros(1, 3, 320, 320)
    tmp = path.with_suffix(".tmp.onnx")
    import warnings

    warnings.filterwarnings("ignore", category=DeprecationWarning)  # the TorchScript exporter: no onnxscript needed
    torch.onnx.export(model, (x,), str(tmp), input_names=["images"], output_names=["detections"],
                      dynamic_axes={"images": {2: "height", 3: "width"}}, opset_version=17, dynamo=False)
    tmp.replace(path)
    set_metadata(path, meta)


def set_metadata(path: Path, meta: dict) -> None:
    """Write ``meta`` into the ONNX file's metadata (keys already there are replaced), atomically."""
    import onnx

    m = onnx.load(str(path))
    kept = [(p.key, p.value) for p in m.metadata_props if p.key not in meta]
    del m.metadata_props[:]
    for k, v in kept + [(k, str(v)) for k, v in meta.items()]:
        p = m.metadata_props.add()
        p.key, p.value = k, v
    m.producer_name = "harpy"
    tmp = path.with_suffix(".tmp.onnx")
    onnx.save(m, str(tmp))
    tmp.replace(path)


def calibrate(model_path: Path, seed: int, n: int = 64) -> dict:
    """Held-out renders (seed ``seed + 1000``, never trained on): the score threshold of the best F1 at
    IoU 0.5, and precision, recall, AP50, mean IoU there. Real images are not used for this."""
    from harpy.evaluate import score_detections
    from harpy.operators.onnx_detect import OnnxConfig

    det = OnnxConfig(str(model_path), score_threshold=0.05).build()
    raw = []
    for i in range(n):
        s = synth.sample(seed + 1000, i)
        boxes, scores, _ = det.detect(s["image"], det.scale_for(s["gsd_m"]))
        vis = s["visible"] >= 0.5
        raw.append((np.c_[boxes, scores], s["boxes"][vis], s["boxes"][~vis]))
    best = None
    for thr in np.arange(0.1, 0.71, 0.05):
        r = score_detections([(d[d[:, 4] >= thr], g, i) for d, g, i in raw])
        f1 = 2 * r["precision"] * r["recall"] / max(1e-9, r["precision"] + r["recall"])
        if best is None or f1 > best[0] + 1e-9:
            best = (f1, round(float(thr), 2), r)
    f1, thr, r = best
    return {"score_threshold": thr, "f1": f1, "precision": r["precision"], "recall": r["recall"], "ap50": r["ap50"],
            "mean_iou": r["mean_iou"], "images": n, "vehicles": r["truth_boxes"], "seed": seed + 1000}


def finish(net: Net, out: Path, meta: dict, seed: int) -> None:
    """Export, calibrate the score threshold on held-out renders and write it into the metadata."""
    export(net, out, meta)
    cal = calibrate(out, seed)
    set_metadata(out, {"score_threshold": cal["score_threshold"], "heldout": json.dumps(cal, sort_keys=True)})
    print(f"held-out renders ({cal['images']} images, {cal['vehicles']} vehicles): threshold {cal['score_threshold']}, "
          f"precision {cal['precision']:.1f}%, recall {cal['recall']:.1f}%, AP50 {cal['ap50']:.1f}%, "
          f"mean IoU {cal['mean_iou']:.1f}%")


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="train Harpy's vehicle detector and export it to ONNX")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--synth", type=int, default=6000, help="simulator images to render")
    ap.add_argument("--plain", type=int, default=0, help="renders with vehicles drawn plain (the highway scenarios' "
                    "look), the same scenes as the first of --synth, added to the renders' share")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--real-frac", type=float, default=0.2, help="fraction of each batch from the CC BY road images")
    ap.add_argument("--nadir-frac", type=float, default=0.0, help="fraction of each batch from real nadir stills "
                    "(harpy.detector.real, $HARPY_REAL_DATA or ../data; default 0: none read)")
    ap.add_argument("--nadir-parts", default="kit-ais", help="parts of the real nadir sets to train on, comma-separated, "
                    "PART of aerial-cars-minsk-kit or SET/PART (default kit-ais, CC BY 3.0; cars-overhead-view/junkyard: "
                    "Public Domain)")
    ap.add_argument("--nadir-box-weight", type=float, default=1.0, help="weight of the nadir crops' box loss (0: "
                    "heatmap and class only)")
    ap.add_argument("--nadir-export", type=float, default=0.0, help="fraction of the nadir crops squeezed, shrunk to "
                    "0.25-0.5 m/px, JPEG'd and resampled back, as a dataset export and --gsd leave a still (NadirLooks)")
    ap.add_argument("--nadir-shade", type=float, default=0.0, help="fraction of the nadir crops given a soft shadow")
    ap.add_argument("--nadir-hard", type=float, default=0.0, help="fraction of the nadir crops centred on a false "
                    "detection of the --init ONNX model in the still (hard negatives mined once at the start)")
    for name, what in (("noise", "salt-and-pepper specks (0.3-2%% of the pixels at 0.6-0.9 the size)"),
                       ("rotate", "turned by up to 10 degrees, corners black or grey, boxes redrawn round the turned boxes"),
                       ("cutout", "two to ten black squares of 8-16 px"),
                       ("exposure", "brightness and contrast shifted by up to 25%%"),
                       ("hue", "a colour cast (channel gains 0.85-1.15)")):
        ap.add_argument(f"--nadir-{name}", type=float, default=0.0, help=f"fraction of the nadir crops given {what}, "
                        "as an export or a user's pipeline treats a still (NadirLooks; default 0)")
    ap.add_argument("--nadir-rotate-box", choices=ROTATE_BOXES, default="turned", help="a turned crop's boxes "
                    "(--nadir-rotate): round the turned boxes (default, as an export redraws them), round the turned "
                    "cars (each car's rectangle read from its box and the image: car_corners), or none (no box loss)")
    ap.add_argument("--init", help="start from these weights (a .pt of this trainer, or an ONNX file it exported) "
                    "instead of random ones")
    ap.add_argument("--pad-frac", type=float, default=0.0, help="fraction of crops given a grey margin, 0-1 (default "
                    "0: the shipped model's training, crop for crop)")
    ap.add_argument("--pad-px", type=int, default=32, help="that margin, px at the working resolution, 0-96 (default 32, "
                    "as inference's pad_px)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", default=str(ROOT / ".cache" / "detector"))
    ap.add_argument("-o", "--out", default=str(ROOT / "models" / "harpy-vehicles.onnx"))
    ap.add_argument("--export-only", action="store_true", help="export and calibrate the weights OUT.pt, no training")
    a = ap.parse_args(argv)
    for flag, v in (("--real-frac", a.real_frac), ("--nadir-frac", a.nadir_frac), ("--nadir-box-weight", a.nadir_box_weight),
                    ("--nadir-export", a.nadir_export), ("--nadir-shade", a.nadir_shade), ("--nadir-hard", a.nadir_hard),
                    *((f"--nadir-{k}", getattr(a, f"nadir_{k}")) for k in PIPELINE_LOOKS)):
        if not 0.0 <= v <= 1.0:
            ap.error(f"{flag} {v:g}: from 0 to 1")
    if a.real_frac + a.nadir_frac > 1.0:
        ap.error(f"--real-frac {a.real_frac:g} + --nadir-frac {a.nadir_frac:g} is over 1: leave a share for the renders or none")
    if a.steps < 1 or a.batch < 1 or a.synth < 1 or a.threads < 1 or a.plain < 0 or not a.lr > 0:
        ap.error("--steps, --batch, --synth and --threads are counts of at least 1, --plain at least 0, --lr positive")
    if a.init and not Path(a.init).is_file():
        print(f"harpy.detector.train: --init {a.init}: no such file", file=sys.stderr)
        return 2
    parts = tuple(p for p in a.nadir_parts.split(",") if p)
    if a.nadir_frac > 0 and not all(real_images.shippable(p) for p in parts):
        print(f"warning: training on {', '.join(parts)}: check its licence allows shipped weights "
              "(../data/README.md; minsk-drone is CC BY-SA)", file=sys.stderr)
    if not 0 <= a.pad_frac <= 1:
        ap.error(f"--pad-frac {a.pad_frac:g}: a fraction from 0 to 1")
    if not 0 <= a.pad_px <= 96:  # a 256 px crop keeps at least 64 px of image
        ap.error(f"--pad-px {a.pad_px}: from 0 to 96 px")
    torch.manual_seed(a.seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(a.seed)
    t0 = time.time()
    out = Path(a.out)
    if a.export_only:
        meta = json.loads(out.with_suffix(".json").read_text())
        net = Net()
        net.load_state_dict(torch.load(out.with_suffix(".pt")))
        finish(net, out, meta, a.seed)
        return 0
    syn = synth_set(a.seed, a.synth, Path(a.cache))
    if a.plain:
        syn = syn + synth_set(a.seed, a.plain, Path(a.cache), detail=False)
    real = oblique_set("train") if OBLIQUE.exists() else []
    try:
        nadir = nadir_set(parts) if a.nadir_frac > 0 else []
    except BadInput as e:
        print(f"harpy.detector.train: {e}", file=sys.stderr)
        return 2
    print(f"data: {len(syn)} simulator images ({a.plain} plain), {len(real)} CC BY road images, {len(nadir)} real nadir stills "
          f"({sum(len(l) for _, l in nadir)} vehicles) ({time.time() - t0:.0f} s)", flush=True)
    looks = NadirLooks(a.nadir_export, a.nadir_shade, a.nadir_hard, *(getattr(a, f"nadir_{k}") for k in PIPELINE_LOOKS),
                       rotate_box=a.nadir_rotate_box)
    hard = None
    if a.nadir_hard > 0:
        if not nadir or not a.init or Path(a.init).suffix != ".onnx":
            print("harpy.detector.train: --nadir-hard mines false detections with the --init model: give --nadir-frac "
                  "and an --init ONNX file", file=sys.stderr)
            return 2
        hard = mine_false_detections(Path(a.init), nadir)
        print(f"hard negatives: {sum(len(c) for c in hard)} false detections of {Path(a.init).name} in "
              f"{len(nadir)} stills ({time.time() - t0:.0f} s)", flush=True)
    net = Net()
    init = None
    if a.init:
        ip = Path(a.init)
        if ip.suffix == ".pt":
            net.load_state_dict(torch.load(ip))
        else:  # BatchNorm statistics from 4 batches of the training mix, drawn from their own seed
            crng = np.random.default_rng(a.seed + 7919)
            load_onnx(net, ip, [batch(crng, syn, real, a.batch, a.real_frac, nadir, a.nadir_frac)[0] for _ in range(4)])
        init = {"file": ip.name, "sha256": _sha256(ip)}
        print(f"init: {ip}", flush=True)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=a.steps, pct_start=0.1)
    net.train()
    for step in range(a.steps):
        x, h, hw, bt, bw, ct = batch(rng, syn, real, a.batch, a.real_frac, nadir, a.nadir_frac, a.pad_px, a.pad_frac,
                                     a.nadir_box_weight, looks, hard)
        ph, pb, pc = net(x)
        lh = focal(ph[:, 0], h, hw)
        lb = giou_loss(pb, bt, bw)
        lc = F.cross_entropy(pc, ct, ignore_index=-1) if (ct >= 0).any() else pc.sum() * 0
        loss = lh + 2.0 * lb + 0.2 * lc
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == a.steps - 1:
            print(f"step {step:5d}  heat {lh.item():.3f}  giou {lb.item():.3f}  cls {lc.item():.3f}  "
                  f"({time.time() - t0:.0f} s)", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), out.with_suffix(".pt"))
    args = {"seed": a.seed, "synth": a.synth, "synth_version": synth.VERSION}
    if a.plain:
        args["plain"] = a.plain
    args.update({"steps": a.steps, "batch": a.batch, "lr": a.lr, "real_frac": a.real_frac, "real_images": len(real)})
    if a.nadir_frac > 0:
        args["nadir_frac"] = a.nadir_frac
        if a.nadir_box_weight != 1:
            args["nadir_box_weight"] = a.nadir_box_weight
        for k in ("nadir_export", "nadir_shade", "nadir_hard", *(f"nadir_{k}" for k in PIPELINE_LOOKS)):
            if getattr(a, k):
                args[k] = getattr(a, k)
        if a.nadir_rotate and a.nadir_rotate_box != "turned":
            args["nadir_rotate_box"] = a.nadir_rotate_box
        if hard is not None:
            args["nadir_hard_negatives"] = int(sum(len(c) for c in hard))
        args.update({"nadir_parts": list(parts), "nadir_images": len(nadir),
                     "nadir_vehicles": int(sum(len(l) for _, l in nadir))})
    if init:
        args["init"] = init
    if a.pad_frac:
        args.update({"pad_frac": a.pad_frac, "pad_px": a.pad_px})
    args.update({"threads": a.threads, "torch": torch.__version__, "train_s": round(time.time() - t0)})
    meta = {"names": repr(NAMES), "end2end": True, "gsd_m": synth.WORK_GSD_M, "stride": 32, "harpy_model": "harpy-vehicles",
            "train": json.dumps(args)}
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    finish(net, out, meta, a.seed)
    print(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB) in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
