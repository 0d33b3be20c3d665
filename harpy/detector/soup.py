"""``python -m harpy.detector.soup A.onnx B.onnx --weight W -o OUT.onnx``: a weight soup of two fine-tunes.

Two models that :mod:`harpy.detector.train` exported, where B was fine-tuned from A (or both from
one init), averaged weight by weight: every float initializer of the graph (the convolutions with
their BatchNorm folded in, as the files hold them) becomes ``(1 - W) * a + W * b``; the graph,
its decoding and A's metadata are kept. So ``W`` 0 is A and 1 is B, and between them a model
that keeps most of what B learnt on the real crops and most of A's boxes on the renders (as
WiSE-FT, Wortsman et al. 2022, does between a model and its fine-tune).

The score threshold is calibrated afresh on held-out renders (:func:`train.calibrate`, seed
``--seed`` + 1000, as a training run's); the metadata's ``train`` says what was averaged (both
files' names and sha256, ``W``), ``heldout`` the calibration. The same inputs give the same bytes.
Needs the optional ``train`` extra (onnx, torch).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from harpy.folders import sha256_file
from harpy.streams.errors import BadInput


def soup(a_path: Path, b_path: Path, weight: float, out: Path) -> dict:
    """Write ``(1 - weight) * A + weight * B`` to ``out`` with A's graph and metadata; returns the ``train`` record.

    Raises :class:`BadInput` naming the file when either is unreadable or the two graphs' weights differ in
    names or shapes (not two exports of one architecture)."""
    import onnx
    from onnx import numpy_helper

    models = []
    for p in (a_path, b_path):
        try:
            models.append(onnx.load(str(p)))
        except Exception as e:  # a truncated or foreign file
            raise BadInput(f"{p}: not a readable ONNX model ({type(e).__name__})") from None
    a, b = models
    bw = {t.name: numpy_helper.to_array(t) for t in b.graph.initializer}
    aw = {t.name: numpy_helper.to_array(t) for t in a.graph.initializer}
    floats = {n for n, x in aw.items() if x.dtype.kind == "f"}
    if floats != {n for n, x in bw.items() if x.dtype.kind == "f"} or any(aw[n].shape != bw[n].shape for n in floats):
        raise BadInput(f"{b_path}: its weights are not those of {a_path}'s graph (names or shapes differ): "
                       "a soup needs two exports of one architecture")
    for t in a.graph.initializer:
        if t.name in floats:
            x = aw[t.name]
            mixed = ((1.0 - weight) * x.astype(np.float64) + weight * bw[t.name].astype(np.float64)).astype(x.dtype)
            t.CopyFrom(numpy_helper.from_array(mixed, t.name))
    record = {"soup": {"a": Path(a_path).name, "a_sha256": sha256_file(a_path), "b": Path(b_path).name,
                       "b_sha256": sha256_file(b_path), "weight": weight}}
    for key, m in (("a_train", a), ("b_train", b)):  # each one's own training run, for the record
        meta = {p.key: p.value for p in m.metadata_props if p.key == "train"}
        if "train" in meta:
            record["soup"][key] = json.loads(meta["train"])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.onnx")
    onnx.save(a, str(tmp))
    tmp.replace(out)
    return record


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harpy.detector.soup",
                                 description="average two fine-tuned detectors weight by weight (a weight soup)")
    ap.add_argument("a", help="the first model (W 0), e.g. the init of B's fine-tune")
    ap.add_argument("b", help="the second model (W 1)")
    ap.add_argument("--weight", type=float, default=0.5, help="B's share, 0-1 (default 0.5)")
    ap.add_argument("--seed", type=int, default=0, help="calibrate on held-out renders of seed + 1000 (default 0)")
    ap.add_argument("-o", "--out", required=True)
    a = ap.parse_args(argv)
    if not 0.0 <= a.weight <= 1.0:
        ap.error(f"--weight {a.weight:g}: from 0 to 1")
    for p in (a.a, a.b):
        if not Path(p).is_file():
            print(f"harpy.detector.soup: {p}: no such file", file=sys.stderr)
            return 2
    from . import train

    try:
        record = soup(Path(a.a), Path(a.b), a.weight, Path(a.out))
    except BadInput as e:
        print(f"harpy.detector.soup: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    train.set_metadata(out, {"train": json.dumps(record)})
    cal = train.calibrate(out, a.seed)
    train.set_metadata(out, {"score_threshold": cal["score_threshold"], "heldout": json.dumps(cal, sort_keys=True)})
    print(f"{out}: {1 - a.weight:g} x {Path(a.a).name} + {a.weight:g} x {Path(a.b).name}; held-out renders "
          f"({cal['images']} images, {cal['vehicles']} vehicles): threshold {cal['score_threshold']}, precision "
          f"{cal['precision']:.1f}%, recall {cal['recall']:.1f}%, AP50 {cal['ap50']:.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
