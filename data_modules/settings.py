"""Checks of single settings, with one message form for every config key:
`key=value: expected <what>` (`data.batch_size=0: expected an integer >= 1`).

The DataModules and the evaluation callbacks raise these when they are built, naming the
full key the user overrides and only the value that is wrong.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable

from effgrasp.errors import ConfigError

__all__ = ["check_choice", "check_int", "setting_error"]


def setting_error(key: str, value: object, expected: str) -> ConfigError:
    """The error for a bad setting: `key=value: expected <expected>`, on one line."""
    return ConfigError(f"{key}={value!r}: expected {expected}")


def check_int(key: str, value: object, minimum: int) -> int:
    """`value` as an int >= `minimum`, else `setting_error` (ints only: 2.5 objects or "3"
    grasps are a mistake, and `int()` would truncate them or fail without naming the key)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise setting_error(key, value, f"an integer >= {minimum}")
    return int(value)


def check_choice(key: str, value: object, choices: Iterable[str]) -> str:
    """`value` if it is one of `choices`, else `setting_error` listing them."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        raise setting_error(key, value, f"one of {', '.join(choices)}")
    return value
