"""Typed messages that flow between operators inside a replay (never written as-is).

Inputs come from the runtime (:class:`Frame` for every decoded video frame, and the log's own
messages as :class:`streams.reader.LogMessage`); operators emit their own kinds and, for what
leaves the chain, :class:`McapOut` (a message for the output MCAP) and :class:`TableRows`
(rows for a parquet table).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded video frame: BGR ``uint8`` (H, W, 3), its log time and its ordinal in this replay."""

    t_ns: int
    index: int
    image: np.ndarray
    topic: str = "/camera/video"

    def __post_init__(self):
        if self.image.ndim != 3 or self.image.shape[2] != 3 or self.image.dtype != np.uint8:
            raise ValueError(f"frame image: expected (H, W, 3) uint8, got {self.image.shape} {self.image.dtype}")

    @property
    def width(self) -> int:
        return self.image.shape[1]

    @property
    def height(self) -> int:
        return self.image.shape[0]


@dataclass(frozen=True)
class McapOut:
    """A message for the output MCAP on ``topic`` (channel registered on first use)."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" | "jsonschema"
    schema_data: bytes
    message_encoding: str  # "protobuf" | "json"
    log_time: int
    data: bytes


@dataclass(frozen=True, eq=False)
class TableRows:
    """A batch of rows for the parquet table ``table``: equal-length columns, units in the names."""

    table: str
    columns: dict

    def __post_init__(self):
        lengths = {k: len(v) for k, v in self.columns.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"table {self.table}: columns of unequal length {lengths}")

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def __eq__(self, other) -> bool:
        if not isinstance(other, TableRows) or self.table != other.table or list(self.columns) != list(other.columns):
            return False
        return all(_same(np.asarray(self.columns[k]), np.asarray(other.columns[k])) for k in self.columns)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Exact equality of two columns, NaN equal to NaN."""
    if a.dtype.kind == "f" and b.dtype.kind == "f":
        return np.array_equal(a, b, equal_nan=True)
    return np.array_equal(a, b)


@dataclass(frozen=True, eq=False)
class VehicleSamples:
    """Positions of vehicles at one instant (truth or tracks), struct of arrays.

    ``x_m`` is along the road (ground frame), ``direction`` +1/-1, ``lane`` 1 = rightmost (0 = unknown).
    """

    t_ns: int
    id: np.ndarray
    x_m: np.ndarray
    direction: np.ndarray
    lane: np.ndarray

    def __post_init__(self):
        n = len(self.id)
        for name, dtype in (("id", np.int64), ("x_m", np.float64), ("direction", np.int8), ("lane", np.int8)):
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if arr.shape != (n,):
                raise ValueError(f"vehicle samples {name}: expected shape ({n},), got {arr.shape}")
            object.__setattr__(self, name, arr)
