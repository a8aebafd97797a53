"""The Kalman filter core, filterpy-like: public state ``x`` and covariance ``P``, a
prediction and a scalar update; the last update's innovation ``y``, its variance ``S``, the
gain ``K`` and ``nis`` are kept on the object, so consistency checks (NIS, NEES) are one line.

It knows nothing of robots or anchors: the state layout (which entries are the robot, the
calibration, each anchor) belongs to the EKF facade. Entries may be locked (covariance 0,
never moved by an update): the seed's reference anchor, a held range scale. Every operation
uses the sparsity of the range-only problem, so a step costs O(n^2), never O(n^3), except
the eigenvalue check, which runs on a cadence.
"""
from __future__ import annotations

import math

import numpy as np

# The eigenvalue check's tolerance below zero, relative to P's largest variance: round-off,
# not a loss of definiteness.
EIG_RELATIVE_TOL = 1e-10
CLIP_EIGENVALUE = 1e-12  # the floor of a clipped spectrum (P stays invertible)


def diagonal(A: np.ndarray) -> np.ndarray:
    """A writable view of a square array's diagonal, whatever its strides."""
    return np.lib.stride_tricks.as_strided(A, shape=(A.shape[0],), strides=(A.strides[0] + A.strides[1],))


class KalmanFilter:
    def __init__(self, x, P, q=None):
        self.x = np.asarray(x, dtype=float).copy()
        self.P = np.asarray(P, dtype=float).copy()
        self.locked = np.zeros(len(self.x), dtype=bool)
        # Per-step process noise on the diagonal of each entry (scaled by the prediction's
        # steps); locked entries get none.
        self.q = np.zeros(len(self.x)) if q is None else np.asarray(q, dtype=float).copy()
        # The last update (filterpy names).
        self.y: float | None = None
        self.S: float | None = None
        self.K: np.ndarray | None = None
        self.nis: float | None = None
        self.updates = 0
        self._q_free: np.ndarray | None = None  # q with locked entries zeroed, cached
        self._scratch: tuple[np.ndarray, np.ndarray] | None = None  # the update's buffers
        self._diag_of: np.ndarray | None = None  # the P whose diagonal view ``_diag`` is
        self._diag = np.empty(0)

    @property
    def n(self) -> int:
        return len(self.x)

    def _diagonal(self) -> np.ndarray:
        """A view of P's diagonal, made again when P is another array (grown, shrunk, set)."""
        if self._diag_of is not self.P:
            self._diag_of, self._diag = self.P, diagonal(self.P)
        return self._diag

    def _buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """Two n x n scratch arrays for the update, made again when the state's size changes."""
        n = self.n
        if self._scratch is None or self._scratch[0].shape != (n, n):
            self._scratch = (np.empty((n, n)), np.empty((n, n)))
        return self._scratch

    # ------------------------------------------------------------------ layout
    def grow(self, values, cov: np.ndarray, q: float = 0.0) -> int:
        """Append entries with covariance ``cov``, no cross terms and per-step process noise
        ``q``; returns the first index."""
        i, k = self.n, len(values)
        self.x = np.concatenate([self.x, np.asarray(values, dtype=float)])
        P = np.zeros((i + k, i + k))
        P[:i, :i] = self.P
        P[i:, i:] = cov
        self.P = P
        self.locked = np.concatenate([self.locked, np.zeros(k, dtype=bool)])
        self.q = np.concatenate([self.q, np.full(k, float(q))])
        self._q_free = None
        return i

    def remove(self, i: int, k: int) -> None:
        keep = np.r_[0:i, i + k:self.n]
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        self.locked = self.locked[keep]
        self.q = self.q[keep]
        self._q_free = None

    def lock(self, i: int, k: int = 1) -> None:
        """Covariance 0 and no gain: no update ever moves these entries."""
        self.locked[i:i + k] = True
        self.decorrelate(i, k)
        self._q_free = None

    def unlock(self, i: int, variance: float) -> None:
        self.locked[i] = False
        self.P[i, i] = variance
        self._q_free = None

    def decorrelate(self, i: int, k: int, cov: np.ndarray | None = None) -> None:
        """Entries i..i+k lose every cross term; their block becomes ``cov`` (or 0)."""
        self.P[i:i + k, :] = 0.0
        self.P[:, i:i + k] = 0.0
        if cov is not None and not self.locked[i]:
            self.P[i:i + k, i:i + k] = cov

    # ------------------------------------------------------------------ prediction
    def set_process_noise(self, i: int, q: float) -> None:
        self.q[i] = q
        self._q_free = None

    def predict(self, robot_x, dx_dtheta: float, dy_dtheta: float, steps: float, Q_pose=None,
                cv: tuple[float, float, float] | None = None, at: int = 0, step_noise: np.ndarray | None = None) -> None:
        """x <- f(x), P <- F P F^T + Q, for a motion that changes only the robot block.

        F is the identity but for d x / d theta and d y / d theta (an odometry step) and, for
        the constant-velocity step, ``cv`` = (d x / d v, d y / d v, d theta / d w): applied as
        row and column operations, O(n). ``steps`` scales the cached per-step Q of the other
        entries; ``Q_pose`` (3x3) is the noise of this motion on (x, y, theta). ``at``: the
        first index of the robot block [x, y, theta, v, w] (several robots share a state);
        ``step_noise``: the variance added to each entry in place of ``steps`` times its per-step
        Q (several robots: each entry's noise once per time, not once per robot's prediction).
        """
        a = at
        self.x[a:a + len(robot_x)] = robot_x
        P = self.P
        row2 = P[a + 2, :].copy() if cv is not None else P[a + 2, :]
        P[a, :] += dx_dtheta * row2
        P[a + 1, :] += dy_dtheta * row2
        if cv is not None:
            P[a, :] += cv[0] * P[a + 3, :]
            P[a + 1, :] += cv[1] * P[a + 3, :]
            P[a + 2, :] += cv[2] * P[a + 4, :]
        col2 = P[:, a + 2].copy() if cv is not None else P[:, a + 2]
        P[:, a] += dx_dtheta * col2
        P[:, a + 1] += dy_dtheta * col2
        if cv is not None:
            P[:, a] += cv[0] * P[:, a + 3]
            P[:, a + 1] += cv[1] * P[:, a + 3]
            P[:, a + 2] += cv[2] * P[:, a + 4]
        # The row and column operations round differently: restore the exact symmetry of
        # the rows they touched (O(n)), as the seed symmetrises after every step.
        P[a + 3:, a:a + 3] = P[a:a + 3, a + 3:].T
        P[:a, a:a + 3] = P[a:a + 3, :a].T
        block = P[a:a + 3, a:a + 3]
        mean = block + block.T
        mean *= 0.5
        block[...] = mean
        if step_noise is not None:
            self._diagonal()[...] += step_noise
        elif steps > 0.0:
            self._diagonal()[...] += steps * self.q_free()  # a view: P.flat[...] copied it out and back
        if Q_pose is not None:
            P[a:a + 3, a:a + 3] += Q_pose

    def q_free(self) -> np.ndarray:
        """The per-step process noise of each entry, 0 where locked (cached)."""
        if self._q_free is None:
            self._q_free = np.where(self.locked, 0.0, self.q)
        return self._q_free

    # ------------------------------------------------------------------ update
    def innovation_variance(self, idx: np.ndarray, h: np.ndarray, R: float) -> float:
        """S = H P H^T + R for a sparse measurement row (columns ``idx``, values ``h``)."""
        return float(h @ (self.P[idx[:, None], idx] @ h)) + R  # np.ix_(idx, idx), without its call

    def update(self, idx: np.ndarray, h: np.ndarray, y: float, R: float) -> bool:
        """Scalar Kalman update with a sparse row. Returns False (nothing changed) when S is
        not a positive number.

        Joseph form P = (I-KH) P (I-KH)^T + K R K^T, not the short (I-KH) P: the short form
        is right only for the optimal gain, and ours is not optimal where entries are locked
        (their gain is zeroed); under round-off the short form also loses symmetry and
        definiteness (seed failure 2). For a scalar measurement with b = P H^T and S the
        innovation variance it expands to P - K b^T - b K^T + S K K^T = P + u v^T + v u^T
        with u = K, v = S K / 2 - b: a symmetric rank-2 update in O(n^2), symmetric to the
        bit by construction (the seed's symmetrisation after each update).
        """
        b = self.P[:, idx] @ h
        S = float(h @ b[idx]) + R
        if not (S > 0.0 and math.isfinite(S)):
            return False
        K = b / S
        K[self.locked] = 0.0
        if not np.isfinite(K).all():
            return False
        v = (0.5 * S) * K - b
        # P + (u v^T + v u^T) into two buffers kept between updates: the same sums as
        # A = outer(K, v); A += A.T, without two fresh n x n arrays an update and the copy
        # numpy makes for A.T overlapping A (at 64 anchors 0.12 -> 0.07 ms)
        A, B = self._buffers()
        np.multiply(K[:, None], v[None, :], out=A)
        np.add(A, A.T, out=B)
        np.add(self.P, B, out=self.P)
        self.x += K * y
        self.y, self.S, self.K, self.nis = y, S, K, y * y / S
        self.updates += 1
        return True

    # ------------------------------------------------------------------ safety
    def is_definite(self, min_eigenvalue: float = 0.0) -> bool:
        """Is every eigenvalue of the free part of P above ``min_eigenvalue`` (less the
        round-off tolerance)? A Cholesky factorisation answers that at a fraction of the
        cost of the eigenvalues, which are computed only when it fails."""
        free = np.flatnonzero(~self.locked)
        Pf = self.P[np.ix_(free, free)] if len(free) < self.n else self.P  # nothing locked: no gather
        tol = EIG_RELATIVE_TOL * max(float(np.max(np.diag(Pf))), 1.0)
        shift = min_eigenvalue - tol
        if shift != 0.0:
            Pf = Pf.copy()  # Pf - shift * I, without the identity's two n x n passes
            Pf.reshape(-1)[::len(Pf) + 1] -= shift  # a fresh copy is contiguous: a view
        try:
            np.linalg.cholesky(Pf)
        except np.linalg.LinAlgError:
            return False
        return True

    def smallest_eigen(self) -> tuple[float, np.ndarray, np.ndarray, float]:
        """(smallest eigenvalue of the free part of P, its eigenvector over the full state,
        the free indices, the tolerance below 0 that is round-off)."""
        free = np.flatnonzero(~self.locked)
        Pf = self.P[np.ix_(free, free)]
        w, V = np.linalg.eigh(Pf)
        tol = EIG_RELATIVE_TOL * max(float(np.max(np.diag(Pf))), 1.0)
        vec = np.zeros(self.n)
        vec[free] = V[:, 0]
        return float(w[0]), vec, free, tol

    def clip_spectrum(self) -> bool:
        """Negative eigenvalues of the free part raised to a small positive floor."""
        free = np.flatnonzero(~self.locked)
        Pf = self.P[np.ix_(free, free)]
        w, V = np.linalg.eigh(Pf)
        if w[0] >= 0.0:
            return False
        self.P[np.ix_(free, free)] = (V * np.maximum(w, CLIP_EIGENVALUE)) @ V.T
        return True
