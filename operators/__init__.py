"""Operators of the replay chain, one per module (STYLE.md).

Stateless operators are functions ``item -> list``; stateful ones are a frozen ``Config`` whose
``build(state)`` gives a ``Logic`` with ``on_item``, ``on_eof`` and ``snapshot``.

- :mod:`operators.truth` — ``/truth/vehicles`` messages to vehicle samples (evaluation, tests).
- :mod:`operators.window_stats` — Edie's generalised flow, density and speed over space-time windows.
"""
