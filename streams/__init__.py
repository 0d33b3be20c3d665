"""The replay runtime: read a log in one total order, decode frames once, run operators, write outputs.

- :mod:`streams.reader` reads MCAP logs, complete or damaged, in (log_time, channel, sequence) order.
- :mod:`streams.writer` writes MCAP logs atomically with a pinned header.
- :mod:`streams.video` encodes and decodes H.264/H.265 Annex B through PyAV (FFmpeg).
- :mod:`streams.runtime` feeds a chain of operators and routes their outputs to sinks.
- :mod:`streams.tables` writes Polars parquet tables in bounded memory.
"""
