"""The range scale of the window, held outside its graph and re-fitted in closed form.

The window's range factors are gtsam's native ones on z / s (graph.RangeFactors.factor), the
offset a variable b' = b / s: exactly the calibrated range cost for that scale, evaluated in
C++. The scale itself is re-fitted here from every range the window took (the latest
``range.scale_history``), kept as one row of numbers: robust Gauss-Newton in the anchors and
(scale, offset) with the keyframes at their current estimate (odometry pins the poses; along
the scale-geometry valley scale and anchors must move together, which a scale-only step
cannot do). When the scale moved by more than ``range.rescale_tol_m`` at the longest range,
the window is rebuilt at the new scale and anchors, with anchor priors from this fit over the
ranges already marginalised. Re-fits come every ``window.cov_every`` updates (on the whole
window's read) while the scale moves, and back off up to ``range.refit_backoff`` times that
once it has settled.
"""
from __future__ import annotations

import numpy as np

from .alternation import robust_weights
from .rows import Rows

_COLS = 7  # k, offset x, offset y, z, sigma, anchor index, calibration index
NORMAL_ROWS = 1024  # rows summed at a time: 128 kB a temporary (see _normal)


class ScaleFit:
    def __init__(self, cfg, anchors, track):
        self.cfg, self.anchors, self.track = cfg, anchors, track
        self._rows = Rows(_COLS)
        self._calib_index: dict[int, int] = {}
        self._interval = 1  # in cov_every updates
        self._wait = 0
        self.fits = 0
        self.rescaled = 0

    def add(self, rec) -> None:
        an = self.anchors
        m = self._calib_index.setdefault(an.key(rec.anchor), len(self._calib_index))
        self._rows.append((rec.k, rec.offset[0], rec.offset[1], rec.z, rec.sigma, an.index[rec.anchor], m))
        cap = self.cfg.range.scale_history
        if len(self._rows) > 2 * cap:  # bounded on a live source: the latest cap rows stay
            self._rows.keep_last(cap)

    def reserve(self) -> None:
        """A live source: the rows' whole bound (2 x scale_history + 1) at once, so memory does
        not step up as they fill over the first hour and stays put once they are cut."""
        self._rows.reserve(2 * self.cfg.range.scale_history + 1)

    def due(self) -> bool:
        """Called every cov_every updates: whether to re-fit now (backing off once settled)."""
        self._wait += 1
        if self._wait < self._interval:
            return False
        self._wait = 0
        return True

    def refit(self, lo: int) -> bool:
        """Re-fit anchors and calibration with the keyframes fixed; True when the scale moved
        enough that the window must be rebuilt (anchors, calibration and their prior
        covariances are then updated; ``lo``: the window's oldest keyframe)."""
        r = self.cfg.range
        an = self.anchors
        if not r.calibrate or len(self._rows) < 10 or not an.calib:
            return False
        self.fits += 1
        R = self._rows.array()
        k, j, m = R[:, 0].astype(np.int64), R[:, 5].astype(np.int64), R[:, 6].astype(np.int64)
        keys = list(self._calib_index)
        if set(keys) != set(an.calib):
            return False
        J, M = len(an.index), len(keys)
        n = 2 * J + 2 * M
        P = self.track.kf_pose.array()[k]
        c, s_ = np.cos(P[:, 2]), np.sin(P[:, 2])
        px, py = P[:, 0] + c * R[:, 1] - s_ * R[:, 2], P[:, 1] + s_ * R[:, 1] + c * R[:, 2]
        z, sig = R[:, 3], R[:, 4]
        names = sorted(an.index, key=an.index.get)
        x0 = np.concatenate([np.ravel([an.xy[a] for a in names]), [an.calib[ck][0] for ck in keys],
                             [an.calib[ck][1] for ck in keys]])
        # Priors: the calibration's, the known anchors' stated ones, a weak one on the rest
        # (only there to keep the normal equations definite).
        prior_mean = x0.copy()
        prior_info = np.zeros(n)
        for a in names:
            i = 2 * an.index[a]
            if a in an.prior:
                prior_mean[i:i + 2] = an.prior[a][0]
                prior_info[i:i + 2] = 1.0 / np.maximum(np.diag(an.prior[a][1]), 1e-12)
            else:
                prior_info[i:i + 2] = 1e-6
        pc = an.calib_prior_cov()
        prior_mean[2 * J:2 * J + M], prior_info[2 * J:2 * J + M] = 1.0, 1.0 / pc[0, 0]
        prior_mean[2 * J + M:], prior_info[2 * J + M:] = 0.0, 1.0 / pc[1, 1]
        cols = np.column_stack([2 * j, 2 * j + 1, 2 * J + m, 2 * J + M + m])
        x = x0.copy()
        for _ in range(self.cfg.range.refit_iterations):
            H, g = self._normal(x, cols, j, m, J, M, px, py, z, sig, np.ones(len(z), bool))
            H[np.diag_indices(n)] += prior_info
            g += prior_info * (x - prior_mean)
            try:
                step = np.linalg.solve(H, -g)
            except np.linalg.LinAlgError:
                return False
            x = x + step
            if not np.all(np.isfinite(x)) or np.any(x[2 * J:2 * J + M] <= 0):
                return False
            if np.max(np.abs(step)) < 1e-6:
                break
        ds = np.abs(x[2 * J:2 * J + M] - x0[2 * J:2 * J + M])
        if not float(np.max(ds)) * float(np.max(z)) > r.rescale_tol_m:
            self._interval = min(2 * self._interval, r.refit_backoff)
            return False
        self._interval = 1
        self.rescaled += 1
        # Priors for the rebuilt window: the information of the ranges already marginalised.
        H, _ = self._normal(x, cols, j, m, J, M, px, py, z, sig, k < lo)
        H[np.diag_indices(n)] += prior_info
        try:
            cov = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            cov = None
        for a in names:
            i = 2 * an.index[a]
            an.xy[a] = x[i:i + 2].copy()
            if cov is not None and np.all(np.isfinite(cov[i:i + 2, i:i + 2])):
                an.cov[a] = cov[i:i + 2, i:i + 2].copy()
        for q, ck in enumerate(keys):
            an.calib[ck] = np.array([x[2 * J + q], x[2 * J + M + q]])
        an.changed()
        return True

    def _normal(self, x, cols, j, m, J, M, px, py, z, sig, use):
        """Gauss-Newton normal equations of the robust range cost (rows ``use``).

        Summed NORMAL_ROWS rows at a time: the per-row 4 x 4 blocks of all 40k rows at once
        were 25 MB of temporaries, which glibc then kept from the OS for minutes (the live
        soak's steps of +4-9 MB). np.add.at adds in row order, as one bincount over every row
        did, so the sums are the same to the last bit."""
        n = 2 * J + 2 * M
        ax, ay = x[2 * j], x[2 * j + 1]
        s, b = x[2 * J + m], x[2 * J + M + m]
        ex, ey = ax - px, ay - py
        d = np.maximum(np.hypot(ex, ey), 1e-9)
        res = (s * d + b - z) / sig
        rr = self.cfg.range
        w = robust_weights(res, rr.robust_kernel, rr.robust_k) * use
        V = np.column_stack([s * ex / d, s * ey / d, d, np.ones_like(d)]) / sig[:, None]
        H, g = np.zeros(n * n), np.zeros(n)
        for a in range(0, len(z), NORMAL_ROWS):
            c, wa, Va, ra = cols[a:a + NORMAL_ROWS], w[a:a + NORMAL_ROWS], V[a:a + NORMAL_ROWS], res[a:a + NORMAL_ROWS]
            np.add.at(H, (c[:, :, None] * n + c[:, None, :]).ravel(),
                      (wa[:, None, None] * Va[:, :, None] * Va[:, None, :]).ravel())
            np.add.at(g, c.ravel(), (wa[:, None] * Va * ra[:, None]).ravel())
        return H.reshape(n, n), g
