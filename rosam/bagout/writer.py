"""`--bag-out FILE.mcap|FILE.db3`: the run as a ROS 2 bag, streamed while it runs.

Topics (NAME each estimator):
- ``/rosam/NAME/pose`` (geometry_msgs/PoseWithCovarianceStamped): every online estimate with its
  covariance, when the runner records it;
- ``/tf`` (tf2_msgs/TFMessage): map -> base_link for the same poses (``NAME/base_link`` for every
  estimator but the first, see ``messages``);
- ``/rosam/NAME/path``, ``path_refined``, ``path_online`` (nav_msgs/Path): the final, refined and
  online trajectories at the end, pose for pose the TUM files of the results folder;
- ``/rosam/NAME/anchors`` (visualization_msgs/MarkerArray): the final map with 2-sigma ellipses;
- ``/rosam/input/ranges`` (sensor_msgs/Range, frame ``anchor_ID``) and ``/rosam/input/odom``
  (nav_msgs/Odometry, the dead-reckoned pose): the input, so ``bag:FILE`` replays the run;
- ``/rosam/input/truth`` (geometry_msgs/PoseStamped): the source's ground truth, when it has one
  (``bag:FILE?gt=/rosam/input/truth`` scores the replay). A source's start pose and known
  anchors are not in the bag: a replay of a run that used them starts in its own frame.
Stamps and log times are the source's (live: the arrival stamps; its paths are the final
trajectories only, a live source has no refine). An odometry covariance given by the source is not
carried (it is a covariance of the increment, which Odometry has no field for).

The bag is written into a staging folder beside FILE and moved in place at the end, like the
results folder: an interrupted or failed run leaves no half bag.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from rosbags.interfaces import Connection

from rosam.bagout import SUFFIXES, check_name
from rosam.bagout.messages import Messages, typestore
from rosam.core.errors import RosamError
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.se2 import integrate



def child_frame(name: str, first: bool) -> str:
    return "base_link" if first else f"{name}/base_link"


class BagOut:
    def __init__(self, target: str | Path):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.target = check_name(target)
        if self.target.is_dir():
            raise RosamError(f"--bag-out {target} is a folder; give a file name ending in .mcap or .db3")
        from rosam.results import probe_room

        self.error: str | None = None  # why the bag was dropped part-way (a disk that filled)
        try:
            self.stage = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".tmp",
                                               dir=self.target.parent if str(self.target.parent) else "."))
        except OSError as e:
            raise RosamError(f"cannot write --bag-out {target}: {e.strerror or e}") from None
        plugin = StoragePlugin.MCAP if self.target.suffix == ".mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self.stage / "bag", version=8, storage_plugin=plugin)
        try:
            probe_room(self.stage)  # a full disk refuses the bag before the run, not after it
            self._writer.open()
        except OSError as e:
            shutil.rmtree(self.stage, ignore_errors=True)
            raise RosamError(f"cannot write --bag-out {target}: {e.strerror or e}; nothing was run") from None
        self.ts = typestore()
        self.msg = Messages(self.ts)
        self._conns: dict[str, Connection] = {}
        self._seen: dict[str, int] = {}
        self._odom_pose: np.ndarray | None = None
        self.skipped = 0  # messages before t = 0: a bag's log time cannot be negative
        self.counts: dict[str, int] = {}

    def _write(self, topic: str, msgtype: str, t: float, msg) -> None:
        if self.error is not None:
            raise self._dropped()
        if not t >= 0.0:
            self.skipped += 1
            return
        try:
            conn = self._conns.get(topic)
            if conn is None:
                conn = self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts)
            self._writer.write(conn, int(round(t * 1e9)), self.ts.serialize_cdr(msg, msgtype))
        except OSError as e:  # rosbags' file objects name no file: say which one it was
            raise self._fail(e) from None
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _fail(self, e: OSError) -> RosamError:
        """The bag is dropped at once (its staging freed for the results), the run goes on."""
        self.error = e.strerror or str(e)
        self.abort()
        return self._dropped()

    def _dropped(self) -> RosamError:
        return RosamError(f"cannot write --bag-out {self.target}: {self.error}; the bag was dropped")

    def on_event(self, ev, runs) -> None:
        """The runner's callback: the event as input, then each new online pose. A bag that
        could not be written stays dropped and ``finish`` says so: the run is not stopped."""
        if self.error is not None:
            return
        try:
            self._on_event(ev, runs)
        except RosamError:
            pass

    def _on_event(self, ev, runs) -> None:
        self.input(ev)
        for k, (name, run) in enumerate(runs.items()):
            n = len(run.online)
            if n == self._seen.get(name, 0):
                continue
            self._seen[name] = n
            t, pose = run.online.last()
            self.pose(name, k == 0, t, pose, run.last_online_cov())

    def pose(self, name: str, first: bool, t: float, pose, cov) -> None:
        """One online estimate: its pose with covariance and its /tf."""
        self._write(f"/rosam/{name}/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", t,
                    self.msg.pose_with_covariance(t, pose, cov))
        self._write("/tf", "tf2_msgs/msg/TFMessage", t, self.msg.tf(t, pose, child_frame(name, first)))

    def input(self, ev) -> None:
        if isinstance(ev, RangeEvent):
            self._write("/rosam/input/ranges", "sensor_msgs/msg/Range", ev.t, self.msg.range(ev.t, ev.anchor, ev.range))
        elif isinstance(ev, OdometryEvent):
            if self._odom_pose is None:  # the pose the first increment starts from
                self._odom_pose = np.zeros(3)
                self._write("/rosam/input/odom", "nav_msgs/msg/Odometry", ev.t, self.msg.odometry(ev.t, self._odom_pose))
            self._odom_pose = integrate(self._odom_pose, ev)
            self._write("/rosam/input/odom", "nav_msgs/msg/Odometry", ev.t, self.msg.odometry(ev.t, self._odom_pose))

    def truth(self, gt) -> None:
        """The source's ground-truth poses, each at its own time; those before ``valid_from``
        (unreliable, never scored) are left out, so a replay scores what the run scored."""
        if gt is None:
            return
        T = self.ts.types
        keep = gt.scored(gt.trajectory.t)
        for t, p in zip(gt.trajectory.t[keep].tolist(), gt.trajectory.poses[keep].tolist()):
            msg = T["geometry_msgs/msg/PoseStamped"](header=self.msg.header(t), pose=self.msg.pose(*p))
            self._write("/rosam/input/truth", "geometry_msgs/msg/PoseStamped", t, msg)

    def finish(self, result) -> Path:
        """The paths and maps at the end of the run; the bag closed and put in place."""
        ends = {}
        for name, run in result.runs.items():
            best = run.refined_estimate if run.refined is not None and len(run.refined) else run.final_estimate
            ends[name] = ({"": run.final, "_refined": run.refined, "_online": run.online.trajectory()},
                          best.anchors if best is not None else None)
        return self.close_with(float(result.last_t or 0.0), ends)

    def close_with(self, t_end: float, ends: dict) -> Path:
        """``ends``: {name: ({path suffix: trajectory}, anchors)}, written at ``t_end``; the bag
        closed and put in place."""
        for name, (paths, anchors) in ends.items():
            for suffix, traj in paths.items():
                if traj is not None and len(traj):
                    self._write(f"/rosam/{name}/path{suffix}", "nav_msgs/msg/Path", t_end,
                                self.msg.path(t_end, traj.t, traj.poses))
            if anchors:
                self._write(f"/rosam/{name}/anchors", "visualization_msgs/msg/MarkerArray", t_end,
                            self.msg.anchors(t_end, anchors, name))
        try:
            self._writer.close()
            stored = next((p for p in (self.stage / "bag").iterdir() if p.suffix in SUFFIXES), None)
            if stored is None:
                self.abort()
                raise RosamError(f"--bag-out {self.target}: rosbags wrote no storage file")
            os.replace(stored, self.target)
        except OSError as e:
            raise self._fail(e) from None
        shutil.rmtree(self.stage, ignore_errors=True)
        return self.target

    def abort(self) -> None:
        try:
            self._writer.close()
        except Exception:  # noqa: BLE001 - dropping the bag anyway
            pass
        shutil.rmtree(self.stage, ignore_errors=True)
