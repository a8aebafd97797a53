"""Run the property tests of tests/test_fuzz.py with fresh randomness and a large budget:
100,000 examples across the log, PyFG, bag, TOML and results-writer properties by default
(CI runs about 2,100, derandomised). A failure prints hypothesis's minimal example: add it as
a test (tests/test_fuzz.py's "what the fuzzing found").

    python scripts/fuzz.py [--examples 100000] [-k log]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CI_EXAMPLES = 700 + 600 + 2 * 200 + 400 + 300  # the budgets in tests/test_fuzz.py at scale 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--examples", type=int, default=100_000, help="examples across all properties")
    ap.add_argument("-k", default=None, help="pytest -k expression: only some properties")
    args = ap.parse_args()
    env = dict(os.environ, ROSAM_FUZZ_SCALE=str(args.examples / CI_EXAMPLES), ROSAM_FUZZ_RANDOM="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_fuzz.py",
           "--hypothesis-show-statistics"] + (["-k", args.k] if args.k else [])
    print(f"fuzz: {args.examples} examples (scale {args.examples / CI_EXAMPLES:.1f} of CI's), not derandomised",
          flush=True)
    t0 = time.monotonic()
    rc = subprocess.call(cmd, cwd=ROOT, env=env)
    print(f"fuzz: exit {rc} after {time.monotonic() - t0:.0f} s", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
