"""User-facing errors of the CLIs: one line on stderr, exit status 2, no traceback.

What counts as the user's problem: `UserError` (raised by the CLIs themselves),
`effgrasp.errors.InputError` (bad files and settings found by the library: `MeshError`,
`ConfigError`) and `FileNotFoundError`. Everything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import NoReturn

from ..errors import InputError

__all__ = ["USER_ERRORS", "OneLineArgumentParser", "UserError", "check_output", "check_output_dir", "fail",
           "one_line", "print_lines", "report", "unwrap_instantiation_error"]


class UserError(Exception):
    """A problem the user can fix (missing file, bad option); printed as one line."""


USER_ERRORS: tuple[type[BaseException], ...] = (UserError, InputError, FileNotFoundError)
"""The exceptions a CLI reports with `fail` (one line, exit 2) instead of a traceback."""


def one_line(exc: BaseException | str) -> str:
    """The message of `exc` on one line (runs of whitespace and newlines become one space);
    the exception's class name when it has no message."""
    text = " ".join(str(exc).split())
    if not text and isinstance(exc, BaseException):
        text = type(exc).__name__
    return text


def unwrap_instantiation_error(exc: BaseException) -> BaseException:
    """Hydra wraps errors raised while building objects; surface the original as a UserError
    (one line) when it is a user problem (missing data, bad value), else return it unchanged."""
    from hydra.errors import InstantiationException
    from omegaconf.errors import OmegaConfBaseException

    inner = exc
    while isinstance(inner, InstantiationException) and inner.__cause__ is not None:
        inner = inner.__cause__
    if isinstance(inner, UserError):
        return inner
    if isinstance(inner, (InputError, FileNotFoundError, ValueError, OmegaConfBaseException)):
        return UserError(one_line(inner) or repr(inner))
    if isinstance(exc, InstantiationException):
        return UserError(one_line(exc))
    return exc


def report(prog: str, exc: BaseException | str) -> int:
    """Print `prog: error: message` (one line) on stderr; returns the exit status 2."""
    print(f"{prog}: error: {one_line(exc)}", file=sys.stderr, flush=True)
    return 2


def fail(prog: str, exc: BaseException | str) -> NoReturn:
    """Print `prog: error: message` (one line) on stderr and exit 2."""
    raise SystemExit(report(prog, exc))


def print_lines(lines: Iterable[str]) -> int:
    """Print `lines` on stdout; returns the exit status: 0, or 141 (128 + SIGPIPE, what a
    shell reports for `cat` in `cat f | head`) where the reader of stdout has gone.

    `effgrasp-eval ... | head -3` closes the pipe after three lines: the rest is not
    wanted, which is no error to report with a traceback. stdout is pointed at /dev/null
    so that the interpreter's own flush at exit does not fail again.
    """
    try:
        for line in lines:
            print(line)
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 128 + signal.SIGPIPE
    return 0


class OneLineArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit status 2), naming
    `--help` instead of printing the usage block. Subparsers inherit the class."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, f"{message} (see {self.prog} --help)")


def _check_writable_below(out: Path, option: str) -> None:
    """`out` can be created: its nearest existing ancestor is a folder this process can
    write in (the writers create the missing folders in between)."""
    existing = next((p for p in out.absolute().parents if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise UserError(f"{option}{out}: {existing} is a file, not a folder")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise UserError(f"{option}{out}: cannot write in {existing} (permission denied)")


def check_output_dir(path: str | os.PathLike[str], option: str) -> Path:
    """`check_output` for an output folder: refuse, before any work, a path that is a
    file or lies below one, or in a folder this process cannot write in.

    Raises:
        UserError: naming `option`, the path and what is wrong.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"{option}{out}: is a file; a folder was expected")
    if not out.exists():
        _check_writable_below(out, option)
    return out


def check_output(path: str | os.PathLike[str], option: str,
                 inputs: Iterable[str | os.PathLike[str] | None] = ()) -> Path:
    """Refuse, before any work, an output path that a write would destroy the wrong file at.

    Args:
        path: the output file the command will write (atomically).
        option: how the user named it, with its separator (``"--out "``, ``"out="``): the
            message reads `option` followed by the path.
        inputs: files the command reads; writing over one of them would lose it.

    Returns:
        `path` as a Path.

    Raises:
        UserError: `path` is a directory, one of `inputs`, or below a file or a folder this
            process cannot write in (missing folders are fine: the writers create them).
    """
    out = Path(path)
    if out.is_dir():
        raise UserError(f"{option}{out}: is a directory; give a file path")
    _check_writable_below(out, option)
    for source in inputs:
        if source is None:
            continue
        same = out.exists() and Path(source).exists() and os.path.samefile(out, source)
        if same or out.resolve() == Path(source).resolve():
            raise UserError(f"{option}{out}: is also an input ({source}); writing there would destroy it")
    return out
