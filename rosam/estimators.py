"""Estimator registry: a name on the command line to a class, imported only when chosen.

Every estimator class is built as ``cls(section_config, context)`` where ``section_config`` is
its own part of the config tree and ``context`` an ``EstimatorContext`` (no ground truth).
"""
from __future__ import annotations

import importlib

from rosam.core.errors import RosamError
from rosam.core.source import EstimatorContext

# name -> (module, class, config section, one-line description)
ESTIMATORS: dict[str, tuple[str, str, str, str]] = {
    "deadreckoning": ("rosam.deadreckoning", "DeadReckoning", "deadreckoning",
                      "integrates odometry only: the floor every estimator must beat"),
    "ekf": ("ekf_baseline.ekf", "EKF", "ekf",
            "reference range-only EKF SLAM (the seed's design)"),
    "rosam": ("rosam.smoother.smoother", "Smoother", "rosam",
              "sliding-window iSAM2 range-only SLAM smoother"),
}


def parse_estimator_names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise RosamError("no estimator named")
    for n in names:
        if n not in ESTIMATORS:
            raise RosamError(f"unknown estimator '{n}'; known: {', '.join(ESTIMATORS)}")
    if len(set(names)) != len(names):
        raise RosamError(f"estimator named twice in '{text}'")
    return names


def make_estimator(name: str, config, context: EstimatorContext, robots: list[str] | None = None):
    """The estimator ``name`` for a stream of one robot or several: a class that estimates
    several robots jointly (``many_robots = True``) is built once; any other is given one copy
    per robot by ``rosam.multirobot.PerRobot`` (with one robot, that is the estimator itself).
    ``robots``: the robot ids the source knows before the stream, if any."""
    from rosam.multirobot import PerRobot

    module, cls_name, section, _ = ESTIMATORS[name]
    try:
        cls = getattr(importlib.import_module(module), cls_name)
    except ImportError as e:
        raise RosamError(f"estimator '{name}' is not available: {e}") from None
    cfg = getattr(config, section)
    joint = _joint_class(cls, context, robots)
    if joint is not None:
        return joint(cfg, context, robots)
    return PerRobot(name, lambda robot: cls(cfg, context.for_robot(robot)), robots)


def _joint_class(cls, context: EstimatorContext, robots: list[str] | None):
    """The estimator's joint form for these robots, or None: several robots named before the
    stream, and a frame they can share (every start stated, or 3+ known anchors); else each
    robot is estimated alone. ``cls.joint``: "module:Class" of the joint form."""
    spec = getattr(cls, "joint", None)
    if spec is None or not robots or len(robots) < 2:
        return None
    module, _, name = spec.partition(":")
    mod = importlib.import_module(module)
    return getattr(mod, name) if mod.can_share_frame(context, robots) else None
