"""Several simulated robots (or tags) in one field: ``sim:multirobot``, ``sim:tags``, or any
scenario with ``?n_robots=N`` (``n_tags``), and ``?robot=ID`` to keep one of them.

Each robot is a ``SimSource`` of its own (rosam.sources.sim): the shared anchors and anchor
knowledge are robot 0's, its path is a copy of the scenario's path placed for it
(sim_paths.place_polygon: robots start in different places), and its noise comes from its own
generator streams, so robot 0 is exactly the one-robot run of the seed, and adding robots
leaves the others' events as they were. Robot ids are letters, A, B, C, ... (no L, PyFG's
landmark letter), so a multi-robot simulation exports to PyFG as CORA names its robots.

Between each pair of robots, ``inter_robot_rate`` ranges a second (staggered across the pairs),
drawn from their true positions with the anchors' range model (noise, scale, offset, NLOS,
dropouts) up to ``inter_robot_max_range``, from a generator stream of their own.

``?robot=B`` keeps robot B alone as a one-robot stream: its own events, naming no robot, no
ranges to the other robots, its truth as the truth, its start pose if stated: the very data a
joint run sees for that robot, so single-robot and joint runs can be compared on it.
"""
from __future__ import annotations

import dataclasses
import heapq
import math
from typing import Iterator

import numpy as np

from rosam.core.errors import SourceError
from rosam.core.events import Event, OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.source import GroundTruth, Source, SourceMeta

from .sim import CHUNK_S, SimSource, SCENARIOS
from .sim_config import SimConfig

LETTERS = "ABCDEFGHIJKMNOPQRSTUVWXYZ"  # no L: PyFG's landmark letter
_ORDER = {OdometryEvent: 0, RangeEvent: 1, RobotRangeEvent: 2}  # at one time: odometry first


def robot_ids(n: int) -> list[str]:
    """A, B, ..., Z (no L), then AA, AB, ...: PyFG pose names (letters + index) stay parseable."""
    k = len(LETTERS)
    return [LETTERS[i] if i < k else LETTERS[i // k - 1] + LETTERS[i % k] for i in range(n)]


class MultiSimSource(Source):
    def __init__(self, name: str, cfg: SimConfig, options: dict[str, str]):
        self.cfg = cfg
        self.ids = robot_ids(cfg.n_robots)
        self.robots = [SimSource(name, cfg, {}, robot=i, tag=rid) for i, rid in enumerate(self.ids)]
        first = self.robots[0].meta
        starts = {rid: r.meta.start_pose for rid, r in zip(self.ids, self.robots)
                  if r.meta.start_pose is not None and (cfg.all_starts_known or rid == self.ids[0])}
        truth = {rid: r.truth for rid, r in zip(self.ids, self.robots)}
        anchors = {i: (float(x), float(y)) for i, (x, y) in zip(self.robots[0].anchor_ids, self.robots[0].anchors)}
        super().__init__(SourceMeta(
            name=_spec(name, options), finite=True, start_pose=starts.get(self.ids[0]),
            known_anchors=first.known_anchors,
            ground_truth=GroundTruth(trajectory=truth[self.ids[0]], anchors=anchors, robots=truth),
            description=SCENARIOS[name][0], robots=list(self.ids), start_poses=starts,
            extra={"scenario": name, "settings": dataclasses.asdict(cfg),
                   "path_length_m": {rid: r.path.length for rid, r in zip(self.ids, self.robots)},
                   "laps": {rid: r.meta.extra["laps"] for rid, r in zip(self.ids, self.robots)}},
        ))

    def __iter__(self) -> Iterator[Event]:
        streams = [iter(r) for r in self.robots] + [self._between()]
        return heapq.merge(*streams, key=lambda e: (e.t, _ORDER[type(e)]))

    # ------------------------------------------------------------ ranges between robots

    def _between(self) -> Iterator[Event]:
        cfg = self.cfg
        pairs = [(i, j) for i in range(len(self.robots)) for j in range(i + 1, len(self.robots))]
        if cfg.inter_robot_rate <= 0 or not pairs:
            return
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x72616E67]))  # 'rang': its own stream
        total = cfg.inter_robot_rate * len(pairs)  # slot m: pair m % P at (m + 0.5) / total
        n_slots = int(math.floor(cfg.duration_s * total - 0.5 + 1e-9)) + 1
        per_chunk = max(1, int(CHUNK_S * total))
        for lo in range(0, n_slots, per_chunk):
            m = np.arange(lo, min(n_slots, lo + per_chunk))
            yield from self._pair_ranges(m, total, pairs, rng)

    def _pair_ranges(self, m: np.ndarray, total: float, pairs: list, rng: np.random.Generator) -> Iterator[Event]:
        cfg = self.cfg
        t = (m + 0.5) / total
        k = m % len(pairs)
        a = np.array([pairs[q][0] for q in k], dtype=int)
        b = np.array([pairs[q][1] for q in k], dtype=int)
        pos = np.stack([r.path.positions_at(t) for r in self.robots])  # (robot, time, xy)
        idx = np.arange(len(t))
        true = np.hypot(*(pos[a, idx] - pos[b, idx]).T)
        noise, u_nlos = rng.standard_normal(len(t)), rng.random(len(t))
        nlos_bias, u_drop = rng.uniform(cfg.nlos_min, cfg.nlos_max, len(t)), rng.random(len(t))
        r = cfg.range_scale * true + cfg.range_offset + cfg.range_sigma * noise
        r = r + np.where(u_nlos < cfg.nlos_rate, nlos_bias, 0.0)
        keep = u_drop >= cfg.dropout
        if cfg.inter_robot_max_range > 0:
            keep &= true <= cfg.inter_robot_max_range
        sigma = cfg.stated_sigma or None
        for ti, ai, bi, ri in zip(t[keep].tolist(), a[keep].tolist(), b[keep].tolist(), r[keep].tolist()):
            yield RobotRangeEvent(ti, self.ids[ai], self.ids[bi], ri, sigma)


def _spec(name: str, options: dict[str, str]) -> str:
    return f"sim:{name}" + ("?" + "&".join(f"{k}={v}" for k, v in sorted(options.items())) if options else "")


def open_multi(name: str, cfg: SimConfig, options: dict[str, str], robot: str | None) -> Source:
    """The robots of ``cfg``; with ``robot``, that one alone as a one-robot stream."""
    if robot is None:
        return MultiSimSource(name, cfg, options)
    ids = robot_ids(cfg.n_robots)
    if robot not in ids:
        raise SourceError(f"sim option robot={robot!r}: no such robot (robots: {', '.join(ids)}; n_robots = {cfg.n_robots})")
    i = ids.index(robot)
    one = SimSource(name, cfg, options, robot=i, tag=None)
    if i > 0 and not cfg.all_starts_known:  # as in the joint run: only the first robot's start is stated
        one.meta.start_pose = None
    one.meta.extra["robot"] = robot
    return one
