"""A virtual UWB device on a pseudo-terminal, fed by any source (a sim scenario by default).

It writes the chosen format's lines in real time (scaled by ``speed``) to a pty whose slave
path is reached through a stable symlink (``link``). A simulated unplug closes the pty
(the reader's next read fails with EIO, as for a pulled USB cable), removes the symlink,
waits, then opens a new pty and points the symlink at it: the reader's reopen-the-same-path
logic is exercised exactly as with a real device re-enumerating. Lines due while unplugged
are lost, as they would be. Ground truth is written with stamps on the live clock
(CLOCK_MONOTONIC), so it compares directly with `rosam live` poses on the same host.

Several tags (a source whose events name their robot: ``sim:tags``, ``--tags N``): each robot
is a tag numbered 0, 1, ... in the order the source lists them, written in the formats whose
lines name their tag (TREK1000 ``aT:0``, LinkTrack Tag_Frame0 ids, Makerfabs ``AT+RANGE=tid:``);
a LinkTrack stream also carries the source's tag-to-tag ranges, as Node_Frame2 frames of the
measuring tag listing the other. Each tag's truth goes to ``GT`` with ``.tag_ID`` before its
suffix (the first tag's also to ``GT`` itself).
"""
from __future__ import annotations

import os
import random
import termios
import time
import tty
from dataclasses import dataclass
from pathlib import Path

from rosam.core.errors import RosamError
from rosam.core.events import OdometryEvent, RangeEvent, RobotRangeEvent
from rosam.core.trajectory import Trajectory
from rosam.core.tum import write_tum
from rosam.live.clock import now
from rosam.live.formats import format_module
from rosam.live.formats import odometry as odom_fmt

ROUND_FORMATS = {"dwm1001", "dwm1001-tlv", "dwm3001", "trek1000", "nlink"}  # one line carries a round of all anchors
MAX_ANCHORS = {"trek1000": 4, "nlink": 8}
TAG_FORMATS = {"trek1000", "nlink", "makerfabs"}  # lines that name the tag that measured them
MAKERFABS_AT_ANCHORS = 8  # the multi-tag AT module reports anchor indices 0-7


class PtyPort:
    """A pty pair behind a symlink; writes never block (a device nobody reads loses bytes)."""

    def __init__(self, link: Path):
        self.link = link
        self.master = self.slave = None
        self.dropped = 0
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no CR->NL translation: bytes pass unchanged
        os.set_blocking(self.master, False)
        self._speed0 = termios.tcgetattr(self.slave)[4]
        tmp = self.link.with_name(self.link.name + ".tmp")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self.slave))
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        self.link.unlink(missing_ok=True)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = self.slave = None

    def reader_attached(self) -> bool:
        # pyserial sets the line speed when it opens the port; a changed speed means a reader.
        try:
            return termios.tcgetattr(self.slave)[4] != self._speed0
        except termios.error:
            return False

    def write(self, data: bytes) -> None:
        if self.master is None:  # unplugged
            self.dropped += len(data)
            return
        try:
            n = os.write(self.master, data)
            self.dropped += len(data) - n
        except (BlockingIOError, OSError):
            self.dropped += len(data)
        self._drain()

    def _drain(self) -> None:
        try:
            os.read(self.master, 4096)  # whatever the reader sent (e.g. DWM1001 --init)
        except (BlockingIOError, OSError):
            pass


@dataclass
class DeviceOptions:
    device_format: str
    speed: float = 1.0
    garbage: float = 0.0  # probability of a garbage line after each line
    outliers: float = 0.0  # probability that a range gets +U(1, 5) m
    unplug_at: float | None = None  # source seconds after the start
    unplug_for: float = 1.0  # real seconds
    anchor_z: float = 2.0  # DWM1001: anchor height written in the lines (m)
    tag_z: float = 0.3  # DWM1001: tag height written as POS (m)
    seed: int = 0
    wait_reader_s: float = 0.0  # wait up to this long for a reader before starting
    gt_path: str | None = None  # ground truth (TUM, live clock) written as soon as the clock starts


class SimDevice:
    def __init__(self, source, opts: DeviceOptions, link: Path, odom_link: Path | None = None, log=print):
        self.source, self.opts, self.log = source, opts, log
        self.fmt = format_module(opts.device_format)
        self.rng = random.Random(opts.seed)
        gt = source.meta.ground_truth
        self.anchor_xy = dict(gt.anchors) if gt else {a.id: (a.x, a.y) for a in source.meta.known_anchors}
        robots = list(source.meta.robots)
        if len(robots) > 1 and opts.device_format not in TAG_FORMATS:
            raise RosamError(f"format {opts.device_format} names no tag in its lines, so it cannot carry "
                             f"{len(robots)} tags; use one of {', '.join(sorted(TAG_FORMATS))}")
        self.tag_ids = {r: str(i) for i, r in enumerate(robots)} if len(robots) > 1 else {}
        self.ids = self._device_ids(sorted(self.anchor_xy))
        if opts.gt_path:  # the anchors are known now: a reader may take them as its --anchors file at once
            self.write_anchors(Path(opts.gt_path))
        self.uwb = PtyPort(link)
        self.odom = PtyPort(odom_link) if odom_link else None
        self.lines = 0
        self.t0 = self.t_src0 = None

    def _device_ids(self, names: list[str]) -> dict[str, str]:
        f = self.opts.device_format
        if f in MAX_ANCHORS:
            return {n: str(i) for i, n in enumerate(names[: MAX_ANCHORS[f]])}
        if f in ("dwm1001", "dwm1001-tlv"):
            return {n: f"{0x1A00 + i:04X}" for i, n in enumerate(names)}
        if f == "dwm3001":  # FiRa short MAC addresses, the controlees from 1 (the tag is 0)
            return {n: f"{1 + i:04X}" for i, n in enumerate(names)}
        if f == "makerfabs" and self.tag_ids:  # the AT module's reports: anchor indices
            return {n: str(i) for i, n in enumerate(names[:MAKERFABS_AT_ANCHORS])}
        if f == "makerfabs":
            return {n: f"{0x1780 + i:X}" for i, n in enumerate(names)}
        return {n: n for n in names}

    def wait_for_reader(self) -> None:
        end = time.monotonic() + self.opts.wait_reader_s
        while time.monotonic() < end and not self.uwb.reader_attached():
            time.sleep(0.02)

    def run(self) -> None:
        self.wait_for_reader()
        pending: dict[str | None, dict[str, float]] = {}  # tag -> its round so far
        replug_at = None  # while unplugged: when to plug back (live clock)
        unplugged_once = False
        for ev in self.source:
            if self.t0 is None:
                self.t_src0, self.t0 = ev.t, now()
                if self.opts.gt_path:  # the whole truth is known: a live viewer can show it from the start
                    self.write_ground_truth(Path(self.opts.gt_path))
            due = self.t0 + (ev.t - self.t_src0) / self.opts.speed
            self._sleep_until(due)
            if (self.opts.unplug_at is not None and not unplugged_once
                    and ev.t - self.t_src0 >= self.opts.unplug_at):
                unplugged_once, replug_at, pending = True, now() + self.opts.unplug_for, {}
                self.log(f"unplugging for {self.opts.unplug_for:.1f} s")
                self.uwb.unplug()  # lines until replug_at are lost; odometry keeps flowing
            if replug_at is not None and now() >= replug_at:
                replug_at = None
                self.uwb.plug()
                self.log("plugged back in")
            if isinstance(ev, OdometryEvent):
                # the odometry port is one robot's: the first tag's (`rosam live --odom-tag 0`)
                if self.odom and (ev.robot is None or self.tag_ids.get(ev.robot) == "0"):
                    self.odom.write(odom_fmt.encode_event(now(), ev))
                continue
            if isinstance(ev, RobotRangeEvent):
                self._between_tags(ev)
                continue
            if not isinstance(ev, RangeEvent) or ev.anchor not in self.ids:
                continue
            r = ev.range + (self.rng.uniform(1.0, 5.0) if self.rng.random() < self.opts.outliers else 0.0)
            aid = self.ids[ev.anchor]
            if self.opts.device_format in ROUND_FORMATS or self.tag_ids:
                mine = pending.setdefault(ev.robot, {})
                if aid in mine:
                    self._emit(ev.t, mine, ev.robot)
                    mine = pending[ev.robot] = {}
                mine[aid] = r
            else:
                self._emit(ev.t, {aid: r})
        for robot, mine in pending.items():
            if mine:
                self._emit(None, mine, robot)

    def _between_tags(self, ev) -> None:
        """A tag-to-tag range, in the one format that carries them (LinkTrack Node_Frame2)."""
        if self.opts.device_format != "nlink" or ev.robot not in self.tag_ids or ev.other not in self.tag_ids:
            return
        from rosam.live.formats.nlink import ROLE_TAG, encode_node_frame2
        self.uwb.write(encode_node_frame2(now() - (self.t0 or 0.0), self.tag_ids[ev.robot],
                                          [(ROLE_TAG, self.tag_ids[ev.other], ev.range)]))
        self.lines += 1

    def _sleep_until(self, due: float) -> None:
        dt = due - now()
        if dt > 0:
            time.sleep(dt)

    def _emit(self, t_src, ranges: dict[str, float], robot: str | None = None) -> None:
        tag = None
        if self.opts.device_format in ("dwm1001", "dwm1001-tlv", "nlink") and t_src is not None:
            x, y = self._truth_of(robot).positions_at([t_src])[0] if self.source.meta.ground_truth else (0.0, 0.0)
            tag = (float(x), float(y), self.opts.tag_z)
        anchors3 = {self.ids[n]: (*xy, self.opts.anchor_z) for n, xy in self.anchor_xy.items() if n in self.ids}
        extra = {"tag_id": self.tag_ids[robot]} if robot in self.tag_ids else {}
        line = self.fmt.encode(now() - (self.t0 or 0.0), ranges, anchors=anchors3, tag=tag, seq=self.lines, **extra)
        self.uwb.write(line)
        self.lines += 1
        if self.rng.random() < self.opts.garbage:
            self.uwb.write(self._garbage(line))

    def _garbage(self, line: bytes) -> bytes:
        if self.rng.random() < 0.5:
            return line[: self.rng.randrange(1, max(2, len(line) - 1))] + b"\n"  # truncated line
        return bytes(self.rng.randrange(1, 256) for _ in range(self.rng.randrange(1, 40))) + b"\n"

    def _truth_of(self, robot: str | None) -> Trajectory:
        gt = self.source.meta.ground_truth
        return gt.robots.get(robot, gt.trajectory) if robot is not None else gt.trajectory

    def ground_truth_on_live_clock(self, robot: str | None = None) -> Trajectory | None:
        gt = self.source.meta.ground_truth
        if gt is None or self.t0 is None or self.t_src0 is None:
            return None
        truth = self._truth_of(robot)
        t = self.t0 + (truth.t - self.t_src0) / self.opts.speed
        return Trajectory(t, truth.poses)

    def write_ground_truth(self, path: Path) -> None:
        traj = self.ground_truth_on_live_clock()
        if traj is None:
            return
        write_tum(path, traj)
        for robot, tag in self.tag_ids.items():  # each tag's own truth, named by its device id
            write_tum(path.with_name(f"{path.stem}.tag_{tag}{path.suffix}"), self.ground_truth_on_live_clock(robot))
        self.write_anchors(path)

    def write_anchors(self, gt_path: Path) -> None:
        """The anchors by their device ids, ``id,x,y`` (what `rosam live --anchors` reads), beside the truth."""
        with open(gt_path.with_name(gt_path.name + ".anchors"), "w") as f:
            for n, dev in self.ids.items():
                x, y = self.anchor_xy[n]
                f.write(f"{dev},{x!r},{y!r}\n")

    def close(self) -> None:
        self.uwb.unplug()
        if self.odom:
            self.odom.unplug()
