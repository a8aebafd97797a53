"""The live viewer without a browser: what it logs (innovations against the estimate before
the range, error against a --gt truth, anchors labelled once, bounded trails), the palette,
and where it listens."""
from __future__ import annotations

import io

import numpy as np
import pytest

from rosam.core.estimator import AnchorEstimate, Estimate, EstimatorStats, RangeCalibration
from rosam.core.events import RangeEvent
from rosam.core.source import KnownAnchor
from rosam.core.trajectory import Trajectory
from rosam.core.tum import write_tum
from rosam.live.config import LiveConfig
from rosam.live.viewer import NullViewer, make_viewer
from rosam.report import palette

pytest.importorskip("rerun")


@pytest.fixture
def logged(tmp_path, monkeypatch):
    """A web viewer whose serving is replaced by a file sink; every rec.log call recorded."""
    import rosam.live.viewer_server as server

    calls: list[tuple[str, object, bool]] = []

    def fake_serve(rr, rec, host, grpc_port, web_port, memory_limit, bp, err):
        rec.save(str(tmp_path / "live.rrd"), default_blueprint=bp)
        return server.WebViewer("http://127.0.0.1:1/", "rerun+http://127.0.0.1:2/proxy", None)

    monkeypatch.setattr(server, "serve_web", fake_serve)
    import rerun as rr

    original = rr.RecordingStream.log

    def log(self, path, archetype, static=False):
        calls.append((path, archetype, static))
        return original(self, path, archetype, static=static)

    monkeypatch.setattr(rr.RecordingStream, "log", log)

    def make(**kw):
        return make_viewer("web", LiveConfig(viewer_pose_hz=1000.0, viewer_trail=5, viewer_trail_step_s=0.0),
                           ["rosam", "ekf"], err=io.StringIO(), **kw)

    return make, calls


def _estimate(t, x, y, anchors=None, scale=1.0, offset=0.0):
    return Estimate(t, np.array([x, y, 0.0]), np.diag([0.01, 0.04, 0.001]),
                    {a: AnchorEstimate(np.array(p), np.eye(2) * 0.01) for a, p in (anchors or {}).items()},
                    RangeCalibration(scale, offset))


def _scalars(calls, path):
    return [float(np.asarray(a.as_component_batches()[0].as_arrow_array().to_pylist()).ravel()[0])
            for p, a, s in calls if p == path and not s]


def test_null_viewer_and_unknown_mode():
    assert isinstance(make_viewer("none", LiveConfig()), NullViewer)
    with pytest.raises(Exception, match="unknown viewer"):
        make_viewer("fancy", LiveConfig())


def test_innovation_is_against_the_estimate_before_the_range(logged):
    make, calls = logged
    v = make()
    v.pose("rosam", _estimate(1.0, 0.0, 0.0, {"A": (3.0, 4.0)}, scale=1.1, offset=0.2), EstimatorStats(5, 1))
    v.ranges(1.1, [RangeEvent(1.1, "A", 6.0)])  # predicted 1.1 * 5 + 0.2 = 5.7
    v.pose("rosam", _estimate(1.2, 3.0, 0.0, {"A": (3.0, 4.0)}), EstimatorStats(9, 2))
    v.close()
    assert _scalars(calls, "innovation/rosam/A") == pytest.approx([0.3])
    assert not _scalars(calls, "innovation/ekf/A")  # ekf had no estimate yet


def test_error_against_truth_and_anchor_labels_once(logged, tmp_path):
    make, calls = logged
    gt = tmp_path / "gt.tum"
    write_tum(gt, Trajectory(np.array([0.0, 10.0]), np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])))
    (tmp_path / "gt.tum.anchors").write_text("A,3.0,4.0\nB,0.0,5.0\n")
    v = make(truth=str(gt))
    v.anchors([KnownAnchor("A", 3.0, 4.0, 0.1), KnownAnchor("B", 0.0, 5.0, 0.1)])  # known: no alignment
    v.pose("ekf", _estimate(5.0, 5.0, 0.3, {"A": (3.0, 4.1)}))
    v.close()
    assert _scalars(calls, "error/ekf") == pytest.approx([0.3])
    labelled = [p for p, a, s in calls if "Points2D" in type(a).__name__ and a.labels is not None
                and p.startswith("map/") and "pose" not in p]
    assert labelled == ["map/truth/anchors"]  # known and estimated anchors carry no second label


def test_trail_is_bounded(logged):
    make, calls = logged
    v = make()
    for i in range(50):
        v.pose("rosam", _estimate(float(i), float(i), 0.0))
    v.close()
    trails = [a for p, a, s in calls if p == "map/rosam/trail"]
    assert trails and all(len(a.strips.as_arrow_array().to_pylist()[0]) <= 5 for a in trails)


def test_palette_is_by_name_and_kinds_are_distinct():
    assert palette.estimator_color("rosam") != palette.estimator_color("ekf") != palette.estimator_color("deadreckoning")
    base = palette.estimator_color("rosam", ["ekf", "rosam"])
    assert base == palette.estimator_color("rosam", ["rosam"])  # order does not matter
    kinds = {palette.kind_color(base, k) for k in ("online", "final", "refined")}
    assert len(kinds) == 3
    other = palette.estimator_color("mine", ["rosam", "mine"])
    assert other not in palette.ESTIMATOR_COLORS.values()


def test_a_host_beyond_loopback_is_warned_about(monkeypatch):
    import rosam.live.viewer_server as server

    class Sink:
        def __init__(self, **kw):
            self.kw = kw

    class RR:
        GrpcServerSink = Sink

    class Rec:
        def set_sinks(self, sink, default_blueprint=None):
            self.sink = sink

    class Proc:
        def poll(self):
            return 0  # exited at once: serve_web does not wait for it

    cmds = []
    monkeypatch.setattr(server.subprocess, "Popen", lambda cmd, **kw: cmds.append(cmd) or Proc())
    monkeypatch.setattr(server, "port_taken", lambda host, port: None)  # no real port here
    monkeypatch.setattr(server, "_wait_listening", lambda *a, **k: True)
    for host, warned in (("127.0.0.1", False), ("::1", False), ("192.0.2.7", True)):
        err, rec = io.StringIO(), Rec()
        web = server.serve_web(RR, rec, host, 9876, 9090, "64MB", None, err)
        assert ("anyone who can reach" in err.getvalue()) == warned
        assert rec.sink.kw["bind_ip"] == host and cmds[-1][cmds[-1].index("--bind") + 1] == host
        assert web.url.startswith("http://[::1]:9090/" if host == "::1" else f"http://{host}:9090/")


def test_every_tag_is_an_entity_of_its_own_in_its_estimators_colour(logged):
    """Several tags (issue 23): one trail and labelled pose per estimator per tag, innovations
    against that tag's own estimate, the anchors drawn once per estimator (its first tag's)."""
    make, calls = logged
    v = make()
    for i in range(3):
        for tag, x in (("A", 0.0), ("B", 5.0)):
            v.pose("ekf", _estimate(float(i), x + i, 0.0, {"0": (3.0, 4.0)}), EstimatorStats(5 + i, 0), tag)
    v.ranges(3.5, [RangeEvent(3.5, "0", 6.0, robot="B")])  # B last at (7, 0), A at (2, 0)
    v.close()
    poses = {p: a for p, a, s in calls if p.endswith("/pose")}
    assert sorted(poses) == ["map/ekf/tag_A/pose", "map/ekf/tag_B/pose"]
    assert poses["map/ekf/tag_B/pose"].labels.as_arrow_array().to_pylist() == ["ekf B"]
    colors = {p: a.colors.as_arrow_array().to_pylist() for p, a in poses.items()}
    assert colors["map/ekf/tag_A/pose"] == colors["map/ekf/tag_B/pose"]  # the estimator's colour
    assert {p for p, a, s in calls if p.endswith("/trail")} == {"map/ekf/tag_A/trail", "map/ekf/tag_B/trail"}
    assert {p for p, a, s in calls if p.startswith("map/ekf") and p.endswith("/anchors")} == {"map/ekf/anchors"}
    assert _scalars(calls, "innovation/ekf/tag_B/0") == pytest.approx([6.0 - np.hypot(7.0 - 3.0, 4.0)])
    assert not _scalars(calls, "innovation/ekf/tag_A/0")
