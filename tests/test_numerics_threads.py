"""The console script runs BLAS single-threaded unless told otherwise (issue 26: OpenBLAS's
threads made a 135 x 135 Cholesky 300 times slower on a busy 2-core machine)."""
from __future__ import annotations

import os
import subprocess
import sys

PROBE = ("import os, rosam.cli as c; "
         "c.main = lambda **k: print(os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('OMP_NUM_THREADS'), "
         "'numpy' in __import__('sys').modules) or 0; c.console()")


def _probe(**env) -> list[str]:
    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_console_sets_one_blas_thread_before_numpy_is_imported():
    assert _probe() == ["1", "1", "False"]


def test_a_users_own_thread_count_is_kept():
    assert _probe(OPENBLAS_NUM_THREADS="4") == ["4", "1", "False"]
