"""A growable (N, k) float array: per-keyframe and per-odometry-event state kept as flat
doubles instead of one numpy object per row (a 3-vector as an ndarray costs ~130 bytes, as
three doubles here 24), so a very long run's memory grows by bytes per event, not objects."""
from __future__ import annotations

import numpy as np


class Rows:
    __slots__ = ("_a", "_n")

    def __init__(self, width: int, capacity: int = 1024):
        self._a = np.zeros((max(capacity, 1), width))
        self._n = 0

    def append(self, row) -> None:
        if self._n == len(self._a):
            grown = np.zeros((2 * len(self._a), self._a.shape[1]))
            grown[: self._n] = self._a
            self._a = grown
        self._a[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        """A row (a view: copy it before keeping it) or, for a slice / index array, rows."""
        if isinstance(i, (int, np.integer)):
            if i < 0:
                i += self._n
            if not 0 <= i < self._n:
                raise IndexError(i)
            return self._a[i]
        return self.array()[i]

    def __setitem__(self, i: int, row) -> None:
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(i)
        self._a[i] = row

    def array(self) -> np.ndarray:
        """The filled rows (a view)."""
        return self._a[: self._n]

    def copy(self) -> "Rows":
        c = Rows(self._a.shape[1], len(self._a))
        c._a[: self._n] = self._a[: self._n]
        c._n = self._n
        return c
