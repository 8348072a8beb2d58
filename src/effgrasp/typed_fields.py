"""Typed dataclass fields: checking a value against a field's annotation, and parsing one
from a string (a ``--set FIELD=VALUE`` on a command line).

`SimProtocol` and `MujocoSettings` check their fields with `check_type` and parse
overrides with `parse_overrides`; the messages name the class, the field, the value and
what the field accepts.
"""

from __future__ import annotations

import ast
import numbers
import typing
from collections.abc import Iterable
from typing import Any

from effgrasp.errors import ConfigError

__all__ = ["check_type", "describe_type", "field_types", "parse_field_value", "parse_overrides"]

_TRUE = ("true", "1", "yes")
_FALSE = ("false", "0", "no")


def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotations of a dataclass (they are strings under `from __future__`)."""
    cached = _TYPE_CACHE.get(cls)
    if cached is None:
        cached = _TYPE_CACHE[cls] = typing.get_type_hints(cls)
    return cached


_TYPE_CACHE: dict[type, dict[str, Any]] = {}


def describe_type(tp: Any) -> str:
    """What a field of type `tp` accepts, in words."""
    if tp is bool:
        return "true/false (also 1/0, yes/no)"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        item = describe_type(args[0]).removeprefix("a ").removeprefix("an ")
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a comma-separated list of {item}s"
        return f"{len(args)} comma-separated {item}s"
    if args:  # a union such as str | float
        return " or ".join(describe_type(a) for a in args)
    return getattr(tp, "__name__", str(tp))


def _is_type(value: Any, tp: Any) -> bool:
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_is_type(v, args[0]) for v in value)
        return len(value) == len(args) and all(_is_type(v, a) for v, a in zip(value, args))
    if args:
        return any(_is_type(value, a) for a in args)
    return True  # a type this checker does not know: leave it to the field's own checks


def check_type(owner: str, name: str, value: Any, tp: Any) -> None:
    """Raise `ConfigError` naming ``owner.name`` when `value` is not of type `tp`."""
    if not _is_type(value, tp):
        raise ConfigError(f"{owner}.{name} must be {describe_type(tp)}, got {value!r}")


def _parse_scalar(raw: str, tp: Any) -> Any:
    """`raw` as a value of the scalar type `tp`; ValueError when it is not one."""
    text = raw.strip()
    if tp is bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise ValueError(text)
    if tp is int:
        return int(text)
    if tp is float:
        return float(text)
    if tp is str:
        # A quoted string (--set "collision='capsules'") means the same as a bare one.
        if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
            return text[1:-1]
        return text
    args = typing.get_args(tp)
    if args:  # a union: the first member that parses (numbers before strings)
        for member in sorted(args, key=lambda a: a is str):
            try:
                return _parse_scalar(raw, member)
            except ValueError:
                continue
    raise ValueError(text)


def parse_field_value(cls: type, name: str, raw: str) -> Any:
    """The string `raw` parsed by the declared type of field `name` of dataclass `cls`.

    bool fields take true/false, 1/0, yes/no (any case); int and float fields a number;
    tuple fields a comma-separated list (``+x,-x`` or ``0,0,-9.81``; ``[...]`` and
    ``(...)`` also read); unions such as ``str | float`` a number if it reads as one,
    else the string. Ranges are not checked here (the dataclass checks its own).

    Raises:
        ConfigError: an unknown field, or `raw` is not of the field's type (the message
            names the field, the value and what the field accepts).
    """
    types = field_types(cls)
    if name not in types:
        raise ConfigError(f"{cls.__name__}: unknown field {name!r}; known: {sorted(types)}")
    tp = types[name]
    try:
        if typing.get_origin(tp) is tuple:
            args = typing.get_args(tp)
            text = raw.strip()
            if text[:1] in "[(" and text[-1:] in "])":
                try:  # a Python/JSON literal list: ['+x', '-x'] or [0, 0, -9.81]
                    items = [str(v) for v in ast.literal_eval(text)]
                except (ValueError, SyntaxError, TypeError):
                    items = [t for t in text[1:-1].split(",")]
            else:
                items = text.split(",")
            items = [t.strip() for t in items]
            if items == [""]:
                items = []
            member = args[0]
            if not (len(args) == 2 and args[1] is Ellipsis) and len(items) != len(args):
                raise ValueError(text)
            if "" in items:
                raise ValueError(text)
            return tuple(_parse_scalar(t, member) for t in items)
        return _parse_scalar(raw, tp)
    except ValueError:
        raise ConfigError(f"{cls.__name__}.{name} must be {describe_type(tp)}, got {raw!r}") from None


def parse_overrides(cls: type, overrides: Iterable[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` strings as a dict of typed values for dataclass `cls` (`parse_field_value`).

    Raises:
        ConfigError: an item without ``=``, an unknown field or a badly typed value.
    """
    values: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"expected FIELD=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        values[key.strip()] = parse_field_value(cls, key.strip(), raw)
    return values
