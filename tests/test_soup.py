"""harpy.detector.soup: two exports of the detector averaged weight by weight."""

import json

import numpy as np
import pytest

from harpy.operators.onnx_detect import OnnxConfig

from tests.operators.test_onnx_detect import constant_model


def _two_exports(tmp_path):
    torch = pytest.importorskip("torch", reason="the soup needs the optional 'train' extra (torch, onnx)")
    from harpy.detector import train

    paths = []
    for k in range(2):  # two nets of the architecture with different weights
        torch.manual_seed(k)
        net = train.Net()
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.01 * torch.randn_like(p))
        paths.append(tmp_path / f"m{k}.onnx")
        train.export(net, paths[-1], {"names": repr(train.NAMES), "end2end": True, "gsd_m": 0.2, "stride": 32,
                                      "train": json.dumps({"seed": k})})
    return paths


def _weights(path):
    import onnx
    from onnx import numpy_helper

    return {t.name: numpy_helper.to_array(t) for t in onnx.load(str(path)).graph.initializer}


def test_a_soup_lies_between_its_two_models_and_says_what_it_averaged(tmp_path, capsys):
    from harpy.detector import soup

    a, b = _two_exports(tmp_path)
    wa, wb = _weights(a), _weights(b)
    floats = [n for n in wa if wa[n].dtype.kind == "f"]
    assert any(not np.array_equal(wa[n], wb[n]) for n in floats)
    for w in (0.0, 1.0, 0.25):
        out = tmp_path / f"s{w}.onnx"
        soup.soup(a, b, w, out)
        ws = _weights(out)
        for n in floats:
            np.testing.assert_allclose(ws[n], (1 - w) * wa[n] + w * wb[n], rtol=1e-6, atol=1e-7)
    assert soup.main([str(a), str(b), "--weight", "0.5", "-o", str(tmp_path / "half.onnx")]) == 0
    assert "threshold" in capsys.readouterr().out
    det = OnnxConfig(str(tmp_path / "half.onnx")).build()
    meta = det.sess.get_modelmeta().custom_metadata_map
    rec = json.loads(meta["train"])["soup"]
    assert rec["a"] == "m0.onnx" and rec["b"] == "m1.onnx" and rec["weight"] == 0.5 and len(rec["b_sha256"]) == 64
    assert rec["a_train"] == {"seed": 0} and rec["b_train"] == {"seed": 1}
    assert json.loads(meta["heldout"])["images"] == 64 and float(meta["score_threshold"]) > 0
    boxes, scores, _ = det.detect(np.zeros((256, 320, 3), np.uint8))
    assert boxes.shape[1] == 4 and len(scores) == len(boxes)
    again = tmp_path / "again.onnx"  # the same inputs: the same bytes
    assert soup.main([str(a), str(b), "--weight", "0.5", "-o", str(again)]) == 0
    assert again.read_bytes() == (tmp_path / "half.onnx").read_bytes()


def test_a_soup_refuses_models_of_another_graph_and_bad_weights(tmp_path, capsys):
    from harpy.detector import soup

    a, _ = _two_exports(tmp_path)
    other = constant_model(tmp_path / "other.onnx", np.zeros((1, 4, 6), np.float32), {"names": "['car']"})
    assert soup.main([str(a), str(other), "-o", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert "other.onnx" in err and "one architecture" in err and len(err.strip().splitlines()) == 1
    assert soup.main([str(a), str(tmp_path / "absent.onnx"), "-o", str(tmp_path / "x.onnx")]) == 2
    assert "absent.onnx: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        soup.main([str(a), str(a), "--weight", "1.5", "-o", str(tmp_path / "x.onnx")])
    assert not (tmp_path / "x.onnx").exists()
