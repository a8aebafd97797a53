"""rosam: range-only SLAM, a sliding-window iSAM2 smoother beside a reference EKF."""

__version__ = "0.1.0"  # the one place the version is written (pyproject reads it)
