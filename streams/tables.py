"""Parquet tables written in bounded memory: batches go to part files, merged at the end.

Rows keep the order in which they were appended; the final file is written to a temporary
and renamed, so a table is either complete or absent.

Memory stays flat in the length of the log: at most ``batch_rows`` rows or ``batch_appends``
appended batches wait in memory before they go to a part file (the pending list is emptied each
time), and the final merge streams the part files (polars ``scan_parquet`` + ``sink_parquet``),
holding about one row group. Every file is cut into row groups of :data:`ROW_GROUP_ROWS`
rows, so its bytes depend on the rows alone, not on where the part files were cut or whether
there were any: same rows, same bytes. So a run that spilled at checkpoints and one resumed
from a checkpoint write the same bytes as one that never spilled.

A writer can be checkpointed (:meth:`TableWriter.checkpoint`: pending rows spilled, the part
count returned) and restored from that (:meth:`TableWriter.restore`: parts written after the
checkpoint are dropped), which is how ``harpy run --resume`` continues a table.
"""

from __future__ import annotations

import itertools
import os
import shutil
from pathlib import Path

import numpy as np
import polars as pl

# Rows per parquet row group of every table. It is also what the final merge holds in memory
# (a tracks row group is about 10 MB); polars' own default (512**2 rows) gives the same bytes
# for a table of fewer rows, and would hold 4x as much.
ROW_GROUP_ROWS = 65_536


class TableWriter:
    """Append batches of columns; ``close()`` writes ``path`` (parquet, zstd).

    ``batch_rows``: rows kept in memory before a part file is written; ``batch_appends``: batches
    kept in memory before a part file is written (a frame's batch is a few rows, and each small
    DataFrame costs kilobytes of its own, so the count is bounded too). Raising either holds
    more in memory and writes fewer part files; neither changes the table's bytes.
    """

    def __init__(self, path: str | os.PathLike, batch_rows: int = 50_000, batch_appends: int = 500):
        self.path = Path(path)
        self.batch_rows = batch_rows
        self.batch_appends = batch_appends
        self._pending: list[dict] = []
        self._pending_rows = 0
        self._parts: list[Path] = []
        self._schema: pl.Schema | None = None
        self._partdir = self.path.with_name(f".{self.path.stem}.parts")
        self.rows = 0

    def append(self, columns: dict) -> None:
        if self._schema is None:
            # the first batch fixes the table's column types; later batches are cast to them
            df = pl.DataFrame(columns)
            self._schema = df.schema
            n = df.height
        else:
            n = len(next(iter(columns.values()))) if columns else 0
        # the batch waits as its columns: one DataFrame per spill, not per frame (a few rows each,
        # building a DataFrame cost more than the rows)
        self._pending.append({k: v.copy() if isinstance(v, np.ndarray) else list(v) if isinstance(v, list) else v
                              for k, v in columns.items()})
        self._pending_rows += n
        self.rows += n
        if self._pending_rows >= self.batch_rows or len(self._pending) >= self.batch_appends:
            self._spill()

    def _frame(self) -> pl.DataFrame:
        """The pending batches as one DataFrame of the table's types."""
        names = list(self._schema.names())
        if all(list(b) == names for b in self._pending):
            cols = {}
            for c in names:
                vals = [b[c] for b in self._pending]
                if all(isinstance(v, np.ndarray) for v in vals) and len({v.dtype for v in vals}) == 1:
                    cols[c] = np.concatenate(vals)
                elif all(isinstance(v, list) for v in vals):
                    cols[c] = list(itertools.chain.from_iterable(vals))
                else:
                    break
            else:
                return pl.DataFrame(cols, schema=self._schema)
        return pl.concat([pl.DataFrame(b, schema=self._schema) for b in self._pending])

    def _spill(self) -> None:
        if not self._pending:
            return
        self._partdir.mkdir(parents=True, exist_ok=True)
        part = self._partdir / f"{len(self._parts):06d}.parquet"
        tmp = part.with_name(f".{part.name}.partial")
        self._frame().write_parquet(tmp, compression="zstd", statistics=False)
        os.replace(tmp, part)
        self._parts.append(part)
        self._pending, self._pending_rows = [], 0

    def checkpoint(self) -> dict:
        """Spill what is pending; the plain-data state :meth:`restore` continues from."""
        self._spill()
        return {"parts": len(self._parts), "rows": self.rows}

    @classmethod
    def restore(cls, path: str | os.PathLike, state: dict, batch_rows: int = 50_000,
                batch_appends: int = 500) -> "TableWriter":
        """The writer as it was at ``checkpoint()``; parts written after it are deleted."""
        w = cls(path, batch_rows, batch_appends)
        n = int(state["parts"])
        w._parts = [w._partdir / f"{i:06d}.parquet" for i in range(n)]
        missing = [p.name for p in w._parts if not p.exists()]
        if missing:
            raise FileNotFoundError(w._parts[0].parent / missing[0])
        if w._partdir.exists():
            keep = {p.name for p in w._parts}
            for p in w._partdir.iterdir():
                if p.name not in keep:
                    p.unlink()
        w.rows = int(state["rows"])
        if w._parts:
            w._schema = pl.Schema(pl.read_parquet_schema(w._parts[0]))
        return w

    def close(self, empty_schema: dict | None = None, derive=None) -> Path:
        """Write the table. ``derive(schema) -> [expr, ...]``: the columns of the file, computed from
        the appended ones in the streaming merge (e.g. the times in seconds and UTC beside ``t_ns``)."""
        tmp = self.path.with_name(f".{self.path.name}.partial")
        if self._parts:
            self._spill()
            lf = pl.scan_parquet(self._parts)
            if derive is not None:
                lf = lf.select(derive(lf.collect_schema()))
            lf.sink_parquet(tmp, compression="zstd", statistics=False, maintain_order=True,
                            row_group_size=ROW_GROUP_ROWS)
        else:
            df = self._frame() if self._pending else pl.DataFrame(schema=empty_schema or {})
            if derive is not None:
                df = df.select(derive(df.schema))
            df.write_parquet(tmp, compression="zstd", statistics=False, row_group_size=ROW_GROUP_ROWS)
        os.replace(tmp, self.path)
        shutil.rmtree(self._partdir, ignore_errors=True)
        return self.path
