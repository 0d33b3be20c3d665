"""``python -m bench.sources [MODEL.onnx ...]``: a detector on ``aerial-cars`` without KIT AIS, source by source.

Diagnosis of the gap between the Minsk originals (AP50 87% with ``harpy-real``) and their
Roboflow copies in ``../shared/data/aerial-cars`` (44%): each source of the not-KIT-AIS subset
(:func:`bench.train_eval.is_kit`), told by the original's file name that the export keeps
before ``_jpg.rf.``, scored three ways:

* ``pooled``: the whole subset's ground resolution from its cars (``--gsd 0.25,0.173``, what one
  user-given figure can do);
* ``own``: each source's own per-axis figure, measured from *its* labels
  (:func:`harpy.detector.images.gsd_from_cars`): an oracle, for diagnosis only;
* ``auto``: no labels at all, the ground resolution estimated image by image from the detector's
  own boxes (:func:`operators.onnx_detect.auto_scale`, ``harpy eval --images --gsd auto``).

Sources: the Minsk drone videos (``DJI_0005``, ``DJI_0013``, ``DJI_0762``, ``DJI-00760``), the
Minsk photos (``DJI_00nn``, split into the three nadir ones of ``aerial-cars-minsk-kit``'s
``minsk-drone``, the five oblique ones of its ``minsk-oblique`` and the twelve whose originals the
snapshot lacks) and the ``harlem`` YouTube frames. Also each still at its *own* per-axis figure
from its labels (oracle), the set without each source, and the Roboflow train split (3x augmented:
rotations, noise, cut-out squares) against valid + test.

``--median``: only the pooled figure, each still as it is and through a 3x3 median filter before
the detector, per split: what the train split's salt-and-pepper noise (Roboflow's "1 percent of
pixels") costs. A diagnosis, not a preprocessing step of ``harpy``.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np

from bench.train_eval import AERIAL, is_kit, link_subset
from harpy.detector import images
from harpy.evaluate import score_detections
from harpy.operators.onnx_detect import OnnxConfig, gsd_from_sizes

ROOT = Path(__file__).resolve().parents[1]
NADIR_PHOTOS = ("DJI_0010", "DJI_0012", "DJI_0022")  # minsk-drone's photos (the originals looked at: nadir)
OBLIQUE_PHOTOS = ("DJI_0019", "DJI_0020", "DJI_0028", "DJI_0030", "DJI_0031")  # minsk-oblique's


def original(name: str) -> str:
    """The original's file stem of an ``aerial-cars`` file: ``DJI_0005-0018_jpg.rf.<hash>.jpg`` -> ``DJI_0005-0018``."""
    return re.split(r"_(?:jpg|JPG|jpeg|png)\.rf\.", name)[0]


def source_of(name: str) -> str:
    """The source of an ``aerial-cars`` file, by its original's name (see the module docstring)."""
    o = original(name)
    if re.fullmatch(r"DJI_\d{4}", o):
        return "photos-nadir" if o in NADIR_PHOTOS else "photos-oblique" if o in OBLIQUE_PHOTOS else "photos-other"
    return re.sub(r"-?\d+$", "", o)


SOURCES = ("DJI_0005", "DJI_0013", "DJI_0762", "DJI-00760", "photos-nadir", "photos-oblique", "photos-other", "harlem")


def _frames(folder: Path, det, scale_of) -> list:
    """(name, (detections, truth, ignored)) per still of ``folder``; ``scale_of(name, truth)`` the factor(s), or "auto"."""
    out = []
    for p, img, gt, ign in images.load_folder(folder):
        b, sc = det.detect_auto(img)[:2] if scale_of is None else det.detect(img, scale_of(p.name, gt))[:2]
        out.append((p.name, (np.c_[b, sc], gt, ign)))
    return out


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--median" in argv:
        argv.remove("--median")
        return _median(argv or [str(ROOT / "models" / "harpy-vehicles-real.onnx")])
    models = argv or [str(ROOT / "models" / "harpy-vehicles-real.onnx")]
    tmp = Path(os.environ.get("TMPDIR", "/tmp"))
    whole = link_subset(tmp / "harpy-aerial-cars-not-kit")
    pooled = images.gsd_from_cars([whole])
    names = [p.name for p, _, _, _ in images.load_folder(whole, read_images=False)]
    own_src = {}
    for src in SOURCES:
        sub = link_subset(tmp / f"harpy-aerial-cars-src-{src}", keep=lambda n, s=src: not is_kit(n) and source_of(n) == s)
        own_src[src] = images.gsd_from_cars([sub])
    print(f"aerial-cars not KIT AIS: {len(names)} images, pooled ground resolution from its cars "
          f"{pooled[0]:.3f},{pooled[1]:.3f} m/px")
    print("own GSD per source (oracle): " + ", ".join(f"{k} {v[0]:.3f},{v[1]:.3f}" for k, v in own_src.items()))
    for m in models:
        det = OnnxConfig(m).build()
        g0 = det.gsd_m

        def own_image(name, gt):
            g = gsd_from_sizes(np.c_[gt[:, 2] - gt[:, 0], gt[:, 3] - gt[:, 1]], min_each=6) or own_src[source_of(name)]
            return (g[0] / g0, g[1] / g0)

        variants = {"pooled --gsd": lambda n, gt: images.scale_for_gsd(det, pooled),
                    "own per source (oracle)": lambda n, gt: images.scale_for_gsd(det, own_src[source_of(n)]),
                    "own per image (oracle)": own_image,
                    "--gsd auto (no labels)": None}
        runs = {}
        for label, fn in variants.items():
            runs[label] = _frames(whole, det, fn)
        print(f"\n{Path(m).name}: AP50 / recall per source (cars); 'without' = the whole set less that source")
        print(f"{'source':<16} {'cars':>5} | " + " | ".join(f"{k:<24}" for k in variants) + " | without (pooled)")
        for src in SOURCES + ("all",):
            cells = []
            for label in variants:
                fr = [f for n, f in runs[label] if src == "all" or source_of(n) == src]
                r = score_detections(fr)
                cells.append(f"{r['ap50']:5.1f} / {r['recall']:5.1f}          ")
            rest = score_detections([f for n, f in runs["pooled --gsd"] if source_of(n) != src]) if src != "all" else None
            n_cars = sum(len(f[1]) for n, f in runs["pooled --gsd"] if src == "all" or source_of(n) == src)
            print(f"{src:<16} {n_cars:>5} | " + " | ".join(cells) + (f" | {rest['ap50']:5.1f} / {rest['recall']:5.1f}"
                                                                   if rest else ""), flush=True)
        for label in ("pooled --gsd", "--gsd auto (no labels)"):
            for split in ("train", "valid+test"):
                fr = [f for n, f in runs[label] if (split == "train") == (AERIAL / "train" / "images" / n).exists()]
                r = score_detections(fr)
                print(f"  {label}, {split} split only ({'Roboflow-augmented' if split == 'train' else 'plain'}): "
                      f"AP50 {r['ap50']:.1f}, recall {r['recall']:.1f} ({r['truth_boxes']} cars)")
    return 0


def _median(models) -> int:
    import cv2

    whole = link_subset(Path(os.environ.get("TMPDIR", "/tmp")) / "harpy-aerial-cars-not-kit")
    pooled = images.gsd_from_cars([whole])
    for m in models:
        det = OnnxConfig(m).build()
        scale = images.scale_for_gsd(det, pooled)
        runs = {(look, split): [] for look in ("as it is", "3x3 median") for split in ("train", "valid+test")}
        for p, img, gt, ign in images.load_folder(whole):
            split = "train" if (AERIAL / "train" / "images" / p.name).exists() else "valid+test"
            for look, im in (("as it is", img), ("3x3 median", cv2.medianBlur(img, 3))):
                b, sc = det.detect(im, scale)[:2]
                runs[look, split].append((np.c_[b, sc], gt, ign))
        print(f"{Path(m).name}, pooled --gsd {pooled[0]:.3f},{pooled[1]:.3f}: precision / recall / AP50")
        for (look, split), fr in runs.items():
            r = score_detections(fr)
            print(f"  {split:<11} {look:<10} {r['precision']:5.1f} / {r['recall']:5.1f} / {r['ap50']:5.1f} ({r['truth_boxes']} cars)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
