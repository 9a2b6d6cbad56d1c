"""isolation-monitor analyze: identify the rigid-body modes in a recording, window by window."""

from __future__ import annotations

import argparse

HELP = "identify the rigid-body modes in a bag and compare them with the model (the main offline job)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory, .mcap/.db3 file, or folder of recorded segments")


def run(args: argparse.Namespace) -> int:
    raise NotImplementedError
