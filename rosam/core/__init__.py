"""Shared, gtsam-free pieces: events, source and estimator types, trajectories, geometry.

Everything under ``rosam.core`` depends on numpy (and the standard library) only, so the
reference EKF in ``ekf_baseline`` can use it without pulling in gtsam.
"""
