"""The incremental window: gtsam's IncrementalFixedLagSmoother (iSAM2 inside) with one update
per keyframe that brings information (keyframes with only odometry wait for the next range,
window.odometry_only_wait_s at most), the estimate read back, marginals on a cadence, and
recovery after a solver failure (a fresh window from the last good estimate).

Poses older than ``lag_s`` are marginalised; anchors and calibration are re-stamped at every
update so they never leave the window. The window keeps its own factors as records (a
rebuild needs them), popped as their keyframes are marginalised.
"""
from __future__ import annotations

import math
from collections import deque

import gtsam
import numpy as np

from . import factors as F
from .calibration_variable import UNIT, JointCalibration, NativeCalibration
from .graph import B, BetweenRecord, L, RangeRecord, X, adopt, between, current_values
from .motion import carried, compose, full, upper
from .scale import ScaleFit

# Solver failures gtsam raises through pybind: IndeterminantLinearSystemException and other
# C++ exceptions arrive as RuntimeError; a key without value as ValueError / IndexError.
SOLVER_ERRORS = (RuntimeError, ValueError, IndexError, OverflowError, ArithmeticError)


def fixed_lag_smoother(wcfg, lag: float) -> gtsam.IncrementalFixedLagSmoother:
    """The window's solver, with the [rosam.window] relinearisation settings."""
    p = gtsam.ISAM2Params()
    p.setRelinearizeThreshold(wcfg.relinearize_threshold)
    p.relinearizeSkip = wcfg.relinearize_skip
    p.findUnusedFactorSlots = True  # keeps factor indices bounded as the window slides
    return gtsam.IncrementalFixedLagSmoother(lag, p)


class Window:
    def __init__(self, cfg, track, anchors, ranges, hold, errors, stats):
        self.cfg, self.wcfg = cfg, cfg.window
        self.track, self.anchors, self.ranges, self.hold = track, anchors, ranges, hold
        self.errors, self.stats = errors, stats
        self.lag = 1e12 if cfg.window.full_isam2 else cfg.window.lag_s
        self.isam = None
        self._theta_view = None  # see _make
        self.lo = 0  # oldest keyframe still in the window
        self.betweens: deque[BetweenRecord] = deque()
        self.range_recs: deque[RangeRecord] = deque()
        self.extra_recs: deque = deque()  # (record, factor maker): add_factor
        self.n_solved = 0  # keyframes the solver holds (the newer ones wait for information)
        # Full iSAM2's update costs what its growing tree costs, not a call's overhead: there
        # waiting saves nothing and makes the update after it the slower (Plaza1 p99 twice).
        self._wait_s = 0.0 if cfg.window.full_isam2 else min(cfg.window.odometry_only_wait_s, 0.5 * self.lag)
        self.n_ranges = 0  # range factors added so far
        self._good_ranges = 0  # n_ranges at the last successful update
        self._new = self._fresh()
        self._remove_next: list[int] = []
        self._newest: tuple[int, np.ndarray] | None = None  # (keyframe, marginal) for estimate()
        self._solved: tuple[int, np.ndarray] | None = None  # (newest solved keyframe, its marginal)
        self.scale = ScaleFit(cfg, anchors, track)
        # Several robots (robots.py): keyframes marginalised above the window's oldest one
        self._gone: set | None = set() if track.interleaved else None
        self.cv = NativeCalibration(anchors, ranges) if cfg.range.scale_sigma_native >= 1 else JointCalibration(anchors, ranges)

    @staticmethod
    def _fresh() -> dict:
        return {"graph": gtsam.NonlinearFactorGraph(), "values": gtsam.Values(), "stamps": {}, "betweens": 0}

    def _make(self):
        solver = fixed_lag_smoother(self.wcfg, self.lag)
        # A Python view of the solver's own linearisation point, held for the solver's life:
        # a Python factor (CustomFactor) evaluated by the solver is handed the values it is
        # evaluated on, and pybind11 hands over the existing Python object of those values
        # when there is one, else a copy of every value in the window, at every call. The
        # view makes each call cost the factor, not the window (sim:tags online 2-4x).
        self._theta_view = solver.getLinearizationPoint()
        return solver

    def solver_update(self, graph, values, stamps) -> None:
        """The one call into the incremental solver (a seam for failure-injection tests)."""
        remove, self._remove_next = self._remove_next, []
        self._newest = self._solved = None
        if remove:
            self.isam.update(graph, values, stamps, remove)
        else:
            self.isam.update(graph, values, stamps)

    # ------------------------------------------------------------------ start
    def start(self, betweens, ranges, known_priors, extras=()) -> None:
        """Seed the window with the start-up window's factors at the start-up batch's
        estimate (the window marginalises what is older than its lag at once). ``extras``:
        (record, factor maker) pairs of other kinds (ranges between robots)."""
        self.betweens, self.range_recs = deque(betweens), deque(ranges)
        self.extra_recs = deque(extras)
        self.n_ranges = len(ranges)
        tr, an = self.track, self.anchors
        n = len(tr)
        t_now = tr.kf_t[-1]
        graph = gtsam.NonlinearFactorGraph()
        graph.add(F.pose_prior(X(0), tr.start, tr.start_cov))
        for rec in betweens:
            graph.add(between(rec))
        for a, (xy, cov) in known_priors.items():
            graph.add(F.anchor_prior(L(an.index[a]), xy, cov))
        for ck in an.calib:
            graph.add(self.cv.prior(ck, UNIT, an.calib_prior_cov()))
        for rec in ranges:
            graph.add(self.cv.factor(rec))
            self.scale.add(rec)
        for rec, make in extras:
            graph.add(make(rec))
        self.hold.add_to(graph, an.calib, self._hold_factor)
        values = current_values(tr, an, 0, n, bias=self.cv.native)
        stamps = {X(i): self.track.kf_t[i] for i in range(n)}
        for k in values.keys():
            stamps.setdefault(k, t_now)
        self.isam = self._make()
        self.n_solved = n
        try:
            self.solver_update(graph, values, stamps)
            self.hold.note_slots(self.isam)
            self._read()
            self._good_ranges = self.n_ranges
        except SOLVER_ERRORS as e:
            self.errors(e, solver=True)
            self.recover()
        self.marginals()

    # ------------------------------------------------------------------ growth
    def add_keyframe(self, rec: BetweenRecord) -> None:
        self.betweens.append(rec)
        self._new["graph"].add(between(rec))
        self._new["betweens"] += 1
        self._new["stamps"][X(rec.j)] = self.track.kf_t[rec.j]

    def add_range(self, rec: RangeRecord) -> None:
        self.range_recs.append(rec)
        self.n_ranges += 1
        self._new["graph"].add(self.cv.factor(rec))
        self.scale.add(rec)

    def add_anchor(self, a: str, new_calib: bool) -> None:
        """A new anchor (and its calibration variable) with a prior from the initialiser: it
        holds information from ranges on keyframes already marginalised."""
        j, ck = self.anchors.index[a], self.anchors.key(a)
        g, v, t = self._new["graph"], self._new["values"], self.track.kf_t[-1]
        v.insert(L(j), self.anchors.xy[a])
        self._new["stamps"][L(j)] = t
        g.add(F.anchor_prior(L(j), self.anchors.xy[a], self.anchors.cov[a]))
        if new_calib:
            v.insert(self.cv.key(ck), self.cv.value(ck))
            self._new["stamps"][self.cv.key(ck)] = t
            g.add(self.cv.prior(ck, UNIT, self.anchors.calib_prior_cov()))

    def _hold_factor(self, ck, sigma: float):
        return self.cv.prior(ck, UNIT, np.eye(2) * sigma ** 2)

    def add_factor(self, rec, make) -> None:
        """A factor of another kind (a robot-to-robot range): queued now, and made again from
        ``rec`` by ``make`` when the window is rebuilt while ``rec.first`` is in it."""
        self.extra_recs.append((rec, make))
        self._new["graph"].add(make(rec))

    def pending(self) -> bool:
        return self._new["graph"].size() > 0

    def worth_solving(self) -> bool:
        """Whether the queued factors bring information beyond odometry (a range, an anchor,
        a prior), or keyframes have waited window.odometry_only_wait_s. A keyframe with only its
        odometry factor changes no other variable, and its solved pose is the one the odometry
        composes: solving for it at once would cost an update and yield nothing new."""
        b = self._new
        if b["graph"].size() > b["betweens"] or self.isam is None or self.track.range_only:
            return b["graph"].size() > 0 or self.isam is None
        return self.track.kf_t[-1] - self.track.kf_t[self.n_solved - 1] >= self._wait_s

    # ------------------------------------------------------------------ update
    def update(self) -> None:
        batch, self._new = self._new, self._fresh()
        t_now, n = self.track.kf_t[-1], len(self.track)
        stamps = batch["stamps"]
        P = self.track.kf_pose
        for j in range(self.n_solved, n):  # at their current poses (a read may have moved the chain)
            batch["values"].insert(X(j), gtsam.Pose2(*P[j].tolist()))
        for j in self.anchors.index.values():  # re-stamp: anchors never leave the window
            stamps[L(j)] = t_now
        for ck in self.anchors.calib:
            stamps[self.cv.key(ck)] = t_now
        if self.isam is None:
            self.recover()
            return
        n_before, self.n_solved = self.n_solved, n
        every = self.wcfg.cov_every
        release = self.hold.held and self.stats.extra["updates"] % every == 0 and self.hold.observable(self.track)
        if release:  # the path has bent: the calibration is free from here on
            self._remove_next = list(self.hold.slots)
        full = (self.stats.extra["updates"] + 1) % every == 0
        try:
            lo = self._read_leaving(t_now - self.lag, n_before)
            self.solver_update(batch["graph"], batch["values"], stamps)
            if release:
                self.hold.release(t_now - self.track.kf_t[0])
            self._read() if full else self._read_latest(lo, n_before)
            self._good_ranges = self.n_ranges
        except SOLVER_ERRORS as e:
            self.errors(e, solver=True)
            self.recover()
        self.stats.extra["updates"] += 1
        if self.stats.extra["updates"] % every == 0:
            self.marginals()
        if self.hold.held:
            return
        if not self.cv.native:
            if self._scale_settled():  # from here on the range factors are native
                self._switch_to_native()
                self.stats.extra["native_ranges_after_s"] = float(t_now - self.track.kf_t[0])
        elif full and self.scale.due() and self.scale.refit(self.lo):  # on the whole window's read
            self.rebuild()

    def _switch_to_native(self) -> None:
        """New ranges become native factors on the bias variable b' = b / s, tied to the
        calibration variable by one factor; the calibration variable is no longer re-stamped,
        so the window marginalises it after lag_s and the tie hands its information (and
        the anchors' correlation with it) to b'. Nothing is rebuilt, nothing is lost."""
        an = self.anchors
        self.cv = NativeCalibration(an, self.ranges)
        an.scale_held = True  # new ranges fold the held scale's sigma into theirs (anchors.gate)
        g, v, t = self._new["graph"], self._new["values"], self.track.kf_t[-1]
        for ck in an.calib:
            v.insert(B(ck), self.cv.value(ck))
            self._new["stamps"][B(ck)] = t
            g.add(F.bias_tie(ck, B(ck), self.cfg.range.bias_tie_sigma))
            self.anchors.calib_cov.setdefault(ck, an.calib_prior_cov())

    def _scale_settled(self) -> bool:
        """The scale's marginal sigma below range.scale_sigma_native (every calibration), and
        small against the range noise (anchors.native_scale_sigma).
        Never without odometry: the re-fit holds the keyframes fixed, and random-walk poses
        do not pin the metric scale as odometry does. Never in full iSAM2 either: nothing is
        marginalised there, so the joint variable would stay in the graph under the older
        ranges beside the held scale under the newer ones, two scales pulling apart."""
        if self.track.range_only or self.wcfg.full_isam2:
            return False
        thr = self.anchors.native_scale_sigma()
        cc = self.anchors.calib_cov
        return bool(cc) and all(c[0, 0] ** 0.5 <= thr for c in cc.values())

    def _read_leaving(self, t_cut: float, solved: int) -> int:
        """Keyframes the next update will marginalise (stamped before t_cut, as the fixed-lag
        smoother's findKeysBefore decides) keep their estimate from before it, what a full read
        after every update would have left them with. ``solved``: keyframes the solver holds
        before it. Returns the oldest keyframe left.
        Keyframes still waiting for a range can leave too, in the update that takes them (a
        pause in the stream longer than the lag): they keep their odometry pose, and the
        window starts after them."""
        kf_t, P, est = self.track.kf_t, self.track.kf_pose, self.isam.calculateEstimatePose2
        i, last, newest = self.lo, min(solved, len(self.track) - 1), len(self.track) - 1
        if self._gone is not None:
            return self._read_leaving_interleaved(t_cut, last, newest)
        while i < last and kf_t[i] < t_cut:
            p = est(X(i))
            P[i] = (p.x(), p.y(), p.theta())
            i += 1
        while i < newest and kf_t[i] < t_cut:
            i += 1
        return i

    def _read_leaving_interleaved(self, t_cut: float, last: int, newest: int) -> int:
        """``_read_leaving`` for several robots, whose keyframes' times need not rise with
        their numbers (a robot's held ranges get keyframes at their own, older times): every
        keyframe of the window is looked at, and those gone are remembered."""
        kf_t, P, est, gone = self.track.kf_t, self.track.kf_pose, self.isam.calculateEstimatePose2, self._gone
        for i in range(self.lo, last):
            if kf_t[i] < t_cut and i not in gone:
                p = est(X(i))
                P[i] = (p.x(), p.y(), p.theta())
                gone.add(i)
        i = self.lo
        while i < newest and (i in gone or kf_t[i] < t_cut):
            gone.discard(i)
            i += 1
        return i

    def _read_latest(self, lo: int, solved_before: int) -> None:
        """The incremental read after an update: the newest pose, the anchors and the
        calibration (one variable each; the whole window is read every cov_every updates,
        before a re-check and at the end). ``lo``: the oldest keyframe the update kept.
        Several robots: each other robot's newest keyframe too when this update solved it
        (at or above ``solved_before``); one solved before moves in later updates only
        through what it shares, and is read with the whole window, as a robot alone is."""
        isam, tr, an, n = self.isam, self.track, self.anchors, len(self.track)
        self.lo = lo
        self._pop_records()
        p = isam.calculateEstimatePose2(X(n - 1))
        pose = (p.x(), p.y(), p.theta())
        for k in tr.other_newest():  # several robots: each one's newest too
            if max(lo, solved_before) <= k < self.n_solved:
                q = isam.calculateEstimatePose2(X(k))
                if math.isfinite(q.x() + q.y() + q.theta()):
                    tr.kf_pose[k] = (q.x(), q.y(), q.theta())
        xy = {a: isam.calculateEstimatePoint2(L(j)) for a, j in an.index.items()}
        calib = {ck: self.cv.read(isam, ck) for ck in an.calib}
        # one sum: NaN or inf anywhere makes it non-finite (per-array checks cost more than the read)
        total = sum(pose) + sum(v[0] + v[1] for v in xy.values()) + sum(c[0] + c[1] for c in calib.values())
        if not math.isfinite(total):
            raise RuntimeError("the smoother's estimate is not finite")
        tr.kf_pose[n - 1] = pose
        an.xy.update(xy)
        an.calib.update(calib)
        an.changed()

    def _pop_records(self) -> None:
        """Records on marginalised keyframes leave the window's lists."""
        wb, wr, lo = self.betweens, self.range_recs, self.lo
        while wb and wb[0].i < lo:
            wb.popleft()
        while wr and wr[0].k < lo:
            wr.popleft()
        we = self.extra_recs
        while we and we[0][0].first < lo:
            we.popleft()

    def read_all(self) -> None:
        """Every window variable's current estimate (before a rebuild, at the end)."""
        if self.isam is not None:
            try:
                self._read()
            except SOLVER_ERRORS as e:
                self.errors(e, solver=True)

    def _read(self) -> None:
        est = self.isam.calculateEstimate()
        n = len(self.track)
        while self.lo < n - 1 and not est.exists(X(self.lo)):
            self.lo += 1
        self._pop_records()
        if not adopt(est, self.lo, n, self.track, self.anchors):
            raise RuntimeError("the smoother's estimate is not finite")
        self._recompose(n)

    def _recompose(self, n: int) -> None:
        """Keyframes waiting for the solver follow their solved predecessor by odometry."""
        P = self.track.kf_pose
        for rec in self._waiting(n):
            if rec.i != rec.j:  # (i == j: a robot's start prior; its pose stays)
                P[rec.j] = compose(P[rec.i], rec.rel)

    def _waiting(self, n: int) -> list[BetweenRecord]:
        """The odometry records of keyframes n_solved..n-1 (not yet in the solver)."""
        wb = self.betweens  # the newest records, read from the deque's end (no copy of the window)
        return [wb[i] for i in range(self.n_solved - n, 0)]

    def newest_marginal(self) -> np.ndarray | None:
        """The newest keyframe's marginal, computed when an estimate asks for it and cached
        until the next update (~0.1 ms; estimate() is read at display rate live, after every
        event by the runner). Predicted forward from an older marginal it would ignore the
        ranges of every update between, and the pose ellipse would claim metres of error where
        there are centimetres. A keyframe waiting for a range gets the newest solved one's
        marginal predicted by the odometry between (no range is between: it differs from the
        solver's own only by the linearisation points, 1-2 % on a test circle). The
        gate does not use it: the estimate's cadence must not change the result."""
        n = len(self.track) - 1
        if self._newest is not None and self._newest[0] == n:
            return self._newest[1]
        if self.isam is None:
            return None
        s = self.n_solved - 1
        if self._solved is not None and self._solved[0] == s:  # waiting keyframes share it
            cov = self._solved[1]
        else:
            try:
                cov = self.isam.marginalCovariance(X(s))
            except SOLVER_ERRORS as e:
                self.errors(e, solver=True)
                return None
            self._solved = (s, cov)
        for rec in self._waiting(n + 1):  # odometry alone since: its prediction is the marginal
            cov = full(carried(upper(cov), rec.rel)) + rec.cov
        if not np.all(np.isfinite(cov)):
            return None
        self._newest = (n, cov)
        return cov

    def marginals(self) -> None:
        """The latest keyframe's, the anchors' and the calibration's marginal covariances
        (a report, not the estimate: on failure the cached ones stay)."""
        if self.isam is None:
            return
        an = self.anchors
        try:
            cov = self.isam.marginalCovariance(X(len(self.track) - 1))
            if np.all(np.isfinite(cov)):
                self.track.kf_cov = cov
                self._newest = (len(self.track) - 1, cov)
            for k in self.track.other_newest():  # several robots: each one's newest
                if self.lo <= k < self.n_solved:
                    ck = self.isam.marginalCovariance(X(k))
                    if np.all(np.isfinite(ck)):
                        self.track.set_kf_cov(k, ck)
            for a, j in an.index.items():
                ca = self.isam.marginalCovariance(L(j))
                if np.all(np.isfinite(ca)):
                    an.cov[a] = ca
            for ck in an.calib:
                cc = self.cv.marginal(self.isam, ck)
                if np.all(np.isfinite(cc)):
                    an.calib_cov[ck] = cc
            an.publish()
        except SOLVER_ERRORS as e:
            self.errors(e, solver=True)

    # ------------------------------------------------------------------ recovery
    def rebuild(self) -> None:
        """Rebuild around the current estimate (an anchor moved by its re-check, a re-fitted
        scale: the caller read the window before changing it): what was queued for the next
        update is in the window's records, so the queue starts empty."""
        self._new = self._fresh()
        oldest = None
        if self.isam is not None:
            try:  # the oldest pose keeps what the window knew of it
                oldest = self.isam.marginalCovariance(X(self.lo))
            except SOLVER_ERRORS as e:
                self.errors(e, solver=True)
        self.recover(counted=False, oldest_cov=oldest)

    def recover(self, counted: bool = True, oldest_cov=None) -> None:
        """Re-initialise the window from the last good estimate: a fresh smoother holding the
        window's keyframes, anchors and calibration, priors summarising what had been
        marginalised (cached marginals), and the recorded factors among them. If that fails
        too, the newest ranges are dropped; then only priors at the last estimate remain."""
        if counted:
            self.stats.solver_recoveries += 1
        tr, an = self.track, self.anchors
        n = len(tr)
        t_now = tr.kf_t[-1]
        lo = self.lo
        while lo < n - 1 and tr.kf_t[lo] < t_now - self.lag:
            lo += 1
        w = self.wcfg
        pose_cov = np.diag([w.recovery_pose_sigma_xy ** 2] * 2 + [w.recovery_pose_sigma_theta ** 2])
        if oldest_cov is not None and lo == self.lo and np.all(np.isfinite(oldest_cov)):
            pose_cov = oldest_cov
        for attempt in range(3):
            lo_try = lo if attempt < 2 else n - 1
            g = gtsam.NonlinearFactorGraph()
            g.add(F.pose_prior(X(lo_try), tr.kf_pose[lo_try], pose_cov if lo_try else tr.start_cov))
            for a, j in an.index.items():
                g.add(F.anchor_prior(L(j), an.xy[a], an.cov.get(a, np.eye(2)) + np.eye(2) * 1e-4))
            for ck, c in an.calib.items():
                cov = an.calib_prior_cov() if self.hold.held else an.calib_cov.get(ck, an.calib_prior_cov())
                g.add(self.cv.prior(ck, c, cov))
            if attempt < 2:
                for rec in self.betweens:
                    if rec.i >= lo_try:
                        g.add(between(rec, lo_try))
                recs = list(self.range_recs)
                if attempt == 1:  # without the ranges added since the last good update
                    recs = recs[:max(len(recs) - (self.n_ranges - self._good_ranges), 0)]
                for rec in recs:
                    if rec.k >= lo_try:
                        g.add(self.cv.factor(rec))
                for rec, make in self.extra_recs:
                    if rec.first >= lo_try:
                        g.add(make(rec))
            values = current_values(tr, an, lo_try, n, bias=self.cv.native)
            stamps = {X(i): tr.kf_t[i] for i in range(lo_try, n)}
            for k in values.keys():
                stamps.setdefault(k, t_now)
            self.hold.add_to(g, an.calib, self._hold_factor)
            self._remove_next = []
            self.isam = self._make()
            try:
                self.solver_update(g, values, stamps)
                self.hold.note_slots(self.isam)
                self.n_solved = n
                self.lo = lo_try
                self._read()
                self._good_ranges = self.n_ranges
                return
            except SOLVER_ERRORS as e:
                self.errors(e, solver=True)
        self.isam = self._theta_view = None  # give up on the window; the next keyframe builds a fresh one
