"""The `rosam` command line: a thin layer over library functions a user can call from Python.

Each subcommand lives in ``rosam.commands.<name>`` with ``add_parser(subparsers)`` and
``main(args) -> int``. Heavy libraries (gtsam, rerun, matplotlib) are imported inside the
commands that need them, so ``rosam --help`` stays quick. User errors (``RosamError``) print
one line and exit with status 2; a traceback is never the answer to bad input.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

from rosam.core.errors import RosamError

COMMANDS = ["compare", "run", "export", "sources", "calibrate", "live", "sim_device", "bench", "tune", "config"]
# One-shot commands that have written and closed everything when they return: the console
# script ends them without the interpreter's teardown (freeing every object of the run, about
# 75 ms of a 1.6 s `rosam run plaza2`), as mypy does. Not live, sim-device, bench or tune:
# their threads, pools and clusters are shut down by that teardown.
QUICK_EXIT = {"compare", "run", "export", "sources", "calibrate", "config"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rosam",
        description="Range-only SLAM: a sliding-window iSAM2 smoother beside a reference EKF, "
                    "on real logs, simulations, ROS bags and live UWB serial streams.",
    )
    from rosam import __version__
    parser.add_argument("--version", action="version", version=f"rosam {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"rosam.commands.{name}").add_parser(sub)
    return parser


def single_threaded_numerics() -> None:
    """One thread for BLAS and OpenMP unless the user's environment says otherwise; before
    numpy is imported. rosam's matrices are at most a few hundred wide, where a BLAS thread
    pool only contends: the EKF's 135 x 135 definiteness check (64 anchors) took 36 ms with
    OpenBLAS's threads on the shared 2-core machine and 0.12 ms with one, and `rosam run` of
    64 known anchors with the EKF went 32 s -> 9.3 s wall."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def console() -> int:
    """The `rosam` console script and `python -m rosam`."""
    single_threaded_numerics()
    return main(quick_exit=True)


def main(argv: list[str] | None = None, quick_exit: bool = False) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    code = _run(args)
    if quick_exit and args.command in QUICK_EXIT:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except OSError:  # a closed pipe: nothing left to say
            pass
        os._exit(code)
    return code


def _run(args) -> int:
    # SIGTERM (a timeout, a scheduler) ends a run like Ctrl-C: what was read is kept and
    # written. `live` and `sim-device` install their own handlers over this one.
    signal.signal(signal.SIGTERM, _interrupt)
    given = sys.stdout
    watched = sys.stdout = _WatchedStdout(given)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, so a full or closed stdout is reported, not lost at exit
        return code
    except RosamError as e:
        print(f"rosam: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rosam: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as e:
        if watched.failed:
            # stdout on a full disk (/dev/full): whatever was written to files stays written
            _stdout_lost()
            print(f"rosam: error: cannot write to standard output: {e.strerror or e}", file=sys.stderr)
        else:
            # a file no command turned into its own message (a file object's OSError names no
            # file): still one line, never a traceback, and never blamed on stdout
            where = f" {e.filename}" if e.filename is not None else ""
            print(f"rosam: error: cannot write{where}: {e.strerror or e}", file=sys.stderr)
        return 2
    finally:
        if sys.stdout is watched:
            sys.stdout = given


class _WatchedStdout:
    """stdout, noting when a write to it fails: an OSError names no file when it comes from a
    file object (stdout, a bag, a CSV alike), so only this tells a full stdout from a full disk
    elsewhere. Everything else is stdout's own."""

    def __init__(self, f):
        self._f = f
        self.failed = False

    def write(self, s):
        try:
            return self._f.write(s)
        except OSError:
            self.failed = True
            raise

    def flush(self):
        try:
            return self._f.flush()
        except OSError:
            self.failed = True
            raise

    def __getattr__(self, name):
        return getattr(self._f, name)


def _stdout_lost() -> None:
    """Drop what is buffered for a stdout that cannot take it, so exit does not retry."""
    try:
        sys.stdout = open(os.devnull, "w")
    except OSError:
        pass


def _interrupt(*_):
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(console())
