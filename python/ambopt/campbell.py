"""Campbell diagram: damped natural frequencies of the lowest modes vs rotor speed.

The modes are followed along the speeds by continuation, not re-solved and
re-sorted at each speed: the lowest ``n_modes`` at the first speed (a Krylov solve
of the band system, any model size) are predicted to the next speed from their
speed sensitivities (eq. 2-20) and Newton-corrected there (``_core.track_modes``,
with step halving and a guard against two modes converging to one eigenvalue).
Each branch keeps the label it has at the first speed, through veering and
crossings; only a mode whose continuation fails takes the nearest eigenpair of a
fresh Krylov solve of twice as many modes at that speed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import RPM, check_count, check_speeds, gain_dict
from ambopt.errors import NumericalError
from ambopt.modal import (
    damped_frequency_hz,
    damping_ratio,
    mode_labels,
    rotor_modes,
    take_nearest,
)
from ambopt.plot import plot_campbell

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["CampbellDiagram", "campbell_diagram"]


@dataclass(frozen=True)
class CampbellDiagram:
    """Eigenvalues of the followed modes at each speed.

    Attributes
    ----------
    speeds_rpm : ndarray, shape (n_speeds,)
    gains : ndarray
        [kp_1 .. kp_nb, kd_1 .. kd_nb].
    eigenvalues : ndarray of complex, shape (n_speeds, n_modes)
        lambda [rad/s] of branch k at speed s; the branches are the lowest modes
        at the first speed, in label order there, followed by continuation.
    whirl, number : ndarray of int, shape (n_speeds, n_modes)
        Whirl code (-1 B, +1 F, 0 R, 2 C) and mode number of each branch: its label
        at the first speed (the same in every row).
    """

    speeds_rpm: np.ndarray
    gains: np.ndarray
    eigenvalues: np.ndarray
    whirl: np.ndarray
    number: np.ndarray
    n_bearings: int = -1  # -1: two gains per bearing

    def to_pandas(self) -> Any:
        """One row per (speed, branch).

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.campbell_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def gain_dict(self) -> dict[str, list[float]]:
        """The gains as ``{"kp": [...], "kd": [...]}`` (and ``"ki"``)."""
        nb = len(self.gains) // 2 if self.n_bearings < 0 else self.n_bearings
        return gain_dict(self.gains, nb)

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Damped frequencies |Im lambda| / 2 pi [Hz], shape (n_speeds, n_modes)."""
        return damped_frequency_hz(self.eigenvalues)

    @property
    def damping_ratios(self) -> np.ndarray:
        """zeta = -Re lambda / |lambda| of each branch, shape (n_speeds, n_modes)."""
        return damping_ratio(self.eigenvalues)

    @property
    def log_decrements(self) -> np.ndarray:
        """Logarithmic decrement -2 pi Re lambda / |Im lambda| of each branch (inf
        for a non-oscillating mode), shape (n_speeds, n_modes)."""
        lam = self.eigenvalues
        with np.errstate(divide="ignore"):
            return -2.0 * np.pi * lam.real / np.abs(lam.imag)

    def unstable_ranges(self) -> dict[str, list[tuple[float, float]]]:
        """Per label, the speed ranges [rpm] where the branch grows (Re lambda > 0),
        with their ends interpolated linearly in Re lambda between sweep points."""
        out: dict[str, list[tuple[float, float]]] = {}
        x = self.speeds_rpm
        for k, lab in enumerate(self.labels()):
            re = self.eigenvalues[:, k].real
            ranges = []
            start = float(x[0]) if re[0] > 0 else None
            for i in range(1, len(x)):
                if (re[i - 1] > 0) != (re[i] > 0):
                    t = re[i - 1] / (re[i - 1] - re[i])
                    cross = float(x[i - 1] + t * (x[i] - x[i - 1]))
                    if re[i] > 0:
                        start = cross
                    else:
                        assert start is not None
                        ranges.append((start, cross))
                        start = None
            if start is not None:
                ranges.append((start, float(x[-1])))
            if ranges:
                out[lab] = ranges
        return out

    def labels(self, speed_index: int = 0) -> list[str]:
        """Mode labels at one speed."""
        return mode_labels(self.whirl[speed_index], self.number[speed_index])

    def curves(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per label: (speeds [rpm], damped frequencies [Hz]) where it exists."""
        out: dict[str, tuple[list[float], list[float]]] = {}
        freq = self.frequencies_hz
        for s, speed in enumerate(self.speeds_rpm):
            for k, lab in enumerate(self.labels(s)):
                xs, ys = out.setdefault(lab, ([], []))
                xs.append(float(speed))
                ys.append(float(freq[s, k]))
        return {lab: (np.array(x), np.array(y)) for lab, (x, y) in out.items()}

    def critical_speeds(
        self, order: float = 1.0, co_rotating_only: bool = True
    ) -> dict[str, list[float]]:
        """Speeds [rpm] where a mode's damped frequency crosses ``order`` x the
        running speed (linear interpolation between sweep points).

        By default only modes whirling with the rotation, the ones unbalance
        excites in an isotropic rotor: F modes at positive speeds, B modes at
        negative speeds (labels refer to the fixed +y -> +z sense).
        """
        out: dict[str, list[float]] = {}
        for lab, (x, y) in self.curves().items():
            if co_rotating_only:
                keep = (x > 0) if lab.endswith("F") else (x < 0)
                if not lab.endswith(("F", "B")) or not keep.any():
                    continue
                x, y = x[keep], y[keep]
            gap = y - order * np.abs(x) / 60.0
            hits = np.nonzero(np.sign(gap[:-1]) * np.sign(gap[1:]) < 0)[0]
            found = [
                float(x[i] - gap[i] * (x[i + 1] - x[i]) / (gap[i + 1] - gap[i]))
                for i in hits
            ]
            if found:
                out[lab] = found
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready data: speeds, gains and per-label frequency curves."""
        zeta = self.damping_ratios
        index = {lab: k for k, lab in enumerate(self.labels())}
        return {
            "speeds_rpm": [float(s) for s in self.speeds_rpm],
            **self.gain_dict,
            "modes": [
                {
                    "label": lab, "speeds_rpm": x.tolist(), "frequency_hz": y.tolist(),
                    "damping_ratio": zeta[:, index[lab]].tolist(),
                }
                for lab, (x, y) in self.curves().items()
            ],
            "critical_speeds_rpm": self.critical_speeds(),
            "unstable_ranges_rpm": self.unstable_ranges(),
        }  # fmt: skip

    def plot(
        self,
        path: str | Path | None = None,
        ax: Any = None,
        title: str | None = None,
        damping: bool = True,
    ) -> Any:
        """Plot with the 1x synchronous line; B dashed, F solid; with ``damping``
        (and no ``ax`` given) the damping ratios beside, unstable ranges shaded.
        Returns the axes (the frequency axes)."""
        return plot_campbell(self, path=path, ax=ax, title=title, damping=damping)


def campbell_diagram(
    system: RotorSystem,
    speeds_rpm: Sequence[float] | np.ndarray,
    kp: Gains | None = None,
    kd: Gains | None = None,
    n_modes: int = 10,
    *,
    ki: Gains | None = None,
) -> CampbellDiagram:
    """The lowest ``n_modes`` modes of ``system`` at the first speed, followed by
    continuation along the speeds [rpm] (see the module docstring and
    :meth:`RotorSystem.campbell`). The speeds are taken in the order given (a
    continuation path: sorted speeds make the shortest steps)."""
    speeds = check_speeds(speeds_rpm)
    n_modes = check_count("n_modes", n_modes, system.max_modes)
    g = system.gains(kp, kd, ki)
    core = system._core
    first = _core.rotor_modes(core, float(speeds[0]) * RPM, g, True, n_modes)
    whirl, number = np.asarray(first.whirl), np.asarray(first.number)
    tracked = _core.correct_modes(
        core, float(speeds[0]) * RPM, g, first.values, first.vectors, True
    )
    if not np.asarray(tracked.ok).all():
        bad = mode_labels(whirl, number)[int(np.argmin(np.asarray(tracked.ok)))]
        raise NumericalError(
            f"Campbell diagram: mode {bad} at {speeds[0]:g} rpm could not be refined"
        )
    values = np.empty((speeds.size, n_modes), complex)
    values[0] = np.asarray(tracked.values)
    for i in range(1, speeds.size):
        tracked = _follow(system, tracked, float(speeds[i]), g, n_modes)
        values[i] = np.asarray(tracked.values)
    rows = np.broadcast_to(whirl, values.shape).copy()
    numbers = np.broadcast_to(number, values.shape).copy()
    return CampbellDiagram(speeds, g, values, rows, numbers, system.n_bearings)


def _follow(
    system: RotorSystem, tracked: Any, speed_rpm: float, g: np.ndarray, n_modes: int
) -> Any:
    """The branches of ``tracked`` continued to ``speed_rpm``; those whose
    continuation fails take the nearest eigenpairs (to their first-order
    prediction) of a fresh solve of 2 n_modes modes there."""
    core = system._core
    omega = speed_rpm * RPM
    out = _core.track_modes(core, tracked, omega, g, threads=0)  # modes in parallel
    ok = np.asarray(out.ok)
    if ok.all():
        return out
    count = min(2 * n_modes, system.max_modes)
    full = rotor_modes(system, speed_rpm, n_modes=count, **system.split(g))
    dspeed = np.asarray(tracked.dvalues)[:, -1]  # d lambda / d Omega
    predicted = np.asarray(tracked.values) + dspeed * (omega - tracked.omega)
    values = np.array(out.values)
    vectors = np.array(out.vectors)
    take_nearest(full, values, vectors, ok, predicted)
    out = _core.correct_modes(core, omega, g, values, vectors, True)
    if not np.asarray(out.ok).all():
        raise NumericalError(
            f"Campbell diagram: the modes could not be continued to {speed_rpm:g} rpm"
        )
    return out
