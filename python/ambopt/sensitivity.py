"""Eigenpair sensitivities w.r.t. the PD gains (eq. 2-16 to 2-23) and continuation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core
from ambopt.checks import (
    RPM,
    check_choice,
    check_has_bearings,
    check_speed,
    gain_labels,
    gain_parts,
)
from ambopt.modal import Modes, label, rotor_modes, take_nearest
from ambopt.plot import plot_gain_scan

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = [
    "EigenSensitivities",
    "GainScan",
    "continue_modes",
    "gain_scan",
    "sensitivities",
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
    names : tuple of str
        The gain vector's names (the columns of dlambda; a free controller corner
        is per Hz).
    """

    modes: Modes
    dlambda: np.ndarray
    dlambda_dspeed: np.ndarray
    dvectors: np.ndarray
    names: tuple[str, ...] = ()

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
        names = tuple(system.gain_names)
        return cls(modes, dlam[:, :ng], dlam[:, ng] * RPM, dvec, names)

    @property
    def labels(self) -> list[str]:
        return self.modes.labels

    def predict(
        self,
        kp: Sequence[float] | np.ndarray,
        kd: Sequence[float] | np.ndarray,
        speed_rpm: float | None = None,
        *,
        ki: Sequence[float] | np.ndarray | None = None,
    ) -> np.ndarray:
        """First-order eigenvalues at other gains (eq. 2-19, with the increments
        Delta k_m that the paper's typo writes as k_m) and, optionally, speed.
        ``ki`` (a controlled model) defaults to the modes' own."""
        parts = [np.asarray(kp, float), np.asarray(kd, float)]
        n = len(self.modes.gains)
        nb = parts[0].size
        if n != 2 * nb:  # a controlled model: kp, kd, ki (then its free corners)
            tail = self.modes.gains[2 * nb :]
            if ki is not None:  # the corners stay the modes' own
                tail = np.concatenate([np.asarray(ki, float).ravel(), tail[nb:]])
            parts.append(tail)
        g = np.concatenate(parts)
        if g.shape != self.modes.gains.shape:
            names = ", ".join(sorted({x[:2] for x in self.gain_names[: 3 * nb]}))
            raise ValueError(f"{names} must have one entry per bearing each")
        lam = self.modes.eigenvalues + self.dlambda @ (g - self.modes.gains)
        if speed_rpm is not None:
            lam = lam + self.dlambda_dspeed * (float(speed_rpm) - self.modes.speed_rpm)
        return lam

    def to_dict(self) -> dict[str, Any]:
        """``{"speed_rpm", "kp", "kd", "sensitivities": [{"label", "lambda",
        "dlambda": {"kp1": [re, im], ...}}]}`` (lambda in rad/s)."""
        names = self.gain_names
        return {
            "speed_rpm": self.modes.speed_rpm,
            **self.modes.gain_dict,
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

    @property
    def gain_names(self) -> list[str]:
        """kp1, kp2, kd1, kd2 (ki1, ki2, free corners): the columns of dlambda."""
        if self.names:
            return list(self.names)
        nb = (
            len(self.modes.gains) // 2
            if self.modes.n_bearings < 0
            else self.modes.n_bearings
        )
        return gain_labels(nb, len(self.modes.gains))

    def table(self) -> str:
        names = self.gain_names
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


def sensitivities(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    n_modes: int = 10,
    *,
    ki: Gains | None = None,
) -> EigenSensitivities:
    """d lambda / d k and d u / d k of the lowest ``n_modes`` modes (eq. 2-23)."""
    # (the lowest n_modes only: a Krylov solve, so it scales to any model size)
    modes = rotor_modes(system, speed_rpm, kp, kd, n_modes, ki=ki)
    return EigenSensitivities.compute(system, modes)


def continue_modes(
    system: RotorSystem,
    modes: Modes,
    speed_rpm: float | None = None,
    kp: Gains | None = None,
    kd: Gains | None = None,
    info: bool = False,
    *,
    ki: Gains | None = None,
) -> Modes | tuple[Modes, dict[str, Any]]:
    """Continue eigenpairs to a new speed [rpm] and gains (see
    :meth:`RotorSystem.continue_modes`); arguments left out keep those of
    ``modes``."""
    if modes.vectors is None:
        raise ValueError("modes must carry eigenvectors (use RotorSystem.modes)")
    nb = system.n_bearings
    speed = modes.speed_rpm if speed_rpm is None else check_speed(speed_rpm)
    kp0, kd0, ki0 = gain_parts(modes.gains, nb)
    gains = system.gains(
        kp0 if kp is None else kp,
        kd0 if kd is None else kd,
        ki0 if ki is None else ki,
        system.split(modes.gains).get("corners"),  # the free corners: the modes'
    )
    c = _core.continue_modes(
        system._core,
        modes.speed_rpm * RPM,
        modes.gains,
        modes.eigenvalues,
        modes.vectors,
        speed * RPM,
        gains,
    )
    values, vectors, ok = np.array(c.values), np.array(c.vectors), np.asarray(c.ok)
    left = np.array(c.left) if np.asarray(c.left).size else None
    if not ok.all():
        # Fall back to a full solve for the modes whose continuation failed.
        kp1, kd1, ki1 = gain_parts(gains, nb)
        full = rotor_modes(
            system, speed, kp1, kd1, ki=ki1, corners=system.split(gains).get("corners")
        )
        predicted = EigenSensitivities.compute(system, modes).predict(
            kp1, kd1, speed, ki=ki1
        )
        take_nearest(full, values, vectors, ok, predicted)
        if left is not None:  # the fallbacks' left vectors: a fresh correction
            fresh = _core.correct_modes(
                system._core, speed * RPM, gains, values, vectors, False
            )
            values, vectors = np.array(fresh.values), np.array(fresh.vectors)
            left = np.array(fresh.left)
    whirl, number, order = label(system, speed, gains, values, vectors, left)
    out = Modes(
        float(speed),
        gains,
        values[order],
        vectors[:, order],
        whirl[order],
        number[order],
        nb,
        None if left is None else left[:, order],
    )
    if not info:
        return out
    steps = np.asarray(c.steps)
    stats = {
        "fallbacks": int(np.count_nonzero(~ok)),
        "substeps": int(steps.max() if len(steps) else 0),
    }
    return out, stats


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
        return plot_gain_scan(self, path=path, ax=ax)


def gain_scan(
    system: RotorSystem,
    label: str = "1B",
    gain: str = "kp1",
    values: Sequence[float] | np.ndarray | None = None,
    speed_rpm: float = 5000.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    ki: Gains | None = None,
) -> GainScan:
    """Eigenvalue ``label`` vs one gain, exact and first order (paper Fig. 4; see
    :meth:`RotorSystem.gain_scan`)."""
    check_has_bearings(system.n_bearings, "gain_scan")
    gains = system.gains(kp, kd, ki)
    names = system.gain_names[: system.n_gains - len(system.corner_names)]
    if gain in system.corner_names:
        raise ValueError(
            f"gain_scan over a free corner ({gain}) is not supported: the first-order "
            "prediction and the continuation here vary kp, kd and ki only; scan "
            "model.with_corners(...) models, or use EigenSensitivities.dlambda"
        )
    m = names.index(check_choice("gain", gain, names))
    speed = check_speed(speed_rpm)
    if values is None:
        values = gains[m] * np.linspace(0.5, 1.5, 41)
    vals = np.asarray(values, dtype=float).reshape(-1)
    if vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ValueError("values must be a non-empty list of finite gains")
    nb = system.n_bearings
    kp0, kd0, ki0 = gain_parts(gains, nb)
    nominal = rotor_modes(system, speed, kp0, kd0, ki=ki0)
    # the labelled mode alone (not the k + 1 smallest |lambda|: a controlled model's
    # slow C modes come first by |lambda| but last by label)
    start = nominal.select([nominal.index(label)])
    sens = EigenSensitivities.compute(system, start)
    first = np.array(
        [
            sens.predict(*gain_parts(g, nb)[:2], ki=gain_parts(g, nb)[2])[0]
            for g in (_with(gains, m, v) for v in vals)
        ]
    )
    # "Exact": the same branch followed by continuation (Newton-corrected steps) out
    # from the nominal gain in both directions; picking the mode by label at every
    # value could switch branch where modes swap order.
    exact = np.empty(len(vals), complex)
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
            kp1, kd1, ki1 = gain_parts(g, nb)
            modes = continue_modes(system, modes, speed, kp1, kd1, ki=ki1)  # type: ignore[assignment]
            j = int(np.argmin(np.abs(modes.eigenvalues - first[i])))
            exact[i] = modes.eigenvalues[j]
    return GainScan(label, gain, speed, float(gains[m]), vals, exact, first)


def _with(gains: np.ndarray, m: int, value: float) -> np.ndarray:
    g = gains.copy()
    g[m] = value
    return g
