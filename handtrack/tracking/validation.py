"""Checks shared by the tracker's sub-configs: each raises ``ValueError`` naming the field and its value."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["require_positive", "require_non_negative", "require_fraction", "require_at_least"]


def _value(config: Any, name: str) -> float:
    return getattr(config, name)


def _fail(config: Any, name: str, rule: str) -> None:
    raise ValueError(f"{type(config).__name__}.{name} must be {rule}, got {getattr(config, name)!r}")


def require_positive(config: Any, *names: str) -> None:
    """Every named field is a finite number > 0."""
    for name in names:
        v = _value(config, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            _fail(config, name, "> 0")


def require_non_negative(config: Any, *names: str) -> None:
    """Every named field is a finite number ≥ 0."""
    for name in names:
        v = _value(config, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            _fail(config, name, ">= 0")


def require_fraction(config: Any, *names: str) -> None:
    """Every named field is a probability-like number in [0, 1]."""
    for name in names:
        v = _value(config, name)
        if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
            _fail(config, name, "in [0, 1]")


def require_at_least(config: Any, name: str, low: float) -> None:
    """The named field is a number ≥ ``low``."""
    v = _value(config, name)
    if not (isinstance(v, (int, float)) and v >= low):
        _fail(config, name, f">= {low}")
