"""The anchors and the range calibration: which anchors are in the graph and where, the
ranges of anchors not yet fixed (buffered, fed to the initialiser), entry once the
initialiser fixes one, the innovation gate, and the re-check of an anchor the gate keeps
rejecting. No gtsam: the window turns entries into factors.

Key naming: anchor ``a`` is variable L(j) with j = index[a]; the calibration is C(0), or
C(j + 1) per anchor.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from rosam.core.estimator import AnchorEstimate, RangeCalibration
from rosam.core.hypotheses import find_hypotheses
from rosam.core.multilateration import robust_cost

from .anchor_init import AnchorInitializer
from .config import SmootherConfig
from .graph import C, RangeRecord
from .range_noise import RangeNoise

UNIT_CALIB = np.array([1.0, 0.0])


class Anchors:
    def __init__(self, cfg: SmootherConfig, known: dict, stats, noise: RangeNoise):
        """``noise``: the range noise the track places ranges with (one object, shared)."""
        self.cfg, self.acfg, self.known, self.stats = cfg, cfg.anchors, known, stats
        self.noise = noise
        self.init = AnchorInitializer(cfg.anchor_init, robust_scale_m=cfg.range.sigma,
                                      sigma_floor_m=cfg.range.sigma_min)
        self.index: dict[str, int] = {}
        self.xy: dict[str, np.ndarray] = {}
        self.first: dict[str, np.ndarray] = {}
        self.cov: dict[str, np.ndarray] = {}
        self.since: dict[str, float] = {}
        self.prior: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.buffer: dict[str, list[RangeRecord]] = {}
        self.calib: dict[int, np.ndarray] = {}
        self.calib_cov: dict[int, np.ndarray] = {}
        self._rejects_in_row: dict[str, int] = {}
        self._turn = 0  # where the next entry round starts (see fixed)
        self.scale_held = False  # the window's ranges are native, the scale held outside its graph
        # Each anchor's latest gate decisions, and the longer stretch of ranges a re-fit uses.
        self._recent: dict[str, deque] = {}
        self._evidence: dict[str, deque] = {}
        self._out: dict[str, AnchorEstimate] | None = {}
        self._calib_out: RangeCalibration | None = None

    # ------------------------------------------------------------------ calibration
    def key(self, anchor: str) -> int:
        return C(self.index[anchor] + 1) if self.cfg.range.per_anchor_calibration else C(0)

    def calib_prior_cov(self) -> np.ndarray:
        r = self.cfg.range
        if not r.calibrate:
            return np.diag([1e-8, 1e-8])
        return np.diag([r.scale_prior_sigma ** 2, r.offset_prior_sigma ** 2])

    def calibration(self) -> RangeCalibration:
        if self._calib_out is None:  # cached: estimate() asks after every odometry event
            g = self.calib.get(C(0), UNIT_CALIB)
            per = {}
            if self.cfg.range.per_anchor_calibration:
                per = {a: (float(self.calib[C(j + 1)][0]), float(self.calib[C(j + 1)][1]))
                       for a, j in self.index.items() if C(j + 1) in self.calib}
            self._calib_out = RangeCalibration(scale=float(g[0]), offset=float(g[1]), per_anchor=per)
        return self._calib_out

    def changed(self) -> None:
        """Positions or calibration moved: the published copies are rebuilt when next asked."""
        self._calib_out = None
        self._out = None

    def publish(self) -> None:
        self._out = None

    @property
    def out(self) -> dict[str, AnchorEstimate]:
        """The anchors as published (built lazily: the window moves them at every update,
        the caller may ask far less often). A new dict each time they changed: estimates
        already handed out must not change under the caller."""
        if self._out is None:
            self._out = {a: AnchorEstimate(self.xy[a].copy(), None if a not in self.cov else self.cov[a].copy())
                         for a in self.index}
        return self._out

    # ------------------------------------------------------------------ entry
    def enter(self, a: str, xy, cov, prior: bool, t: float) -> bool:
        """Anchor ``a`` joins at ``xy``; True when it brings a new calibration variable."""
        j = len(self.index)
        self.index[a] = j
        self.xy[a] = np.asarray(xy, dtype=float).copy()
        self.first[a] = self.xy[a].copy()
        self.cov[a] = np.asarray(cov, dtype=float).copy()
        self.since[a] = t
        if prior:
            self.prior[a] = (self.xy[a].copy(), self.cov[a].copy())
        ck = self.key(a)
        new_calib = ck not in self.calib
        if new_calib:
            self.calib[ck] = UNIT_CALIB.copy()
            self.calib_cov[ck] = self.calib_prior_cov()
        self.stats.extra["anchors_initialised"] = len(self.index)
        self.changed()
        return new_calib

    def enter_known(self, t: float) -> None:
        for a in self.known.values():
            self.enter(a.id, np.array([a.x, a.y]), np.eye(2) * max(a.sigma, 1e-3) ** 2, prior=True, t=t)

    def fixed(self, limit: int | None = None) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Buffered anchors the initialiser can now fix: (anchor, xy, prior covariance), at
        most ``limit`` (the rest are asked again at the next keyframe)."""
        out: list[tuple[str, np.ndarray, np.ndarray]] = []
        solves = self.init.solves
        names = list(self.buffer)
        k = self._turn % max(len(names), 1)  # a budget cut starts the next call where it stopped
        for n, a in enumerate(names[k:] + names[:k]):
            if a in self.index or (limit is not None and len(out) >= limit):
                continue
            if self.init.solves - solves >= self.acfg.max_solves_per_keyframe:
                self._turn = k + n
                break
            # the initialiser's first scale: the range noise as it stands now
            self.init.robust_scale_m, self.init.stated_factor = self.noise.sigma, self.noise.stated_factor
            res = self.init.try_initialize(a)
            if res is None or res.ambiguous:
                continue
            if not (np.all(np.isfinite(res.xy)) and np.all(np.isfinite(res.cov))):
                continue
            if res.stated_sigma_m > 0:  # what the fit found of the ranges' statement
                self.noise.hint_stated(res.found_sigma_m / res.stated_sigma_m)
            cov = self.acfg.init_cov_inflation * np.asarray(res.cov) + np.eye(2) * self.acfg.init_sigma_floor ** 2
            out.append((a, res.xy, cov))
        return out

    def hold(self, rec: RangeRecord, sensor_xy, window_lo: int | None) -> None:
        """A range of an anchor not in the graph: buffered, and fed to the initialiser.
        ``window_lo`` (live, no history): buffered ranges on marginalised keyframes are
        dropped, they could only serve refine."""
        self.init.add(rec.anchor, sensor_xy, rec.z, rec.t, rec.stated)
        buf = self.buffer.setdefault(rec.anchor, [])
        buf.append(rec)
        if window_lo is not None and buf[0].k < window_lo:
            self.buffer[rec.anchor] = [r for r in buf if r.k >= window_lo]

    # ------------------------------------------------------------------ gate
    def gate(self, rec: RangeRecord, sensor_xy, pose_cov: np.ndarray | None) -> bool:
        """Innovation gate against the current estimate (cached marginals, so cheap). The
        range's sigma gains what the estimate knows of it first: the held scale's share and
        the second-order term of a short range (near_field_sigma)."""
        a = rec.anchor
        if rec.t - self.since.get(a, rec.t) < self.acfg.gate_after_s:
            return True
        ck = self.key(a)
        s, b = self.calib[ck]
        axy = self.xy[a]
        d = math.hypot(sensor_xy[0] - axy[0], sensor_xy[1] - axy[1])
        y = rec.z - (s * d + b)
        self._held_scale(rec, ck, d)
        P = pose_cov if pose_cov is not None else self._recovery_cov()
        Pa = self.cov.get(a)
        v = 0.5 * (P[0, 0] + P[1, 1] + (Pa[0, 0] + Pa[1, 1] if Pa is not None else 2.0))  # one direction's share, isotropic
        if self.cfg.range.near_field:
            rec.sigma = near_field_sigma(rec.sigma, d, v)
        S = rec.sigma ** 2 + s * s * v
        if abs(y) <= self.acfg.gate_sigma * math.sqrt(S):
            self._rejects_in_row[a] = 0
            # A sample of the range noise (range_noise.py), not a lockout's pass-through (likely
            # an outlier); one that states its sigma is a sample of how true the statement is.
            self.noise.innovation(rec, y)
            return True
        n = self._rejects_in_row.get(a, 0) + 1
        self._rejects_in_row[a] = n
        if n >= self.acfg.gate_lockout:
            self._rejects_in_row[a] = 0
            self.stats.extra["gate_lockouts"] = self.stats.extra.get("gate_lockouts", 0) + 1
            return True
        return False

    def native_scale_sigma(self) -> float:
        """The scale's sigma below which the window's ranges may go native (window.py):
        range.scale_sigma_native for a ranger as noisy as range.sigma, in proportion for one
        the data shows to be tighter, so the held scale's error stays as small against its
        noise (a held scale counts as exact, and its error bends the map)."""
        r = self.cfg.range
        if self.noise.use and not self.noise.ready:
            return 0.0  # not before the range noise is known: native is for the rest of the run
        # noise.sigma is range.sigma unless the data's estimate is in use
        return r.scale_sigma_native * min(1.0, self.noise.sigma / r.sigma)

    def _held_scale(self, rec: RangeRecord, ck: int, d: float) -> None:
        """Once the window's ranges are native, the scale is held outside the graph, exact as far
        as the factor knows: its uncertainty times the distance goes into the range's sigma
        (bounded by native_scale_sigma)."""
        var = self.calib_cov.get(ck)
        if self.scale_held and var is not None:
            rec.sigma = math.sqrt(rec.sigma ** 2 + var[0, 0] * d * d)

    def _recovery_cov(self) -> np.ndarray:
        w = self.cfg.window
        return np.diag([w.recovery_pose_sigma_xy ** 2] * 2 + [w.recovery_pose_sigma_theta ** 2])

    # ------------------------------------------------------------------ re-check
    def watch(self, rec: RangeRecord, accepted: bool) -> bool:
        """Note the gate's decision; True when ``rec.anchor`` is due for a re-check."""
        acfg = self.acfg
        if not acfg.recheck or rec.anchor in self.known:
            return False
        n = acfg.recheck_window
        q = self._recent.get(rec.anchor)
        if q is None:
            q = self._recent[rec.anchor] = deque(maxlen=n)
        q.append(accepted)
        ev = self._evidence.get(rec.anchor)
        if ev is None:
            ev = self._evidence[rec.anchor] = deque(maxlen=max(acfg.recheck_evidence, n))
        ev.append(rec)
        if len(q) < n or accepted or self._rejected_fraction(rec.anchor) < acfg.recheck_reject_fraction:
            return False
        # Many anchors rejected at once: the trajectory is off, not one anchor; a fresh fit
        # over a wrong path would not help.
        bad = sum(self._rejected_fraction(a) >= acfg.recheck_reject_fraction for a in self._recent)
        return not (bad > 1 and 2 * bad >= len(self.index))

    def _rejected_fraction(self, a: str) -> float:
        q = self._recent.get(a)
        if not q or len(q) < self.acfg.recheck_window:
            return 0.0
        return sum(1 for ok in q if not ok) / len(q)

    def recheck(self, a: str, track, t: float) -> bool:
        """Re-test anchor ``a`` against a fresh robust multilateration over its latest ranges
        at the current smoothed positions (ranges corrected by the current calibration).
        True when it moved there (the caller rebuilds the window around it)."""
        acfg = self.acfg
        self._recent[a].clear()  # the next test needs a fresh run of rejections
        recs = list(self._evidence[a])
        pos = track.sensor_positions(recs)
        sc, b = self.calib[self.key(a)]
        if not sc > 0:
            return False
        r = np.maximum((np.array([x.z for x in recs]) - b) / sc, 0.0)
        self.stats.extra["anchor_rechecks"] = self.stats.extra.get("anchor_rechecks", 0) + 1
        scale = self.cfg.range.sigma
        hyps = find_hypotheses(pos, r, scale)
        if not hyps:
            return False
        h = hyps[0]
        cur = self.xy[a]
        f_cur = np.linalg.norm(pos - cur, axis=1) - r
        c_cur = float(robust_cost(f_cur, scale))
        s2 = max(scale ** 2, h.rms_residual_m ** 2)
        moved = float(np.linalg.norm(h.xy - cur))
        cur_inliers = float(np.mean(np.abs(f_cur) <= 3.0 * scale))
        if not (cur_inliers < acfg.recheck_max_inliers and h.inlier_fraction >= acfg.recheck_min_inliers
                and h.sigma_max_m <= acfg.recheck_max_sigma_m and 2.0 * (c_cur - h.cost) / s2 > acfg.recheck_chi2
                and moved > acfg.recheck_min_move_sigmas * scale
                and np.all(np.isfinite(h.xy)) and np.all(np.isfinite(h.cov))):
            return False
        self.xy[a] = np.asarray(h.xy, dtype=float).copy()
        self.cov[a] = acfg.init_cov_inflation * np.asarray(h.cov) + np.eye(2) * max(moved, acfg.init_sigma_floor) ** 2
        self.since[a] = t
        self._rejects_in_row[a] = 0
        self.stats.extra["anchors_reinitialised"] = self.stats.extra.get("anchors_reinitialised", 0) + 1
        self.publish()
        return True


def near_field_sigma(sigma: float, d: float, var_t: float) -> float:
    """A range's sigma with the second-order term of its distance: with the sensor-anchor
    offset uncertain by var_t across the line of sight, |p - a| = d + t^2 / (2 d) + ..., whose
    variance var_t^2 / (2 d^2) the linearised factor leaves out. Negligible far off (d >>
    sigma_t), dominant over an anchor, where the bearing is unknown and a range says little
    more than 'about here'."""
    return math.sqrt(sigma * sigma + var_t * var_t / (2.0 * max(d, 1e-3) ** 2))
