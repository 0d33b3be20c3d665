"""``harpy adapt --images`` measured on real video frames: the Minsk drone videos (CC BY-SA, never trained on).

``python -m bench.adapt_minsk [--detector harpy|harpy-real ...] [--steps N] [--seed S] [-o DIR]``

The minsk-drone part of ``aerial-cars-minsk-kit`` (``$HARPY_REAL_DATA`` or ``../data``) holds sparse
frames of four videos (``DJI_0005-*``, ``DJI-00760-*``, ``DJI_0762-*``, ``DJI_0013-*``). For each base
model: ``harpy adapt --images`` on the first half of each video's frames (by file name; their
labels are not read: the folder given holds the images alone), then the base and the adapted model
scored on the second half with its labels, each still at its own pixels resampled from its cars'
ground resolution (:func:`harpy.detector.real.estimate_gsd`, as ``bench.train_eval``'s minsk-drone
rows), cars the truth, the set's other vehicles ignored. The adapted model is the user's, for this
measurement only (CC BY-SA frames): never shipped.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

VIDEOS = ("DJI_0005-", "DJI-00760-", "DJI_0762-", "DJI_0013-")


def split(folder: Path) -> tuple[list[str], list[str]]:
    """(first halves, second halves) of each video's frames, file names in order."""
    names = sorted(p.name for p in (folder / "images").iterdir())
    first, second = [], []
    for v in VIDEOS:
        mine = [n for n in names if n.startswith(v)]
        k = len(mine) // 2
        first += mine[:k]
        second += mine[k:]
    return first, second


def score(det, keep: set[str]) -> dict:
    from harpy.detector import real
    from harpy.evaluate import score_detections

    frames = []
    for r in real.iter_images(parts=("minsk-drone",)):
        if r.name.split("/", 1)[1] not in keep:
            continue
        g = real.estimate_gsd(r.boxes, r.classes)
        boxes, scores, _ = det.detect(np.ascontiguousarray(r.image[..., ::-1]), det.scale_for(g) if g is not None else 1.0)
        car = r.classes == 0
        frames.append((np.c_[boxes, scores], r.boxes[car], r.boxes[~car]))
    res = score_detections(frames)
    res["images"] = len(frames)
    return res


def main(argv=None) -> int:
    from harpy.cli import main as harpy
    from harpy.detector import real
    from harpy.operators.onnx_detect import OnnxConfig
    from harpy.pipeline import detector_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detector", nargs="+", default=["harpy", "harpy-real"])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", dest="out", default=None, help="keep the adapted models here (default: a temporary folder)")
    a = ap.parse_args(argv)
    folder = real.set_folder(None) / "minsk-drone"
    if not (folder / "images").is_dir():
        print(f"bench.adapt_minsk: {folder}: absent (models/README.md says how to get it)", file=sys.stderr)
        return 2
    first, second = split(folder)
    out = Path(a.out or tempfile.mkdtemp(prefix="harpy-adapt-minsk-"))
    imgs = out / "adapt-half"
    imgs.mkdir(parents=True, exist_ok=True)
    for n in first:  # the images alone: the labels are not beside them
        if not (imgs / n).exists():
            (imgs / n).symlink_to(folder / "images" / n)
    print(f"adapt on {len(first)} frames, score on {len(second)} ({', '.join(VIDEOS)})", flush=True)
    rows = {}
    for base in a.detector:
        model = out / f"adapted-{base}.onnx"
        if not model.exists():
            code = harpy(["adapt", "--images", str(imgs), "-o", str(model), "--detector", base, "--steps", str(a.steps),
                          "--seed", str(a.seed)])
            if code:
                return code
        for name, path in ((base, detector_config(base).model), (f"{base} adapted", str(model))):
            r = score(OnnxConfig(path).build(), set(second))
            rows[name] = {k: r[k] for k in ("precision", "recall", "ap50", "images", "truth_boxes")}
            print(f"  {name:<22} P {r['precision']:5.1f}  R {r['recall']:5.1f}  AP50 {r['ap50']:5.1f}  "
                  f"({r['images']} frames, {r['truth_boxes']} cars)", flush=True)
        prov = json.loads(model.with_suffix(".json").read_text())["adapt"]
        rows[f"{base} adapted"]["pseudo_labels"] = prov["pseudo_labels"]
    print(json.dumps(rows, indent=1, sort_keys=True, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
