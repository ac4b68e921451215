"""``--version`` of every console script: the installed package's version (importlib.metadata)."""

from __future__ import annotations

import argparse
from importlib import metadata

__all__ = ["DISTRIBUTION", "add_version_argument", "package_version"]

DISTRIBUTION = "mad-ddqn-fleet"


def package_version() -> str:
    """The version of the installed distribution, or ``unknown`` when it runs from a tree that was never installed."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown"


def add_version_argument(parser: argparse.ArgumentParser) -> None:
    """``--version``: prints ``PROG VERSION`` (e.g. ``uav-agent 0.1.0``) and exits 0."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                        help="print the program's name and the package version, and exit")
