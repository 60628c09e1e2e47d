"""Eigenpair sensitivities w.r.t. the PD gains (eq. 2-16 to 2-23) and continuation."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ambopt import _core
from ambopt.modal import Modes

if TYPE_CHECKING:
    from ambopt.system import RotorSystem

__all__ = ["EigenSensitivities", "gain_names"]

RPM = math.pi / 30.0  # rad/s per rpm


def gain_names(n_bearings: int) -> list[str]:
    """['kp1', 'kp2', 'kd1', 'kd2'] for two bearings."""
    return [f"kp{i + 1}" for i in range(n_bearings)] + [
        f"kd{i + 1}" for i in range(n_bearings)
    ]


@dataclass(frozen=True)
class EigenSensitivities:
    """First derivatives of retained eigenpairs w.r.t. the gains and the speed.

    Attributes
    ----------
    modes : Modes
        The eigenpairs at the nominal point.
    dlambda : ndarray of complex, shape (n_modes, n_gains)
        d lambda / d k_m [rad/s per unit gain], gains [kp1, kp2, kd1, kd2] (kd in s).
    dlambda_dspeed : ndarray of complex, shape (n_modes,)
        d lambda / d speed [rad/s per rpm].
    dvectors : ndarray of complex, shape (n_dof, n_modes, n_gains)
        d u / d k_m.
    """

    modes: Modes
    dlambda: np.ndarray
    dlambda_dspeed: np.ndarray
    dvectors: np.ndarray

    @classmethod
    def compute(cls, system: RotorSystem, modes: Modes) -> EigenSensitivities:
        if modes.vectors is None:
            raise ValueError("modes must carry eigenvectors (use RotorSystem.modes)")
        dlam, du = _core.eigenpair_sensitivities(
            system._core,
            modes.speed_rpm * RPM,
            modes.gains,
            modes.eigenvalues,
            modes.vectors,
            True,
        )
        dlam = np.asarray(dlam)
        ng = len(modes.gains)
        dvec = (
            np.stack([d[:, :ng] for d in du], axis=1)
            if du
            else np.zeros((system.n_dof, 0, ng), complex)
        )
        return cls(modes, dlam[:, :ng], dlam[:, ng] * RPM, dvec)

    @property
    def labels(self) -> list[str]:
        return self.modes.labels

    def predict(
        self,
        kp: Sequence[float] | np.ndarray,
        kd: Sequence[float] | np.ndarray,
        speed_rpm: float | None = None,
    ) -> np.ndarray:
        """First-order eigenvalues at other gains (eq. 2-19, with the increments
        Delta k_m that the paper's typo writes as k_m) and, optionally, speed."""
        g = np.concatenate([np.asarray(kp, float), np.asarray(kd, float)])
        if g.shape != self.modes.gains.shape:
            raise ValueError(
                f"kp and kd must have {len(self.modes.gains) // 2} entries each"
            )
        lam = self.modes.eigenvalues + self.dlambda @ (g - self.modes.gains)
        if speed_rpm is not None:
            lam = lam + self.dlambda_dspeed * (float(speed_rpm) - self.modes.speed_rpm)
        return lam

    def to_dict(self) -> dict[str, Any]:
        """``{"speed_rpm", "kp", "kd", "sensitivities": [{"label", "lambda",
        "dlambda": {"kp1": [re, im], ...}}]}`` (lambda in rad/s)."""
        names = gain_names(len(self.modes.gains) // 2)
        nb = len(names) // 2
        return {
            "speed_rpm": self.modes.speed_rpm,
            "kp": [float(x) for x in self.modes.gains[:nb]],
            "kd": [float(x) for x in self.modes.gains[nb:]],
            "sensitivities": [
                {
                    "label": lab,
                    "lambda": [float(lam.real), float(lam.imag)],
                    "dlambda": {
                        n: [float(d.real), float(d.imag)] for n, d in zip(names, row)
                    },
                    "dlambda_dspeed": [float(ds.real), float(ds.imag)],
                }
                for lab, lam, row, ds in zip(
                    self.labels,
                    self.modes.eigenvalues,
                    self.dlambda,
                    self.dlambda_dspeed,
                )
            ],
        }

    def table(self) -> str:
        names = gain_names(len(self.modes.gains) // 2)
        head = f"{'mode':>5} {'lambda [rad/s]':>24} " + " ".join(
            f"{'dlambda/d' + n:>24}" for n in names
        )
        rows = [
            f"eigenvalue sensitivities at {self.modes.speed_rpm:g} rpm (eq. 2-23)",
            head,
        ]
        for lab, lam, row in zip(self.labels, self.modes.eigenvalues, self.dlambda):
            rows.append(
                f"{lab:>5} {_c(lam):>24} " + " ".join(f"{_c(d):>24}" for d in row)
            )
        return "\n".join(rows)


def _c(z: complex) -> str:
    return f"{z.real:.5g}{z.imag:+.5g}j"


def continue_modes(
    system: RotorSystem, modes: Modes, speed_rpm: float, gains: np.ndarray
) -> tuple[Modes, dict[str, Any]]:
    """Continue retained eigenpairs to a new speed and gains (see RotorSystem)."""
    if modes.vectors is None:
        raise ValueError("modes must carry eigenvectors (use RotorSystem.modes)")
    values, vectors, status, steps = _core.continue_modes(
        system._core,
        modes.speed_rpm * RPM,
        modes.gains,
        modes.eigenvalues,
        modes.vectors,
        speed_rpm * RPM,
        gains,
    )
    values, vectors, status = (
        np.asarray(values),
        np.asarray(vectors),
        np.asarray(status),
    )
    failed = np.nonzero(status != 0)[0]
    if failed.size:
        # Fall back to a full solve; take for each failed mode the eigenpair nearest
        # to its first-order prediction that no continued mode already holds.
        full = system.modes(
            speed_rpm, gains[: len(gains) // 2], gains[len(gains) // 2 :]
        )
        pred = EigenSensitivities.compute(system, modes).predict(
            gains[: len(gains) // 2], gains[len(gains) // 2 :], speed_rpm
        )
        taken = {
            int(np.argmin(np.abs(full.eigenvalues - v)))
            for k, v in enumerate(values)
            if status[k] == 0
        }
        assert full.vectors is not None
        for k in failed:
            order = np.argsort(np.abs(full.eigenvalues - pred[k]))
            j = next(int(i) for i in order if int(i) not in taken)
            taken.add(j)
            values[k] = full.eigenvalues[j]
            vectors[:, k] = full.vectors[:, j]
    whirl, number, order_ = _core.label_modes(values)
    order = np.asarray(order_)
    out = Modes(
        float(speed_rpm),
        gains,
        values[order],
        vectors[:, order],
        np.asarray(whirl)[order],
        np.asarray(number)[order],
    )
    info = {
        "fallbacks": int(failed.size),
        "substeps": int(np.asarray(steps).max() if len(steps) else 0),
    }
    return out, info


@dataclass(frozen=True)
class GainScan:
    """One eigenvalue vs one gain: exact re-solves against the first order (Fig. 4).

    Attributes
    ----------
    label, gain : str
        Mode label (e.g. '1B') and gain name (e.g. 'kp1').
    values : ndarray
        The scanned gain values.
    exact, first_order : ndarray of complex
        lambda [rad/s] from a full solve at each value, and from eq. 2-19.
    """

    label: str
    gain: str
    speed_rpm: float
    nominal: float
    values: np.ndarray
    exact: np.ndarray
    first_order: np.ndarray

    @property
    def relative_error(self) -> np.ndarray:
        """|lambda_first_order - lambda_exact| / |lambda_exact|."""
        return np.abs(self.first_order - self.exact) / np.abs(self.exact)

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "gain": self.gain,
            "speed_rpm": self.speed_rpm,
            "nominal": self.nominal,
            "values": self.values.tolist(),
            "exact": [[z.real, z.imag] for z in self.exact],
            "first_order": [[z.real, z.imag] for z in self.first_order],
            "max_relative_error": float(self.relative_error.max()),
        }

    def plot(self, path: Any = None, ax: Any = None) -> Any:
        from ambopt.plot import plot_gain_scan

        return plot_gain_scan(self, path=path, ax=ax)


def gain_scan(
    system: RotorSystem,
    speed_rpm: float,
    gains: np.ndarray,
    label: str,
    gain: str,
    values: np.ndarray,
) -> GainScan:
    """Scan one gain (name checked by :meth:`RotorSystem.gain_scan`)."""
    m = gain_names(system.n_bearings).index(gain)
    nominal = system.modes(
        speed_rpm, gains[: system.n_bearings], gains[system.n_bearings :]
    )
    k = nominal.index(label)
    sens = EigenSensitivities.compute(system, nominal.retained(n_modes=k + 1))
    nb = system.n_bearings
    vals = np.asarray(values, float)
    first = np.array(
        [sens.predict(g[:nb], g[nb:])[k] for g in (_with(gains, m, v) for v in vals)]
    )
    # "Exact": the same branch followed by continuation (Newton-corrected steps) out
    # from the nominal gain in both directions; picking the mode by label at every
    # value could switch branch where modes swap order.
    exact = np.empty(len(vals), complex)
    start = nominal.retained(n_modes=k + 1)
    for direction in (1, -1):
        order = np.argsort(vals)
        order = (
            order[vals[order] >= gains[m]]
            if direction > 0
            else order[vals[order] < gains[m]][::-1]
        )
        modes = start
        for i in order:
            g = _with(gains, m, vals[i])
            modes = cast(Modes, system.continue_modes(modes, speed_rpm, g[:nb], g[nb:]))
            j = int(np.argmin(np.abs(modes.eigenvalues - first[i])))
            exact[i] = modes.eigenvalues[j]
    return GainScan(label, gain, float(speed_rpm), float(gains[m]), vals, exact, first)


def _with(gains: np.ndarray, m: int, value: float) -> np.ndarray:
    g = gains.copy()
    g[m] = value
    return g
