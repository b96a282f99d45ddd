"""The harness's user-facing error type, apart from the CLI: the library never imports the CLI.

Also the checks of the command line's common arguments (output paths, seeds), shared by every command, so
that each says the same thing in the same words.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

#: the largest seed: seeds are 63-bit (``trial.spec.trial_seed``, ``uncertainty.seed``, and
#: ``models.inertial.SEED_MAX``, which the sampler checks: the models may not import this module)
SEED_MAX = 2**63 - 1


class UsageError(Exception):
    """Bad command-line or batch input; the CLI prints it as ``error: <message>`` with exit status 2."""


def check_seed(seed: object, flag: str = "--seed") -> int:
    """``seed`` if it is an integer in ``[0, SEED_MAX]``.

    Raises:
        UsageError: another value (the message names ``flag``, the value and the range).
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise UsageError(
            f"{flag} {seed!r} is not allowed: a seed is an integer in [0, 2**63 - 1 = {SEED_MAX}]"
        )
    return seed


def _file_ancestor(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` that is not a directory (None: there is none)."""
    for parent in path.parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def check_out_dir(text: str, flag: str = "--out") -> Path:
    """An output directory given on the command line, checked before anything is written.

    Args:
        text: the argument.
        flag: the option, for the message.

    Raises:
        UsageError: an empty argument, an existing file, or a path under a file (each named).
    """
    if not text.strip():
        raise UsageError(f"{flag} {text!r}: an empty path is not allowed: give a directory")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} '{path}' is a file, not a directory: give a new or existing directory")
    blocker = _file_ancestor(path)
    if blocker is not None:
        raise UsageError(f"{flag} '{path}': '{blocker}' is a file, so no directory can be made under it")
    return path


def check_out_file(text: str, flag: str = "--out") -> Path:
    """An output file given on the command line, checked before anything is computed or written.

    Args:
        text: the argument.
        flag: the option, for the message.

    Raises:
        UsageError: an empty argument, an existing directory, or a path under a file (each named).
    """
    if not text.strip():
        raise UsageError(f"{flag} {text!r}: an empty path is not allowed: give a file")
    path = Path(text)
    if path.is_dir():
        raise UsageError(f"{flag} '{path}' is a directory: give a file path")
    blocker = _file_ancestor(path)
    if blocker is not None:
        raise UsageError(
            f"{flag} '{path}': '{blocker}' is a file, not a directory, so it cannot hold '{path.name}'"
        )
    return path


# ---------------------------------------------------------------------------------------------------------
# writes the environment refused (read-only directory, full disk)

#: errno values of a write the environment refused (not a bug, not bad input): the CLI exits with 2
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG})
#: of those, the ones that only a write can give (the others may come from reading as well)
_ONLY_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG})


class OutputError(Exception):
    """An output file could not be written (read-only directory, full disk): the CLI exits with 2.

    The message is one line naming the path and the system's reason, e.g. ``cannot write
    'out/results.jsonl': No space left on device (ENOSPC)``, then ``note`` when given.

    Attributes:
        path: the file or directory that could not be written.
        errno: the ``errno`` of the failed call (None: the reason is not an ``OSError``).
        reason: the reason alone, e.g. ``No space left on device (ENOSPC)``.
    """

    def __init__(self, path: str | os.PathLike[str], reason: OSError | str, note: str = "") -> None:
        self.path = Path(path)
        self.errno = reason.errno if isinstance(reason, OSError) else None
        self._args = (path, reason, note)
        self.reason = describe_os_error(reason) if isinstance(reason, OSError) else str(reason)
        super().__init__(f"cannot write '{self.path}': {self.reason}" + (f"; {note}" if note else ""))

    def __reduce__(self) -> tuple[type[OutputError], tuple[object, ...]]:
        return type(self), self._args

    @classmethod
    def of(cls, exc: OSError, path: str | os.PathLike[str] | None = None, note: str = "") -> OutputError:
        """The error of ``exc``, naming ``path`` if given, else the file the call named."""
        name = path if path is not None else exc.filename
        return cls(os.fsdecode(name) if name is not None else "?", exc, note)


def describe_os_error(exc: OSError) -> str:
    """``No space left on device (ENOSPC)``: the reason of an ``OSError``, without its path."""
    code = errno.errorcode.get(exc.errno, "") if exc.errno is not None else ""
    text = exc.strerror or (os.strerror(exc.errno) if exc.errno is not None else str(exc))
    return f"{text} ({code})" if code else text


def is_write_fault(exc: BaseException) -> bool:
    """An ``OSError`` of :data:`WRITE_ERRNOS`: the environment refused a write (or an access)."""
    return isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS


def os_error_message(exc: OSError, path: str | os.PathLike[str] | None = None) -> str:
    """One line for an ``OSError`` of :data:`WRITE_ERRNOS` that no caller turned into an :class:`OutputError`.

    ``cannot write 'PATH': …``, or ``cannot read 'PATH': …`` for a permission refused on an existing file
    this process may not read (reading can be refused as well). ``PATH`` is the file the call named, else
    ``path`` (a buffered write's error names none).
    """
    name = exc.filename if exc.filename is not None else path
    path = os.fsdecode(name) if name is not None else "?"
    unreadable = exc.errno not in _ONLY_WRITE_ERRNOS and os.path.exists(path) and not os.access(path, os.R_OK)
    return f"cannot {'read' if unreadable else 'write'} '{path}': {describe_os_error(exc)}"
