"""Is this object the size of something a hand holds? A check of units and scale.

Meshes come in millimetres, centimetres, inches or metres, and nothing in the file says
which. An object whose largest extent (after ``scale``) is under 1 cm or over 50 cm is
almost surely in the wrong units; :func:`check_extent` says so with the likely fix.
"""

from __future__ import annotations

import logging
import math

from effgrasp.errors import ConfigError, MeshError

__all__ = ["MAX_EXTENT_M", "MIN_EXTENT_M", "SIZE_CHECKS", "check_extent", "size_hint"]

log = logging.getLogger(__name__)

MIN_EXTENT_M = 0.01
MAX_EXTENT_M = 0.50
SIZE_CHECKS = ("warn", "error", "off")

# Unit factors to metres, tried in this order by size_hint.
_UNITS = (("metres", 1.0), ("millimetres", 1e-3), ("centimetres", 1e-2), ("inches", 0.0254), ("decimetres", 0.1))


def _fmt_length(metres: float) -> str:
    if metres >= 1.0:
        return f"{metres:.3g} m"
    if metres >= 0.01:
        return f"{100 * metres:.3g} cm"
    return f"{1000 * metres:.3g} mm"


def size_hint(extent_m: float, scale: float, option: str = "object_scale=") -> str | None:
    """The likely fix for an object of largest extent ``extent_m`` at ``scale``, or None if it is sized well.

    The file's own extent (``extent_m / scale``) is tried in metres, millimetres,
    centimetres, inches and decimetres; the first unit that gives a hand-held size
    (2-30 cm) is suggested as the scale, else the scale that makes the object 10 cm.

    Args:
        extent_m: largest extent after scaling, metres.
        scale: the scale that was applied.
        option: how the command the user ran spells the scale, value appended:
            ``object_scale=`` (effgrasp-sample, the default) or ``--scale `` (effgrasp-data mesh).
    """
    if MIN_EXTENT_M <= extent_m <= MAX_EXTENT_M:
        return None
    source = extent_m / scale  # the file's own units
    for unit, factor in _UNITS:
        if factor != scale and 0.02 <= source * factor <= 0.30:
            return f"is the mesh in {unit}? try {option}{_round(factor)}"
    return f"try {option}{_round(scale * 0.1 / extent_m)} for a 10 cm object"


def _round(x: float) -> str:
    return f"{x:.3g}" if x < 1e-3 or x >= 1e4 else f"{float(f'{x:.3g}'):g}"


def check_extent(extent_m: float, name: str, scale: float = 1.0, mode: str = "warn", *,
                 option: str = "object_scale=", log_warning: bool = True) -> str | None:
    """Warn (or raise) when an object's largest extent is outside [1 cm, 50 cm].

    Args:
        extent_m: largest extent after scaling, metres.
        name: file or object name for the message.
        scale: the scale that was applied (for the suggested fix).
        mode: "warn" logs a warning, "error" raises, "off" checks nothing.
        option: the scale's spelling in the suggested fix (see :func:`size_hint`).
        log_warning: False returns the "warn" message without logging it, for a caller
            that prints it itself (effgrasp-data mesh's report).

    Returns:
        The message, or None when the size is plausible (or the check is off).

    Raises:
        MeshError: ``mode="error"`` and the size is implausible.
        ConfigError: an unknown ``mode``.
    """
    if mode not in SIZE_CHECKS:
        raise ConfigError(f"size_check must be one of {', '.join(SIZE_CHECKS)}, got {mode!r}")
    if mode == "off" or not math.isfinite(extent_m):
        return None
    hint = size_hint(extent_m, scale, option)
    if hint is None:
        return None
    message = (f"{name}: largest extent {_fmt_length(extent_m)} at scale {scale:g} is outside "
               f"{_fmt_length(MIN_EXTENT_M)}-{_fmt_length(MAX_EXTENT_M)}: {hint}")
    if mode == "error":
        raise MeshError(message)
    if log_warning:
        log.warning("%s", message)
    return message
