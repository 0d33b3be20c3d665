"""Seeded fuzzing of the ``harpy`` command line: damaged logs, hostile values, dangerous outputs.

Every case is a pure function of ``(seed, index)``: a base input (a golden recording, a tiny
simulated flight and its exported mp4/tlog/SRT, the real SRT and tlog samples under
``../shared/data/telemetry`` when present, a TOML config), one mutation of it, and one or more
``harpy`` commands run in a subprocess with a wall-clock timeout and a memory bound. Each case
ends in one class (``fuzz.runner.CLASSES``): ``ok``, ``error`` (a clear one-line refusal),
``unclear`` (non-zero exit with nothing or a wall of text on stderr), ``traceback``, ``crash``
(killed by a signal such as SIGSEGV), ``hang``, ``memory`` or ``overwritten`` (an input file's
sha256 changed). Two more flags help triage without being failures by themselves: ``accepted``
(a value no flight can have, taken with exit 0) and ``refused`` (a valid documented path that
did not exit 0).

    python -m fuzz --cases 500 --seed 0 --jobs 2     # make fuzz
    python -m fuzz --seed 0 --case 17 --keep         # re-create case 17 and keep its folder

>>> from fuzz.cases import KINDS
>>> "mcap-record" in KINDS
True
"""

from fuzz.runner import CLASSES, FAILURES, run_fuzz

__all__ = ["CLASSES", "FAILURES", "run_fuzz"]
