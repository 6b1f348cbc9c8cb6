"""Options several commands share."""

from __future__ import annotations

import argparse

from skinfree.errors import SkinfreeError


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """``--threads`` and ``--quiet`` (no progress bars): the options every long-running command takes."""
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: the cores not already busy, from the load average)")
    parser.add_argument("--quiet", action="store_true")


def fusion_settings(settings: list[str] | None) -> list[str]:
    """``--set`` values of a command whose settings are all fusion settings: each must read fusion.KEY=VALUE."""
    bad = [s for s in settings or [] if not s.startswith("fusion.")]
    if bad:
        raise SkinfreeError(f"--set {bad[0]!r}: only fusion settings can be set here (fusion.KEY=VALUE)")
    return list(settings or [])
