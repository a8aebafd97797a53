"""One tree of dataclasses holds every setting, with defaults; a TOML file overrides parts.

Unknown keys are rejected with the dotted path of the key, so a typo never silently
falls back to a default. ``config.json`` in every results folder is ``to_dict`` of the
configuration actually used.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from ekf_baseline.config import EKFConfig
from rosam.alignment import ALIGNMENTS
from rosam.core.errors import ConfigError
from rosam.core.knob import check_value, knob
from rosam.core.validate import EventLimits
from rosam.live.config import LiveConfig
from rosam.smoother.config import SmootherConfig
from rosam.sources.sim_config import SimConfig


@dataclass
class RunConfig:
    refine: bool = knob(True, why="the smoother's final global batch over the whole log, finite sources only (--no-refine)")
    use_known_anchors: bool = knob(True, why="hand the source's known anchors to the estimators (off: every anchor from the data)")
    progress: bool = knob(True, why="a progress bar on the terminal (--no-progress)")
    stall_s: float = knob(1.0, lo=0.0, lo_open=True, why=(
        "one process() call longer than this is flagged as a stall: the table's p99 hid an "
        "18.8 s call with 64 anchors"))
    anchor_overconfidence_sigmas: float = knob(10.0, lo=1.0, why=(
        "with ground truth, an anchor further off than this many of its own sigmas is flagged: "
        "an anchor 1342 m off claimed sigma 20 m"))
    min_truth_overlap: float = knob(0.5, lo=0.0, hi=1.0, why=(
        "ground truth covering less than this fraction of an estimate's time span is warned about: "
        "truth on another clock (+1000 s) gave ATE null without a word"))


@dataclass
class EvalConfig:
    """How estimates are scored against ground truth (never what the estimators do)."""

    align: str = knob("se2", choices=ALIGNMENTS, why=(
        "the alignment before ATE, anchor error and NEES: se2 fits rotation and translation to every "
        "pose (the default, every table's figure), sim2 a scale too, origin puts the first pose on "
        "the truth's, first_n fits the first align_n poses, none scores the raw estimate"))
    align_n: int = knob(10, lo=1, why="poses first_n fits: with 1-2 poses a fit is exact and hides the drift")
    rpe_delta_m: float = knob(10.0, lo=0.0, lo_open=True, why=(
        "RPE per distance: the stretch of true path each pair spans (Plaza's beacons are ~10-40 m apart)"))
    rpe_delta_s: float = knob(10.0, lo=0.0, lo_open=True, why=(
        "RPE per time: the seconds each pair spans (about one odometry drift time constant)"))
    time_offset_max_s: float = knob(2.0, lo=0.0, why=(
        "the largest clock offset between estimate and truth searched for (0: not estimated); "
        "a latency shows as an ATE that a shift of the truth would shrink"))
    time_offset_step_s: float = knob(0.05, lo=0.0, lo_open=True, why=(
        "the grid step of the offset search, refined by a parabola: finer costs time, not accuracy"))


@dataclass
class DeadReckoningConfig:
    pass


@dataclass
class Config:
    run: RunConfig = field(default_factory=RunConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    deadreckoning: DeadReckoningConfig = field(default_factory=DeadReckoningConfig)
    ekf: EKFConfig = field(default_factory=EKFConfig)
    rosam: SmootherConfig = field(default_factory=SmootherConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    input: EventLimits = field(default_factory=EventLimits)
    evaluation: EvalConfig = field(default_factory=EvalConfig)


def to_dict(obj) -> dict:
    return dataclasses.asdict(obj)


def _coerce(tp, value, path: str):
    """Convert a TOML value to the annotated type, or raise ConfigError naming the key."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{path}' must be a table")
        return from_dict(tp, value, path)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        errors = []
        for a in args:
            try:
                return _coerce(a, value, path)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"bad value for '{path}'")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key '{path}' must be a list")
        args = typing.get_args(tp)
        item = args[0] if args else typing.Any
        out = [_coerce(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{path}' must be a table")
        _, vt = typing.get_args(tp) or (str, typing.Any)
        return {str(k): _coerce(vt, v, f"{path}.{k}") for k, v in value.items()}
    if tp is typing.Any:
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{path}' must be a number, got {value!r}")
        if math.isnan(value):  # never a setting: it poisons every sum it enters (q_xy = nan)
            raise ConfigError(f"config key '{path}' must be a number, got nan")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{path}' must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{path}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{path}' must be a string, got {value!r}")
        return value
    return value


def from_dict(cls, data: dict, path: str = ""):
    """Build dataclass ``cls`` from ``data``; keys not in ``data`` keep their defaults."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"[{path}]" if path else "the top level"
        raise ConfigError(
            f"unknown config key '{(path + '.') if path else ''}{unknown[0]}' in {where}; "
            f"known keys: {', '.join(sorted(names))}"
        )
    kwargs = {k: _checked(cls, hints, k, v, f"{path}.{k}" if path else k) for k, v in data.items()}
    return cls(**kwargs)


def _checked(cls, hints, key: str, value, path: str):
    """The TOML value converted to the field's type and checked against its knob's range."""
    out = _coerce(hints[key], value, path)
    meta = {f.name: f.metadata for f in dataclasses.fields(cls)}.get(key)
    problem = check_value(meta, out, path)
    if problem:
        raise ConfigError(problem)
    return out


def merge(base, overrides: dict, path: str = ""):
    """A copy of dataclass ``base`` with ``overrides`` (a nested dict) applied."""
    hints = typing.get_type_hints(type(base))
    names = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown config key '{(path + '.') if path else ''}{unknown[0]}'")
    changes = {}
    for k, v in overrides.items():
        cur = getattr(base, k)
        sub = f"{path}.{k}" if path else k
        if dataclasses.is_dataclass(cur) and isinstance(v, dict):
            changes[k] = merge(cur, v, sub)
        else:
            changes[k] = _checked(type(base), hints, k, v, sub)
    return dataclasses.replace(base, **changes)


def load_config(path: str | Path | None = None) -> Config:
    """Defaults, overridden by the TOML file at ``path`` when one is given."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {p} is not valid TOML: {e}") from None
    except RecursionError:  # tomllib recurses per nested array or inline table (5000 deep)
        raise ConfigError(f"config file {p} nests arrays or tables too deeply to be a rosam config") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file {p} is not UTF-8 text (byte {e.start}): TOML files are UTF-8") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {p}: {e.strerror}") from None
    return merge(Config(), data)
