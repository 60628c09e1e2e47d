"""The quadratic performance index J of PD control and its exact gradient.

J = tr(P Z0) with A_R^* P + P A_R + Q = 0 on the reduced modal model at the
current gains (paper eq. 3-1 to 3-5); its gradient follows eq. 3-7 to 3-9 through
the eigenpair sensitivities (eq. 2-23). Both are evaluated by the compiled core
(``cpp/src/objective.cpp``); this module holds the conventions and the bookkeeping
that carries the retained eigenpairs from one evaluation to the next. The weights
S1, S2, T are :class:`ambopt.weights.Weights`.

Every evaluation goes through :func:`evaluate_many`, which hands the evaluations of
many objectives (the points of a sweep, or just one) to one call of
``_core.evaluate_batch``: mode continuation, energy certificate, J and its gradient,
on C++ threads. Where that cannot decide (a failed continuation, an uncertified
full model) the point is evaluated carefully, here: a full eigen-solve where needed.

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core
from ambopt.checks import (
    RPM,
    check_choice,
    check_count,
    check_gain_vector,
    check_has_bearings,
    check_speed,
)
from ambopt.errors import NumericalError, UnstableSystemError
from ambopt.modal import Modes, label, mode_labels, rotor_modes, take_nearest
from ambopt.weights import Weights, check_weights

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = [
    "CONTROL_CONVENTIONS",
    "Z0_CONVENTIONS",
    "Evaluation",
    "PerformanceIndex",
    "evaluate_many",
    "tracked_are_lowest",
]

CONTROL_CONVENTIONS = ("kappa", "printed")
MAX_ANCHORS = 16  # stable points kept to continue from (and evaluations cached)
Z0_CONVENTIONS = ("impulse", "identity")


@dataclass(frozen=True, slots=True)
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
    system: Any = field(default=None, repr=False, compare=False)

    @property
    def stable(self) -> bool:
        return math.isfinite(self.J)

    @property
    def modes(self) -> Modes | None:
        if self.tracked is None:
            return None
        return _modes_of(self.system, self.speed_rpm, self.gains, self.tracked)


class PerformanceIndex:
    """J(k) and dJ/dk at one speed, the retained modes followed from call to call.

    The retained modes (the lowest ``n_modes`` in label order, 10 = 1B .. 5F as in
    the paper) are re-solved at every new set of gains: the eigenpairs of the
    nearest stable point evaluated so far are continued to the new gains
    (first-order prediction from their sensitivities, Newton correction, eq. 2-19
    and 2-23) and only modes whose continuation fails fall back to a full
    eigen-solve. The same eigenpairs give the exact gradient.

    With bearing controllers the gain vector has ki1, ki2 too. At ki = 0 a bearing
    has no integrator state (its mode is born as ki leaves 0, near lambda = 0): J is
    continuous there only if the retained set does not change, and dJ/dki at 0 is
    that of the loop without the integrator, not J's one-sided derivative; keep a
    free ki > 0.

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
    ki : sequence, optional
        Integral gains [1/s] of a controlled model (default: nominal, or 0).
    corners : mapping, optional
        Free controller corners [Hz] by name (default: the model's); with them the
        gain vector ends in the corners and the gradient covers them (dJ/dHz).
    start_modes : _core.TrackedModes, optional
        The retained modes at this speed and the start gains, e.g. continued from
        a neighbouring speed (:func:`ambopt.sweep.sweep`); skips the start's
        eigen-solve.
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
        ki: Gains | None = None,
        corners: Mapping[str, float] | None = None,
        start_modes: Any = None,
    ) -> None:
        self.system = system
        self.speed_rpm = check_speed(speed_rpm)
        check_has_bearings(system.n_bearings, "the performance index J")
        self.weights = check_weights(weights, system.n_bearings)
        self.control = check_choice("control", control, CONTROL_CONVENTIONS)
        self.z0 = check_choice("z0", z0, Z0_CONVENTIONS)
        start = system.gains(kp, kd, ki, corners)
        # (a controlled model has more modes than 2 n_dof: its controllers')
        self.n_modes = check_count("n_modes", n_modes, int(system._core.n_modes(start)))
        self.n_evaluations = 0  # distinct gain vectors evaluated
        self.n_full_solves = 0  # full eigen-solves (the start and fallbacks)
        self._omega = self.speed_rpm * RPM
        if start_modes is None:
            solution = _core.rotor_modes(
                system._core, self._omega, start, True, self.n_modes
            )
            self.n_full_solves += 1
            # one speed: no speed sensitivities needed
            start_modes = _core.correct_modes(
                system._core,
                self._omega,
                start,
                solution.values,
                solution.vectors,
                False,
            )
        elif not isinstance(start_modes, _core.TrackedModes):
            raise ValueError(
                f"start_modes must be a _core.TrackedModes, got {start_modes!r}"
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
        # the evaluations of objectives with the same key share a batched core call
        self._batch_key = (system._core, self.control == "kappa", self.z0 == "impulse")
        self._scale = np.where(start != 0, np.abs(start), 1.0)
        # Stable points whose modes new evaluations continue from (the nearest one),
        # with their gains scaled by the start's.
        self._anchors: list[Any] = [self._start]
        # (a row per anchor; a free slot is infinitely far from any gains)
        self._anchor_gains = np.full((MAX_ANCHORS, start.size), np.inf)
        self._anchor_gains[0] = start / self._scale
        self._oldest = 1  # the slot a new anchor takes once all are in use
        self._cache: dict[bytes, Evaluation] = {}  # the most recent, by gains
        # (the gain vector's layout, read once: check_gains runs at every evaluation)
        self._layout = (system.n_bearings, system.n_gains, tuple(system.corner_names))

    # --- evaluation ---

    def check_gains(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """The gain vector as a float array of the right length, checked."""
        return check_gain_vector(x, *self._layout)

    def evaluate(self, x: Sequence[float] | np.ndarray) -> Evaluation:
        """J, its gradient and the retained modes at gains ``x``."""
        (out,) = evaluate_many([(self, x)])
        if isinstance(out, NumericalError):
            raise out
        return out

    def _from_batch(self, g: np.ndarray, row: Any, gs: np.ndarray) -> Evaluation:
        """The evaluation at g (``gs``: scaled by the start's) from its row of
        ``_core.evaluate_batch``; where the batch could not decide (the
        continuation failed, the full model is not certified, the core raised),
        the careful serial path."""
        if row.error:
            return self._evaluate_carefully(g)
        cost = row.cost
        if not row.certified or math.isnan(cost.J):
            return self._evaluate_carefully(g, row.modes)
        return self._record(g, row.modes, cost, gs)

    def _evaluate_carefully(self, g: np.ndarray, tracked: Any = None) -> Evaluation:
        """The full model's stability first (where the energy certificate does
        not apply: ``_core.stability_margin``, a dense solve of small models, else
        the modes of its band), then the continuation with a fresh-solve
        fallback for the modes that fail, then J. ``tracked``: the continuation
        to g already made (by the batch)."""
        unstable_full, max_real_full = self._full_model_unstable(g)
        if unstable_full:
            ev = Evaluation(
                self.speed_rpm, g, math.inf, None, max_real_full, unstable_full, None,
                self.system,
            )  # fmt: skip
            self._remember(ev)
            return ev
        tracked = self._track(g, tracked)
        cost = _core.performance_index(
            self.system._core,
            tracked,
            self.weights.S1,
            self.weights.S2,
            self.weights.T,
            self.control == "kappa",
            self.z0 == "impulse",
            True,
        )
        return self._record(g, tracked, cost, g / self._scale)

    def _record(
        self, g: np.ndarray, tracked: Any, cost: Any, gs: np.ndarray
    ) -> Evaluation:
        """An evaluation from the core's modes and cost; stable points become
        anchors of later continuations (``gs``: g scaled by the start's)."""
        self.n_evaluations += 1
        gradient: np.ndarray | None = None
        reason = ""
        J = cost.J
        if math.isfinite(J):
            n = len(self._anchors)
            if n < MAX_ANCHORS:
                self._anchors.append(tracked)
            else:  # replace the oldest but the start (slots 1 .. MAX_ANCHORS - 1)
                n = self._oldest
                self._anchors[n] = tracked
                self._oldest = n % (MAX_ANCHORS - 1) + 1
            self._anchor_gains[n] = gs
            gradient = np.array(cost.gradient)  # a copy the caller may change
        elif cost.unstable_mode < 0:
            raise NumericalError(f"J is not finite at gains {g.tolist()}")
        else:
            left = np.asarray(tracked.left)
            whirl, number, _ = label(
                self.system, self.speed_rpm, g, np.asarray(tracked.values),
                np.asarray(tracked.vectors), left if left.size else None,
            )  # fmt: skip
            k = int(cost.unstable_mode)
            lam = complex(tracked.values[k])
            name = mode_labels(whirl, number)[k]
            reason = (
                f"retained mode {name} is unstable (Re lambda = {lam.real:.6g} "
                f"1/s >= 0) at gains {g.tolist()}"
            )
        ev = Evaluation(
            self.speed_rpm, g, J, gradient, cost.max_real, reason, tracked,
            self.system,
        )  # fmt: skip
        self._remember(ev)
        return ev

    def _remember(self, ev: Evaluation) -> None:
        cache = self._cache
        if len(cache) >= MAX_ANCHORS:  # the oldest goes (dicts keep their order)
            del cache[next(iter(cache))]
        cache[ev.gains.tobytes()] = ev

    def _full_model_unstable(self, g: np.ndarray) -> tuple[str, float]:
        """("", nan) if the full model has no growing mode at g, else the reason
        and the largest Re lambda of all its modes.

        The energy certificate (K positive definite, C positive semi-definite) is
        O(n); only where it does not apply are eigenvalues computed: all of them
        up to ``_core.MAX_DENSE_CHECK_DOF``, beyond it those of the band that
        ``_core.stability_margin`` covers (computed, not proven beyond it; see
        ``_margin``). This also
        catches instabilities of modes that are not retained, or that the
        continuation of the retained ones could miss (a pair of real eigenvalues
        splitting off a rigid-body mode)."""
        core = self.system._core
        if core.energy_stable(g):
            return "", math.nan
        max_real = self._margin(g).max_real
        self.n_full_solves += 1
        if max_real < 0:
            return "", math.nan
        why = f"the full model is unstable (a mode has Re lambda = {max_real:.6g} 1/s "
        why += f">= 0) at gains {g.tolist()}"
        if not self.system.rational:
            k = core.bearing_stiffness(g)
            why += f"; bearing stiffnesses k_y + kappa kp = {[float(x) for x in k]} N/m"
        return why, float(max_real)

    def _margin(self, g: np.ndarray) -> Any:
        """``_core.stability_margin`` at g: all modes (dense) up to
        ``_core.MAX_DENSE_CHECK_DOF``; beyond, by shift-invert Arnoldi, every mode
        near the imaginary axis up to twice the controllers' largest pole and twice
        the start's highest retained mode (``floor``), refined by Newton."""
        floor = 2.0 * float(np.abs(np.asarray(self._start.values)).max(initial=0.0))
        return _core.stability_margin(self.system._core, self._omega, g, floor)

    def _anchor_for(self, gs: np.ndarray) -> Any:
        """The stable point nearest to the gains ``gs`` (relative to the start's,
        g / self._scale)."""
        if len(self._anchors) == 1:
            return self._anchors[0]
        n = np.array([len(self._anchors)])
        return self._anchors[int(_nearest(self._anchor_gains[None], gs[None], n)[0])]

    def _track(self, g: np.ndarray, tracked: Any = None) -> Any:
        """Retained eigenpairs at gains g, continued from the nearest stable point;
        modes whose continuation fails take the nearest eigenpairs of a fresh solve
        of the lowest 2 n_modes modes (Krylov where they are few, so it scales)."""
        core = self.system._core
        anchor = self._anchor_for(g / self._scale)
        if tracked is None:
            tracked = _core.track_modes(core, anchor, self._omega, g)
        ok = np.asarray(tracked.ok)
        if ok.all():
            return tracked
        # (a controlled model has more modes than 2 n_dof: all it has at g)
        count = min(2 * self.n_modes, int(core.n_modes(g)))
        split = self.system.split(g)
        full = rotor_modes(
            self.system, self.speed_rpm, split.pop("kp"), split.pop("kd"), count,
            **split,
        )  # fmt: skip
        self.n_full_solves += 1
        assert full.vectors is not None
        delta = g - np.asarray(anchor.gains)
        predicted = (
            np.asarray(anchor.values) + np.asarray(anchor.dvalues)[:, :-1] @ delta
        )
        values = np.array(tracked.values)
        vectors = np.array(tracked.vectors)
        take_nearest(full, values, vectors, ok, predicted)
        tracked = _core.correct_modes(core, self._omega, g, values, vectors, False)
        if not np.asarray(tracked.ok).all():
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
        """Largest Re lambda of all modes of the full FE model at gains x [1/s]
        (beyond ``_core.MAX_DENSE_CHECK_DOF``: of the modes ``_margin`` looks at,
        as every evaluation's check; its dense solve cost 7.6 s at 506 DOF with
        controllers on pedestals, the whole descent's time)."""
        g = self.check_gains(x)
        self.n_full_solves += 1
        if self.system._core.n_dof > _core.MAX_DENSE_CHECK_DOF:
            return float(self._margin(g).max_real)
        values, _, _ = _core.sweep_speeds(self.system._core, np.array([self._omega]), g)
        return float(np.asarray(values).real.max())


def evaluate_many(
    requests: Sequence[tuple[PerformanceIndex, Sequence[float] | np.ndarray]],
    threads: int = 1,
) -> list[Evaluation | NumericalError]:
    """Evaluate objectives at gains, ``[(objective, gains), ...]``, in one batched
    call of the core per rotor and convention (``_core.evaluate_batch``, on
    ``threads`` C++ threads, 0 for all cores).

    Each result is what ``objective.evaluate(gains)`` gives, or the
    :class:`NumericalError` that it would raise (so that one failing point does not
    stop the others). An objective may appear once per call. Bad gains raise
    ValueError.
    """
    out: list[Evaluation | NumericalError | None] = [None] * len(requests)
    groups: dict[
        tuple[Any, bool, bool], list[tuple[int, PerformanceIndex, Any, Any]]
    ] = {}
    for i, (f, x) in enumerate(requests):
        g = f.check_gains(x)
        hit = f._cache.get(g.tobytes())
        if hit is not None:
            out[i] = hit
            continue
        beyond = f.system.out_of_range(g)
        if beyond:  # a trial point of a descent out there is no stable point
            out[i] = Evaluation(
                f.speed_rpm, g, math.inf, None, math.nan, beyond, None, f.system
            )
            continue
        gs = g / f._scale  # (the anchors' coordinates)
        groups.setdefault(f._batch_key, []).append((i, f, g, gs))
    for (core, kappa, impulse), members in groups.items():
        weights = [f.weights for _, f, _, _ in members]
        nearest = _nearest(
            np.array([f._anchor_gains for _, f, _, _ in members]),
            np.array([gs for _, _, _, gs in members]),
            np.array([len(f._anchors) for _, f, _, _ in members]),
        ).tolist()  # (all members at once: the anchor search of _anchor_for)
        results = _core.evaluate_batch(
            core,
            [m[1]._anchors[k] for m, k in zip(members, nearest)],
            np.array([f._omega for _, f, _, _ in members]),
            np.array([g for _, _, g, _ in members]),
            [w.S1 for w in weights],
            [w.S2 for w in weights],
            [w.T for w in weights],
            kappa,
            impulse,
            threads,
        )
        for (i, f, g, gs), row in zip(members, results):
            try:
                out[i] = f._from_batch(g, row, gs)
            except NumericalError as error:
                out[i] = error
    return out  # type: ignore[return-value]


def _nearest(tables: np.ndarray, points: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """For each point (a row of ``points``), the index of its nearest row among the
    first ``counts[i]`` rows of its table (``tables[i]``, rows x gains)."""
    d = tables - points[:, None, :]
    d *= d
    distance = np.add.reduce(d, axis=2)
    # (the free rows, and NaN from an infinite scaled gain, never nearest)
    distance[np.arange(tables.shape[1]) >= counts[:, None]] = np.inf
    return distance.argmin(axis=1)


def tracked_are_lowest(core: Any, tracked: Any, n_modes: int) -> bool:
    """Whether continued modes (a ``_core.TrackedModes``) are still the lowest
    ``n_modes`` (smallest |lambda|) at their speed and gains: a fresh Krylov solve
    of the eigenvalues (the dense one if it fails), compared by |lambda| to 1e-2."""
    values, _, ok = _core.arnoldi_modes(core, tracked.omega, tracked.gains, n_modes)
    if not ok:
        values = _core.rotor_modes(
            core, tracked.omega, tracked.gains, False, n_modes
        ).values
    fresh = np.sort(np.abs(np.asarray(values)))
    current = np.sort(np.abs(np.asarray(tracked.values)))
    # (np.allclose(fresh, current, rtol=1e-2, atol=0) for finite values, cheaper)
    return bool(
        ((np.abs(fresh - current) <= 1e-2 * np.abs(current)) | (fresh == current)).all()
    )


def _modes_of(system: Any, speed_rpm: float, gains: np.ndarray, tracked: Any) -> Modes:
    """The tracked eigenpairs as Modes in label order."""
    values = np.asarray(tracked.values)
    vectors = np.asarray(tracked.vectors)
    left = np.asarray(tracked.left) if np.asarray(tracked.left).size else None
    whirl, number, order = label(system, speed_rpm, gains, values, vectors, left)
    return Modes(
        speed_rpm,
        gains,
        values[order],
        vectors[:, order],
        whirl[order],
        number[order],
        system.n_bearings,
        None if left is None else left[:, order],
    )
