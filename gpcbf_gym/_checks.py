"""Argument checks shared by the config dataclasses and the refine API, so NaN and inf are
refused everywhere in one wording (``x < 0`` is False for NaN: a bare comparison lets it pass)."""
from __future__ import annotations

import math


def _as_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def check_number(name: str, value, positive: bool = False) -> float:
    """``value`` as a float; it must be finite and > 0 (``positive``) or >= 0."""
    x = _as_float(value)
    if math.isfinite(x) and (x > 0 if positive else x >= 0):
        return x
    raise ValueError(f"{name} must be a {'positive finite number' if positive else 'finite number >= 0'}, got {value!r}")


def check_integer(name: str, value, lo: int) -> int:
    """``value`` as an int; it must be integral (3 or 3.0, not True) and >= ``lo``."""
    x = math.nan if isinstance(value, bool) else _as_float(value)
    if math.isfinite(x) and int(x) == x and x >= lo:
        return int(x)
    raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
