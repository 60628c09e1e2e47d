"""ISO 14839-3 sensitivity functions of the control axes, their peaks and zones.

Each radial AMB has two real control axes, y and z (p = y + j z). With all loops
closed, the sensitivity function of an axis is the diagonal entry S_ii of
S = (I + G C)^-1, G the plant from the bearing forces to the bearing
displacements (the rotor with the position stiffness k_y only) and C the
decentralized controller, kappa (kp + kd s) on every axis of a bearing. The
complementary sensitivity is T = I - S and the open loop of an axis, broken with
the others closed, G_o = 1 / S_ii - 1.

Derivation (``cpp/include/ambopt/frequency.hpp``): for real signals the transform of
conj(p(t)) is conj(P(conj s)), so the real receptance at the bearings in the order
[y_1 .. y_nb, z_1 .. z_nb] is [[A, -B], [B, A]] with A = (H + Hc) / 2 and
B = (H - Hc) / (2 j), H(s) = E^T (s^2 M + s D + K)^-1 E the complex-coordinate
receptance and Hc(s) = conj(H(conj s)) (the same rotor with backward and forward
whirl swapped). A real force on y excites both whirls; B, nonzero when the rotor
spins, couples y and z. Since S = I - G_cl C (G_cl the closed-loop receptance),
S_b = 1 - A_cl(b, b) kappa_b (kp_b + kd_b s) on both axes of bearing b: for the
isotropic rotor the y and z axes of a bearing have the same sensitivity function
(the rotor is invariant under a quarter turn of the frame), and because C is
diagonal the input-side sensitivity (I + C G)^-1 has the same diagonal. Both are
tested against a real-coordinate model.

Zones. The peak |S| of each axis places the machine in a zone: A up to 3 (9.5 dB),
B up to 4 (12 dB), C up to 5 (14 dB), D above. Source: the evaluation zones of
ISO 14839-3:2006 (Mechanical vibration - Vibration of rotating machinery equipped
with active magnetic bearings - Part 3: Evaluation of stability margin) for the peak
of the sensitivity function, with the boundaries 3 / 4 / 5 as they are commonly
quoted (and as the project's issue states them); the standard's text was not
available here to check, so they are defaults: pass ``limits=`` for others, e.g. a
purchaser's.

The peak is found by the core (``_core.sensitivity_peaks``, many speeds in one call
on C++ threads): a logarithmic scan of the band joined by 5 points across the
half-power band of every closed-loop pole in it (so that a resonance narrower than
the log spacing is bracketed), then refinement by Brent's method of the local maxima
of the scan, largest first, to 1e-8 relative in frequency, until one is below 0.8
of the best peak found (it cannot exceed it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import (
    RPM,
    check_count,
    check_has_bearings,
    check_speed,
    check_speeds,
    check_threads,
    gain_dict,
)
from ambopt.errors import NumericalError, UnstableSystemError
from ambopt.plot import plot_axis_responses

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = [
    "BAND_HZ",
    "ZONE_LIMITS",
    "AxisPeak",
    "AxisResponses",
    "Margins",
    "axis_responses",
    "check_limits",
    "sensitivity_margins",
    "zone",
]

ZONE_LIMITS = (3.0, 4.0, 5.0)  # peak |S| at the zone boundaries A/B, B/C, C/D
BAND_HZ = (1.0, 10_000.0)  # frequencies searched for the peak [Hz]
AXES = ("y", "z")


def check_limits(limits: Sequence[float]) -> tuple[float, float, float]:
    """Three increasing zone boundaries, each > 1 (a peak |S| below 1 is not one)."""
    if isinstance(limits, (str, bytes)):
        raise ValueError(
            f"limits must be three numbers (A/B, B/C, C/D), got {limits!r}"
        )
    try:
        out = tuple(float(x) for x in limits)
    except (TypeError, ValueError):
        raise ValueError(
            f"limits must be three numbers (A/B, B/C, C/D), got {limits!r}"
        ) from None
    if len(out) != 3 or not all(math.isfinite(x) for x in out):
        raise ValueError(f"limits must be three finite numbers, got {limits!r}")
    if not (1.0 < out[0] < out[1] < out[2]):
        raise ValueError(
            f"limits must be increasing and > 1 (A/B < B/C < C/D), got {list(out)}"
        )
    return out  # type: ignore[return-value]


def check_band(band_hz: Sequence[float]) -> tuple[float, float]:
    """A frequency band (low, high) [Hz] with 0 < low < high."""
    if isinstance(band_hz, (str, bytes)):
        raise ValueError(f"band_hz must be (low, high) [Hz], got {band_hz!r}")
    try:
        low, high = (float(x) for x in band_hz)
    except (TypeError, ValueError):
        raise ValueError(f"band_hz must be (low, high) [Hz], got {band_hz!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low < high):
        raise ValueError(
            f"band_hz must satisfy 0 < low < high [Hz], got ({low}, {high})"
        )
    return low, high


def zone(peak: float, limits: Sequence[float] = ZONE_LIMITS) -> str:
    """The zone "A", "B", "C" or "D" of a peak |S| (a boundary belongs to the
    better zone)."""
    a, b, c = limits
    return "A" if peak <= a else "B" if peak <= b else "C" if peak <= c else "D"


@dataclass(frozen=True)
class AxisPeak:
    """The peak of one control axis's sensitivity function."""

    bearing: int  # from 1
    axis: str  # "y" or "z"
    peak: float  # max |S| over the band
    frequency_hz: float  # where
    zone: str

    @property
    def peak_db(self) -> float:
        return 20.0 * math.log10(self.peak)

    def to_dict(self) -> dict[str, Any]:
        return {
            "bearing": self.bearing,
            "axis": self.axis,
            "peak": self.peak,
            "peak_db": self.peak_db,
            "frequency_hz": self.frequency_hz,
            "zone": self.zone,
        }


@dataclass(frozen=True)
class Margins:
    """The sensitivity peaks of every control axis at one speed."""

    speed_rpm: float
    gains: np.ndarray
    limits: tuple[float, float, float]
    axes: list[AxisPeak]

    def to_pandas(self) -> Any:
        """One row per bearing and axis; tables.margins_frame takes a list of speeds.

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.margins_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def worst(self) -> AxisPeak:
        """The axis with the largest peak."""
        return max(self.axes, key=lambda a: a.peak)

    @property
    def zone(self) -> str:
        return self.worst.zone

    def to_dict(self) -> dict[str, Any]:
        """``{"speed_rpm", "kp", "kd", "limits": {"A/B", "B/C", "C/D"}, "axes"}``."""
        nb = max((a.bearing for a in self.axes), default=len(self.gains) // 2)
        return {
            "speed_rpm": self.speed_rpm,
            **gain_dict(self.gains, nb),
            "limits": dict(zip(("A/B", "B/C", "C/D"), self.limits)),
            "axes": [a.to_dict() for a in self.axes],
        }

    def table(self) -> str:
        a, b, c = self.limits
        rows = [
            f"ISO 14839-3 sensitivity peaks at {self.speed_rpm:g} rpm "
            f"(zones A/B/C/D at {a:g}/{b:g}/{c:g})",
            f"{'bearing':>8} {'axis':>5} {'peak':>8} {'[dB]':>7} {'f [Hz]':>9} "
            f"{'zone':>5}",
        ]
        for x in self.axes:
            rows.append(
                f"{x.bearing:>8} {x.axis:>5} {x.peak:8.4f} {x.peak_db:7.2f} "
                f"{x.frequency_hz:9.2f} {x.zone:>5}"
            )
        return "\n".join(rows)


def peaks(
    system: RotorSystem,
    speeds_rpm: np.ndarray,
    gains: np.ndarray,
    band_hz: Sequence[float] = BAND_HZ,
    gradient: bool = False,
    threads: int = 0,
    strict: bool = True,
) -> Any:
    """``_core.SensitivityPeaks`` (one per bearing: y and z share it) at each speed,
    with ``gains`` (one vector, or one row per speed); a speed where the core failed
    raises UnstableSystemError (an unstable closed loop) or NumericalError naming
    it (without ``strict``: its peaks are NaN)."""
    low, high = check_band(band_hz)
    g = np.asarray(gains, dtype=float)
    g = np.broadcast_to(g, (len(speeds_rpm), g.shape[-1]))
    out = _core.sensitivity_peaks(
        system._core, speeds_rpm * RPM, np.ascontiguousarray(g), 2 * math.pi * low,
        2 * math.pi * high, gradient=gradient, threads=check_threads(threads),
    )  # fmt: skip
    for speed, error, unstable in zip(speeds_rpm, out.error, out.unstable):
        if error and strict:
            kind = UnstableSystemError if unstable else NumericalError
            raise kind(f"sensitivity peaks at {speed:g} rpm: {error}")
    return out


def sensitivity_margins(
    system: RotorSystem,
    speeds_rpm: float | Sequence[float] | np.ndarray,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    ki: Gains | None = None,
    limits: Sequence[float] = ZONE_LIMITS,
    band_hz: Sequence[float] = BAND_HZ,
    threads: int = 0,
) -> list[Margins]:
    """The sensitivity peak and zone of every control axis at each speed [rpm].

    Parameters
    ----------
    system : RotorSystem
    speeds_rpm : float or sequence
        Rotor speeds [rpm].
    kp, kd : sequences, optional
        Gains per bearing (default: the model's).
    limits : three floats
        Peak |S| at the zone boundaries A/B, B/C, C/D (default 3, 4, 5).
    band_hz : (low, high)
        Frequencies searched for the peak [Hz] (default 1 Hz to 10 kHz).
    threads : int
        C++ threads over the speeds (0: all cores).

    Returns
    -------
    list of Margins
        One per speed, in the order given.
    """
    check_has_bearings(system.n_bearings, "the sensitivity margins")
    speeds = check_speeds(speeds_rpm)
    lim = check_limits(limits)
    g = system.gains(kp, kd, ki)
    found = peaks(system, speeds, g, band_hz, threads=threads)
    peak, freq = np.asarray(found.peak), np.asarray(found.frequency) / (2 * math.pi)
    return [
        Margins(
            float(speed),
            g,
            lim,
            [
                AxisPeak(
                    b + 1,
                    axis,
                    float(peak[s, b]),
                    float(freq[s, b]),
                    zone(float(peak[s, b]), lim),
                )
                for b in range(system.n_bearings)
                for axis in AXES
            ],
        )
        for s, speed in enumerate(speeds)
    ]


@dataclass(frozen=True)
class AxisResponses:
    """Frequency responses of the control axes at one speed (for Bode plots).

    Attributes
    ----------
    speed_rpm : float
    gains : ndarray
    frequency_hz : ndarray, (n_freq,)
    S : ndarray of complex, (n_freq, n_bearings)
        Sensitivity S_b(j 2 pi f) of bearing b's axes (y and z alike).
    limits : the zone boundaries drawn on |S|
    """

    speed_rpm: float
    gains: np.ndarray
    frequency_hz: np.ndarray
    S: np.ndarray
    limits: tuple[float, float, float] = ZONE_LIMITS

    @property
    def T(self) -> np.ndarray:
        """Complementary sensitivity 1 - S."""
        return 1.0 - self.S

    @property
    def Go(self) -> np.ndarray:
        """Open loop of each axis, its loop broken and the others closed: 1/S - 1."""
        return 1.0 / self.S - 1.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "speed_rpm": self.speed_rpm,
            "frequency_hz": self.frequency_hz.tolist(),
            "S": [[[z.real, z.imag] for z in row] for row in self.S.T],
        }

    def plot(self, path: str | Path | None = None) -> Any:
        """Bode plots (magnitude and phase) of S, T and G_o per bearing, with the
        zone boundaries drawn on |S|."""
        return plot_axis_responses(self, path)


def axis_responses(
    system: RotorSystem,
    speed_rpm: float,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    ki: Gains | None = None,
    frequency_hz: Sequence[float] | np.ndarray | None = None,
    limits: Sequence[float] = ZONE_LIMITS,
) -> AxisResponses:
    """S, T and G_o of every control axis at the frequencies [Hz] (default: 1000
    points, logarithmic over 1 Hz .. 10 kHz)."""
    check_has_bearings(system.n_bearings, "the axis responses")
    speed = check_speed(speed_rpm)
    g = system.gains(kp, kd, ki)
    if frequency_hz is None:
        f = np.geomspace(*BAND_HZ, 1000)
    else:
        f = np.asarray(frequency_hz, dtype=float).reshape(-1)
        if f.size == 0 or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ValueError(
                "frequency_hz must be a non-empty list of finite values >= 0"
            )
    check_count("frequency_hz points", f.size, 1_000_000)
    S = np.asarray(
        _core.axis_sensitivity(system._core, speed * RPM, g, 2 * math.pi * f)
    )
    return AxisResponses(speed, g, f, S, check_limits(limits))
