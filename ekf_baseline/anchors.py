"""The anchors' lifecycle in the EKF: how each one enters the state, what the gate's
rejections do to it, and when it leaves to be surveyed again.

Entry, the seed's three ways: known (tape-measured, with its sigma; sigma 0 locks it),
surveyed (delayed initialisation: dead-reckoned positions and ranges are collected until a
robust multilateration is well conditioned and unambiguous, then the anchor joins with the
fit's covariance plus the robot's, with the robot's cross terms), or unknown (joins at once
at a guess with a large covariance). After ``resets_after`` consecutive rejections an
anchor's block goes back to its initial covariance with no cross terms (the filter had grown
over-sure); a surveyed anchor whose resets keep coming after rejections that agree is in the
wrong basin and is surveyed again.

Several robots share the anchors: each robot's ranges are surveyed apart (a survey takes one
robot's dead-reckoned positions as exact, and the anchor joins with that robot's cross terms),
``at`` being the first index of the ranging robot's block in the state and ``robot`` its id;
the first fit that passes brings the anchor in for every robot.
"""
from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np

from rosam.core.multilateration import multilaterate, principal_frame

from .config import AnchorsConfig, GateConfig, SurveyConfig
from .filter import KalmanFilter

# Rejected innovations in a row tell of one state error, not independent outliers, when they
# share a sign and spread no more than this share of their size (or the gate's width).
AGREEING_SPREAD = 0.25
# An anchor block is the one to reset for a non-definite P when it carries this share of the
# offending direction.
BLOCK_MASS = 0.1
MIN_SCALE = 1e-3  # a range scale below this is not a calibration: the survey divides by it
# Standard error of a MAD-based scale estimate, in sigmas times sqrt(n), for normal residuals.
MAD_SCALE_SE = 1.17


class AnchorLifecycle:
    def __init__(self, kf: KalmanFilter, anchors: AnchorsConfig, survey: SurveyConfig, gate: GateConfig,
                 q_other: float, stats, sigma_floor: float, reference: str = "", on_join=None, on_remove=None,
                 on_statement=None, range_sigma=None):
        self.kf = kf
        self.cfg, self.survey_cfg, self.gate_cfg = anchors, survey, gate
        self.q_other = q_other
        self.sigma_floor = sigma_floor  # the smallest range sigma a survey fit may claim
        self.stats = stats
        self.reference = reference
        self._on_join = on_join or (lambda aid: None)
        self._on_remove = on_remove or (lambda i, k: None)
        # told (found spread / stated sigma) when a survey fit joins with stated ranges
        self._on_statement = on_statement or (lambda factor: None)
        # the survey's unit for ranges: range_sigma(stated) -> metres (stated: their median
        # sigma, or None), the filter's current view of the ranges' noise
        self._range_sigma = range_sigma or (lambda stated: stated if stated else survey.range_sigma)
        self.index: dict[str, int] = {}
        self.pending: dict[str, str] = {}  # anchors seen but not in the state, and why
        self._P0: dict[str, np.ndarray] = {}
        self._surveyed: set[str] = set()
        self._buffers: dict[tuple, deque] = {}  # (robot, anchor) -> its survey's ranges
        self._new: Counter[tuple] = Counter()
        self._rejections: Counter[str] = Counter()
        self._run: dict[str, deque] = {}  # the current run of rejected innovations
        self._reset_times: dict[str, deque] = {}
        stats.extra.update(anchor_resets=0, anchors_surveyed=0, gate_resets=0)

    def slice(self, aid: str) -> slice:
        i = self.index[aid]
        return slice(i, i + 2)

    # ------------------------------------------------------------------ entry
    def _join(self, aid: str, xy, cov: np.ndarray, robot_cross: bool = False, at: int = 0) -> None:
        self._on_join(aid)
        kf = self.kf
        i = kf.grow(xy, np.zeros((2, 2)), q=self.q_other)
        kf.P[i:i + 2, i:i + 2] = cov
        if robot_cross:
            # Surveyed in the robot's frame: the anchor = robot position + fitted offset, so it
            # inherits the robot position's uncertainty and its correlations.
            cross = kf.P[at:at + 2, :i]
            kf.P[i:i + 2, :i] = cross
            kf.P[:i, i:i + 2] = cross.T
            kf.P[i:i + 2, i:i + 2] += kf.P[at:at + 2, at:at + 2]
        self.index[aid] = i
        self._P0[aid] = kf.P[i:i + 2, i:i + 2].copy()
        if aid == self.reference:
            kf.lock(i, 2)  # the gauge anchor (seed failure 1): covariance 0, never moved

    def add_known(self, aid: str, x: float, y: float, sigma: float) -> None:
        self._join(aid, [x, y], np.eye(2) * float(sigma) ** 2)
        if sigma <= 0.0:
            self.kf.lock(self.index[aid], 2)

    def add_unknown(self, aid: str, z: float, at: int = 0) -> None:
        """Join at once (seed way 3) at the configured guess, else at the range's distance to
        the (ranging) robot's left."""
        g = self.cfg.guesses.get(aid)
        if g is not None and len(g) >= 2:
            xy = [float(g[0]), float(g[1])]
        else:
            x = self.kf.x
            th = x[at + 2] + 0.5 * math.pi
            xy = [x[at] + z * math.cos(th), x[at + 1] + z * math.sin(th)]
        self._join(aid, xy, np.eye(2) * self.cfg.unknown_cov)

    def survey(self, aid: str, z: float, scale: float, offset: float, sigma: float | None = None,
               at: int = 0, robot=None) -> None:
        """Delayed initialisation: collect (dead-reckoned position, range, stated sigma) and
        join once the multilateration is well conditioned, unambiguous and, when the ranges
        state their sigma, consistent with it. Until then ``pending[aid]`` says why not."""
        cfg = self.survey_cfg
        key = (robot, aid)
        buf = self._buffers.setdefault(key, deque(maxlen=cfg.max_ranges))
        x, P = self.kf.x, self.kf.P
        buf.append((x[at], x[at + 1], z, sigma if sigma is not None else math.nan))
        self._new[key] += 1
        if len(buf) < cfg.min_ranges:
            self.pending[aid] = f"collecting ranges ({len(buf)} of {cfg.min_ranges})"
            return
        if self._new[key] < cfg.every:
            return
        self._new[key] = 0
        reason = self._try_join(aid, np.asarray(buf), P, scale, offset, at)
        if reason:
            self.pending[aid] = reason

    def _try_join(self, aid: str, data: np.ndarray, P: np.ndarray, scale: float, offset: float, at: int = 0) -> str:
        """Fit and join; returns why the anchor still waits ('' once it joined)."""
        cfg = self.survey_cfg
        pts = data[:, :2]
        c, axes = principal_frame(pts)
        local = (pts - c) @ axes.T  # along and across the path's main axis: frame independent
        extent = float(np.ptp(local[:, 0]))
        stated = data[:, 3][np.isfinite(data[:, 3])]
        stated_sigma = float(np.median(stated)) if len(stated) == len(data) else None
        unit = self._range_sigma(stated_sigma)
        if extent < cfg.min_baseline_sigmas * unit:
            # the robot has not moved (or runs without odometry): nothing to fit yet
            return (f"baseline {extent:.2f} m < survey.min_baseline_sigmas = {cfg.min_baseline_sigmas:g} x the "
                    f"ranges' {unit:.2f} m")
        if cfg.bend_sigmas > 0.0:
            # The mirror image across a straight path is told apart only by how the path
            # bends; a bend smaller than the robot's own position uncertainty may be drift,
            # so the fit's cost gap (which takes the positions as exact) does not count yet.
            bend = float(np.std(local[:, 1]))
            robot_sigma = math.sqrt(max(float(np.max(np.linalg.eigvalsh(P[at:at + 2, at:at + 2]))), 0.0))
            if bend < cfg.bend_sigmas * robot_sigma:
                return f"path too straight to tell the mirror image (bend {bend:.2f} m)"
        dist = np.maximum((data[:, 2] - offset) / max(scale, MIN_SCALE), 0.0)
        fit = multilaterate(pts, dist, sigma_floor=self.sigma_floor, grid=cfg.grid)
        if fit is None:
            return "no fit"
        # Every test below is in the ranges' sigma: the filter's view of it, and for stated
        # ranges their fit's spread when larger (the statement was optimistic), so the same
        # settings hold in a 2 m room and on a kilometre acoustic field.
        if stated_sigma is not None and fit.sigma > unit:
            unit = fit.sigma
            if extent < cfg.min_baseline_sigmas * unit:
                return (f"baseline {extent:.2f} m < survey.min_baseline_sigmas = {cfg.min_baseline_sigmas:g} x the "
                        f"ranges' {unit:.2f} m")
        if fit.runner_up_gap < cfg.ambiguity:
            return f"ambiguous (cost gap {fit.runner_up_gap:.1f} < {cfg.ambiguity:g})"
        sd = math.sqrt(float(np.max(np.linalg.eigvalsh(fit.cov))))
        if sd > cfg.max_sigma_sigmas * unit:
            return (f"fit too uncertain ({sd:.2f} m > survey.max_sigma_sigmas = {cfg.max_sigma_sigmas:g} x the "
                    f"ranges' {unit:.2f} m)")
        if stated_sigma is not None:
            self._statement(stated_sigma, fit.sigma, fit.inliers)
        self._join(aid, fit.xy, fit.cov * cfg.cov_inflation, robot_cross=True, at=at)
        self.stats.extra["anchors_surveyed"] += 1
        self._surveyed.add(aid)
        self._forget_survey(aid)
        self.pending.pop(aid, None)
        return ""

    def _statement(self, sigma: float, found: float, n: int) -> None:
        """The ranges stated ``sigma``; the fit found ``found``. A statement off by more than
        survey.stated_sigma_z standard errors is reported (stats.stated_sigma_notes); either
        way the filter is told the factor, a prior until its own innovations say it."""
        z = self.survey_cfg.stated_sigma_z
        se = z * MAD_SCALE_SE / math.sqrt(max(n, 1))
        if z > 0.0 and not sigma * (1.0 - se) <= found <= sigma * (1.0 + se):
            notes = self.stats.extra.setdefault("stated_sigma_notes", [])
            if len(notes) < 10:
                kind = "optimistic" if found > sigma else "pessimistic"
                notes.append(f"stated {sigma:.3g} m is {kind}: a survey fit's ranges spread {found:.3g} m")
        self._on_statement(found / sigma)

    # ------------------------------------------------------------------ gate outcomes
    def accepted(self, aid: str) -> None:
        self._rejections[aid] = 0
        self._run.pop(aid, None)

    def rejected(self, aid: str, y: float, S: float, t: float) -> None:
        """A gated-out range: after ``resets_after`` in a row the anchor's block resets; a
        surveyed anchor whose resets repeat after agreeing rejections is surveyed again."""
        n = self.gate_cfg.resets_after
        self._rejections[aid] += 1
        run = self._run.setdefault(aid, deque(maxlen=max(n, 1)))
        run.append(y)
        if n <= 0 or self._rejections[aid] < n:
            return
        self.reset(aid)  # seed: 3 rejections in a row -> the filter is over-sure
        self.stats.extra["gate_resets"] += 1
        self._rejections[aid] = 0
        if self._agree(run, S):
            self._maybe_resurvey(aid, t)

    def reset(self, aid: str) -> None:
        """Back to the initial covariance with no cross terms."""
        i = self.index[aid]
        self.kf.decorrelate(i, 2, self._P0[aid])
        self.stats.extra["anchor_resets"] += 1

    def _agree(self, run, S: float) -> bool:
        """A wrong anchor gives innovations of one sign that agree with each other; NLOS
        ranges are independent, their spread as large as their size."""
        ys = np.asarray(run)
        if not (np.all(ys > 0.0) or np.all(ys < 0.0)):
            return False
        width = math.sqrt(self.gate_cfg.nis_max * S)
        return float(np.ptp(ys)) <= max(AGREEING_SPREAD * float(np.min(np.abs(ys))), width)

    def _maybe_resurvey(self, aid: str, t: float) -> None:
        n = self.cfg.resurvey_after_resets
        if n <= 0 or aid not in self._surveyed:
            return
        times = self._reset_times.setdefault(aid, deque(maxlen=n))
        times.append(t)
        if len(times) < n or times[-1] - times[0] > self.cfg.resurvey_window_s:
            return
        self.remove(aid)
        self.stats.extra["anchors_resurveyed"] = self.stats.extra.get("anchors_resurveyed", 0) + 1

    def remove(self, aid: str) -> None:
        """The anchor leaves the state (and is surveyed again from new ranges)."""
        i = self.index.pop(aid)
        self.kf.remove(i, 2)
        self.index = {a: (j - 2 if j > i else j) for a, j in self.index.items()}
        self._on_remove(i, 2)
        for d in (self._P0, self._reset_times, self._rejections, self._run):
            d.pop(aid, None)
        self._forget_survey(aid)
        self._surveyed.discard(aid)
        self.pending[aid] = "surveyed again after repeated gate resets"

    def _forget_survey(self, aid: str) -> None:
        """Every robot's survey buffer of ``aid`` (it joined, or left to start again)."""
        for key in [k for k in self._buffers if k[1] == aid]:
            del self._buffers[key]
        for key in [k for k in self._new if k[1] == aid]:
            del self._new[key]

    # ------------------------------------------------------------------ numerical safety
    def carrying(self, direction: np.ndarray) -> str | None:
        """The anchor whose block carries most of ``direction`` (unit, full state), if it
        carries a fair share of it."""
        mass = direction ** 2
        worst = max(self.index, key=lambda a: mass[self.slice(a)].sum(), default=None)
        if worst is None or mass[self.slice(worst)].sum() < BLOCK_MASS:
            return None
        return worst
