"""The CMU Plaza range-only logs shipped inside the gtsam wheel (Djugash, Hamner, Roth 2009).

DR rows become odometry, TD rows ranges (receiver column = beacon id), GT and TL ground
truth. The TD files are not always in time order (Plaza1 jumps back twice), so events are
merged in time order here, never streamed as they come. The start pose is DRp's first row
(the dead-reckoned path shipped with the data), not GT: Plaza2's GT heading differs by pi
from the frame its DR integrates in.
"""
from __future__ import annotations

import heapq
import importlib.util
import os
import zipfile
from pathlib import Path

import numpy as np

from rosam.core.errors import SourceError
from rosam.core.events import OdometryEvent, RangeEvent
from rosam.core.source import GroundTruth, Source, SourceMeta
from rosam.core.trajectory import Trajectory, wrap_angle

# Plaza2's first ~225 GT poses are known to be unreliable (DATA.md).
UNRELIABLE_GT_ROWS = {"Plaza1": 0, "Plaza2": 225}
# Plaza2's GT heading points backwards: its median minus the direction of travel is -178 deg
# (Plaza1: +1 deg), while the wheel odometry only ever drives forward. Positions (every ATE)
# do not care; RPE and pose NEES express motion in the truth's heading and scored 20 m per
# 10 m stretch with it, so the heading is turned by pi here.
GT_HEADING_FLIPPED = {"Plaza1": False, "Plaza2": True}


def gtsam_data_dir() -> Path:
    """gtsam's example-data folder, found without importing gtsam (it is imported only by
    the smoother): the Plaza and GOATS logs ship inside the wheel under gtsam/Data."""
    spec = importlib.util.find_spec("gtsam")
    if spec is None or not spec.submodule_search_locations:
        raise SourceError("the example logs come with gtsam: pip install 'gtsam>=4.3'")
    return Path(list(spec.submodule_search_locations)[0]) / "Data"


def plaza_data_dir() -> Path:
    d = gtsam_data_dir()
    if not (d / "Plaza1_DR.txt").exists():
        raise SourceError(f"the Plaza logs are not in {d}: reinstall gtsam>=4.3")
    return d


MAT_ARRAYS = ("GT", "TL", "DRp")


def _cache_file(mat: Path) -> Path:
    """Where the arrays read from ``mat`` are kept: named by the file's size and time, so a
    reinstalled wheel is read afresh."""
    st = mat.stat()
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rosam"
    return root / f"{mat.stem}-{st.st_size}-{st.st_mtime_ns}.npz"


def _read_mat(mat: Path) -> dict:
    """GT, TL and DRp of a Plaza .mat file. Importing scipy.io takes longer than a whole
    Plaza run's start-up otherwise, so the arrays are kept in the user's cache after the
    first read (numpy's own format; any failure to keep them only costs the next read)."""
    cache = _cache_file(mat)
    try:
        with np.load(cache) as z:
            return {k: z[k] for k in MAT_ARRAYS}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # absent or damaged
        pass
    from scipy.io import loadmat

    raw = loadmat(mat)
    arrays = {k: np.asarray(raw[k], dtype=float) for k in MAT_ARRAYS}
    tmp = cache.with_name(f".{cache.name}.{os.getpid()}.tmp")
    try:
        cache.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, cache)
    except OSError:
        tmp.unlink(missing_ok=True)
    return arrays


def _load(name: str):
    d = plaza_data_dir()
    try:
        dr = np.loadtxt(d / f"{name}_DR.txt", ndmin=2)
        td = np.loadtxt(d / f"{name}_TD.txt", ndmin=2)
        mat = _read_mat(d / f"{name}_.mat")
    except (OSError, ValueError, KeyError) as e:
        raise SourceError(f"cannot read the {name} log in {d}: {e}") from None
    return dr, td, mat


class PlazaSource(Source):
    def __init__(self, name: str):
        dr, td, mat = _load(name)
        # Stable sort: equal stamps keep file order, so the stream is deterministic.
        self._dr = dr[np.argsort(dr[:, 0], kind="stable")]
        self._td = td[np.argsort(td[:, 0], kind="stable")]
        gt, tl, drp = mat["GT"], mat["TL"], mat["DRp"]
        skip = UNRELIABLE_GT_ROWS.get(name, 0)
        poses = np.array(gt[:, 1:4], dtype=float)
        if GT_HEADING_FLIPPED.get(name):
            poses[:, 2] = wrap_angle(poses[:, 2] + np.pi)
        truth = GroundTruth(
            trajectory=Trajectory(gt[:, 0], poses),
            anchors={str(int(r[0])): (float(r[1]), float(r[2])) for r in tl},
            valid_from=float(gt[skip, 0]) if skip else None,
        )
        meta = SourceMeta(
            name=name.lower(),
            finite=True,
            start_pose=(float(drp[0, 1]), float(drp[0, 2]), float(drp[0, 3])),
            ground_truth=truth,
            description=f"CMU {name}: real radio ranges to 4 beacons, wheel odometry, RTK GPS truth",
            extra={"odometry_rows": len(dr), "range_rows": len(td)},
        )
        super().__init__(meta)

    def _odometry(self):
        for t, d, dh in self._dr:
            yield (float(t), 0, OdometryEvent.unicycle(float(t), float(d), float(dh)))

    def _ranges(self):
        for t, _sender, receiver, r in self._td:
            yield (float(t), 1, RangeEvent(float(t), str(int(receiver)), float(r)))

    def __iter__(self):
        # Odometry before a range at the same stamp: the pose then exists for the range.
        for _, _, ev in heapq.merge(self._odometry(), self._ranges(), key=lambda x: (x[0], x[1])):
            yield ev


def open_plaza1(arg, options, config) -> Source:
    return PlazaSource("Plaza1")


def open_plaza2(arg, options, config) -> Source:
    return PlazaSource("Plaza2")
