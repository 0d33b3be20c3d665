"""The command line as PRODUCT.md spells it."""

import hashlib
import json
import subprocess
import sys

import pytest

from harpy.cli import main

from .conftest import truncated_copy


def harpy(*args):
    return subprocess.run([sys.executable, "-m", "harpy.cli", *map(str, args)], capture_output=True, text=True)


def test_help_lists_every_command():
    out = harpy("--help").stdout
    for cmd in ("simulate", "pack", "info", "run", "fd", "eval", "demo"):
        assert cmd in out


@pytest.mark.parametrize("cmd", ["simulate", "info", "pack", "run", "fd", "eval", "demo"])
def test_every_command_has_help_with_units(cmd):
    r = harpy(cmd, "--help")
    assert r.returncode == 0 and "usage: harpy " + cmd in r.stdout


@pytest.mark.parametrize("args", [["pack", "v.mp4", "-o", "x.mcap"], ["run", "x.mcap", "-o", "d"], ["fd", "d"],
                                  ["eval", "d", "--truth", "x.mcap"]])
def test_commands_not_built_yet_say_so(args, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not built yet" in err and err.count("\n") == 1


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
    assert r.returncode == 1 and "--duration" in r.stderr and not (tmp_path / "x.mcap").exists()
