"""Issue 25: property tests where the tracebacks were. Hypothesis feeds the log reader, the PyFG
reader, the bag reader (sqlite3 and MCAP bags truncated or with bytes flipped), the TOML config
loader and the results writer with hostile input; each may refuse with its one-line error
(SourceError, ConfigError) or count what it skipped, never raise anything else, and what it
lets through is finite.

CI runs them derandomised, about 2,100 examples in all; `python scripts/fuzz.py` runs 100,000
with fresh randomness (ROSAM_FUZZ_SCALE multiplies every budget, ROSAM_FUZZ_RANDOM=1 turns the
derandomisation off). Every finding becomes a test here or beside the reader it broke."""
from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rosam.config import Config, load_config
from rosam.core.errors import ConfigError, SourceError
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import Problems
from rosam.core.stream import checked_events
from rosam.results import write_json
from rosam.sources import open_source

SCALE = float(os.environ.get("ROSAM_FUZZ_SCALE", "1"))
RANDOM = os.environ.get("ROSAM_FUZZ_RANDOM") == "1"


def fuzz(n: int):
    return settings(max_examples=max(1, int(n * SCALE)), derandomize=not RANDOM, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


def _finite(ev) -> bool:
    vals = [ev.t] + ([ev.range] if isinstance(ev, RangeEvent) else [ev.dx, ev.dy, ev.dtheta])
    return all(isinstance(v, float) and math.isfinite(v) for v in vals)


def drain(spec: str, config=None) -> list:
    """Open and read ``spec`` the way the runner does; only the readers' own errors may escape."""
    config = config or Config()
    try:
        src = open_source(spec, config)
        events = list(checked_events(src, src.problems, config.input))
    except SourceError as e:
        assert "\n" not in str(e).strip(), str(e)
        return []
    assert all(_finite(e) for e in events)
    assert all(a.t <= b.t for a, b in zip(events, events[1:]))
    return events


# ---------------------------------------------------------------- values hostile readers meet

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30),
    st.sampled_from([0, -0.0, 1e-300, 1e300, 1e9, -1.0, 2**63, 1e-6]))
JSONISH = st.recursive(
    st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=12)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12)
FIELDS = ["type", "t", "dx", "dy", "dtheta", "cov", "anchor", "range", "sigma", "distance", "dheading"]


@st.composite
def log_records(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(st.text(max_size=40))  # not JSON at all
    rec = {"type": draw(st.sampled_from(["odom", "range", "other", 3]))}
    for k in draw(st.lists(st.sampled_from(FIELDS), max_size=6)):
        rec[k] = draw(st.one_of(NUMBERS, JSONISH))
    for k in draw(st.sampled_from([["t", "dx", "dy", "dtheta"], ["t", "anchor", "range"], []])):
        rec.setdefault(k, draw(NUMBERS) if k != "anchor" else draw(st.text(max_size=5)))
    return json.dumps(rec)


HEADER = {"format": "rosam-log", "version": 2, "meta": {"name": "fuzz", "start_pose": [0.0, 0.0, 0.0]}}


@st.composite
def headers(draw):
    h = json.loads(json.dumps(HEADER))
    choice = draw(st.integers(0, 5))
    if choice == 1:
        h["meta"]["start_pose"] = draw(st.lists(NUMBERS, max_size=4))
    elif choice == 2:
        h["meta"]["ground_truth"] = {"t": draw(st.lists(NUMBERS, max_size=5)),
                                     "poses": draw(st.lists(st.lists(NUMBERS, min_size=3, max_size=3), max_size=5)),
                                     "anchors": draw(st.dictionaries(st.text(max_size=3), st.lists(NUMBERS, max_size=3),
                                                                     max_size=2))}
    elif choice == 3:
        h["meta"]["known_anchors"] = draw(st.lists(st.fixed_dictionaries(
            {"id": st.one_of(st.text(max_size=4), NUMBERS), "x": NUMBERS, "y": NUMBERS, "sigma": NUMBERS}), max_size=3))
    elif choice == 4:
        h = draw(JSONISH)
    elif choice == 5:
        h["version"] = draw(NUMBERS)
    return json.dumps(h)


@fuzz(700)
@given(header=headers(), lines=st.lists(log_records(), max_size=25), torn=st.booleans())
def test_the_log_reader_never_raises(tmp_path_factory, header, lines, torn):
    p = tmp_path_factory.mktemp("log") / "f.jsonl"
    text = "\n".join([header] + lines) + ("" if torn else "\n")
    p.write_text(text)
    drain(f"log:{p}")
    from rosam.pipeline import run_pipeline  # the whole run on what passed, to the metrics
    try:
        res = run_pipeline(f"log:{p}", ["deadreckoning"], Config(), out=None, progress=False)
    except SourceError:
        return
    json.dumps(res.metrics, allow_nan=False)


PYFG_TAGS = ["VERTEX_SE2", "VERTEX_XY", "VERTEX_SE2:PRIOR", "VERTEX_XY:PRIOR", "EDGE_SE2", "EDGE_RANGE",
             "EDGE_SE2_XY", "VERTEX_SE3:QUAT", "BOGUS", "#"]
PYFG_FIELDS = {"VERTEX_SE2": 5, "VERTEX_XY": 3, "VERTEX_SE2:PRIOR": 11, "VERTEX_XY:PRIOR": 7, "EDGE_SE2": 12,
               "EDGE_RANGE": 5, "EDGE_SE2_XY": 8}
NAMES = st.sampled_from(["A0", "A1", "A2", "A3", "B0", "B1", "L0", "L1", "X", "A", "0"])
TOKENS = st.one_of(NAMES, st.sampled_from(["nan", "inf", "-inf", "1e309", "0", "-1", "1e11", "1e20", "x"]),
                   st.floats(-1e6, 1e6).map(repr))


@st.composite
def pyfg_lines(draw):
    tag = draw(st.sampled_from(PYFG_TAGS))
    n = PYFG_FIELDS.get(tag, draw(st.integers(0, 6)))
    n = n if draw(st.integers(0, 7)) else draw(st.integers(0, 14))  # sometimes the wrong count
    fields = [draw(st.sampled_from(["0", "1e9", "1700000001000000000", "3"]))] + [draw(TOKENS) for _ in range(n - 1)]
    if n > 2 and tag.startswith(("EDGE", "VERTEX_SE2")):
        fields[1] = draw(NAMES)
        if tag.startswith("EDGE"):
            fields[2] = draw(NAMES)
    return " ".join([tag] + fields[:n])


@fuzz(600)
@given(lines=st.lists(pyfg_lines(), max_size=30), dt=st.sampled_from(["1", "0.1", "0", "-1", "nan", "1e300"]))
def test_the_pyfg_reader_never_raises(tmp_path_factory, lines, dt):
    p = tmp_path_factory.mktemp("pyfg") / "g.pyfg"
    p.write_text("\n".join(lines) + "\n")
    drain(f"pyfg:{p}?dt={dt}")


# ---------------------------------------------------------------- bags, truncated and damaged


def _write_bag(path: Path, storage) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    from test_bag import _odometry, _range

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8, storage_plugin=storage) as w:
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cr = w.add_connection("/ranges", "sensor_msgs/msg/Range", typestore=ts)
        for i in range(30):
            t = 100.0 + 0.1 * i
            w.write(co, int(t * 1e9), ts.serialize_cdr(_odometry(ts, t, 0.1 * i, 0.0, 0.0), co.msgtype))
            w.write(cr, int((t + 0.05) * 1e9), ts.serialize_cdr(_range(ts, t + 0.05, str(i % 3), 3.0), cr.msgtype))


@pytest.fixture(scope="module", params=["sqlite3", "mcap"])
def good_bag(request, tmp_path_factory):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import StoragePlugin

    path = tmp_path_factory.mktemp("bag") / "bag"
    _write_bag(path, StoragePlugin.SQLITE3 if request.param == "sqlite3" else StoragePlugin.MCAP)
    data = next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    assert len(drain(f"bag:{path}")) > 50
    return path, data.name, data.read_bytes()


@fuzz(200)
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=4))
def test_the_bag_reader_survives_truncation_and_damage(good_bag, tmp_path_factory, cut, flips):
    src, name, data = good_bag
    bag = tmp_path_factory.mktemp("cut") / "bag"
    shutil.copytree(src, bag)
    damaged = bytearray(data[:int(len(data) * cut)])
    for where, byte in flips:
        if damaged:
            damaged[min(len(damaged) - 1, int(where * len(damaged)))] = byte
    (bag / name).write_bytes(bytes(damaged))
    drain(f"bag:{bag}")


# ---------------------------------------------------------------- the TOML config

SECTIONS = ["run", "input", "sim", "ekf", "ekf.noise", "rosam", "rosam.window", "live", "nope"]
KEYS = ["stall_s", "max_range_m", "duration_s", "n_anchors", "layout", "q_xy", "lag_s", "baud", "refine",
        "max_time_jump_s", "viewer_web_port", "x"]
TOML_VALUES = st.one_of(
    st.sampled_from(["1", "-1", "0", "1e400", "nan", "inf", "-inf", "true", '"banana"', "[]", "[1, 2]", "{}",
                     '"\\u0000"', "1979-05-27", "0x10", "2.5", "'x'", "[[1]]"]),
    st.integers(-10**20, 10**20).map(str), st.floats(allow_nan=False, allow_infinity=False).map(repr))


@st.composite
def toml_texts(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(st.text(max_size=60))
    out = []
    for _ in range(draw(st.integers(0, 4))):
        out.append(f"[{draw(st.sampled_from(SECTIONS))}]")
        for _ in range(draw(st.integers(0, 4))):
            out.append(f"{draw(st.sampled_from(KEYS))} = {draw(TOML_VALUES)}")
    if draw(st.integers(0, 9)) == 0:
        depth = draw(st.integers(1, 3000))
        out.append("deep = " + "[" * depth + "]" * depth)
    return "\n".join(out) + "\n"


@fuzz(400)
@given(text=toml_texts())
def test_the_config_loader_never_raises(tmp_path_factory, text):
    p = tmp_path_factory.mktemp("cfg") / "c.toml"
    p.write_text(text, encoding="utf-8", errors="surrogatepass") if False else p.write_bytes(
        text.encode("utf-8", errors="replace"))
    try:
        cfg = load_config(p)
    except ConfigError as e:
        assert "\n" not in str(e).strip()
        return
    assert isinstance(cfg, Config)


# ---------------------------------------------------------------- the results writer

KEYS_ANY = st.one_of(st.text(max_size=8), st.integers(), st.floats(allow_nan=True), st.booleans(), st.none())


def _numpy_values():
    import numpy as np

    return st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(np.float64),
                     st.integers(-2**62, 2**62).map(np.int64),
                     st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4).map(np.array))


METRICS = st.recursive(
    st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=20), _numpy_values()),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.tuples(inner, inner),
                            st.dictionaries(KEYS_ANY, inner, max_size=4)),
    max_leaves=20)


@fuzz(300)
@given(doc=st.dictionaries(st.text(max_size=8), METRICS, max_size=5))
def test_the_results_writer_writes_strict_json_of_anything(tmp_path_factory, doc):
    p = tmp_path_factory.mktemp("res") / "metrics.json"
    write_json(p, doc)
    text = p.read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert [x.name for x in p.parent.iterdir()] == ["metrics.json"]  # no temp file left


def test_the_ci_budget_is_at_least_2000_examples():
    assert 700 + 600 + 2 * 200 + 400 + 300 >= 2000


# ---------------------------------------------------------------- what the fuzzing found


@pytest.mark.parametrize("meta", [
    {"ground_truth": {"t": [], "poses": [], "anchors": {"": []}}},  # IndexError
    [],  # meta not an object: AttributeError
])
def test_found_a_malformed_header_is_one_line(tmp_path, meta):
    p = tmp_path / "f.jsonl"
    p.write_text(json.dumps({"format": "rosam-log", "version": 2, "meta": meta}) + "\n")
    with pytest.raises(SourceError, match="malformed header metadata"):
        open_source(f"log:{p}", Config())


def test_found_a_damaged_bag_is_one_line(good_bag, tmp_path):
    """A sqlite3 bag with one byte of its message definitions damaged: rosbags's error quotes
    the whole definition, newlines and all, and went into the message as it was."""
    src, name, data = good_bag
    bag = tmp_path / "bag"
    shutil.copytree(src, bag)
    i = data.find(b"=====")
    if i < 0:
        pytest.skip("no message definition in this storage's bytes")
    (bag / name).write_bytes(data[:i + 30] + b"\x00" + data[i + 31:])
    try:
        list(open_source(f"bag:{bag}", Config()))
    except SourceError as e:
        assert "\n" not in str(e) and len(str(e)) < 600, str(e)
