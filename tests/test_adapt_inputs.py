"""``harpy adapt`` never writes over its inputs: checked before torch is needed, so it runs without the train extra."""

from __future__ import annotations

import hashlib
import shutil

import pytest

from harpy.cli import main
from harpy.pipeline import DEFAULT_MODEL


def _digest(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.parametrize("detector", [None, "copy"])
def test_adapt_refuses_to_write_over_its_base_model(tmp_path, capsys, detector):
    base = DEFAULT_MODEL
    if detector == "copy":  # a user's own model file as the base, and its card beside it
        base = tmp_path / "mine.onnx"
        shutil.copy(DEFAULT_MODEL, base)
        (tmp_path / "mine.json").write_text("{}")
    before = _digest(base)
    args = ["adapt", "--images", str(tmp_path), "-o", str(base)] + ([] if detector is None else ["--detector", str(base)])
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "would overwrite the base model" in err
    assert _digest(base) == before


def test_adapt_refuses_to_write_over_the_base_models_card(tmp_path, capsys):
    base = tmp_path / "mine.onnx"
    shutil.copy(DEFAULT_MODEL, base)
    card = tmp_path / "mine.json"
    card.write_text('{"keep": true}')
    out = tmp_path / "sub" / "mine.onnx"
    out.parent.mkdir()
    (tmp_path / "sub" / "mine.json").symlink_to(card)  # the output's MODEL.json is the base's card
    assert main(["adapt", "--images", str(tmp_path), "-o", str(out), "--detector", str(base)]) == 2
    assert "would overwrite" in capsys.readouterr().err
    assert card.read_text() == '{"keep": true}'
