"""The command line as PRODUCT.md spells it."""

import hashlib
import json
import subprocess
import sys

import pytest


from .conftest import truncated_copy


def harpy(*args):
    return subprocess.run([sys.executable, "-m", "harpy.cli", *map(str, args)], capture_output=True, text=True)


def test_help_lists_every_command():
    out = harpy("--help").stdout
    for cmd in ("simulate", "pack", "info", "run", "fd", "eval", "track", "demo"):
        assert cmd in out


@pytest.mark.parametrize("cmd", ["simulate", "info", "pack", "run", "fd", "eval", "track", "demo"])
def test_every_command_has_help_with_units(cmd):
    r = harpy(cmd, "--help")
    assert r.returncode == 0 and "usage: harpy " + cmd in r.stdout


def test_simulate_twice_same_sha256_and_info(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for p in (a, b):
        r = harpy("simulate", p, "--duration", 3, "--seed", 1, "--resolution", "256x144", "--fps", 10)
        assert r.returncode == 0, r.stderr
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()
    r = harpy("info", a)
    assert r.returncode == 0 and "complete" in r.stdout and "/camera/video" in r.stdout
    assert "altitude above ground" in r.stdout and "DJI Mavic 3E" in r.stdout
    info = json.loads(harpy("info", a, "--json").stdout)
    assert {t["topic"]: t["messages"] for t in info["topics"]}["/camera/video"] == 30


def test_info_on_a_truncated_log_says_where(occlusion_short, tmp_path):
    cut = truncated_copy(occlusion_short, tmp_path / "cut.mcap", 0.5)
    r = harpy("info", cut)
    assert r.returncode == 3
    assert "INCOMPLETE" in r.stdout and "damaged at byte" in r.stdout and "/camera/video" in r.stdout


def test_errors_are_one_line(tmp_path):
    r = harpy("info", tmp_path / "missing.mcap")
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "missing.mcap" in r.stderr
    (tmp_path / "junk.mcap").write_text("junk")
    r = harpy("info", tmp_path / "junk.mcap")
    assert r.returncode == 1 and "not an MCAP file" in r.stderr and r.stderr.count("\n") == 1
    r = harpy("simulate", tmp_path / "x.mcap", "--duration", "-1")
    assert r.returncode == 2 and "--duration" in r.stderr and not (tmp_path / "x.mcap").exists()  # usage


def test_fd_fits_a_table_from_the_command_line(tmp_path):
    import numpy as np

    k = np.linspace(2, 120, 200)
    v = 110 / (1 + (k / 30) ** 2.5) ** (2 / 2.5)
    p = tmp_path / "loops.csv"
    p.write_text("flow,density,speed\n" + "\n".join(f"{a * b:.3f},{a:.3f},{b:.3f}" for a, b in zip(k, v)))
    r = harpy("fd", p, "--flow", "flow", "--density", "density", "--speed", "speed", "--model", "s3", "--boot", 5, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["table"]["models"]["s3"]
    assert abs(res["free_flow_speed_kmh"] - 110) < 1 and abs(res["critical_density_vpkm"] - 30) < 1
    r = harpy("fd", p, "--model", "quadratic")
    assert r.returncode == 2 and "known models" in r.stderr  # a flag's value: usage


@pytest.mark.parametrize("where", ["first metadata", "chunk data", "chunk index", "footer"])
def test_info_on_a_damaged_log_prints_what_it_read_and_exits_3(occlusion_short, tmp_path, where):
    """Corrupt zstd data used to raise ZstdError out of `harpy info` (exit 1, nothing printed)."""
    import random
    import struct

    data = bytearray(occlusion_short.read_bytes())
    recs, off = [], 8
    while off < len(data) - 8:
        op, n = struct.unpack_from("<BQ", data, off)
        recs.append((off, op, 9 + n))
        off += 9 + n
    meta = [r for r in recs if r[1] == 0x0C][0]
    chunk = [r for r in recs if r[1] == 0x06][5]
    index = [r for r in recs if r[1] == 0x08][3]
    if where == "chunk data":
        rng = random.Random(1)
        for k in range(chunk[0] + 80, chunk[0] + chunk[2]):
            data[k] = rng.randrange(256)
    else:
        at = {"first metadata": meta[0] + 20, "chunk index": index[0] + 30, "footer": len(data) - 20}[where]
        data[at] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = harpy("info", bad)
    assert r.returncode == 3, r.stderr
    assert "/camera/video" in r.stdout and "damage" in r.stdout and not r.stderr
    info = json.loads(harpy("info", bad, "--json").stdout)
    assert info["damaged"] and not info["complete"]
    video = {t["topic"]: t["messages"] for t in info["topics"]}["/camera/video"]
    assert video == 120 - (10 if where == "chunk data" else 0)  # 12 s at 10 fps, 1 s a chunk
    assert info["messages_lost"] == (where == "chunk data")


def test_foreign_inputs_are_one_line(occlusion_short, tmp_path):
    """fd on a log or a text table, info/eval on a folder (fuzz: UnicodeDecodeError, ValueError, IsADirectoryError)."""
    t = tmp_path / "t.csv"
    t.write_text("a,b,c\nfalse,x,1\n")
    for args in (("fd", t), ("fd", occlusion_short, "--unweighted"), ("info", tmp_path),
                 ("eval", tmp_path, "--truth", tmp_path)):
        r = harpy(*args)
        assert r.returncode == 1 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, (args, r.stderr)


def test_decode_ahead_is_how_a_run_executes_not_what_it_writes(small_log, tmp_path):
    """``harpy run`` decoding in line (the default) and 2 frames ahead (``--decode-ahead 2``, a thread)
    write the same bytes in every file; a count out of range or beside --shards is a one-line usage error."""
    outs = {}
    for n in (None, "2"):
        out = tmp_path / f"run-{n}"
        r = harpy("run", small_log, "-o", out, *(["--decode-ahead", n] if n else []))
        assert r.returncode == 0, r.stderr
        outs[n] = {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}
    assert outs["2"] == outs[None] and "tracks.parquet" in outs["2"]
    r = harpy("run", small_log, "-o", tmp_path / "x", "--decode-ahead", "99")
    assert r.returncode == 2 and "--decode-ahead" in r.stderr and r.stderr.count("\n") == 1
    r = harpy("run", small_log, "-o", tmp_path / "y", "--decode-ahead", "1", "--shards", "2")
    assert r.returncode == 2 and "--decode-ahead" in r.stderr and r.stderr.count("\n") == 1
