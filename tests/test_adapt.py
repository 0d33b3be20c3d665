"""``harpy adapt``: the detector fine-tuned to one flight without labels (harpy/detector/adapt.py)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import polars as pl
import pytest

from harpy.cli import main

torch = pytest.importorskip("torch", reason="harpy adapt needs torch (the optional train extra: pip install 'harpy[train]')")
onnx = pytest.importorskip("onnx", reason="the train extra's onnx")

STEPS = 3


@pytest.fixture(scope="module")
def adapted(occlusion_short, occlusion_run, tmp_path_factory):
    """The recording adapted twice with the same seed (from its run folder, a few steps)."""
    d = tmp_path_factory.mktemp("adapt")
    outs = []
    for k in range(2):
        out = d / f"m{k}.onnx"
        assert main(["adapt", str(occlusion_short), "--run", str(occlusion_run), "-o", str(out), "--steps", str(STEPS),
                     "--batch", "4", "--seed", "7"]) == 0
        outs.append(out)
    return outs


def test_adapted_model_is_a_detector_with_its_provenance(adapted, occlusion_short, occlusion_run):
    from harpy.detector.adapt import sha256
    from harpy.pipeline import DEFAULT_MODEL, load_config

    out = adapted[0]
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    prov = json.loads(meta["adapt"])
    assert prov["base"] == {"file": DEFAULT_MODEL.name, "sha256": sha256(DEFAULT_MODEL)}
    assert prov["log"] == {"file": occlusion_short.name, "sha256": sha256(occlusion_short)}
    assert (prov["steps"], prov["seed"], prov["batch"], prov["run"]) == (STEPS, 7, 4, occlusion_run.name)
    lab = prov["pseudo_labels"]
    assert lab["positive_tracks"] > 0 and lab["positives"] > lab["positive_tracks"] and lab["frames"] > 0
    assert json.loads(out.with_suffix(".json").read_text())["adapt"] == prov
    # harpy run --detector OUT takes it: the configuration builds it, and it finds the vehicles of a frame
    cfg = load_config(None, None, str(out))
    det = cfg.detect.build()
    assert det.gsd_m == 0.2 and det.score_threshold > 0
    from harpy.detector.adapt import _grab_frames

    tracks = pl.read_parquet(occlusion_run / "tracks.parquet").filter(pl.col("measured"))
    t = int(tracks["t_ns"].sort()[len(tracks) // 2])
    frames, _ = _grab_frames(occlusion_short, {t}, t + 1, motion=False)
    img, gsd, _ = frames[t]
    boxes, scores, _ = det.detect(img, det.scale_for(gsd))
    assert len(boxes) > 0 and np.isfinite(boxes).all()


def test_same_seed_same_bytes(adapted, occlusion_short, occlusion_run, tmp_path):
    a, b = adapted
    assert a.read_bytes() == b.read_bytes()
    assert a.with_suffix(".json").read_bytes() == b.with_suffix(".json").read_bytes()
    c = tmp_path / "other-seed.onnx"
    assert main(["adapt", str(occlusion_short), "--run", str(occlusion_run), "-o", str(c), "--steps", str(STEPS),
                 "--batch", "4", "--seed", "8", "--no-motion"]) == 0
    assert c.read_bytes() != a.read_bytes()


def test_bad_input_is_one_line(occlusion_short, occlusion_run, tmp_path, capsys):
    def err(args):
        capsys.readouterr()
        code = main(["adapt", *args])
        e = capsys.readouterr().err.strip()
        assert code != 0 and "\n" not in e and "Traceback" not in e, e
        return e

    out = str(tmp_path / "m.onnx")
    assert "no-such.mcap: no such file" in err([str(tmp_path / "no-such.mcap"), "-o", out])
    assert "one of them" in err(["-o", out])
    assert "MODEL.onnx" in err([str(occlusion_short), "-o", str(tmp_path / "m.pt")])
    assert "motion detector has no weights" in err([str(occlusion_short), "-o", out, "--detector", "motion"])
    assert "--steps" in err([str(occlusion_short), "-o", out, "--steps", "0"])
    assert "not a finished harpy run folder" in err([str(occlusion_short), "-o", out, "--run", str(tmp_path)])
    # a run folder with no tracks, and one whose tracks never moved
    empty = tmp_path / "empty"
    shutil.copytree(occlusion_run, empty)
    tracks = pl.read_parquet(occlusion_run / "tracks.parquet")
    tracks.head(0).write_parquet(empty / "tracks.parquet")
    assert "no tracks" in err([str(occlusion_short), "-o", out, "--run", str(empty)])
    still = tmp_path / "still"
    shutil.copytree(occlusion_run, still)
    first = tracks.group_by("track_id").agg(pl.col("x_m").first().alias("x0"), pl.col("y_m").first().alias("y0"))
    tracks.join(first, on="track_id").with_columns(x_m=pl.col("x0"), y_m=pl.col("y0")).drop("x0", "y0") \
        .write_parquet(still / "tracks.parquet")
    assert "no track moved consistently" in err([str(occlusion_short), "-o", out, "--run", str(still)])
    assert not (tmp_path / "m.onnx").exists()
