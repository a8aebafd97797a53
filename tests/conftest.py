"""Shared fixtures. Every random generator in the tests is seeded."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def run_cli(*args, timeout=600, input=None):
    """Run `python -m rosam ARGS` as a user would; returns the CompletedProcess."""
    return subprocess.run([sys.executable, "-m", "rosam", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, input=input)


@pytest.fixture
def cli():
    return run_cli
