"""User-facing errors of the CLIs: one line on stderr, exit status 2, no traceback."""

from __future__ import annotations

import sys

__all__ = ["UserError", "fail", "unwrap_instantiation_error"]


class UserError(Exception):
    """A problem the user can fix (missing file, bad option); printed as one line."""


def unwrap_instantiation_error(exc: BaseException) -> BaseException:
    """Hydra wraps errors raised while building objects; surface the original as a UserError
    when it is a user problem (missing data, bad value), else return it unchanged."""
    from hydra.errors import InstantiationException
    from omegaconf.errors import OmegaConfBaseException

    inner = exc
    while isinstance(inner, InstantiationException) and inner.__cause__ is not None:
        inner = inner.__cause__
    if isinstance(inner, UserError):
        return inner
    if isinstance(inner, (FileNotFoundError, ValueError, OmegaConfBaseException)):
        return UserError(str(inner).strip().splitlines()[0] if str(inner).strip() else repr(inner))
    if isinstance(exc, InstantiationException):
        return UserError(str(exc).strip().splitlines()[0])
    return exc


def fail(prog: str, exc: BaseException) -> None:
    """Print `prog: error: message` and exit 2."""
    print(f"{prog}: error: {exc}", file=sys.stderr)
    raise SystemExit(2)
