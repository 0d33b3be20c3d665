"""The golden recordings regenerate byte for byte (the highway one only in `make golden`: it takes a minute)."""

import hashlib

from harpy.sim.recordings import RECORDINGS, make

from .conftest import RECORDINGS as DIR


def _pinned():
    lines = (DIR / "SHA256SUMS").read_text().split("\n")
    return {name: sha for sha, name in (ln.split() for ln in lines if ln.strip())}


def test_every_recording_is_pinned():
    pinned = _pinned()
    assert set(pinned) == {f"{n}.mcap" for n in RECORDINGS}
    for name, sha in pinned.items():
        assert hashlib.sha256((DIR / name).read_bytes()).hexdigest() == sha, f"{name} differs from SHA256SUMS"


def test_small_recording_regenerates_byte_for_byte(tmp_path):
    out = make("occlusion-short", tmp_path / "o.mcap")
    assert hashlib.sha256(out.read_bytes()).hexdigest() == _pinned()["occlusion-short.mcap"]
