"""Modes of the rotor-bearing system: eigenvalues, eigenvectors, B/F labels."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import RPM, check_count, check_speed, gain_dict

# The full (all-modes) eigen-solve is dense, limited to this many DOF (the core's
# kMaxDenseDof, modal.hpp); subsets of modes come from the Krylov path at any size.
MAX_DENSE_DOF = int(_core.MAX_DENSE_DOF)

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["Modes", "mode_labels", "rotor_modes", "take_nearest"]

_WHIRL = {-1: "B", 1: "F", 0: "R", 2: "C"}


def _count(n: Any, total: int) -> int:
    """At most ``total`` of the ``n`` modes asked for (an integer >= 1)."""
    return min(check_count("n_modes", n), total)


def damped_frequency_hz(values: np.ndarray) -> np.ndarray:
    """|Im lambda| / 2 pi [Hz] of eigenvalues lambda [rad/s]."""
    return np.abs(np.asarray(values).imag) / (2 * math.pi)


def damping_ratio(values: np.ndarray) -> np.ndarray:
    """-Re lambda / |lambda| (0 for lambda = 0; negative: unstable)."""
    values = np.asarray(values)
    mod = np.abs(values)
    return np.divide(-values.real, mod, out=np.zeros_like(mod), where=mod > 0)


def mode_labels(whirl: np.ndarray, number: np.ndarray) -> list[str]:
    """Labels such as '1B', '1F' from whirl codes (-1 B, +1 F, 0 R, 2 C) and
    numbers."""
    return [f"{int(n)}{_WHIRL[int(w)]}" for w, n in zip(whirl, number)]


@dataclass(frozen=True)
class Modes:
    """Modes at one speed and set of gains, in label order 1B, 1F, 2B, 2F, ...

    Backward modes (B) have Im lambda < 0 and forward modes (F) Im lambda > 0; each
    set is numbered by |Im lambda|. Non-oscillating modes (|Im lambda| <= 0.02
    |Re lambda|, e.g. overdamped) are labelled 1R, 2R, ... and listed after them.
    A controlled model (:mod:`ambopt.controllers`) also has controller modes,
    those in which the controller states participate more than the rotor (an
    integrator's, an amplifier's, a filter's): 1C, 2C, ... by |lambda|, listed last.
    Eigenvectors are then normalized by u^T T'(lambda) u = 1, T(lambda) = lambda^2 M
    + lambda D + K + diag(kappa C(lambda)) at the bearings.

    Attributes
    ----------
    speed_rpm : float
        Rotor speed [rpm].
    gains : ndarray
        [kp_1 .. kp_nb, kd_1 .. kd_nb].
    eigenvalues : ndarray of complex
        lambda [rad/s].
    vectors : ndarray of complex or None
        Column k is mode k's eigenvector u (DOF 2i: p [m], 2i+1: slope),
        normalized by u^T (2 lambda M + D) u = 1 (eq. 2-13). None when only
        eigenvalues were computed.
    whirl : ndarray of int
        -1 backward, +1 forward, 0 non-oscillating, 2 controller mode (C).
    number : ndarray of int
        Mode number within its set.
    n_bearings : int
        Bearings of the model (the gain vector has 2 or 3 entries per bearing).
    """

    speed_rpm: float
    gains: np.ndarray
    eigenvalues: np.ndarray
    vectors: np.ndarray | None
    whirl: np.ndarray
    number: np.ndarray
    n_bearings: int = -1  # -1: two gains per bearing (len(gains) // 2)
    # left eigenvectors (w^T T' u = 1) with a sensor beside its actuator; None: = u
    left: np.ndarray | None = None

    def to_pandas(self) -> Any:
        """One row per mode: label, lambda, frequencies [Hz], damping, log decrement.

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.modes_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def gain_dict(self) -> dict[str, list[float]]:
        """The gains as ``{"kp": [...], "kd": [...]}`` (and ``"ki"``)."""
        nb = len(self.gains) // 2 if self.n_bearings < 0 else self.n_bearings
        return gain_dict(self.gains, nb)

    def __len__(self) -> int:
        return len(self.eigenvalues)

    @property
    def labels(self) -> list[str]:
        return mode_labels(self.whirl, self.number)

    @property
    def natural_frequency_hz(self) -> np.ndarray:
        """Undamped natural frequency |lambda| / 2 pi [Hz]."""
        return np.abs(self.eigenvalues) / (2 * math.pi)

    @property
    def frequency_hz(self) -> np.ndarray:
        """Damped natural frequency |Im lambda| / 2 pi [Hz]."""
        return damped_frequency_hz(self.eigenvalues)

    @property
    def damping_ratio(self) -> np.ndarray:
        """Damping ratio -Re lambda / |lambda| (negative: unstable mode)."""
        return damping_ratio(self.eigenvalues)

    @property
    def is_stable(self) -> bool:
        """True if every eigenvalue has Re lambda < 0."""
        return bool(np.all(self.eigenvalues.real < 0))

    def index(self, label: str) -> int:
        """Position of the mode with this label (e.g. '1F')."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise KeyError(
                f"no mode labelled {label!r}; modes are "
                f"{', '.join(self.labels[:6])}, ..."
            ) from None

    def select(self, indices: Any) -> Modes:
        """The modes at these positions (in the given order)."""
        idx = np.atleast_1d(np.asarray(indices, dtype=int))
        return Modes(
            self.speed_rpm, self.gains, self.eigenvalues[idx],
            None if self.vectors is None else self.vectors[:, idx],
            self.whirl[idx], self.number[idx], self.n_bearings,
            None if self.left is None else self.left[:, idx],
        )  # fmt: skip

    def retained(
        self, n_modes: int | None = None, cutoff_hz: float | None = None
    ) -> Modes:
        """The modes kept in a reduced model (paper eq. 2-5).

        Parameters
        ----------
        n_modes : int, optional
            Keep the lowest ``n_modes``: those of smallest |lambda| (undamped
            natural frequency), ties in label order, listed in label order. For the
            flywheel 10 keeps 1B .. 5F, as the paper does; unlike "the first 10
            labels" the set does not jump when a heavily damped rigid-body pair
            becomes two real (R) modes, which label order lists last.
        cutoff_hz : float, optional
            Keep every mode whose damped frequency |Im lambda| / 2 pi is at most
            this 'cutting frequency' [Hz] (non-oscillating modes by |lambda| / 2 pi).
        """
        if (n_modes is None) == (cutoff_hz is None):
            raise ValueError("give exactly one of n_modes and cutoff_hz")
        if n_modes is not None:
            count = check_count("n_modes", n_modes, len(self))
            # stable: equal moduli (B and F at rest) keep their label order
            keep = np.sort(np.argsort(np.abs(self.eigenvalues), kind="stable")[:count])
        else:
            cut = float(cutoff_hz)  # type: ignore[arg-type]
            if not (math.isfinite(cut) and cut > 0):
                raise ValueError(
                    f"cutoff_hz must be finite and > 0 [Hz], got {cutoff_hz!r}"
                )
            f = np.where(self.whirl == 0, self.natural_frequency_hz, self.frequency_hz)
            keep = np.nonzero(f <= cut)[0]
            if keep.size == 0:
                raise ValueError(
                    f"no mode has a frequency below cutoff_hz = {cut} Hz "
                    f"(the lowest is {f.min():.4g} Hz)"
                )
        return self.select(keep)

    def to_dict(self, n_modes: int | None = None) -> dict[str, Any]:
        """JSON-ready data: ``{"speed_rpm", "gains", "modes": [...]}``.

        Each mode is ``{"label", "whirl", "real", "imag", "frequency_hz",
        "damping_ratio"}``, lambda in rad/s, frequency the damped one.
        """
        n = len(self) if n_modes is None else _count(n_modes, len(self))
        return {
            "speed_rpm": self.speed_rpm,
            **self.gain_dict,
            "modes": [
                {
                    "label": lab,
                    "whirl": _WHIRL[int(w)],
                    "real": float(lam.real),
                    "imag": float(lam.imag),
                    "frequency_hz": float(f),
                    "damping_ratio": float(z),
                }
                for lab, w, lam, f, z in list(
                    zip(
                        self.labels,
                        self.whirl,
                        self.eigenvalues,
                        self.frequency_hz,
                        self.damping_ratio,
                    )
                )[:n]
            ],
        }

    def table(self, n_modes: int | None = 10) -> str:
        """A readable table of the lowest ``n_modes`` modes (all with None)."""
        n = len(self) if n_modes is None else _count(n_modes, len(self))
        head = (
            f"{'mode':>5} {'Re lambda':>13} {'Im lambda':>13} {'f_d [Hz]':>10} "
            f"{'f_n [Hz]':>10} {'zeta':>9}"
        )
        rows = [f"modes at {self.speed_rpm:g} rpm", head, "-" * len(head)]
        for k in range(n):
            lam = self.eigenvalues[k]
            rows.append(
                f"{self.labels[k]:>5} {lam.real:13.5g} {lam.imag:13.5g} "
                f"{self.frequency_hz[k]:10.4g} "
                f"{self.natural_frequency_hz[k]:10.4g} "
                f"{self.damping_ratio[k]:9.4f}"
            )
        return "\n".join(rows)

    def __repr__(self) -> str:
        return (
            f"Modes(speed_rpm={self.speed_rpm:g}, n={len(self)}, "
            f"labels={self.labels[:4]}...)"
        )


def rotor_modes(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    n_modes: int | None = None,
    vectors: bool = True,
    *,
    ki: Gains | None = None,
    corners: Mapping[str, float] | None = None,
) -> Modes:
    """The modes of ``system`` at a speed [rpm] and gains, in label order (see
    :meth:`RotorSystem.modes`); without ``vectors`` only the eigenvalues, of all
    modes. ``corners``: free controller corners [Hz] by name (default: the
    model's)."""
    speed = check_speed(speed_rpm)
    g = system.gains(kp, kd, ki, corners)
    # (a controlled model has more modes than 2 n_dof: all its closed loop has at g)
    count = (
        -1
        if n_modes is None
        else check_count("n_modes", n_modes, int(system._core.n_modes(g)))
    )
    s = _core.rotor_modes(system._core, speed * RPM, g, vectors, count)
    # copies: the caller may change them (the core's arrays are read-only views)
    return Modes(
        speed, g, np.array(s.values), np.array(s.vectors) if vectors else None,
        np.array(s.whirl), np.array(s.number), system.n_bearings,
        np.array(s.left) if vectors and np.asarray(s.left).size else None,
    )  # fmt: skip


def label(
    system: RotorSystem,
    speed_rpm: float,
    gains: np.ndarray,
    values: np.ndarray,
    vectors: np.ndarray,
    left: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(whirl, number, order) of eigenpairs, controller modes told by their
    vectors (a controlled model; ``left``: the left vectors of a model with a
    sensor beside its actuator), as the core's full solve labels them."""
    mask: list[bool] = []
    if system.rational:
        mask = _core.controller_modes(
            system._core, speed_rpm * RPM, gains, values, vectors,
            np.zeros((0, 0), complex) if left is None else left,
        )  # fmt: skip
    whirl, number, order = _core.label_modes(values, mask)
    return np.asarray(whirl), np.asarray(number), np.asarray(order)


def take_nearest(
    full: Modes,
    values: np.ndarray,
    vectors: np.ndarray,
    ok: np.ndarray,
    predicted: np.ndarray,
) -> None:
    """The fallback of a continuation: each mode whose continuation failed
    (``ok[k]`` False) takes, in place, the eigenpair of the full solve ``full``
    nearest to its prediction ``predicted[k]`` that no other mode holds (the
    continued modes hold the eigenpairs nearest to their values)."""
    assert full.vectors is not None
    taken: set[int] = set()

    def nearest_free(target: complex) -> int:
        # (the nearest of all when the full solve has no eigenpair left)
        order = [int(i) for i in np.argsort(np.abs(full.eigenvalues - target))]
        return next((i for i in order if i not in taken), order[0])

    for k in np.nonzero(ok)[0]:  # each its own (a double zero holds both zeros)
        taken.add(nearest_free(values[k]))
    for k in np.nonzero(~np.asarray(ok, bool))[0]:
        j = nearest_free(predicted[k])
        taken.add(j)
        values[k] = full.eigenvalues[j]
        vectors[:, k] = full.vectors[:, j]
