"""Start-up: everything before the incremental window runs.

* ``StartHold``: no start pose but 3+ known anchors (live among surveyed anchors): the frame is
  the anchors', so events are held until the first ranges fix the start position
  (``StartFinder``); the heading is found from the first metres of motion (``find_heading``,
  with ``rosam.core.heading``, the EKF's procedure too).
* ``CalibrationHold``: the range calibration held at its prior mean while the start-up path
  is nearly straight (along a line scale and offset trade against the anchors' distances),
  released by removing the hold factors once the path bends.
* ``Startup``: keyframes are dead-reckoned and ranges buffered until enough anchors are fixed;
  then one batch solves that first window (poses, anchors, calibration), as the refine does
  (alternation.py: native range factors, the calibration in closed form and along its
  profile; the joint model's LM to finish the winning start), also restarted from anchors
  refitted on offset-corrected ranges, one start per call, and seeds the window.
"""
from __future__ import annotations

import math

import gtsam
import numpy as np

from rosam.core.events import Event, RangeEvent
from rosam.core.heading import start_misfit
from rosam.core.hypotheses import find_hypotheses
from rosam.core.multilateration import straightness
from rosam.core.trilateration import StartFinder

from . import factors as F
from .graph import L, Log, WorkBudget, adopt, elimination_order, full_graph, levenberg_marquardt
from .motion import compose
from .alternation import bias_key
from .refine import solve_by_alternation
from .window import SOLVER_ERRORS


class StartHold:
    def __init__(self, cfg, known: dict, stats):
        self.cfg, self.known, self.stats = cfg.startup, known, stats
        self.finder = StartFinder({a.id: (a.x, a.y) for a in known.values()},
                                  window_s=self.cfg.window_s, range_sigma=self.cfg.range_sigma)
        self.held: list[Event] = []

    def add(self, ev: Event):
        """Hold ``ev``; (xy, cov) of the start position once fixed (or given up on), else None."""
        if self.held and ev.t < self.held[-1].t:
            self.stats.events_dropped += 1
            return None
        self.held.append(ev)
        fix = self.finder.add(ev) if isinstance(ev, RangeEvent) else None
        if fix is not None and np.all(np.isfinite(fix.xy)) and np.all(np.isfinite(fix.cov)):
            self.stats.extra["start_fix"] = {"xy": [float(v) for v in fix.xy], "rms_residual_m": float(fix.rms_residual_m),
                                             "n_anchors": int(fix.n_anchors), "after_s": float(ev.t - self.held[0].t)}
            return fix.xy, np.asarray(fix.cov, dtype=float)
        if ev.t - self.held[0].t > self.cfg.fix_max_wait_s:
            return self.without_fix()
        return None

    def without_fix(self):
        """No fix in time (anchors out of reach, on one line): the anchors' centroid with a
        prior as wide as their spread; the ranges place the robot from there."""
        xy = np.array([[a.x, a.y] for a in self.known.values()])
        spread = max(float(np.max(np.linalg.norm(xy - xy.mean(axis=0), axis=1))), 1.0)
        self.stats.extra["start_fix"] = None
        return xy.mean(axis=0), np.eye(2) * spread ** 2

    def gauge(self, xy, cov):
        """The start pose and its prior from a start position: heading unknown."""
        start = np.array([float(xy[0]), float(xy[1]), 0.0])
        start_cov = np.zeros((3, 3))
        start_cov[:2, :2] = 0.5 * (cov + cov.T) + np.eye(2) * self.cfg.first_pose_sigma_xy ** 2
        start_cov[2, 2] = self.cfg.heading_sigma ** 2
        return start, start_cov


def start_misfit_of(track, log, anchors, range_sigma: float):
    """The start-up window's misfit against its ranges to known anchors (``rosam.core.heading``):
    the turn about the start and the shift its dead-reckoned path needs; None with < 3."""
    known = [r for r in log.ranges if r.anchor in anchors.known]
    if len(known) < 3:
        return None
    A = np.array([[anchors.known[r.anchor].x, anchors.known[r.anchor].y] for r in known])
    return start_misfit(track.start[:2], track.sensor_positions(known), A, np.array([r.z for r in known]), range_sigma)


def find_heading(track, log, anchors, range_sigma: float) -> float | None:
    """The start-up window was dead-reckoned with heading 0 from the fixed position: the
    heading that best explains its ranges to known anchors, applied as a rotation of the
    window (and of anchors fixed from it) about the start."""
    fit = start_misfit_of(track, log, anchors, range_sigma)
    if fit is None:
        return None
    return turn_window(track, anchors, fit.turn)


def turn_window(track, anchors, turn: float, shift=(0.0, 0.0)) -> float:
    """Turn the start-up window about the start by ``turn`` and move it by ``shift`` (with the
    anchors fixed from it); the new start heading."""
    s0 = track.start[:2].copy()
    shift = np.asarray(shift, dtype=float)
    P = track.kf_pose.array()
    c, s_ = math.cos(turn), math.sin(turn)
    Rm = np.array([[c, -s_], [s_, c]])
    P[:, :2] = s0 + shift + (P[:, :2] - s0) @ Rm.T
    P[:, 2] = (P[:, 2] + turn + math.pi) % (2 * math.pi) - math.pi
    track.start[:2] = P[0, :2]
    track.start[2] = P[0, 2]
    for a in anchors.index:  # anchors fixed from the window's dead reckoning turn with it
        if a not in anchors.known:
            anchors.xy[a] = s0 + shift + Rm @ (anchors.xy[a] - s0)
            anchors.first[a] = anchors.xy[a].copy()
            if a in anchors.cov:
                anchors.cov[a] = Rm @ anchors.cov[a] @ Rm.T
    anchors.init.transform_positions(lambda xy: s0 + shift + (xy - s0) @ Rm.T)
    return float(track.start[2])


class CalibrationHold:
    def __init__(self, cfg, stats):
        self.cfg, self.calibrate, self.stats = cfg.startup, cfg.range.calibrate, stats
        self.held = False
        self.slots: list[int] = []  # the hold factors' slots in the incremental solver
        self._added = 0  # hold factors in the graph last built, for note_slots

    def observable(self, track) -> bool:
        thr = self.cfg.calib_free_straightness
        if not (self.calibrate and thr > 0):
            return True
        P = track.kf_pose.array()[:, :2]
        return (straightness(P) if len(P) >= 3 else 0.0) >= thr

    def cov(self) -> np.ndarray:
        return np.eye(2) * self.cfg.calib_hold_sigma ** 2

    def add_to(self, g, calib, factor=None) -> None:
        """Hold factors (one per calibration variable) appended to ``g`` while held;
        ``factor(key, sigma)`` makes the window's (on its bias variables), else (s, b) priors."""
        self._added = len(calib) if self.held else 0
        for ck in calib if self.held else ():
            g.add(factor(ck, self.cfg.calib_hold_sigma) if factor else F.calib_prior(ck, np.array([1.0, 0.0]), self.cov()))

    def note_slots(self, isam) -> None:
        if self._added:
            idx = list(isam.getISAM2Result().getNewFactorsIndices())
            self.slots = [int(i) for i in idx[-self._added:]]
            self._added = 0

    def release(self, after_s: float) -> None:
        self.held, self.slots = False, []
        self.stats.extra["calibration_released_at_s"] = float(after_s)


class Startup:
    def __init__(self, cfg, track, anchors, log, ranges, hold, errors, stats, heading_known: bool,
                 check_start: bool = False):
        self.cfg, self.scfg = cfg, cfg.startup
        self.track, self.anchors, self.log, self.ranges, self.hold = track, anchors, log, ranges, hold
        self.errors, self.stats = errors, stats
        # A stated start pose among 3+ known anchors is checked against their ranges once the
        # robot has moved, as an unknown heading would be found: kept when it agrees.
        self.check_start = check_start and heading_known
        self.heading_known = heading_known and not self.check_start
        self.active = True
        self._job: tuple | None = None  # the batch under way: (its starts, keyframes in its graph)
        self._batch_log = log  # the records in its graph

    def ready(self, force: bool) -> bool:
        """Enough anchors (or waited long enough), and the heading found when it was unknown;
        or the batch under way."""
        if self._job is not None:
            return True
        n = len(self.anchors.index)
        kf_t = self.track.kf_t
        waited = kf_t[-1] - kf_t[0]
        s = self.scfg
        if not (n >= s.min_anchors or (n >= 1 and waited >= s.max_wait_s) or waited >= 2 * s.max_wait_s
                or (force and len(self.track) > 1)):
            return False
        if not self.heading_known and not self.track.range_only:
            if self.track.distance < s.heading_after_m and not force:
                if self.track.distance >= s.provisional_heading_after_m:
                    self._heading(final=False)
                return False
            self._heading(final=True)
        return True

    def _heading(self, final: bool) -> None:
        if self.check_start:
            refuted = self._check_start()
            if not (refuted or final):
                return  # provisional and agreeing: judged again at the final point
            self.check_start = False
            if not refuted:
                self.heading_known = True  # the stated heading stands
                return
            # refuted: the heading is searched for from here on as if none had been stated
        self.heading_known = final
        h = find_heading(self.track, self.log, self.anchors, self.cfg.range.sigma)
        if h is not None:
            self.stats.extra["start_heading"] = h

    def _check_start(self) -> bool:
        """The stated start against the known anchors, in sigmas of the fit: beyond
        ``start_check_sigmas`` the window takes the anchors' start, the stated one is only a
        weak prior, and the run warns."""
        tr, s = self.track, self.scfg
        fit = start_misfit_of(tr, self.log, self.anchors, self.cfg.range.sigma)
        if fit is None:
            return False
        stated_cov = tr.start_cov[:2, :2]
        turn_s, shift_s = fit.sigmas(stated_cov)
        self.stats.extra["start_check"] = {"turn_deg": math.degrees(fit.turn), "turn_sigmas": turn_s,
                                           "shift_m": [float(v) for v in fit.shift], "shift_sigmas": shift_s}
        if max(turn_s, shift_s) <= s.start_check_sigmas:
            return False
        stated = tr.start.copy()
        turn_window(tr, self.anchors, fit.turn, fit.shift)
        cov = np.zeros((3, 3))
        cov[:2, :2] = fit.shift_cov + np.outer(fit.shift, fit.shift) + np.eye(2) * s.first_pose_sigma_xy ** 2
        cov[2, 2] = max(fit.turn ** 2 + fit.turn_sigma ** 2, s.first_pose_sigma_theta ** 2)
        tr.start_cov = cov  # the stated pose's word is worth no more than its own error
        self.stats.extra["start_pose_contradicted"] = {
            "stated": [float(v) for v in stated], "taken": [float(v) for v in tr.start],
            "turn_deg": math.degrees(fit.turn), "turn_sigmas": turn_s,
            "shift_m": float(np.hypot(*fit.shift)), "shift_sigmas": shift_s}
        return True

    def batch(self, force: bool = False) -> bool:
        """Solve the start-up window (poses, anchors, calibration) in one batch, one start of
        it per call (a keyframe's): True when solved and adopted, the window to start. The
        keyframes that came meanwhile follow the solved ones by their odometry; anchors wait
        (``entering``). ``force`` (the stream's end): every start in this call."""
        if self._job is None:
            an = self.anchors
            for a in list(an.index):  # buffered ranges of the fixed anchors join the batch
                for rec in an.buffer.pop(a, []):
                    self.log.ranges.append(rec)
                    self.stats.ranges_used += 1
            self.hold.held = not self.hold.observable(self.track)
            self.stats.extra["calibration_held_at_startup"] = self.hold.held
            graph, values = full_graph(self.track, self.log, an, self.ranges, self.hold)
            # the log as the graph has it: records keep coming while the starts run
            self._batch_log = Log(keep=True)
            for name in ("betweens", "ranges", "refine_only", "robot_ranges"):
                setattr(self._batch_log, name, list(getattr(self.log, name)))
            self._job = (self._starts(graph, values), len(self.track))
        steps, n = self._job
        try:
            while True:
                next(steps)
                if not force:
                    return False
        except StopIteration as solved:
            adopt(solved.value, 0, n, self.track, self.anchors)
        except SOLVER_ERRORS as e:
            self.errors(e, solver=True)
        except Exception as e:  # noqa: BLE001 - a defect: counted, and the window starts from here
            self.errors(e)
        self._follow(n)
        self._job, self._batch_log = None, self.log
        self.active = False
        self.stats.extra["startup_s"] = float(self.track.kf_t[n - 1] - self.track.kf_t[0])
        return True

    @property
    def entering(self) -> bool:
        """Whether anchors may join now: not while a batch is under way (its graph is made)."""
        return self._job is None

    def _follow(self, n: int) -> None:
        """Keyframes n.. (after the batch's graph was made) follow the solved ones by their
        odometry, as the window's waiting keyframes do."""
        P = self.track.kf_pose
        for rec in self.log.betweens:
            if rec.j >= n and rec.i != rec.j:  # (i == j: a robot's start prior; its pose stays)
                P[rec.j] = compose(P[rec.i], rec.rel)

    def _starts(self, graph, values):
        """From the initialiser's anchors and, with the offset free, also from anchors
        multilaterated on ranges corrected by other offsets (``offset_starts`` prior sigmas):
        the initialiser fits uncorrected ranges, and an offset of a few tenths of a metre
        pushes every anchor out (or in) so far that the batch settles in a neighbouring basin
        (wrong-signed offset, scale < 1, anchors metres off). The lowest joint robust cost
        wins; no ground truth involved. A generator: it yields after each start (batch()
        runs one a call) and returns the solution."""
        budget = WorkBudget(self.scfg.max_batch_linearisations)  # one process() call must not stall
        solve, finish = self._solver(graph, budget)
        best, done = solve(values)
        best_cost = graph.error(best)
        an = self.anchors
        unknown = [a for a in an.index if a not in an.known]
        if not (self.cfg.range.calibrate and not self.hold.held and unknown and an.calib):
            return best if done else finish(best)
        tried = []
        for f in self.scfg.offset_starts:
            if budget.spent:
                self.stats.extra["startup_batch_budget_spent"] = True
                break
            b0 = float(f) * self.cfg.range.offset_prior_sigma
            v = gtsam.Values(values)
            for a in unknown:
                _, xy, r = an.init.batch(a)
                hyps = find_hypotheses(xy, np.maximum(r - b0, 0.0), self.cfg.range.sigma) if len(r) else []
                if not hyps:
                    break
                v.update(L(an.index[a]), np.asarray(hyps[0].xy, dtype=float))
            else:
                for ck in an.calib:
                    v.update(ck, np.array([1.0, b0]))
                yield  # the next start in the next call
                try:
                    res, res_done = solve(v)
                except SOLVER_ERRORS as e:
                    self.errors(e, solver=True)
                    continue
                cost = graph.error(res)
                tried.append((b0, float(cost)))
                if math.isfinite(cost) and cost < best_cost * (1.0 - 1e-6):  # not a rounding tie
                    best, best_cost, done = res, cost, res_done
        self.stats.extra["startup_offset_starts"] = tried
        if not done:
            yield  # the finish in a call of its own
        return best if done else finish(best)

    def _solver(self, graph, budget: WorkBudget):
        """(``solve(values)`` -> (values, finished: at the joint model's optimum already),
        ``finish(values)``) of the start-up
        batch: as the refine solves (``refine.method``), by default alternating native range
        factors with a closed-form calibration (a Python factor per range per iteration made
        this one call last seconds with many anchors), else LM on the calibrated factors. The
        start that wins is finished by that LM from where its alternation got to, so the
        batch ends at the joint model's optimum: where the valley is flat the alternation's
        stopping point can lie off it by little cost and much geometry (one anchor: online
        ATE 0.11 -> 0.16-0.19 m unfinished). The others are judged by their cost so far
        (never below their optimum's)."""
        order: list = []  # the joint graph's COLAMD order (one graph, several starts), when first needed

        def finish(v):
            if not order:
                order.append(elimination_order(graph))
            return levenberg_marquardt(graph, v, self.cfg.refine.max_iterations, budget=budget, order=order[0])

        if self.cfg.refine.method == "custom":
            return (lambda v: (finish(v), True)), finish

        def solve(v):
            solved = solve_by_alternation(self.cfg, self.track, self._batch_log, self.anchors, self.hold,
                                          self.ranges.noise, v, None, budget.native(), n_kf=self._job[1])
            if solved is not None:
                v = solved[0]
                for m in range(len(self.anchors.calib)):  # its b / s keys are not in this graph
                    v.erase(bias_key(m))
            return v, False
        return solve, finish
