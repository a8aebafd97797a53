"""The sliding-window iSAM2 range-only SLAM smoother. gtsam is imported only in this package,
and only by the modules that build graphs, so reading the config stays cheap."""
