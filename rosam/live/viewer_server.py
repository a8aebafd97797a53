"""Where the live view is served: rerun's gRPC log server and its web viewer, on one address.

rerun 0.41's ``rr.serve_grpc()`` takes no bind address and ``rr.serve_web_viewer()`` none
either: both listen on 0.0.0.0, so anyone on the network could watch the robot. Instead the
recording's sink is a ``rr.GrpcServerSink(bind_ip=host)`` and the web viewer's static files
are served by the ``rerun`` binary shipped in the wheel, ``rerun --serve-web --bind host``,
given the gRPC address (with a URL it serves the viewer only, no second log server). Both
listen on 127.0.0.1 unless ``--viewer-host`` asks for more, which is said on stderr. A port
already taken is an error before anything starts, and the file server is tied to rosam's life
(a parent-death signal), so a SIGKILLed `rosam live` leaves nothing listening.
"""
from __future__ import annotations

import atexit
import errno
import ipaddress
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from rosam.core.errors import RosamError

LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1"}


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def reachable_name(host: str) -> str:
    """The host name to put in the printed address (the browser connects to it)."""
    if host in ("0.0.0.0", "::"):  # noqa: S104 - all interfaces: this machine's name reaches it
        return socket.gethostname()
    return host


def url_host(name: str) -> str:
    return f"[{name}]" if ":" in name else name


def rerun_binary() -> Path:
    try:
        import rerun_cli
    except ImportError:
        raise RosamError("the web viewer needs the rerun binary: pip install 'rerun-sdk>=0.41,<0.42'") from None
    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.exists():
        raise RosamError(f"the rerun binary is missing from the rerun-sdk wheel ({exe})")
    return exe


@dataclass
class WebViewer:
    """A running web viewer: its address and the process serving its files."""

    url: str
    grpc_uri: str
    process: subprocess.Popen | None

    def close(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self.process.kill()


def serve_web(rr, rec, host: str, grpc_port: int, web_port: int, memory_limit: str, default_blueprint,
              err) -> WebViewer:
    """Log ``rec`` to a gRPC server on ``host`` and serve the web viewer beside it."""
    if not is_loopback(host):
        print(f"rosam live: warning: the viewer listens on {host}: anyone who can reach this machine there "
              "can watch the robot (default 127.0.0.1)", file=err, flush=True)
    for port, what, key in ((grpc_port, "log server", "viewer_grpc_port"), (web_port, "web viewer", "viewer_web_port")):
        taken = port_taken(host, port)
        if taken:  # else the URL printed would serve the other program's page
            raise RosamError(f"the viewer's {what} port {port} on {host} is in use by another program ({taken}); "
                             f"free it or set [live] {key} to another port")
    sink = rr.GrpcServerSink(bind_ip=host, port=grpc_port, server_memory_limit=memory_limit)
    rec.set_sinks(sink, default_blueprint=default_blueprint)
    name = url_host(reachable_name(host))
    grpc_uri = f"rerun+http://{name}:{grpc_port}/proxy"
    cmd = [str(rerun_binary()), "--serve-web", "--bind", host, "--web-viewer-port", str(web_port), grpc_uri]
    try:
        proc = subprocess.Popen(tied_to_us(cmd), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError as e:
        raise RosamError(f"cannot start the web viewer ({cmd[0]}): {e.strerror}") from None
    viewer = WebViewer(f"http://{name}:{web_port}/?url={quote(grpc_uri, safe='')}", grpc_uri, proc)
    atexit.register(viewer.close)  # never leave the file server behind, whatever stops us
    if not _wait_listening("127.0.0.1" if host in ("0.0.0.0", "::") else host, web_port, proc):  # noqa: S104
        if proc.poll() is not None:
            raise RosamError(f"the web viewer ({cmd[0]}) exited at start with status {proc.returncode} "
                             f"(port {web_port} taken meanwhile?)")
        print(f"rosam live: warning: the web viewer is not answering on port {web_port} yet", file=err, flush=True)
    return viewer


def port_taken(host: str, port: int) -> str | None:
    """Why ``port`` cannot be ours on ``host`` (it is bound already), or None."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT is free
        try:
            s.bind((host, port))
        except OSError as e:  # only "in use": an address not ours to bind is the servers' to report
            return (e.strerror or str(e)) if e.errno == errno.EADDRINUSE else None
    return None


# Run in the child before it becomes the rerun binary: the kernel sends it SIGTERM when rosam
# dies, even by SIGKILL (atexit does not run then, and the file server kept listening). The
# parent-death signal survives exec; if rosam died before it was set, the child just exits.
_TIE = ("import ctypes, os, signal, sys\n"
        "try:\n"
        "    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG\n"
        "except (OSError, AttributeError):\n"
        "    pass  # not Linux: atexit is all there is\n"
        "if os.getppid() != int(sys.argv[1]):\n"
        "    sys.exit(0)\n"
        "os.execv(sys.argv[2], sys.argv[2:])\n")


def tied_to_us(cmd: list[str]) -> list[str]:
    """``cmd`` started so that it ends when this process does (a small exec wrapper rather than
    ``preexec_fn``, which is not safe with the reader threads running)."""
    if not sys.platform.startswith("linux"):
        return cmd
    return [sys.executable, "-c", _TIE, str(os.getpid()), *cmd]


def _wait_listening(host: str, port: int, proc, timeout_s: float = 10.0) -> bool:
    """So the address printed is one a browser can open right away."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.1)
    return False
