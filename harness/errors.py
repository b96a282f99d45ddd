"""The harness's user-facing error type, apart from the CLI: the library never imports the CLI."""

from __future__ import annotations


class UsageError(Exception):
    """Bad command-line or batch input; the CLI prints it as ``error: <message>`` with exit status 2."""
