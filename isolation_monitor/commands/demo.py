"""isolation-monitor demo: the main job on the bundled defaults (what `make demo` runs)."""

from __future__ import annotations

import argparse

HELP = "run the main job on the bundled reference facility (and bundled bag, once there is one)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser


def run(args: argparse.Namespace) -> int:
    from . import model

    return model.run(argparse.Namespace(facility=None, json=False))
