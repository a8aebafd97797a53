"""The anchors of an EKF estimate: one copy of their state, their objects made when read.

``EKF.estimate()`` is asked for after every odometry event (the runner's online poses, the
live loop's pose lines), and those callers read the pose only. With 64 anchors, building an
``AnchorEstimate`` with its own two copies for each anchor cost about 100-300 us a call, most
of a range update's time; so every anchor's position and 2x2 block are gathered in one
indexing each (copies the estimate owns: the filter never sees what a caller does to them)
and an anchor's object is made on first access (and kept, so a second read is the same one).
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

from rosam.core.estimator import AnchorEstimate

_PAIR = np.arange(2)  # an anchor's two entries, from its first index


class AnchorSnapshot(Mapping):
    """Anchor id -> ``AnchorEstimate``, read-only, from ``x`` and ``P`` at construction."""

    def __init__(self, index: dict[str, int], x: np.ndarray, P: np.ndarray):
        self._k = {a: k for k, a in enumerate(index)}
        first = np.fromiter(index.values(), dtype=np.intp, count=len(index))
        pair = first[:, None] + _PAIR
        self._xy = x[pair]  # (n, 2): fancy indexing copies
        self._cov = P[pair[:, :, None], pair[:, None, :]]  # (n, 2, 2)
        self._made: dict[str, AnchorEstimate] = {}

    def __getitem__(self, anchor: str) -> AnchorEstimate:
        a = self._made.get(anchor)
        if a is None:
            k = self._k[anchor]  # KeyError for an anchor not in the estimate, as a dict
            a = self._made[anchor] = AnchorEstimate(self._xy[k], self._cov[k])
        return a

    def __iter__(self) -> Iterator[str]:
        return iter(self._k)

    def __len__(self) -> int:
        return len(self._k)

    def __contains__(self, anchor) -> bool:
        return anchor in self._k

    def __repr__(self) -> str:
        return f"AnchorSnapshot({dict(self)!r})"
