"""Ports read from the first byte, and the layering that keeps live and sources apart."""
from __future__ import annotations

import ast
import os
import time
import tty
from pathlib import Path

from rosam.live.config import LiveConfig
from rosam.live.ports import BufferingSink, Ports

ROOT = Path(__file__).resolve().parents[1] / "rosam"


class Target:
    def __init__(self):
        self.got = []

    def chunk(self, port, data, t):
        self.got.append((port, data, t))

    def lost(self, port, why):
        self.got.append((port, "lost", why))

    def reopened(self, port, gap):
        self.got.append((port, "reopened", gap))


def test_buffering_sink_keeps_order_and_arrival_stamps():
    sink = BufferingSink()
    sink.chunk("uwb", b"a")
    sink.lost("uwb", "unplugged")
    sink.chunk("odom", b"b")
    t_attach = time.monotonic()
    target = Target()
    assert sink.attach(target) == 2
    sink.chunk("uwb", b"c")
    assert [g[:2] for g in target.got] == [("uwb", b"a"), ("uwb", "lost"), ("odom", b"b"), ("uwb", b"c")]
    assert target.got[0][2] < t_attach <= target.got[3][2]  # stamped on arrival, not on hand-over


def test_ports_read_what_arrives_before_anyone_attaches(tmp_path):
    master, slave = os.openpty()
    tty.setraw(slave)
    ports = Ports(os.ttyname(slave), None, 115200, LiveConfig(), init=False)
    try:
        os.write(master, b"DIST,1,AN0,1151,5.00,8.00,2.25,6.44\r\n")
        time.sleep(0.5)  # what `rosam live` spends importing the estimators
        t_attach = time.monotonic()
        target = Target()
        assert ports.sink.attach(target) >= 1  # held while nobody was attached
        data = b"".join(g[1] for g in target.got if isinstance(g[1], bytes))
        assert data.startswith(b"DIST,1,AN0,1151")
        assert target.got[0][2] < t_attach  # its stamp is its arrival, before the hand-over
    finally:
        ports.close()
        os.close(master), os.close(slave)


def _imports(package: str) -> set[str]:
    out = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
    return out


def test_live_and_sources_do_not_import_each_other():
    # One device-file reader (rosam.replay) sits above both; neither package reaches the other.
    assert not any(m.startswith(("rosam.sources", "rosam.replay")) for m in _imports("live"))
    assert not any(m.startswith("rosam.live") for m in _imports("sources"))
