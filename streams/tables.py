"""Parquet tables written in bounded memory: batches go to part files, merged at the end.

Rows keep the order in which they were appended; the final file is written to a temporary
and renamed, so a table is either complete or absent.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import polars as pl


class TableWriter:
    """Append batches of columns; ``close()`` writes ``path`` (parquet, zstd).

    ``batch_rows``: rows kept in memory before a part file is written (memory bound).
    """

    def __init__(self, path: str | os.PathLike, batch_rows: int = 200_000):
        self.path = Path(path)
        self.batch_rows = batch_rows
        self._pending: list[pl.DataFrame] = []
        self._pending_rows = 0
        self._parts: list[Path] = []
        self._schema: pl.Schema | None = None
        self._partdir = self.path.with_name(f".{self.path.stem}.parts")
        self.rows = 0

    def append(self, columns: dict) -> None:
        df = pl.DataFrame(columns) if self._schema is None else pl.DataFrame(columns, schema=self._schema)
        if self._schema is None:
            self._schema = df.schema
        self._pending.append(df)
        self._pending_rows += df.height
        self.rows += df.height
        if self._pending_rows >= self.batch_rows:
            self._spill()

    def _spill(self) -> None:
        if not self._pending:
            return
        self._partdir.mkdir(parents=True, exist_ok=True)
        part = self._partdir / f"{len(self._parts):06d}.parquet"
        pl.concat(self._pending).write_parquet(part, compression="zstd", statistics=False)
        self._parts.append(part)
        self._pending, self._pending_rows = [], 0

    def close(self, empty_schema: dict | None = None) -> Path:
        tmp = self.path.with_name(f".{self.path.name}.partial")
        if self._parts:
            self._spill()
            pl.scan_parquet(self._parts).sink_parquet(tmp, compression="zstd", statistics=False, maintain_order=True)
        else:
            df = pl.concat(self._pending) if self._pending else pl.DataFrame(schema=empty_schema or {})
            df.write_parquet(tmp, compression="zstd", statistics=False)
        os.replace(tmp, self.path)
        shutil.rmtree(self._partdir, ignore_errors=True)
        return self.path
