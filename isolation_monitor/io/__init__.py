"""Input/output: facility and parameter files, rosbag reading and writing, reports.

`bagqos` and `imu_cdr` are the bag writer's and reader's internals.
"""

__all__ = ["analysis", "bagread", "bagwrite", "config", "history", "layout", "report", "results_bag", "schema"]
