"""Units and argument checks shared by the whole package (a leaf: numpy only).

Every check returns the value converted (a float, an int, an array) or raises
:class:`ValueError` with one line that names the parameter, the value and the
allowed range. Speeds are in rpm at the API and in rad/s in the core.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "RPM",
    "check_bearing",
    "check_bool",
    "check_callable",
    "check_choice",
    "check_count",
    "check_gain_vector",
    "check_positive",
    "check_real",
    "check_speed",
    "check_speeds",
    "check_threads",
    "gain_dict",
    "gain_labels",
    "gain_parts",
    "rpm_to_rad_s",
]

RPM = math.pi / 30.0  # rad/s per rpm


def rpm_to_rad_s(speed_rpm: float | np.ndarray) -> float | np.ndarray:
    """Convert a rotor speed from rpm to rad/s (scalar in, float out)."""
    if np.ndim(speed_rpm) == 0:
        return float(speed_rpm) * RPM
    return np.asarray(speed_rpm, dtype=float) * RPM


def _is_integer(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, np.integer))


def check_real(name: str, value: Any, unit: str) -> float:
    """A finite real number [unit]."""
    if (
        isinstance(value, bool)
        or np.iscomplexobj(value)
        or not isinstance(value, (int, float, np.integer, np.floating))
    ):
        raise ValueError(f"{name} must be a real number [{unit}], got {value!r}")
    if not math.isfinite(float(value)):
        raise ValueError(f"{name} must be finite [{unit}], got {value}")
    return float(value)


# Beyond any machine (1e9 rpm is 1e8 rad/s) and well inside what the solvers
# resolve: at far larger speeds the gyroscopic terms overflow the eigen-solvers.
MAX_SPEED_RPM = 1e9
# Largest |coefficient| of a bearing (|kappa kp| [N/m], |kappa kd| [N s/m]) or a
# passive support (k, k_yz [N/m], c, c_yz [N s/m]; an applied Q of API 617 Level I
# is one): far above any real bearing (1e5..1e9 N/m), below where such terms swamp
# the FE matrices in the solvers. The core checks supports against the same value
# (assembly.cpp).
MAX_COEFFICIENT = 1e14


def check_speed(value: Any, name: str = "speed_rpm") -> float:
    """A rotor speed: a finite real number [rpm], |speed| <= MAX_SPEED_RPM."""
    speed = check_real(name, value, "rpm")
    if abs(speed) > MAX_SPEED_RPM:
        raise ValueError(
            f"{name} must be within +-{MAX_SPEED_RPM:g} rpm, got {speed:g} (beyond "
            "any machine; the gyroscopic terms would overflow the solvers)"
        )
    return speed


def check_speeds(
    values: float | Sequence[float] | np.ndarray,
    name: str = "speeds_rpm",
    distinct: bool = False,
) -> np.ndarray:
    """A non-empty flat array of finite speeds [rpm]; with ``distinct`` no repeats."""
    try:
        speeds = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        speeds = np.array([math.nan])
    if speeds.size == 0 or not np.all(np.isfinite(speeds)):
        raise ValueError(
            f"{name} must be a non-empty list of finite speeds [rpm], got {values!r}"
        )
    if np.any(np.abs(speeds) > MAX_SPEED_RPM):
        worst = float(speeds[np.argmax(np.abs(speeds))])
        raise ValueError(
            f"{name} must be within +-{MAX_SPEED_RPM:g} rpm, got {worst:g} (beyond "
            "any machine; the gyroscopic terms would overflow the solvers)"
        )
    if distinct and np.unique(speeds).size != speeds.size:
        repeated = sorted({float(v) for v in speeds if np.sum(speeds == v) > 1})
        raise ValueError(
            f"{name} must not repeat a speed (a point is one speed and weight "
            f"set), got {repeated} more than once"
        )
    return speeds


def check_positive(name: str, value: Any) -> float:
    """A finite number > 0."""
    if isinstance(value, (bool, str, bytes)):
        raise ValueError(f"{name} must be a number > 0, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number > 0, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0, got {v}")
    return v


def check_count(name: str, value: Any, high: int | None = None, low: int = 1) -> int:
    """An integer in [low, high] (no upper bound if ``high`` is None)."""
    if not _is_integer(value) or value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be an integer {allowed}, got {value!r}")
    return int(value)


def check_threads(value: Any) -> int:
    """A thread count in [0, 1024], 0 meaning all cores."""
    if not _is_integer(value) or not 0 <= value <= 1024:
        raise ValueError(
            f"threads must be an integer in [0, 1024] (0: all cores), got {value!r}"
        )
    return int(value)


def check_callable(name: str, value: Any) -> Any:
    """None or a callable."""
    if value is not None and not callable(value):
        raise ValueError(f"{name} must be a function or None, got {value!r}")
    return value


def check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """One of ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def check_bearing(bearing: Any, n_bearings: int) -> int:
    """A bearing number in [1, n_bearings]; returns its index (from 0)."""
    if not _is_integer(bearing):
        raise ValueError(
            f"bearing must be an integer in [1, {n_bearings}], got {bearing!r}"
        )
    if not 1 <= bearing <= n_bearings:
        raise ValueError(f"bearing must be in [1, {n_bearings}], got {bearing}")
    return int(bearing) - 1


GAIN_KINDS = ("kp", "kd", "ki")


def gain_labels(
    n_bearings: int, n_gains: int | None = None, corners: Sequence[str] = ()
) -> list[str]:
    """kp1 .. kp_nb, kd1 .. kd_nb (then ki1 .. ki_nb for 3 per bearing), then the
    free corners' names (``corners``, counted in ``n_gains``)."""
    nb = n_bearings
    n = (2 * nb if n_gains is None else n_gains) - len(corners)
    kinds = GAIN_KINDS[: n // max(nb, 1)]
    return [f"{k}{b + 1}" for k in kinds for b in range(nb)] + list(corners)


def gain_kind(name: str) -> str:
    """The kind of a gain name: "kp" of "kp1", "amplifier_hz" of "amplifier_hz2"."""
    return name.rstrip("0123456789")


def gain_parts(
    g: np.ndarray, n_bearings: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(kp, kd, ki) of a gain vector; ki is None for 2 gains per bearing."""
    nb = n_bearings
    ki = g[2 * nb : 3 * nb] if g.size >= 3 * nb and nb else None
    return g[:nb], g[nb : 2 * nb], ki


def gain_dict(
    g: np.ndarray | Sequence[float], n_bearings: int, corners: Sequence[str] = ()
) -> dict[str, Any]:
    """A gain vector as ``{"kp": [...], "kd": [...]}`` (and ``"ki"``, and
    ``"corners": {name: Hz}`` for the free corners named by ``corners``), for
    output."""
    if type(g) is list and all(type(x) is float for x in g):
        values = g  # (already plain floats: a history's rows)
    else:
        values = np.asarray(g, dtype=float).tolist()  # plain floats
    nb = n_bearings
    kinds = GAIN_KINDS[: (len(values) - len(corners)) // max(nb, 1)]
    out: dict[str, Any] = {
        k: values[i * nb : (i + 1) * nb] for i, k in enumerate(kinds)
    }
    if corners:
        tail = values[len(values) - len(corners) :]
        out["corners"] = dict(zip(corners, tail))
    return out


def check_gain_vector(
    x: Any, n_bearings: int, n_gains: int | None = None, corners: Sequence[str] = ()
) -> np.ndarray:
    """A gain vector [kp1 .. kp_nb, kd1 .. kd_nb (, ki1 .. ki_nb)] as a flat float
    array of ``n_gains`` entries (default 2 per bearing)."""
    nb = n_bearings
    n = 2 * nb if n_gains is None else n_gains
    if (
        isinstance(x, np.ndarray)
        and x.dtype == np.float64
        and x.shape == (n,)
        and all(map(math.isfinite, x.tolist()))  # (faster than numpy for a few)
    ):
        return x.copy()  # the common case, fast (a descent's own trial points)
    names = gain_labels(nb, n, corners)
    span = f"[{names[0]} .. {names[-1]}]" if names else "[]"
    try:
        g = np.array(x, dtype=float)
        if g.ndim != 1:
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(
            f"gains must be a flat list of {n} numbers {span}, got {x!r}"
        ) from None
    if g.size != n or not np.all(np.isfinite(g)):
        raise ValueError(
            f"gains must be {n} finite numbers {span}, got {[float(v) for v in g]}"
        )
    return g


def check_has_bearings(n_bearings: int, what: str) -> None:
    """ValueError unless the model has magnetic bearings: ``what`` (e.g. "the
    performance index J") is defined by their gains and control axes."""
    if n_bearings == 0:
        raise ValueError(
            f"{what}: the model has no magnetic bearings (passive supports only), "
            "and this needs their gains and control axes"
        )
