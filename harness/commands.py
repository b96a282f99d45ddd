"""Sub-commands beyond ``export-mjcf``: filled in as the harness grows."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Register this module's sub-commands."""
