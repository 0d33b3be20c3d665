"""The golden recordings of ``recordings/``: small simulated logs the tests replay.

``make golden`` (``python -m harpy.sim.recordings``) regenerates them byte for byte; their
sha256 are pinned in ``recordings/SHA256SUMS``.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from .simulate import SimConfig, simulate

ROOT = Path(__file__).resolve().parents[2] / "recordings"

#: name -> configuration; small frames and low rates keep them a few MB in all
RECORDINGS: dict[str, SimConfig] = {
    "highway": SimConfig(scenario="highway", duration_s=150.0, seed=7, fps=10.0, width=960, height=540, crf=28),
    "occlusion-short": SimConfig(scenario="occlusion", duration_s=12.0, seed=3, fps=10.0, width=640, height=360, crf=28),
}


def make(name: str, out: Path | None = None) -> Path:
    out = Path(out) if out else ROOT / f"{name}.mcap"
    simulate(out, RECORDINGS[name], progress=False)
    return out


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def main() -> int:
    lines = []
    for name in RECORDINGS:
        p = make(name)
        lines.append(f"{sha256(p)}  {p.name}")
        print(lines[-1])
    (ROOT / "SHA256SUMS").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
