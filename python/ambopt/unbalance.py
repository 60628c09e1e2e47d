"""Steady-state unbalance response versus speed (API 617 / ISO 14839-2 style).

An unbalance m e [kg m] at a node, at phase phi, turns with the rotor: in complex
coordinates it loads the rotor with the forward-whirling force
m e Omega^2 e^{j (Omega t + phi)}. The isotropic rotor then answers exactly with
p(t) = U e^{j Omega t}, a circular forward orbit of radius |U| (0-peak) and phase
arg U, from one band solve of the closed-loop pencil per speed:
(-Omega^2 M + j Omega D + K) U = sum m e Omega^2 e^{j phi} (paper eq. 2-11; the core's
``_core.unbalance_response``).

At a bearing of displacement U_b the AMB force on the rotor has the amplitude
|k_y + kappa (kp + j Omega kd)| |U_b| [N] and the control current
k_s k_c |kp + j Omega kd| |U_b| [A] (eq. 3-1, 4-1: u = kappa (kp p + kd p'),
kappa = k_i k_s k_c); with a bearing controller C(j Omega) in place of kp + j Omega kd.

Peaks of the orbit radius over the speeds are refined by golden-section search in
speed; where both half-power speeds N1 < N_c < N2 (radius = peak / sqrt 2) lie in
the speed range, the amplification factor is N_c / (N2 - N1) (half-power method).
With an operating range [N_min, N_max] the separation margin of a peak is
100 (N_min - N_c) / N_min below it, 100 (N_c - N_max) / N_max above it [%], and 0
inside it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import RPM, check_real, check_speeds, check_threads
from ambopt.plot import plot_unbalance

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["Unbalance", "UnbalanceResponse", "unbalance_response"]


@dataclass(frozen=True)
class Unbalance:
    """An unbalance: ``amount`` m e [kg m] at model node ``node`` (numbered from 0
    as in model files), at ``phase_deg`` [deg]."""

    node: int
    amount: float
    phase_deg: float = 0.0

    def checked(self, n_nodes: int) -> Unbalance:
        node = self.node
        if isinstance(node, bool) or not isinstance(node, (int, np.integer)):
            raise ValueError(f"unbalance node must be an integer, got {node!r}")
        if not 0 <= node < n_nodes:
            raise ValueError(
                f"unbalance node must be in [0, {n_nodes - 1}], got {node}"
            )
        amount = check_real("unbalance amount", self.amount, "kg m")
        if not amount > 0:
            raise ValueError(f"unbalance amount must be > 0 [kg m], got {amount}")
        phase = check_real("unbalance phase_deg", self.phase_deg, "deg")
        return Unbalance(int(node), amount, phase)

    @property
    def complex_amount(self) -> complex:
        phi = math.radians(self.phase_deg)
        return self.amount * complex(math.cos(phi), math.sin(phi))


@dataclass(frozen=True)
class UnbalanceResponse:
    """The response at ``nodes`` over the speeds.

    Attributes
    ----------
    speeds_rpm : ndarray, (n_speeds,)
    gains : ndarray
    unbalances : list of Unbalance
    nodes : list of int
        Where the orbits are given (model nodes).
    U : ndarray of complex, (n_speeds, n_nodes)
        p = U e^{j Omega t} [m]: |U| the orbit radius (0-peak), arg U its phase.
    force, current : ndarray, (n_speeds, n_bearings)
        Amplitudes of the bearing force [N] and control current [A].
    """

    speeds_rpm: np.ndarray
    gains: np.ndarray
    unbalances: list[Unbalance]
    nodes: list[int]
    U: np.ndarray
    force: np.ndarray
    current: np.ndarray
    _system: Any = None

    def to_pandas(self) -> Any:
        """One row per (speed, node): amplitude [m], phase [deg].

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.unbalance_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def amplitude(self) -> np.ndarray:
        """Orbit radius (0-peak) [m], (n_speeds, n_nodes)."""
        return np.abs(self.U)

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.angle(self.U))

    def _radius(self, node: int, speed_rpm: float) -> float:
        """|U| at one node and speed: one more solve of the core."""
        return float(
            np.abs(_solve(self._system, np.array([speed_rpm]), self.gains,
                          self.unbalances, [2 * node])[0, 0])
        )  # fmt: skip

    def peaks(
        self, operating_range_rpm: Sequence[float] | None = None
    ) -> list[dict[str, Any]]:
        """The peaks of the orbit radius at each node: ``{"node", "speed_rpm",
        "amplitude", "half_power_rpm", "amplification_factor",
        "separation_margin_pct"}`` (None where not resolved or no range given)."""
        rng = None
        if operating_range_rpm is not None:
            lo, hi = (float(x) for x in operating_range_rpm)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(
                    f"operating_range_rpm must be (low, high) with 0 < low <= high, "
                    f"got {operating_range_rpm!r}"
                )
            rng = (lo, hi)
        out = []
        s = self.speeds_rpm
        for k, node in enumerate(self.nodes):
            a = self.amplitude[:, k]

            def radius(v: float, node: int = node) -> float:
                return self._radius(node, v)

            for i in range(1, len(s) - 1):
                if not (a[i] >= a[i - 1] and a[i] > a[i + 1]):
                    continue
                speed = float(_golden_max(radius, s[i - 1], s[i], s[i + 1], a[i]))
                peak = radius(speed)
                half = _half_power(radius, s, a, i, speed, peak)
                af = None if half is None else float(speed / (half[1] - half[0]))
                margin = None
                if rng is not None:
                    lo, hi = rng
                    margin = (
                        100 * (lo - speed) / lo if speed < lo
                        else 100 * (speed - hi) / hi if speed > hi else 0.0
                    )  # fmt: skip
                out.append({
                    "node": node, "speed_rpm": speed, "amplitude": peak,
                    "half_power_rpm": None if half is None else list(half),
                    "amplification_factor": af, "separation_margin_pct": margin,
                })  # fmt: skip
        return out

    def to_dict(
        self, operating_range_rpm: Sequence[float] | None = None
    ) -> dict[str, Any]:
        """``{"rows": [{"speed_rpm", "node", "amplitude", "phase_deg"}], "bearings":
        [{"speed_rpm", "bearing", "force", "current"}], "peaks": [...]}``."""
        return {
            "unbalances": [
                {"node": u.node, "amount": u.amount, "phase_deg": u.phase_deg}
                for u in self.unbalances
            ],
            "rows": [
                {
                    "speed_rpm": float(v),
                    "node": node,
                    "amplitude": float(self.amplitude[i, k]),
                    "phase_deg": float(self.phase_deg[i, k]),
                }
                for i, v in enumerate(self.speeds_rpm)
                for k, node in enumerate(self.nodes)
            ],
            "bearings": [
                {
                    "speed_rpm": float(v),
                    "bearing": b + 1,
                    "force": float(self.force[i, b]),
                    "current": float(self.current[i, b]),
                }
                for i, v in enumerate(self.speeds_rpm)
                for b in range(self.force.shape[1])
            ],
            "peaks": self.peaks(operating_range_rpm),
        }

    def plot(self, path: str | Path | None = None) -> Any:
        return plot_unbalance(self, path)


def _solve(
    system: RotorSystem,
    speeds_rpm: np.ndarray,
    gains: np.ndarray,
    unbalances: Sequence[Unbalance],
    dofs: Sequence[int],
    threads: int = 1,
) -> np.ndarray:
    return np.asarray(
        _core.unbalance_response(
            system._core, speeds_rpm * RPM, gains,
            np.array([u.node for u in unbalances], dtype=np.int32),
            np.array([u.complex_amount for u in unbalances], dtype=complex),
            np.array(dofs, dtype=np.int32), threads,
        )
    )  # fmt: skip


def _golden_max(f: Any, a: float, b: float, c: float, fb: float) -> float:
    """Maximizes f on [a, c] from the bracket's best point b (golden section)."""
    g = 0.5 * (3.0 - math.sqrt(5.0))
    x, fx, lo, hi = b, fb, a, c
    for _ in range(200):
        if hi - lo <= 1e-10 * max(abs(x), 1.0):
            break
        right = hi - x > x - lo
        u = x + g * (hi - x) if right else x - g * (x - lo)
        fu = f(u)
        if fu > fx:
            if right:
                lo = x
            else:
                hi = x
            x, fx = u, fu
        elif right:
            hi = u
        else:
            lo = u
    return x


def _half_power(
    f: Any, s: np.ndarray, a: np.ndarray, i: int, speed: float, peak: float
) -> tuple[float, float] | None:
    """Speeds N1 < speed < N2 where f = peak / sqrt 2, by bisection between grid
    points; None if either is outside the speed range or a higher peak comes first
    (the peak is not resolved)."""
    level = peak / math.sqrt(2.0)
    ends = []
    for step, stop in ((-1, -1), (1, len(s))):
        j = i
        while j + step != stop and a[j + step] > level:
            j += step
            if a[j] > peak:  # another, higher peak before the half-power level
                return None
        if j + step == stop:
            return None
        x0, x1 = (s[j + step], speed if j == i else s[j])
        for _ in range(100):  # f(x0) <= level < f(x1)
            m = 0.5 * (x0 + x1)
            if f(m) > level:
                x1 = m
            else:
                x0 = m
            if abs(x1 - x0) <= 1e-9 * max(abs(m), 1.0):
                break
        ends.append(float(0.5 * (x0 + x1)))
    return (ends[0], ends[1])


def unbalance_response(
    system: RotorSystem,
    speeds_rpm: Sequence[float] | np.ndarray,
    unbalances: Unbalance | Sequence[Unbalance],
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    ki: Gains | None = None,
    nodes: Sequence[int] | None = None,
    threads: int = 0,
) -> UnbalanceResponse:
    """Steady-state response to ``unbalances`` at every speed [rpm].

    Parameters
    ----------
    system : RotorSystem
    speeds_rpm : sequence
        Rotor speeds [rpm] (the response lists them sorted, without repeats).
    unbalances : Unbalance or list of Unbalance
    kp, kd : sequences, optional
        Gains per bearing (default: the model's).
    nodes : sequence of int, optional
        Model nodes where the orbits are wanted (default: the bearings' nodes).
    threads : int
        C++ threads over the speeds (0: all cores).

    Raises
    ------
    UnstableSystemError
        If the closed loop is unstable at a speed (no steady state exists).
    """
    speeds = np.unique(check_speeds(speeds_rpm))  # ascending: peaks are by neighbours
    items = [unbalances] if isinstance(unbalances, Unbalance) else list(unbalances)
    if not items or not all(isinstance(u, Unbalance) for u in items):
        raise ValueError("unbalances must be an Unbalance or a non-empty list of them")
    items = [u.checked(system.n_nodes) for u in items]
    g = system.gains(kp, kd, ki)
    bearing_nodes = [int(d) // 2 for d in system.bearing_dofs] or sorted(
        {p.node for p in system.model.passive_bearings}
    )  # a rotor on passive supports alone: at those
    at = bearing_nodes if nodes is None else list(nodes)
    for node in at:
        if (
            isinstance(node, bool)
            or not isinstance(node, (int, np.integer))
            or not (0 <= node < system.n_nodes)
        ):
            raise ValueError(
                f"nodes must be integers in [0, {system.n_nodes - 1}], got {node!r}"
            )
    nb = system.n_bearings
    sensors = [int(d) for d in system._core.sensor_dofs]
    dofs = [2 * int(n) for n in at] + [int(d) for d in system.bearing_dofs] + sensors
    U = _solve(system, speeds, g, items, dofs, check_threads(threads))
    Ua = U[:, len(at) : len(at) + nb].copy()  # at the actuators (the bearings)
    Us = U[:, len(at) + nb :].copy()  # at the sensors (the same nodes unless beside)
    W = speeds * RPM
    force = np.empty((speeds.size, nb))
    current = np.empty((speeds.size, nb))
    for b, bearing in enumerate(system.model.bearings):
        if bearing.pedestal is not None:  # the bearing acts on p - q = rho p
            rho = np.array([system._core.pedestal_factor(b, g, 1j * w) for w in W])
            Ua[:, b] = Ua[:, b] * rho
            Us[:, b] = Us[:, b] * rho
        if system.rational:  # C_b(j Omega) of the bearing's controller
            control = (
                np.array([system._core.controller_transfer(b, g, 1j * w)[0] for w in W])
                / bearing.kappa
            )
        else:
            control = g[b] + 1j * W * g[nb + b]  # kp + j Omega kd
        force[:, b] = np.abs(
            bearing.position_stiffness * Ua[:, b] + bearing.kappa * control * Us[:, b]
        )
        current[:, b] = (
            bearing.sensor_gain * bearing.amplifier_gain * np.abs(control * Us[:, b])
        )
    return UnbalanceResponse(
        speeds, g, items, [int(n) for n in at], U[:, : len(at)], force, current, system
    )
