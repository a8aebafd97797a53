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

    def keep_last(self, n: int) -> None:
        """Only the newest ``n`` rows stay, moved to the front of the same buffer: a bounded
        history reuses its memory instead of allocating a new one each time it is cut."""
        if n < self._n:
            self._a[:n] = self._a[self._n - n: self._n].copy()
            self._n = n

    def reserve(self, capacity: int) -> None:
        """Room for ``capacity`` rows now, its pages written (numpy's zeros are untouched pages
        the kernel maps on first write, so RSS would still rise row by row)."""
        if capacity > len(self._a):
            grown = np.empty((capacity, self._a.shape[1]))
            grown.fill(0.0)
            grown[: self._n] = self._a[: self._n]
            self._a = grown

    def copy(self) -> "Rows":
        c = Rows(self._a.shape[1], len(self._a))
        c._a[: self._n] = self._a[: self._n]
        c._n = self._n
        return c
