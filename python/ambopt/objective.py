"""The quadratic performance index J of PD control and its exact gradient.

J = tr(P Z0) with A_R^* P + P A_R + Q = 0 on the reduced modal model at the
current gains (paper eq. 3-1 to 3-5); its gradient follows eq. 3-7 to 3-9 through
the eigenpair sensitivities (eq. 2-23). Both are evaluated by the compiled core
(``cpp/src/objective.cpp``) in one call; this module holds the weights, the
conventions and the bookkeeping that carries the retained eigenpairs from one
evaluation to the next.

Conventions (the paper is ambiguous; these are the defaults):

- ``control="kappa"``: the control force u = kappa (kp p_b + kd p_b') of eq. 3-1
  [N], kappa = k_i k_s k_c. ``control="printed"``: u = kp p_b + kd p_b' as
  printed in eq. 3-3 (which drops the kappa of 3-1).
- ``z0="impulse"``: Z0 = B_R B_R^*, unit impulse forces [N s] at every bearing
  (it depends on the gains through the eigenvectors: the dZ0/dk term of eq. 3-7).
  ``z0="identity"``: Z0 = I.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core
from ambopt.modal import check_count, mode_labels
from ambopt.model import read_table

if TYPE_CHECKING:
    from ambopt.modal import Modes
    from ambopt.system import Gains, RotorSystem

__all__ = [
    "CONTROL_CONVENTIONS",
    "Z0_CONVENTIONS",
    "Evaluation",
    "PerformanceIndex",
    "Weights",
]

RPM = math.pi / 30.0  # rad/s per rpm
CONTROL_CONVENTIONS = ("kappa", "printed")
Z0_CONVENTIONS = ("impulse", "identity")


def _weight_matrix(name: str, value: Any, nb: int | None) -> np.ndarray:
    """A weight given as its diagonal (list) or as a full matrix (nested list)."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a list of numbers (the diagonal) or a square matrix, "
            f"got {value!r}"
        ) from None
    if a.ndim == 1:
        a = np.diag(a)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ValueError(f"{name} must be square, got shape {a.shape}")
    if nb is not None and a.shape[0] != nb:
        raise ValueError(
            f"{name} must be {nb} x {nb} (one row per bearing), got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    if not np.allclose(a, a.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"{name} must be symmetric, got {a.tolist()}")
    return a


@dataclass(frozen=True)
class Weights:
    """Weights of the performance index (eq. 3-2), one row per bearing.

    Attributes
    ----------
    S1 : ndarray, (nb, nb)
        On the bearing displacements p_b [1/m^2 s per unit J]; symmetric positive
        semi-definite.
    S2 : ndarray, (nb, nb)
        On the bearing velocities p_b'; symmetric positive semi-definite.
    T : ndarray, (nb, nb)
        On the control u; symmetric positive definite.

    Each can be given as its diagonal (a list) or as a full matrix.
    """

    S1: np.ndarray
    S2: np.ndarray
    T: np.ndarray

    def __post_init__(self) -> None:
        s1 = _weight_matrix("S1", self.S1, None)
        nb = s1.shape[0]
        s2 = _weight_matrix("S2", self.S2, nb)
        t = _weight_matrix("T", self.T, nb)
        for name, a in (("S1", s1), ("S2", s2)):
            low = float(np.linalg.eigvalsh(a).min())
            if low < -1e-12 * max(1.0, float(np.abs(a).max())):
                raise ValueError(
                    f"{name} must be positive semi-definite, its smallest eigenvalue "
                    f"is {low:.6g}"
                )
        low = float(np.linalg.eigvalsh(t).min())
        if not low > 0:
            raise ValueError(
                f"T must be positive definite, its smallest eigenvalue is {low:.6g}"
            )
        object.__setattr__(self, "S1", s1)
        object.__setattr__(self, "S2", s2)
        object.__setattr__(self, "T", t)

    @classmethod
    def paper(cls) -> Weights:
        """The weights of the paper's Section 4: S1 = diag(2, 10) x 1e3,
        S2 = diag(10, 50), T = diag(0.2, 1) x 1e-4."""
        return cls(np.diag([2e3, 1e4]), np.diag([10.0, 50.0]), np.diag([0.2e-4, 1e-4]))

    @property
    def n_bearings(self) -> int:
        return int(self.S1.shape[0])

    def scaled(self, s1: float = 1.0, s2: float = 1.0, t: float = 1.0) -> Weights:
        """These weights with S1, S2, T multiplied by factors."""
        return Weights(self.S1 * s1, self.S2 * s2, self.T * t)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Weights:
        """From ``{"S1": ..., "S2": ..., "T": ...}`` (diagonals or matrices)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"weights must be a table with S1, S2, T, got {data!r}")
        missing = {"S1", "S2", "T"} - set(data)
        unknown = set(data) - {"S1", "S2", "T"}
        if missing or unknown:
            raise ValueError(
                "weights need exactly the keys S1, S2, T"
                + (f"; missing {sorted(missing)}" if missing else "")
                + (f"; unknown {sorted(unknown)}" if unknown else "")
            )
        return cls(data["S1"], data["S2"], data["T"])

    @classmethod
    def load(cls, path: str | Path) -> Weights:
        """From a ``.toml`` or ``.json`` file with keys S1, S2, T."""
        return cls.from_dict(read_table(path, "weights"))

    @classmethod
    def load_sets(cls, path: str | Path) -> list[Weights]:
        """Weight sets for a sweep from a file.

        - ``.toml`` / ``.json``: one set (keys S1, S2, T) or ``sets = [{S1, S2, T},
          ...]``.
        - ``.csv``: one set per row; columns ``S1_1 .. S1_nb``, ``S2_1 ..``,
          ``T_1 ..`` hold the diagonals.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".csv":
            import csv

            if not path.is_file():
                raise ValueError(f"weights file '{path}' does not exist")
            with path.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
            if not rows:
                raise ValueError(f"weights file '{path}' has no rows")
            out = []
            for r, row in enumerate(rows, start=2):
                diag: dict[str, list[float]] = {"S1": [], "S2": [], "T": []}
                for name in diag:
                    b = 1
                    while f"{name}_{b}" in row:
                        try:
                            diag[name].append(float(row[f"{name}_{b}"]))
                        except (TypeError, ValueError):
                            raise ValueError(
                                f"weights file '{path}', line {r}: {name}_{b} must "
                                f"be a number, got {row[f'{name}_{b}']!r}"
                            ) from None
                        b += 1
                    if not diag[name]:
                        raise ValueError(
                            f"weights file '{path}' needs columns {name}_1, "
                            f"{name}_2, ... (the diagonal of {name})"
                        )
                out.append(
                    cls(np.diag(diag["S1"]), np.diag(diag["S2"]), np.diag(diag["T"]))
                )
            return out
        if suffix not in (".toml", ".json"):
            raise ValueError(
                f"weights file must end in .toml, .json or .csv, got '{path}'"
            )
        data = read_table(path, "weights")
        if isinstance(data, Mapping) and set(data) == {"sets"}:
            sets = data["sets"]
            if not isinstance(sets, list) or not sets:
                raise ValueError(f"'sets' in '{path}' must be a non-empty list")
            return [cls.from_dict(d) for d in sets]
        return [cls.from_dict(data)]

    def to_dict(self) -> dict[str, Any]:
        def out(a: np.ndarray) -> list[Any]:
            if np.count_nonzero(a - np.diag(np.diag(a))) == 0:
                return [float(x) for x in np.diag(a)]
            return a.tolist()

        return {"S1": out(self.S1), "S2": out(self.S2), "T": out(self.T)}


@dataclass(frozen=True)
class Evaluation:
    """J and its gradient at one set of gains.

    Attributes
    ----------
    gains : ndarray
        [kp_1 .. kp_nb, kd_1 .. kd_nb] (kd in s).
    J : float
        The performance index (eq. 3-4); ``inf`` if a retained mode is unstable.
    gradient : ndarray or None
        dJ/dk in the order of ``gains``; None when J is inf.
    max_real : float
        Largest Re lambda of the retained modes [1/s] (the stability margin is its
        negative); when the full model is unstable, of all its modes.
    reason : str
        Empty for a stable point; otherwise which mode is unstable.
    modes : Modes or None
        The retained modes at these gains, in label order (None when the full
        model is unstable: they are not computed then).
    tracked : _core.TrackedModes or None
        The same eigenpairs with their sensitivities, as the core holds them.
    """

    speed_rpm: float
    gains: np.ndarray
    J: float
    gradient: np.ndarray | None
    max_real: float
    reason: str
    tracked: Any = field(repr=False)

    @property
    def stable(self) -> bool:
        return math.isfinite(self.J)

    @property
    def modes(self) -> Modes | None:
        if self.tracked is None:
            return None
        return _modes_of(self.speed_rpm, self.gains, self.tracked)


class PerformanceIndex:
    """J(k) and dJ/dk at one speed, the retained modes followed from call to call.

    The retained modes (the lowest ``n_modes`` in label order, 10 = 1B .. 5F as in
    the paper) are re-solved at every new set of gains: the eigenpairs of the last
    stable point are continued to the new gains (first-order prediction from their
    sensitivities, Newton correction, eq. 2-19 and 2-23) and only modes whose
    continuation fails fall back to a full eigen-solve. The same eigenpairs give the
    exact gradient.

    An instance is a function of the gain vector x = [kp1, kp2, kd1, kd2]: ``J(x)``
    or :meth:`fun` gives J, :meth:`jac` the gradient, and :meth:`fun_and_jac` both,
    so it can be passed to :func:`scipy.optimize.minimize` directly.

    Parameters
    ----------
    system : RotorSystem
    speed_rpm : float
        Rotor speed [rpm].
    weights : Weights, optional
        Default: :meth:`Weights.paper`.
    n_modes : int
        Number of retained modes.
    control, z0 : str
        Conventions, see the module docstring.
    kp, kd : sequences, optional
        Gains at which the retained modes are first computed (default: the
        model's nominal gains).
    start_modes : _core.TrackedModes, optional
        The retained modes at this speed and the start gains, e.g. continued from
        a neighbouring speed (:func:`ambopt.sweep.sweep`); skips the start's
        eigen-solve.
    batch : callable, optional
        Where the continuation and J of each evaluation are computed, for many
        objectives at once: ``batch(anchor, omega, gains, weights, kappa, impulse)``
        returns one row of ``_core.evaluate_batch``. Sweeps use it to gather the
        evaluations of concurrent optimizations into one call of the core.
    """

    def __init__(
        self,
        system: RotorSystem,
        speed_rpm: float,
        weights: Weights | None = None,
        n_modes: int = 10,
        control: str = "kappa",
        z0: str = "impulse",
        kp: Gains | None = None,
        kd: Gains | None = None,
        *,
        start_modes: Any = None,
        batch: Callable[..., Any] | None = None,
    ) -> None:
        from ambopt.system import _speed

        self.system = system
        self.speed_rpm = _speed(speed_rpm, "speed_rpm")
        self.weights = Weights.paper() if weights is None else weights
        if not isinstance(self.weights, Weights):
            raise ValueError(f"weights must be a Weights, got {weights!r}")
        if self.weights.n_bearings != system.n_bearings:
            raise ValueError(
                f"weights are {self.weights.n_bearings} x {self.weights.n_bearings} "
                f"but the model has {system.n_bearings} bearings"
            )
        if control not in CONTROL_CONVENTIONS:
            raise ValueError(
                f"control must be one of {', '.join(CONTROL_CONVENTIONS)}, "
                f"got {control!r}"
            )
        if z0 not in Z0_CONVENTIONS:
            raise ValueError(
                f"z0 must be one of {', '.join(Z0_CONVENTIONS)}, got {z0!r}"
            )
        self.control = control
        self.z0 = z0
        self.n_modes = check_count("n_modes", n_modes, 2 * system.n_dof)
        self.n_evaluations = 0  # distinct gain vectors evaluated
        self.n_full_solves = 0  # full eigen-solves (the start and fallbacks)
        self._omega = self.speed_rpm * RPM
        start = system.gains(kp, kd)
        if start_modes is None:
            values, vectors, _, _, _ = _core.rotor_modes(
                system._core, self._omega, start, True, self.n_modes
            )
            self.n_full_solves += 1
            # one speed: no speed sensitivities needed
            start_modes = _core.correct_modes(
                system._core, self._omega, start, values, vectors, False
            )
        elif (
            len(start_modes.values) != self.n_modes
            or start_modes.omega != self._omega
            or not np.array_equal(np.asarray(start_modes.gains), start)
        ):
            raise ValueError(
                f"start_modes must hold {self.n_modes} modes at {self.speed_rpm} rpm "
                f"and the start gains {start.tolist()}"
            )
        self._start = start_modes
        self.batch = batch
        self._scale = np.where(start != 0, np.abs(start), 1.0)
        # Stable points whose modes new evaluations continue from (the nearest one),
        # with their gains scaled by the start's.
        self._anchors: list[Any] = [self._start]
        self._anchor_gains: list[np.ndarray] = [start / self._scale]
        self._cache: dict[bytes, Evaluation] = {}  # recent evaluations by gains

    # --- evaluation ---

    def check_gains(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """The gain vector as a float array of the right length, checked."""
        nb = self.system.n_bearings
        try:
            g = np.array(x, dtype=float)
            if g.ndim != 1:
                raise ValueError
        except (TypeError, ValueError):
            raise ValueError(
                f"gains must be a flat list of {2 * nb} numbers [kp1 .. kd{nb}], "
                f"got {x!r}"
            ) from None
        if g.size != 2 * nb or not np.all(np.isfinite(g)):
            raise ValueError(
                f"gains must be {2 * nb} finite numbers [kp1 .. kd{nb}], got "
                f"{[float(v) for v in g]}"
            )
        return g

    def evaluate(self, x: Sequence[float] | np.ndarray) -> Evaluation:
        """J, its gradient and the retained modes at gains ``x``."""
        g = self.check_gains(x)
        hit = self._cache.get(g.tobytes())
        if hit is not None:
            return hit
        batched = self._batched(g)
        if batched is not None:
            tracked, J, grad, max_real, unstable = batched
        else:
            unstable_full, max_real_full = self._full_model_unstable(g)
            if unstable_full:
                ev = Evaluation(
                    self.speed_rpm, g, math.inf, None, max_real_full, unstable_full,
                    None,
                )  # fmt: skip
                self._remember(ev)
                return ev
            tracked = self._track(g)
            J, grad, max_real, unstable = _core.performance_index(
                self.system._core,
                tracked,
                self.weights.S1,
                self.weights.S2,
                self.weights.T,
                self.control == "kappa",
                self.z0 == "impulse",
                True,
            )
        self.n_evaluations += 1
        if math.isfinite(J):
            reason = ""
            if len(self._anchors) >= 16:
                del self._anchors[1]  # keep the start
                del self._anchor_gains[1]
            self._anchors.append(tracked)
            self._anchor_gains.append(g / self._scale)
            gradient: np.ndarray | None = np.asarray(grad)
        else:
            whirl, number, _ = _core.label_modes(tracked.values)
            k = int(unstable)
            lam = complex(tracked.values[k])
            label = mode_labels(np.asarray(whirl), np.asarray(number))[k]
            reason = (
                f"retained mode {label} is unstable (Re lambda = {lam.real:.6g} "
                f"1/s >= 0) at gains {g.tolist()}"
            )
            gradient = None
        ev = Evaluation(
            self.speed_rpm, g, float(J), gradient, float(max_real), reason, tracked
        )
        self._remember(ev)
        return ev

    def _batched(self, g: np.ndarray) -> tuple[Any, float, Any, float, int] | None:
        """The evaluation at g by ``self.batch`` (the same continuation, energy
        certificate and J as the serial path, computed with other objectives'), or
        None where the serial path must decide: the start itself, a failed
        continuation, an uncertified full model, or an error."""
        if self.batch is None:
            return None
        anchor, distance = self._anchor_for(g)
        if distance == 0.0:
            return None
        tracked, J, grad, max_real, unstable, certified, error = self.batch(
            anchor, self._omega, g, self.weights, self.control == "kappa",
            self.z0 == "impulse",
        )  # fmt: skip
        if error or not certified or math.isnan(J):
            return None
        return tracked, J, grad, max_real, unstable

    def _remember(self, ev: Evaluation) -> None:
        if len(self._cache) >= 16:
            self._cache.pop(next(iter(self._cache)))
        self._cache[ev.gains.tobytes()] = ev

    def _full_model_unstable(self, g: np.ndarray) -> tuple[str, float]:
        """("", nan) if the full model has no growing mode at g, else the reason
        and the largest Re lambda of all its modes.

        The energy certificate (K positive definite, C positive semi-definite) is
        O(n); only where it does not apply are all eigenvalues computed. This also
        catches instabilities of modes that are not retained, or that the
        continuation of the retained ones could miss (a pair of real eigenvalues
        splitting off a rigid-body mode)."""
        core = self.system._core
        if core.energy_stable(g):
            return "", math.nan
        *_, max_real = _core.rotor_modes(core, self._omega, g, False, 0)
        self.n_full_solves += 1
        if max_real < 0:
            return "", math.nan
        k = core.bearing_stiffness(g)
        return (
            f"the full model is unstable (a mode has Re lambda = {max_real:.6g} 1/s "
            f">= 0) at gains {g.tolist()}; bearing stiffnesses k_y + kappa kp = "
            f"{[float(x) for x in k]} N/m"
        ), float(max_real)

    def _anchor_for(self, g: np.ndarray) -> tuple[Any, float]:
        """The stable point nearest to g (in gains relative to the start's)."""
        dist = np.sum((np.array(self._anchor_gains) - g / self._scale) ** 2, axis=1)
        return self._anchors[int(np.argmin(dist))], float(dist.min())

    def _track(self, g: np.ndarray) -> Any:
        """Retained eigenpairs at gains g, continued from the nearest stable point."""
        core = self.system._core
        anchor, distance = self._anchor_for(g)
        if distance == 0.0:  # the start itself
            return anchor
        tracked = _core.track_modes(core, anchor, self._omega, g)
        status = np.asarray(tracked.status)
        if not np.any(status):
            return tracked
        # Fall back to a full solve for the modes whose continuation failed: each
        # takes the eigenpair nearest its first-order prediction that no other
        # retained mode holds.
        nb = self.system.n_bearings
        full = self.system.modes(self.speed_rpm, g[:nb], g[nb:])  # all modes
        self.n_full_solves += 1
        assert full.vectors is not None
        delta = g - np.asarray(anchor.gains)
        predicted = (
            np.asarray(anchor.values) + np.asarray(anchor.dvalues)[:, :-1] @ delta
        )
        values = np.array(tracked.values)
        vectors = np.array(tracked.vectors)
        taken = {
            int(np.argmin(np.abs(full.eigenvalues - values[k])))
            for k in np.nonzero(status == 0)[0]
        }
        for k in np.nonzero(status != 0)[0]:
            order = np.argsort(np.abs(full.eigenvalues - predicted[k]))
            j = next(int(i) for i in order if int(i) not in taken)
            taken.add(j)
            values[k] = full.eigenvalues[j]
            vectors[:, k] = full.vectors[:, j]
        tracked = _core.correct_modes(core, self._omega, g, values, vectors, False)
        if np.any(np.asarray(tracked.status)):
            from ambopt.errors import NumericalError

            raise NumericalError(
                f"retained modes could not be resolved at gains {g.tolist()}"
            )
        return tracked

    def fun(self, x: Sequence[float] | np.ndarray) -> float:
        """J at gains x (``inf`` where the system is unstable)."""
        return self.evaluate(x).J

    __call__ = fun

    def jac(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """dJ/dk at gains x.

        Raises
        ------
        UnstableSystemError
            If a retained mode is unstable at x (J is inf, it has no gradient).
        """
        ev = self.evaluate(x)
        if ev.gradient is None:
            from ambopt.errors import UnstableSystemError

            raise UnstableSystemError(ev.reason)
        return ev.gradient

    def fun_and_jac(self, x: Sequence[float] | np.ndarray) -> tuple[float, np.ndarray]:
        """(J, dJ/dk), for ``scipy.optimize.minimize(..., jac=True)``."""
        return self.fun(x), self.jac(x)

    def retained_set_is_current(self, ev: Evaluation) -> bool:
        """Whether the continued retained modes of ``ev`` are still the lowest
        ``n_modes`` (smallest |lambda|) at its gains: a fresh Krylov solve of the
        eigenvalues (no refinement), compared by |lambda| to 1e-2."""
        if ev.tracked is None:
            return True
        self.n_full_solves += 1
        return tracked_are_lowest(self.system._core, ev.tracked, self.n_modes)

    def full_max_real(self, x: Sequence[float] | np.ndarray) -> float:
        """Largest Re lambda of all modes of the full FE model at gains x [1/s]."""
        g = self.check_gains(x)
        values, _, _ = _core.sweep_speeds(self.system._core, np.array([self._omega]), g)
        self.n_full_solves += 1
        return float(np.asarray(values).real.max())


def tracked_are_lowest(core: Any, tracked: Any, n_modes: int) -> bool:
    """Whether continued modes (a ``_core.TrackedModes``) are still the lowest
    ``n_modes`` (smallest |lambda|) at their speed and gains: a fresh Krylov solve
    of the eigenvalues (the dense one if it fails), compared by |lambda| to 1e-2."""
    values, _, ok = _core.arnoldi_modes(core, tracked.omega, tracked.gains, n_modes)
    if not ok:
        values, *_ = _core.rotor_modes(
            core, tracked.omega, tracked.gains, False, n_modes
        )
    fresh = np.sort(np.abs(np.asarray(values)))
    current = np.sort(np.abs(np.asarray(tracked.values)))
    return bool(np.allclose(fresh, current, rtol=1e-2, atol=0.0))


def _modes_of(speed_rpm: float, gains: np.ndarray, tracked: Any) -> Modes:
    """The tracked eigenpairs as Modes in label order."""
    from ambopt.modal import Modes

    values = np.asarray(tracked.values)
    whirl, number, order_ = _core.label_modes(values)
    order = np.asarray(order_)
    return Modes(
        speed_rpm,
        gains,
        values[order],
        np.asarray(tracked.vectors)[:, order],
        np.asarray(whirl)[order],
        np.asarray(number)[order],
    )
