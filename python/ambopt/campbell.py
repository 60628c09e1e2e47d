"""Campbell diagram: damped natural frequencies of the lowest modes vs rotor speed."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core
from ambopt.checks import RPM, check_count, check_speeds, gain_dict
from ambopt.modal import damped_frequency_hz, damping_ratio, mode_labels
from ambopt.plot import plot_campbell

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["CampbellDiagram", "campbell_diagram"]


@dataclass(frozen=True)
class CampbellDiagram:
    """Eigenvalues of the lowest modes at each speed, in label order.

    Attributes
    ----------
    speeds_rpm : ndarray, shape (n_speeds,)
    gains : ndarray
        [kp_1 .. kp_nb, kd_1 .. kd_nb].
    eigenvalues : ndarray of complex, shape (n_speeds, n_modes)
        lambda [rad/s] of mode k (label order) at speed s.
    whirl, number : ndarray of int, shape (n_speeds, n_modes)
        Whirl code (-1 B, +1 F, 0 R) and mode number of each entry.
    """

    speeds_rpm: np.ndarray
    gains: np.ndarray
    eigenvalues: np.ndarray
    whirl: np.ndarray
    number: np.ndarray
    n_bearings: int = -1  # -1: two gains per bearing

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
        return damping_ratio(self.eigenvalues)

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
        return {
            "speeds_rpm": [float(s) for s in self.speeds_rpm],
            **self.gain_dict,
            "modes": [
                {"label": lab, "speeds_rpm": x.tolist(), "frequency_hz": y.tolist()}
                for lab, (x, y) in self.curves().items()
            ],
            "critical_speeds_rpm": self.critical_speeds(),
        }

    def plot(
        self, path: str | Path | None = None, ax: Any = None, title: str | None = None
    ) -> Any:
        """Plot with the 1x synchronous line; B dashed, F solid. Returns the axes."""
        return plot_campbell(self, path=path, ax=ax, title=title)


def campbell_diagram(
    system: RotorSystem,
    speeds_rpm: Sequence[float] | np.ndarray,
    kp: Gains | None = None,
    kd: Gains | None = None,
    n_modes: int = 10,
    *,
    ki: Gains | None = None,
) -> CampbellDiagram:
    """The lowest ``n_modes`` modes of ``system`` at every speed [rpm] (see
    :meth:`RotorSystem.campbell`)."""
    speeds = check_speeds(speeds_rpm)
    n_modes = check_count("n_modes", n_modes, 2 * system.n_dof)
    g = system.gains(kp, kd, ki)
    values, whirl, number = _core.sweep_speeds(system._core, speeds * RPM, g)
    return CampbellDiagram(
        speeds, g, values[:, :n_modes], whirl[:, :n_modes], number[:, :n_modes],
        system.n_bearings,
    )  # fmt: skip
