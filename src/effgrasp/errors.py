"""Errors a user can fix: bad input files and bad settings.

Library code raises these (never a bare ``ValueError``) where the cause is the user's
input, so that the CLIs can report them as one line on stderr with exit status 2 while
real bugs still show a traceback. Both subclass ``ValueError``: code that catches
``ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = ["ConfigError", "InputError", "MeshError"]


class InputError(ValueError):
    """Bad input the user can fix; the message names the file, field or value and what was expected."""


class MeshError(InputError):
    """A mesh file or mesh that cannot become an object: unreadable, empty, no volume, non-finite."""


class ConfigError(InputError):
    """A setting out of its range (tau <= 0, K < 1, a negative energy weight, ...)."""
