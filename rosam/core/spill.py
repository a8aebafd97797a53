"""Append-only rows of doubles that, on a live (infinite) source, keep only their newest chunk
in memory and spill the rest to an anonymous temporary file.

An estimator's final trajectory needs one row per odometry event for the whole run, read once
at the end. Kept in memory that is 24-40 bytes an event, 50 events a second: RSS rising for as
long as a live run lasts. Spilled, memory holds one preallocated chunk whatever the run's
length, and ``array()`` reads everything back, bit for bit, when the trajectory is written.
When the disk refuses the spill (full), the rows stay in memory instead: never an error, never
a row lost.
"""
from __future__ import annotations

import tempfile
from typing import IO

import numpy as np

CHUNK = 8192  # rows kept in memory when spilling: 320 kB at 5 columns


class SpillRows:
    __slots__ = ("width", "chunk", "_buf", "_n", "_spilled", "_file", "_spill", "_last")

    def __init__(self, width: int, spill: bool = False, chunk: int | None = None):
        self.width, self.chunk = width, max(int(CHUNK if chunk is None else chunk), 1)
        self._buf = np.zeros((self.chunk if spill else 1024, width))
        self._n = 0  # rows in the buffer
        self._spilled = 0  # rows in the file
        self._file: IO[bytes] | None = None
        self._spill = spill
        self._last: np.ndarray | None = None  # the newest row, when the buffer is empty after a spill

    def append(self, row) -> None:
        if self._n == len(self._buf) and not (self._spill and self._flush()):
            grown = np.zeros((2 * len(self._buf), self.width))
            grown[: self._n] = self._buf[: self._n]
            self._buf = grown
        self._buf[self._n] = row
        self._n += 1

    def _flush(self) -> bool:
        """The buffer to the file; False (and no more spilling) when the disk refuses it."""
        try:
            if self._file is None:
                self._file = tempfile.TemporaryFile(prefix="rosam-rows-")
            f = self._file
            f.seek(self._spilled * self.width * 8)
            f.write(self._buf[: self._n].tobytes())
            f.flush()
        except OSError:
            self._spill = False  # the rows stay in memory from now on; the file keeps what it has
            return False
        self._spilled += self._n
        self._last = self._buf[self._n - 1].copy()
        self._n = 0
        return True

    def __len__(self) -> int:
        return self._spilled + self._n

    def __bool__(self) -> bool:
        return len(self) > 0

    @property
    def in_memory(self) -> int:
        """Rows held in memory (the buffer's capacity is what it costs)."""
        return len(self._buf)

    def last(self) -> np.ndarray:
        if self._n:
            return self._buf[self._n - 1]
        if self._last is not None:
            return self._last
        raise IndexError("no rows")

    def array(self) -> np.ndarray:
        """Every row, (N, width): a view of the buffer when nothing was spilled, else a copy."""
        if not self._spilled:
            return self._buf[: self._n]
        assert self._file is not None  # rows were spilled, so the file exists
        self._file.seek(0)
        head = np.frombuffer(self._file.read(self._spilled * self.width * 8), dtype=np.float64)
        return np.concatenate([head.reshape(-1, self.width), self._buf[: self._n]])
