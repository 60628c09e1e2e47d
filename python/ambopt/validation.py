"""Checks of model-description values (model files, :mod:`ambopt.model` and
:mod:`ambopt.controllers`): every failure is a :class:`ModelError` naming the
field, the value and the allowed range."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ambopt.errors import ModelError

__all__ = ["check_keys", "integer", "nonnegative", "number", "positive"]


def number(where: str, value: Any) -> float:
    """A finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ModelError(f"{where} must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise ModelError(
            f"{where} must be finite, got an integer too large for a float"
        ) from None
    if not math.isfinite(v):
        raise ModelError(f"{where} must be finite, got {v}")
    return v


def positive(where: str, value: Any, unit: str) -> float:
    v = number(where, value)
    if v <= 0.0:
        raise ModelError(f"{where} must be > 0 [{unit}], got {v}")
    return v


def nonnegative(where: str, value: Any, unit: str) -> float:
    v = number(where, value)
    if v < 0.0:
        raise ModelError(f"{where} must be >= 0 [{unit}], got {v}")
    return v


def integer(where: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ModelError(f"{where} must be an integer, got {value!r}")
    v = int(value)
    if v < low or (high is not None and v > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ModelError(f"{where} must be {allowed}, got {v}")
    return v


def check_keys(where: str, data: Any, required: set[str], allowed: set[str]) -> None:
    """``data`` is a table with every ``required`` key and no other than ``allowed``."""
    if not isinstance(data, Mapping):
        raise ModelError(f"{where} must be a table/object, got {data!r}")
    missing = sorted(required - set(data))
    if missing:
        raise ModelError(f"{where}: missing key(s) {', '.join(missing)}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ModelError(
            f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
            f"{', '.join(sorted(allowed))}"
        )
