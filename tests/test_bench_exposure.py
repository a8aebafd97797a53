"""Issue 25, the Dask side of `rosam bench`: its own cluster listens on the loopback interface
only and starts no dashboard (8787 was opened though none was asked for); a plain tcp://
scheduler off this machine is warned about, a loopback or TLS one is not."""
from __future__ import annotations

import io

import pytest

pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

from rosam.bench.pool import Pool, warn_plain_tcp  # noqa: E402


def _listening(proc) -> list[tuple[str, int]]:
    out = []
    for p in [proc] + proc.children(recursive=True):
        try:
            out += [(c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="inet") if c.status == "LISTEN"]
        except psutil.Error:
            pass
    return out


def test_the_local_dask_cluster_is_loopback_only_without_a_dashboard():
    pool = Pool("dask", workers=1)
    try:
        socks = _listening(psutil.Process())
    finally:
        pool.close()
    assert socks, "the cluster listens somewhere"
    assert all(ip in ("127.0.0.1", "::1") for ip, _ in socks), socks
    assert 8787 not in {port for _, port in socks}, socks


@pytest.mark.parametrize("address, warned", [
    ("tcp://10.0.0.5:8786", True), ("tcp://scheduler.example:8786", True),
    ("tcp://127.0.0.1:8786", False), ("tcp://localhost:8786", False), ("tls://10.0.0.5:8786", False),
])
def test_plain_tcp_off_this_machine_is_warned(address, warned):
    err = io.StringIO()
    assert warn_plain_tcp(address, err) is warned
    assert ("no TLS" in err.getvalue()) is warned
