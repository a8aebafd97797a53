"""The results folder of a run: trajectories, the configuration used, metrics, and a table.

Written once here for `run` and `compare` alike (kiss-icp style: DIR/trajectory_NAME.tum,
DIR/config.json, DIR/metrics.json). A folder is written whole or not at all: everything goes
to a staging folder beside it (created before the computation, which proves the place is
writable), which then replaces the old folder by rename. An interruption or a failure leaves
the old results or the new, never half of each, and no stale file of an earlier run survives.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

from rosam.core.errors import RosamError
from rosam.core.files import umask, write_text_atomic
from rosam.core.tum import write_tum

RESULTS_DIR = Path("results")
# What a results folder holds; a folder with anything else is not replaced.
_RESULT_FILE = re.compile(r"^(trajectory_.*\.tum|config\.json|metrics\.json|report\.(md|png)|compare\.rrd)$")


class ResultsFolder:
    """A results folder being written: files go to ``path`` (the staging folder) and
    ``commit()`` puts them in place of ``target`` at once; ``abort()`` drops them.

    ``target`` a symlink to a folder: the folder it points to is replaced and the link kept.
    What a run killed with SIGKILL left beside the target (its staging folder, the old results
    moved aside during the final renames) is recovered or removed when the next run starts:
    both names carry the writer's PID, so a running writer's are never touched."""

    def __init__(self, target: str | Path):
        self.given = Path(target)
        self.target = _real_target(self.given)
        _check_replaceable(self.target)
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            recover_leftovers(self.target)
            self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.{os.getpid()}.", suffix=".tmp",
                                              dir=self.target.parent))
        except OSError as e:
            raise RosamError(f"cannot write results to {self.given}: {e.strerror or e}") from None
        try:
            os.chmod(self.path, 0o777 & ~umask())  # mkdtemp makes it private; results are not
            probe_room(self.path)
        except OSError as e:
            self.abort()
            raise RosamError(f"cannot write results to {self.given}: {e.strerror or e}; nothing was run") from None

    @property
    def had_results(self) -> bool:
        """Earlier results are in place (a failed commit leaves them as they were)."""
        return self.target.is_dir()

    def commit(self) -> Path:
        old = None
        if self.target.is_dir():
            old = _old_name(self.target, os.getpid())
            os.rename(self.target, old)
        try:
            os.rename(self.path, self.target)
        except OSError:
            if old is not None:
                os.rename(old, self.target)  # the old results back in place
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.given

    def abort(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


def _real_target(target: Path) -> Path:
    """The folder to replace: a symlink's destination (renaming onto the link would replace
    the link, or fail when it dangles, after the whole run)."""
    if not target.is_symlink():
        return target
    dest = target.resolve()
    if not dest.exists():
        raise RosamError(f"--out {target} is a symlink to {os.readlink(target)}, which does not exist; "
                         "create that folder or choose another --out")
    return dest


def _old_name(target: Path, pid: int) -> Path:
    return target.parent / f".{target.name}.old-{pid}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def recover_leftovers(target: Path) -> list[str]:
    """Clean what dead writers of ``target`` left: their staging folders are removed; old
    results moved aside are put back when ``target`` is missing (killed between the two final
    renames), removed when the new results are in place. Says what it did on stderr."""
    done = []
    stage = re.compile(re.escape(f".{target.name}.") + r"(\d+)\..*\.tmp$")
    moved = re.compile(re.escape(f".{target.name}.old-") + r"(\d+)$")
    for p in sorted(target.parent.iterdir()) if target.parent.is_dir() else []:
        m = moved.match(p.name) or stage.match(p.name)
        if m is None or not p.is_dir() or p.is_symlink() or _alive(int(m.group(1))):
            continue
        if m.re is moved and not target.exists():
            os.rename(p, target)
            done.append(f"recovered the results a killed run had moved aside ({p.name} -> {target.name})")
        else:
            shutil.rmtree(p, ignore_errors=True)
            done.append(f"removed {p.name}, left by a killed run")
    for msg in done:
        print(f"rosam: warning: {msg}", file=sys.stderr)
    return done


def _check_replaceable(target: Path) -> None:
    """A folder is replaced only when it holds nothing but results: never a user's files."""
    if target.exists() and not target.is_dir():
        raise RosamError(f"--out {target} is a file, not a folder")
    if not target.is_dir():
        return
    others = sorted(p.name for p in target.iterdir() if not _RESULT_FILE.match(p.name))
    if others:
        raise RosamError(f"--out {target} holds files that are not rosam results ({', '.join(others[:3])}); "
                         "choose a new or empty folder")


def probe_room(folder: Path, nbytes: int = 4096) -> None:
    """Write and remove one block in ``folder``: a full disk (or quota) is found before a run,
    not after it. A folder needs no data block on tmpfs, so making one proves nothing."""
    fd, tmp = tempfile.mkstemp(prefix=".probe.", dir=folder)
    try:
        os.write(fd, b"\0" * nbytes)
    finally:
        os.close(fd)
        os.unlink(tmp)


def prepare_out_dir(out: str | Path) -> Path:
    """A folder to write into directly (no staging), created if missing, with room for a block."""
    p = Path(out)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RosamError(f"cannot create output folder {p}: {e.strerror}") from None
    try:
        probe_room(p)
    except OSError as e:
        raise RosamError(f"cannot write to output folder {p}: {e.strerror or e}; nothing was run") from None
    return p


def folder_name(spec: str) -> str:
    """A file-system-safe name for a source spec: 'sim:nlos?seed=3' -> 'sim_nlos_seed-3'."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", spec.replace("=", "-")).strip("_.")
    return name[-60:] or "source"


def default_out_dir(spec: str, root: Path = RESULTS_DIR) -> Path:
    """results/<source>_<time>/, as the README promises for runs without --out."""
    stamp = time.strftime("%Y-%m-%d_%H%M%S")
    out = root / f"{folder_name(spec)}_{stamp}"
    n = 1
    while out.exists():
        n += 1
        out = root / f"{folder_name(spec)}_{stamp}_{n}"
    return out


def link_latest(out: Path, root: Path = RESULTS_DIR) -> Path | None:
    """``root/latest`` -> the newest results folder (replaced atomically); None when a real
    file or folder is in the way."""
    latest = root / "latest"
    if latest.exists() and not latest.is_symlink():
        print(f"rosam: warning: {latest} is not a symlink; left alone", file=sys.stderr)
        return None
    tmp = root / f".latest.{os.getpid()}"
    try:
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(out.name if out.parent.resolve() == root.resolve() else out.resolve())
        os.replace(tmp, latest)
    except OSError as e:
        print(f"rosam: warning: cannot link {latest}: {e.strerror}", file=sys.stderr)
        return None
    return latest


def sanitized(obj, path: str = "", bad: list | None = None):
    """``obj`` ready for strict JSON: numpy scalars and arrays as Python values, NaN and inf
    as null; the dotted path of each non-finite value is appended to ``bad``."""
    import numpy as np  # here, so `rosam --help` does not pay for it
    if isinstance(obj, dict):
        return {str(k): sanitized(v, f"{path}.{k}" if path else str(k), bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [sanitized(v, f"{path}[{i}]", bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return sanitized(obj.tolist(), path, bad)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        if bad is not None:
            bad.append(path)
        return None
    return obj


def write_json(path: Path, obj) -> list[str]:
    """Strict JSON (allow_nan=False) after ``sanitized``; returns the paths nulled."""
    bad: list[str] = []
    text = json.dumps(sanitized(obj, bad=bad), indent=2, allow_nan=False) + "\n"
    write_text_atomic(path, text)
    return bad


def write_results(out: Path, result, metrics: dict, config_dict: dict) -> None:
    """TUM trajectories (final, refined when there is one, online), config.json, metrics.json."""
    for name, run in result.runs.items():
        if run.final is not None and len(run.final):
            write_tum(out / f"trajectory_{name}.tum", run.final)
        if run.refined is not None:
            write_tum(out / f"trajectory_{name}_refined.tum", run.refined)
        write_tum(out / f"trajectory_{name}_online.tum", run.online.trajectory())
        for robot, rr in run.robots.items():  # several robots: each one's files too
            stem = f"trajectory_{name}_robot_{robot_file_id(robot)}"
            if rr.final is not None and len(rr.final):
                write_tum(out / f"{stem}.tum", rr.final)
            if rr.refined is not None:
                write_tum(out / f"{stem}_refined.tum", rr.refined)
            write_tum(out / f"{stem}_online.tum", rr.online.trajectory())
    write_json(out / "config.json", config_dict)
    write_json(out / "metrics.json", metrics)


def robot_file_id(robot) -> str:
    """A robot id as it can stand in a file name: letters, digits, ``-`` and ``_`` kept, any
    other character (a ``/`` of a ROS namespace) as ``_`` with a short hash so that two ids
    never share a file; the unnamed robot of a stream is ``default``."""
    if robot is None:
        return "default"
    text = str(robot)
    safe = re.sub(r"[^A-Za-z0-9_-]", "_", text)[:40]
    if safe == text:
        return safe
    import hashlib
    return f"{safe}_{hashlib.sha256(text.encode()).hexdigest()[:6]}"


def sanitize_metrics(metrics: dict) -> dict:
    """metrics.json as it will be written: strict JSON, each non-finite value nulled and
    named in ``warnings`` (a range of 1e300 once put inf in the smoother's stats and lost
    the whole file)."""
    bad: list[str] = []
    clean = sanitized(metrics, bad=bad)
    if bad:
        clean.setdefault("warnings", []).append(
            f"{len(bad)} non-finite value(s) written as null in metrics.json: {', '.join(bad[:5])}")
    return clean


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None else format(v, spec)


TABLE_COLUMNS = [
    ("ATE online", "ate_online_m", ".3f"), ("ATE final", "ate_final_m", ".3f"),
    ("ATE refined", "ate_refined_m", ".3f"), ("anchors", "anchor_rmse_m", ".3f"),
    ("resid mean", "range_residual_mean_m", ".3f"), ("resid std", "range_residual_std_m", ".3f"),
    ("endpoint", "endpoint_error_m", ".3f"), ("used", "ranges_used", "d"),
    ("rejected", "ranges_rejected", "d"), ("realtime x", "realtime_factor", ".0f"),
]


def metrics_table(metrics: dict) -> list[list[str]]:
    # max beside p99: one 18.8 s call hid behind a p99 of a millisecond
    rows = [["estimator"] + [c[0] for c in TABLE_COLUMNS] + ["p99 ms", "max ms"]]
    for name, m in metrics["estimators"].items():
        lat = m["latency_ms"]
        stall = " STALL" if m.get("stalls") else ""
        rows.append([name] + [_fmt(m.get(k), f) for _, k, f in TABLE_COLUMNS]
                    + [_fmt(lat["p99"], ".2f"), _fmt(lat["max"], ".1f") + stall])
        for robot, rm in (m.get("robots") or {}).items():  # several robots: a row each, below
            rows.append([f"  robot {robot or 'default'}"] + [_fmt(rm.get(k), f) for _, k, f in TABLE_COLUMNS]
                        + ["", ""])
    return rows


def format_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def summary_text(metrics: dict) -> str:
    head = f"source {metrics['source']}: {metrics['duration_s']:.1f} s of data, {metrics['events']} events"
    if metrics.get("interrupted"):
        head += " (interrupted: the part read before Ctrl-C)"
    tail = "\n(metres; ATE after rigid 2-D alignment"
    if any(m.get("robots") for m in metrics["estimators"].values()):
        tail += "; an estimator's row: all robots under one alignment, a robot's row: that robot aligned alone"
    return head + "\n" + format_table(metrics_table(metrics)) + tail + ")"
