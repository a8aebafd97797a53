"""rosam's poses, covariances, anchors and events as ROS 2 messages (rosbags' Humble types).

Frames: ``map`` is the estimators' world frame; the robot is ``base_link`` (one estimator) or
``NAME/base_link`` for each estimator but the first, so several online estimates can share one
/tf tree without fighting over a frame. Covariances follow ROS's 6x6 (x, y, z, roll, pitch, yaw)
order, with rosam's (x, y, theta) block put at rows and columns 0, 1, 5; a pose given without a
covariance gets -1 in the first element, robot_localization's "no covariance" convention.
"""
from __future__ import annotations

import math

import numpy as np

MAP = "map"
_AXES = [0, 1, 5]  # x, y, yaw in ROS's 6x6 pose covariance


def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_HUMBLE)


class Messages:
    """Message constructors bound to one typestore."""

    def __init__(self, ts):
        self.ts = ts
        self.T = ts.types

    def stamp(self, t: float):
        sec = math.floor(t)
        nsec = min(int(round((t - sec) * 1e9)), 999_999_999)
        return self.T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=nsec)

    def header(self, t: float, frame: str = MAP):
        return self.T["std_msgs/msg/Header"](stamp=self.stamp(t), frame_id=frame)

    def pose(self, x: float, y: float, th: float):
        T = self.T
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=self.quaternion(th))

    def quaternion(self, th: float):
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))

    def pose_with_covariance(self, t: float, pose, cov3) -> object:
        c = np.zeros((6, 6))
        cov3 = None if cov3 is None else np.asarray(cov3, dtype=float).reshape(3, 3)
        if cov3 is None or not np.all(np.isfinite(cov3)):
            c[0, 0] = -1.0
        else:
            c[np.ix_(_AXES, _AXES)] = cov3
        T = self.T
        return T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self.header(t),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(*pose), covariance=c.reshape(-1)))

    def path(self, t: float, times, poses):
        T = self.T
        stamped = [T["geometry_msgs/msg/PoseStamped"](header=self.header(ti), pose=self.pose(*p))
                   for ti, p in zip(np.asarray(times).tolist(), np.asarray(poses).tolist())]
        return T["nav_msgs/msg/Path"](header=self.header(t), poses=stamped)

    def tf(self, t: float, pose, child: str):
        T = self.T
        x, y, th = (float(v) for v in pose)
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                                              rotation=self.quaternion(th))
        stamped = T["geometry_msgs/msg/TransformStamped"](header=self.header(t), child_frame_id=child, transform=tr)
        return T["tf2_msgs/msg/TFMessage"](transforms=[stamped])

    def range(self, t: float, anchor: str, r: float):
        # frame anchor_ID: what rosam's own bag source reads back as the anchor id
        T = self.T
        return T["sensor_msgs/msg/Range"](header=self.header(t, f"anchor_{anchor}"), radiation_type=2,
                                          field_of_view=0.0, min_range=0.0, max_range=1000.0,
                                          range=float(r))

    def odometry(self, t: float, pose, child: str = "base_link"):
        """The dead-reckoned pose the odometry increments add up to: rosam's bag source turns
        consecutive poses back into the same body-frame increments."""
        T = self.T
        z = np.zeros(36)
        V = T["geometry_msgs/msg/Vector3"]
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, "odom"), child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(*pose), covariance=z),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)),
                covariance=z))

    def anchors(self, t: float, anchors: dict, ns: str, color=(0.9, 0.4, 0.1)):
        """One flat cylinder per anchor, its 2-sigma ellipse (axes 2 * 2 sqrt(eigenvalue),
        turned along the eigenvectors), and a text label; an anchor without a covariance gets
        a small fixed disc."""
        T = self.T
        markers = []
        rgba = T["std_msgs/msg/ColorRGBA"]
        for k, (aid, a) in enumerate(sorted(anchors.items())):
            x, y = (float(v) for v in np.asarray(a.xy, dtype=float)[:2])
            sx, sy, th = _ellipse_axes(a.cov)
            markers.append(self._marker(t, f"{ns}/ellipse", k, 3, self.pose(x, y, th), (sx, sy, 0.02),
                                        rgba(r=color[0], g=color[1], b=color[2], a=0.5)))
            markers.append(self._marker(t, f"{ns}/label", k, 9, self.pose(x, y, 0.0), (0.0, 0.0, 0.5),
                                        rgba(r=1.0, g=1.0, b=1.0, a=1.0), text=str(aid)))
        return T["visualization_msgs/msg/MarkerArray"](markers=markers)

    def _marker(self, t, ns, k, kind, pose, scale, color, text=""):
        """A Marker (3 = CYLINDER, 9 = TEXT_VIEW_FACING) with every other field empty."""
        T = self.T
        empty = np.zeros(0, np.uint8)
        return T["visualization_msgs/msg/Marker"](
            header=self.header(t), ns=ns, id=k, type=kind, action=0, pose=pose,
            scale=T["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]), color=color,
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
            points=[], colors=[], texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](header=self.header(t), format="", data=empty),
            uv_coordinates=[], text=text, mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=empty),
            mesh_use_embedded_materials=False)


NO_COV_DISC_M = 0.2  # the disc of an anchor without a covariance: visible, and plainly not an ellipse


def _ellipse_axes(cov) -> tuple[float, float, float]:
    """(full x extent, full y extent, angle) of the 2-sigma ellipse of a 2x2 covariance."""
    if cov is None:
        return NO_COV_DISC_M, NO_COV_DISC_M, 0.0
    c = np.asarray(cov, dtype=float)
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        return NO_COV_DISC_M, NO_COV_DISC_M, 0.0
    vals, vecs = np.linalg.eigh(0.5 * (c + c.T))
    vals = np.clip(vals, 0.0, None)
    # full width of a 2-sigma ellipse: 2 * 2 sigma along each eigenvector
    return (float(4.0 * math.sqrt(vals[1])) or 1e-3, float(4.0 * math.sqrt(vals[0])) or 1e-3,
            math.atan2(vecs[1, 1], vecs[0, 1]))
