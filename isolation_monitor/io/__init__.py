"""Input/output: facility and parameter files, rosbag reading and writing, reports."""
