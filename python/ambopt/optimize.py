"""PD-gain optimization on the performance index J (paper Section 3.2 and 4).

Three methods (:mod:`ambopt.descent`, each an ask/tell stepper) share one objective
(:class:`~ambopt.objective.PerformanceIndex`, whose retained modes are continued
from iterate to iterate):

- ``"paper"``: the paper's steepest descent exactly as its Section 3.2, with fixed
  steps alpha_p for the P gains and alpha_d for the D gains, stopping when
  |J(i) - J(i-1)| / |J(i-1)| <= eps_R. It has no safeguard: a step into
  instability ends the run (``converged`` False, the gains of the last stable
  iterate returned).
- ``"armijo"``: the same scaled steepest-descent direction with a backtracking
  (Armijo) line search that accepts only stable points of sufficient decrease, so
  J decreases monotonically and the iterates never leave the stable region.
- ``"lbfgsb"``: :func:`scipy.optimize.minimize` (L-BFGS-B, with gain bounds) on the
  exact gradient, in gains scaled by their start values.
- ``"constrained"``: SLSQP on J with the gain bounds of ``"lbfgsb"`` and the
  ISO 14839-3 limit ``max_sensitivity`` on the sensitivity peak of every control
  axis (at the design speed, or at ``sensitivity_speeds_rpm``) as inequality
  constraints with their exact gradients (:mod:`ambopt.margins`); the default
  whenever a limit is given. The full model's stability is certified at the end as
  for the other methods.

:class:`Optimization` is one run at one point: its stepper, the restarts when a
mode crossed into the retained set, the history and the result.
:func:`optimize` drives one; :func:`ambopt.sweep.sweep` drives many in lockstep
(:func:`ambopt.lockstep.drive`), so each point of a sweep gives the result of a
single optimization by construction.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ambopt.checks import (
    check_bool,
    check_callable,
    check_choice,
    check_count,
    check_positive,
    check_speeds,
    gain_dict,
    gain_kind,
    gain_parts,
)
from ambopt.descent import ArmijoStep, LbfgsbStep, PaperStep, SlsqpStep, Stepper
from ambopt.errors import NumericalError, UnstableSystemError
from ambopt.lockstep import drive
from ambopt.margins import BAND_HZ, check_band, peaks
from ambopt.objective import (
    CONTROL_CONVENTIONS,
    Z0_CONVENTIONS,
    Evaluation,
    PerformanceIndex,
)
from ambopt.plot import plot_convergence
from ambopt.weights import Weights

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["METHODS", "Optimization", "OptimizationResult", "Settings", "optimize"]

METHODS = ("paper", "armijo", "lbfgsb", "constrained")
MAX_RESTARTS = 3  # new retained sets taken per optimization


@dataclass(frozen=True)
class OptimizationResult:
    """Outcome of one PD-gain optimization.

    Attributes
    ----------
    method : str
    speed_rpm : float
    gains : ndarray
        Final gains [kp_1 .. kp_nb, kd_1 .. kd_nb] (kd in s), then ki_1 .. ki_nb
        [1/s] and the free corners [Hz] of a controlled model.
    J, J_start : float
        Performance index at the final and at the start gains (the run's first
        start, also after restarts).
    gradient : ndarray
        dJ/dk at the final gains.
    iterations : int
        Gain updates made (for ``"paper"``: before its stopping test passed).
    evaluations : int
        Evaluations of J (each with its gradient), over all restarts (a restart
        evaluates its start again, with the new retained set).
    full_solves : int
        Full eigen-solves (the start, fallbacks of the mode continuation, the
        retained-set checks and the stability checks of the full model), over all
        restarts.
    converged : bool
    reason : str
        Why the run stopped.
    history : list of dict
        Per iteration ``{"iteration", "J", "kp", "kd"}``, iteration 0 the start.
    max_real : float
        Largest Re lambda [1/s] of the retained modes at the final gains.
    stable_full : bool
        The full FE model has no growing mode at the final gains: certified by the
        energy argument (:meth:`RotorSystem.energy_stable`), or else by its
        eigenvalues.
    max_real_full : float or None
        Largest Re lambda [1/s] of all modes of the full model at the final gains
        (a dense eigen-solve); computed with ``full_margin=True`` or when the energy
        certificate does not apply, else None.
    settings : dict
        Method parameters, weights and conventions of the run.
    max_sensitivity : float or None
        ``"constrained"``: the largest ISO 14839-3 sensitivity peak of all axes at
        the constraint speeds at the final gains (else None).
    active : list of dict
        ``"constrained"``: the constraints at their limit (within 1e-4 of it):
        ``{"speed_rpm", "bearing", "axis", "peak", "frequency_hz"}``.
    """

    method: str
    speed_rpm: float
    gains: np.ndarray
    J: float
    J_start: float
    gradient: np.ndarray
    iterations: int
    evaluations: int
    full_solves: int
    converged: bool
    reason: str
    history: list[dict[str, Any]]
    max_real: float
    stable_full: bool
    max_real_full: float | None
    settings: dict[str, Any] = field(default_factory=dict)
    max_sensitivity: float | None = None
    active: list[dict[str, Any]] = field(default_factory=list)
    n_bearings: int = -1  # -1: two gains per bearing
    corner_names: tuple[str, ...] = ()  # the free corners at the end of gains

    @property
    def _nb(self) -> int:
        return len(self.gains) // 2 if self.n_bearings < 0 else self.n_bearings

    @property
    def kp(self) -> np.ndarray:
        return gain_parts(self.gains, self._nb)[0]

    @property
    def kd(self) -> np.ndarray:
        return gain_parts(self.gains, self._nb)[1]

    @property
    def ki(self) -> np.ndarray | None:
        """The integral gains [1/s] of a controlled model (else None)."""
        return gain_parts(self.gains, self._nb)[2]

    @property
    def corners(self) -> dict[str, float]:
        """The free corners [Hz] at the final gains, by name (empty without): give
        them to :meth:`RotorModel.with_corners` for the tuned model."""
        tail = self.gains[len(self.gains) - len(self.corner_names) :]
        return dict(zip(self.corner_names, map(float, tail)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: "kp", "kd", "J", "iterations", "evaluations", "converged",
        "reason", "history" and the other attributes."""
        return {
            "method": self.method,
            "speed_rpm": self.speed_rpm,
            **gain_dict(self.gains, self._nb, self.corner_names),
            "J": float(self.J),
            "J_start": float(self.J_start),
            "gradient": [float(x) for x in self.gradient],
            "iterations": int(self.iterations),
            "evaluations": int(self.evaluations),
            "full_solves": int(self.full_solves),
            "converged": bool(self.converged),
            "reason": self.reason,
            "max_real_retained": float(self.max_real),
            "stable_full": bool(self.stable_full),
            "max_real_full": None
            if self.max_real_full is None
            else float(self.max_real_full),
            "history": self.history,
            "settings": self.settings,
            **(
                {}
                if self.max_sensitivity is None
                else {"max_sensitivity": self.max_sensitivity, "active": self.active}
            ),
        }

    def table(self) -> str:
        nb = len(self.kp)
        lines = [
            f"{self.method} optimization at {self.speed_rpm:g} rpm: {self.reason}",
            f"  iterations {self.iterations}, evaluations {self.evaluations}, "
            f"full eigen-solves {self.full_solves}",
            f"  J: {self.J_start:.6g} -> {self.J:.6g} "
            f"({100 * (self.J / self.J_start - 1):+.2f} %)",
        ]
        start = self.history[0]
        for i in range(nb):
            line = (
                f"  bearing {i + 1}: kp {start['kp'][i]:.4g} -> {self.kp[i]:.4g}, "
                f"kd {start['kd'][i]:.4g} -> {self.kd[i]:.4g} s"
            )
            if self.ki is not None:
                line += f", ki {start['ki'][i]:.4g} -> {self.ki[i]:.4g} 1/s"
            lines.append(line)
        for name, hz in self.corners.items():
            lines.append(f"  {name}: {start['corners'][name]:.5g} -> {hz:.5g} Hz")
        full = (
            "no growing mode (energy certificate)"
            if self.max_real_full is None
            else f"max Re lambda {self.max_real_full:.4g} 1/s"
        )
        lines.append(
            f"  retained modes: max Re lambda {self.max_real:.4g} 1/s; full model: "
            + (full if self.stable_full else f"UNSTABLE, {full}")
        )
        return "\n".join(lines)

    def plot(
        self, directory: str | Path, reference: OptimizationResult | None = None
    ) -> list[Path]:
        """Figures 5, 6, 7 of the paper (J, P gains and D gains vs iteration) as
        PNGs in ``directory``; returns their paths. ``reference`` adds another
        run's final values (e.g. the true minimum) as dashed lines."""
        return plot_convergence(self, directory, reference)


class Settings(NamedTuple):
    """The method and conventions of an optimization (the same for every point of
    a sweep); see :func:`optimize` for each. Build with :meth:`checked`."""

    method: str | None = None  # None: "paper", or "constrained" with a limit
    n_modes: int = 10
    control: str = "kappa"
    z0: str = "impulse"
    alpha_p: float = 0.7
    alpha_d: float = 5e-6
    eps_r: float = 1e-3
    tol: float = 1e-10
    max_iter: int = 1000
    max_sensitivity: float | None = None  # ISO 14839-3 limit on every axis's peak
    sensitivity_speeds_rpm: tuple[float, ...] | None = None  # None: the design speed
    band_hz: tuple[float, float] = BAND_HZ  # where the peaks are searched [Hz]
    # The free gains, e.g. ("kp", "kd", "ki") or ("kp1", "kd2"); None: kp and kd.
    params: tuple[str, ...] | None = None
    alpha_i: float = 0.7  # the step of the integral gains ("paper", "armijo")

    @classmethod
    def checked(cls, system: RotorSystem, **values: Any) -> Settings:
        """Settings from keyword values (defaults for the rest), every one checked
        against its range, without an eigen-solve."""
        unknown = sorted(set(values) - set(cls._fields))
        if unknown:
            raise ValueError(
                f"unknown option {unknown[0]!r}; the options are "
                f"{', '.join(cls._fields)}"
            )
        s = cls(**values)
        limit = None
        if s.max_sensitivity is not None:
            limit = check_positive("max_sensitivity", s.max_sensitivity)
            if not limit > 1.0:
                raise ValueError(
                    f"max_sensitivity must be > 1 (a peak |S| is at least 1), got "
                    f"{limit:g}"
                )
        params = _check_params(system, s.params)
        corners = [
            n for n in system.corner_names
            if params is not None and (n in params or gain_kind(n) in params)
        ]  # fmt: skip
        method = s.method
        if method is None:
            method = "constrained" if limit is not None else (
                "lbfgsb" if corners else "paper"
            )  # fmt: skip
        check_choice("method", method, METHODS)
        if corners and method in ("paper", "armijo"):
            raise ValueError(
                f"method {method!r} cannot free the corner {corners[0]}: its fixed "
                "steps (alpha_p, alpha_d, alpha_i) have no scale for a corner [Hz]; "
                "use method='lbfgsb' or 'constrained' (bounded, scaled by the bounds)"
            )
        if limit is not None and method != "constrained":
            raise ValueError(
                f"method {method!r} cannot honour max_sensitivity; use "
                f"method='constrained' (the default when a limit is given)"
            )
        if limit is None and method == "constrained":
            raise ValueError("method 'constrained' needs max_sensitivity (a limit > 1)")
        speeds = s.sensitivity_speeds_rpm
        if speeds is not None:
            speeds = tuple(
                float(v) for v in check_speeds(speeds, "sensitivity_speeds_rpm")
            )
        return cls(
            params=params,
            alpha_i=check_positive("alpha_i", s.alpha_i),
            method=method,
            n_modes=check_count("n_modes", s.n_modes, system.max_modes),
            control=check_choice("control", s.control, CONTROL_CONVENTIONS),
            z0=check_choice("z0", s.z0, Z0_CONVENTIONS),
            alpha_p=check_positive("alpha_p", s.alpha_p),
            alpha_d=check_positive("alpha_d", s.alpha_d),
            eps_r=check_positive("eps_r", s.eps_r),
            tol=check_positive("tol", s.tol),
            max_iter=check_count("max_iter", s.max_iter, 1_000_000),
            max_sensitivity=limit,
            sensitivity_speeds_rpm=speeds,
            band_hz=check_band(s.band_hz),
        )

    def scale(self, names: Sequence[str]) -> np.ndarray:
        """alpha_p for each free P gain, alpha_d for each free D gain, alpha_i for
        each free I gain, 0 for a fixed one (``names``: the gain vector's; a free
        corner has no fixed step: the methods with steps refuse it)."""
        alpha = {"kp": self.alpha_p, "kd": self.alpha_d, "ki": self.alpha_i}
        return np.array([alpha.get(gain_kind(n), 0.0) for n in names]) * self.free(
            names
        )

    def free(self, names: Sequence[str]) -> np.ndarray:
        """1.0 for each free gain of the gain vector ``names``, 0.0 for a fixed one."""
        params = self.params if self.params is not None else _DEFAULT_PARAMS
        return np.array(
            [1.0 if n in params or gain_kind(n) in params else 0.0 for n in names]
        )

    def to_dict(self) -> dict[str, Any]:
        """The entries that apply to the method (for results and reports)."""
        out: dict[str, Any] = {
            "n_modes": self.n_modes,
            "control": self.control,
            "z0": self.z0,
            "max_iter": self.max_iter,
        }
        if self.params is not None:
            out["params"] = list(self.params)
        ki = (
            {"alpha_i": self.alpha_i}
            if self.params and any(p.startswith("ki") for p in self.params)
            else {}
        )
        if self.method == "paper":
            out.update(
                alpha_p=self.alpha_p, alpha_d=self.alpha_d, eps_r=self.eps_r, **ki
            )
        elif self.method == "armijo":
            out.update(alpha_p=self.alpha_p, alpha_d=self.alpha_d, tol=self.tol, **ki)
        else:
            out.update(tol=self.tol)
        if self.method == "constrained":
            out.update(
                max_sensitivity=self.max_sensitivity,
                sensitivity_speeds_rpm=self.sensitivity_speeds_rpm,
                band_hz=list(self.band_hz),
            )
        return out


_DEFAULT_PARAMS = ("kp", "kd")


def _check_params(system: RotorSystem, params: Any) -> tuple[str, ...] | None:
    """The free gains as listed (kinds "kp", "kd", "ki" or names "kp1", ...),
    checked against the gain vector; None stays None (kp and kd free)."""
    if params is None:
        return None
    if isinstance(params, str):
        params = [p.strip() for p in params.split(",")]
    names = system.gain_names
    kinds = list(dict.fromkeys(gain_kind(n) for n in names))
    allowed = [*kinds, *names]
    out = []
    for p in params:
        if p not in allowed:
            raise ValueError(
                f"params: {p!r} is not a gain of this model; allowed: "
                f"{', '.join(allowed)}"
            )
        out.append(p)
    if not out:
        raise ValueError(
            f"params must name at least one gain; allowed: {', '.join(allowed)}"
        )
    return tuple(out)


def _record(
    i: int, J: float, gains: Sequence[float], nb: int, corners: Sequence[str] = ()
) -> dict[str, Any]:
    return {"iteration": i, "J": float(J), **gain_dict(gains, nb, corners)}


class Optimization:
    """One optimization at one speed, driven from outside (see :func:`drive`).

    Its ``state`` says what it needs next: ``"evaluate"`` J at :meth:`ask`'s gains
    on ``objective`` (answer with :meth:`tell`), ``"check"`` whether the retained
    modes are still the lowest (call :meth:`check`, a Krylov solve that releases
    the GIL), or ``"done"``: then ``result`` holds the
    :class:`OptimizationResult`, or ``error`` the UnstableSystemError (an unstable
    start) or NumericalError that ended it.

    The run: evaluate the start gains; descend with the method's stepper; then check
    that the continued retained modes are still the lowest ``n_modes``. If a mode
    crossed into the set, go on from the best point with the new set (a fresh
    eigen-solve), at most MAX_RESTARTS times. Finally the full FE model's stability
    at the best gains: the energy certificate, or its eigenvalues.

    Parameters
    ----------
    system : RotorSystem
    speed_rpm : float
    start : ndarray
        Start gains [kp_1 .. kd_nb] (checked, e.g. by :meth:`RotorSystem.gains`).
    weights : Weights or None
    settings : Settings
    start_modes, bounds, full_margin, callback
        As for :func:`optimize`.
    tag : optional
        Kept as ``tag``, for the driver's caller.
    """

    def __init__(
        self,
        system: RotorSystem,
        speed_rpm: float,
        start: np.ndarray,
        weights: Weights | None,
        settings: Settings,
        *,
        start_modes: Any = None,
        bounds: Sequence[tuple[float, float]] | None = None,
        full_margin: bool = False,
        callback: Callable[[dict[str, Any]], None] | None = None,
        tag: Any = None,
    ) -> None:
        self.system = system
        self.tag = tag  # the caller's label, e.g. a sweep's (weight set, speed)
        check_bool("full_margin", full_margin)
        check_callable("callback", callback)
        self.settings = settings
        self.start = start
        nb = system.n_bearings
        self._bounds_asked = bounds
        self._bounds: np.ndarray | None = None  # L-BFGS-B's, set at the start
        self.objective = self._objective(speed_rpm, weights, start, start_modes)
        self.state = "evaluate"
        self.result: OptimizationResult | None = None
        self.error: UnstableSystemError | NumericalError | None = None
        # (iteration, J, gains) per accepted iterate; ``history`` makes the dicts
        self._steps: list[tuple[int, float, np.ndarray]] = []
        self._history: list[dict[str, Any]] = []
        self.iterations = 0  # gain updates over all steppers
        self.restarts = 0
        self._full_margin = full_margin
        self._callback = callback
        self._gains = start  # to evaluate next
        self._first: Evaluation | None = None  # the start's evaluation
        self._stepper: Stepper | None = None  # None: a start is being evaluated
        self._last: Stepper | None = None  # the last stepper that finished
        self._counts = [0, 0]  # evaluations, full solves of retired objectives
        self._nb = nb
        self._free = settings.free(system.gain_names)
        self._all_free = bool(self._free.all())
        self._scale = settings.scale(system.gain_names)
        for name, x, free in zip(system.gain_names, start, self._free):
            if free and name.startswith("ki") and not x > 0:
                raise ValueError(
                    f"{name} = {x:g}: a free integral gain must start > 0 [1/s] (at "
                    "ki = 0 the integrator's mode is born: J is not differentiable "
                    "there); start it at a small positive value"
                )
        self._last_constraints: tuple[bytes, Any] = (b"", None)

    def _objective(
        self, speed_rpm: float, weights: Weights | None, g: np.ndarray, modes: Any
    ) -> PerformanceIndex:
        s = self.settings
        return PerformanceIndex(
            self.system, speed_rpm, weights, s.n_modes, s.control, s.z0,
            start_modes=modes, **self.system.split(g),
        )  # fmt: skip

    def ask(self) -> np.ndarray:
        """The gains to evaluate J at (in state ``"evaluate"``)."""
        assert self.state == "evaluate"
        return self._stepper.ask() if self._stepper is not None else self._gains

    def tell(self, ev: Evaluation | NumericalError) -> None:
        """The evaluation at :meth:`ask`'s gains, or the NumericalError it raised."""
        if isinstance(ev, NumericalError):
            self._fail(ev)
            return
        if ev.gradient is not None and not self._all_free:
            # fixed gains: the steppers see no slope along them
            ev = replace(ev, gradient=ev.gradient * self._free)
        try:
            if self._stepper is None:
                self._begin(ev)
            else:
                self._stepper.tell(ev)
        except NumericalError as error:  # e.g. the final check of a restart's end
            self._fail(error)
            return
        if self._stepper is not None and self._stepper.done:
            self._last, self._stepper = self._stepper, None
            self.iterations += self._last.iterations
            self.state = "check"

    def _begin(self, ev: Evaluation) -> None:
        """A start is evaluated: the run's first, or that of a restart."""
        if self._first is None:
            if not ev.stable:
                self._fail(
                    UnstableSystemError(f"start gains are unstable: {ev.reason}")
                )
                return
            self._first = ev
            self._note(0, ev)
        elif not ev.stable or self.iterations >= self.settings.max_iter:
            self._finish()
            return
        self._stepper = self._new_stepper(ev)

    def _new_stepper(self, start: Evaluation) -> Stepper:
        s, left, offset = (
            self.settings,
            self.settings.max_iter - self.iterations,
            self.iterations,
        )
        if s.method == "paper":
            return PaperStep(start, self._scale, s.eps_r, left, self._note, offset)
        if s.method == "armijo":
            return ArmijoStep(start, self._scale, s.tol, left, self._note, offset)
        if self._bounds is None:  # checked once the start is known to be stable
            self._bounds = _bounds(self.system, self.start, self._bounds_asked)
            fixed = self._free == 0  # a fixed gain: low = high = its start
            self._bounds[fixed] = self.start[fixed, None]
            for name, low, free in zip(
                self.system.gain_names, self._bounds[:, 0], self._free
            ):
                if name in self.system.corner_names and not low > 0:
                    raise ValueError(
                        f"bounds: the low bound of {name} must be > 0 [Hz] (a corner "
                        f"frequency), got {low:g}"
                    )
                if free and name.startswith("ki") and not low > 0:
                    raise ValueError(
                        f"bounds: the low bound of {name} must be > 0 [1/s], got "
                        f"{low:g} (at ki = 0 the integrator's mode is born: J is not "
                        "differentiable there)"
                    )
        if s.method == "lbfgsb":
            return LbfgsbStep(start, self._bounds, s.tol, left, self._note, offset)
        return SlsqpStep(
            start, self._bounds, s.tol, left, self._note, offset,
            constraints=self._sensitivity_constraints,
        )  # fmt: skip

    def _sensitivity_speeds(self) -> np.ndarray:
        s = self.settings
        speeds = s.sensitivity_speeds_rpm or (self.objective.speed_rpm,)
        return np.array(speeds, dtype=float)

    def _sensitivity_constraints(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """1 - peak |S_b| / limit at every constraint speed and bearing (its y and z
        axes share the peak), and the gradient (eq. 2-22 at the peak frequency:
        d|S|/dw = 0 there); gains where the peaks cannot be computed count as
        violated."""
        limit = self.settings.max_sensitivity
        assert limit is not None
        key = g.tobytes()
        if self._last_constraints[0] == key:  # SLSQP asks values and jacobian apart
            return self._last_constraints[1]
        speeds = self._sensitivity_speeds()
        nb = self._nb
        try:
            found = peaks(self.system, speeds, g, self.settings.band_hz, gradient=True)
        except (NumericalError, UnstableSystemError):  # no margin there: violated
            m = speeds.size * nb
            return -np.ones(m), np.zeros((m, self.system.n_gains))
        values = 1.0 - np.asarray(found.peak).reshape(-1) / limit
        jac = -np.vstack([np.asarray(d) for d in found.gradient]) / limit
        self._last_constraints = (key, (values, jac))
        return values, jac

    @property
    def history(self) -> list[dict[str, Any]]:
        """The accepted iterates so far, ``{"iteration", "J", "kp", "kd", ...}``
        (built on demand: a sweep's descents only need them at the end)."""
        new = self._steps[len(self._history) :]
        if new:  # (the gain vectors to plain floats at once)
            corners = self.system.corner_names
            rows = np.array([g for _, _, g in new]).tolist()
            for (i, J, _), g in zip(new, rows):
                self._history.append(_record(i, J, g, self._nb, corners))
        return self._history

    def _note(self, i: int, ev: Evaluation) -> None:
        self._steps.append((i, ev.J, ev.gains.copy()))  # (a caller may change ev's)
        if self._callback is not None:
            self._callback(self.history[-1])

    def check(self) -> None:
        """In state ``"check"``: are the retained modes still the lowest? If not,
        restart from the best point with the new set."""
        last = self._last
        assert self.state == "check" and last is not None
        try:
            current = self.objective.retained_set_is_current(last.best)
            if current or self.restarts >= MAX_RESTARTS or last.iterations == 0:
                self._finish()
                return
            self.restarts += 1
            old, g = self.objective, last.best.gains
            self._counts[0] += old.n_evaluations
            self._counts[1] += old.n_full_solves
            self.objective = self._objective(old.speed_rpm, old.weights, g, None)
        except NumericalError as error:
            self._fail(error)
            return
        self._gains = g
        self.state = "evaluate"

    def close(self) -> None:
        """Stop (an interrupted sweep): ends a running L-BFGS-B thread."""
        if self._stepper is not None:
            self._stepper.close()

    def _fail(self, error: UnstableSystemError | NumericalError) -> None:
        self.close()
        self.error, self.state = error, "done"

    def _finish(self) -> None:
        """The result at the best point, with the full model's stability."""
        last, first, f = self._last, self._first, self.objective
        assert last is not None and first is not None
        best, converged, reason = last.best, last.converged, last.reason
        full: float | None = None
        stable_full = bool(self.system._core.energy_stable(best.gains))
        if self._full_margin or not stable_full:
            full = f.full_max_real(best.gains)
            stable_full = full < 0
        if not stable_full:
            converged = False
            reason += (
                f"; but the full model is unstable at the final gains "
                f"(max Re lambda = {full:.6g} 1/s)"
            )
        achieved, active = None, []
        limit = self.settings.max_sensitivity
        if limit is not None:
            speeds = self._sensitivity_speeds()
            found = peaks(self.system, speeds, best.gains, self.settings.band_hz)
            peak = np.asarray(found.peak)
            freq = np.asarray(found.frequency) / (2 * np.pi)
            achieved = float(peak.max())
            active = [
                {"speed_rpm": float(v), "bearing": b + 1, "axis": axis,
                 "peak": float(peak[k, b]), "frequency_hz": float(freq[k, b])}
                for k, v in enumerate(speeds)
                for b in range(self._nb)
                for axis in ("y", "z")
                if peak[k, b] >= limit * (1 - 1e-4)
            ]  # fmt: skip
            if achieved > limit * (1 + 1e-6):
                converged = False
                reason += (
                    f"; but the sensitivity limit is not met (peak {achieved:.6g} > "
                    f"{limit:g})"
                )
        settings = {"weights": f.weights.to_dict(), **self.settings.to_dict()}
        if self._bounds is not None:
            settings["bounds"] = self._bounds.tolist()
        settings["restarts"] = self.restarts
        assert best.gradient is not None
        assert self.settings.method is not None  # Settings.checked chose it
        self.result = OptimizationResult(
            method=self.settings.method,
            speed_rpm=f.speed_rpm,
            gains=best.gains.copy(),
            J=best.J,
            J_start=first.J,
            gradient=best.gradient.copy(),
            iterations=self.iterations,
            evaluations=self._counts[0] + f.n_evaluations,
            full_solves=self._counts[1] + f.n_full_solves,
            converged=converged,
            reason=reason,
            history=self.history,
            max_real=best.max_real,
            stable_full=stable_full,
            max_real_full=full,
            settings=settings,
            max_sensitivity=achieved,
            active=active,
            n_bearings=self._nb,
            corner_names=tuple(self.system.corner_names),
        )
        self.state = "done"


def _static_stiffness(support: Any) -> float:
    """A passive support's static stiffness [N/m]: k, or in series with its
    pedestal's k_p, k k_p / (k + k_p)."""
    k, ped = support.stiffness, support.pedestal
    if ped is None:
        return float(k)
    total = k + ped.stiffness
    return float(k * ped.stiffness / total) if total != 0 else math.inf


def optimize(
    system: RotorSystem,
    speed_rpm: float,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    ki: Gains | None = None,
    method: str | None = None,
    weights: Weights | None = None,
    n_modes: int = 10,
    control: str = "kappa",
    z0: str = "impulse",
    alpha_p: float = 0.7,
    alpha_d: float = 5e-6,
    eps_r: float = 1e-3,
    tol: float = 1e-10,
    max_iter: int = 1000,
    bounds: Sequence[tuple[float, float]] | None = None,
    full_margin: bool = False,
    callback: Callable[[dict[str, Any]], None] | None = None,
    start_modes: Any = None,
    max_sensitivity: float | None = None,
    sensitivity_speeds_rpm: Sequence[float] | None = None,
    band_hz: Sequence[float] = BAND_HZ,
    params: Sequence[str] | str | None = None,
    alpha_i: float = 0.7,
    corners: Mapping[str, float] | None = None,
) -> OptimizationResult:
    """Optimize the PD gains at one speed by minimizing J (eq. 3-4).

    Parameters
    ----------
    system : RotorSystem
    speed_rpm : float
        Rotor speed [rpm].
    kp, kd : sequences, optional
        Start gains per bearing (default: the model's nominal gains).
    ki : sequence, optional
        Start integral gains [1/s] of a controlled model (default: nominal, or 0).
    method : {"paper", "armijo", "lbfgsb", "constrained"}, optional
        See the module docstring. Default: "paper", or "constrained" when
        ``max_sensitivity`` is given (the only method that honours it).
    weights : Weights, optional
        S1, S2, T (default: the paper's, :meth:`Weights.paper`).
    n_modes : int
        Retained modes (10: 1B .. 5F, as the paper).
    control, z0 : str
        Conventions of J, see :mod:`ambopt.objective`.
    alpha_p, alpha_d : float
        Steps for the P and D gains (``"paper"``), and the scaling of the descent
        direction d = -diag(alpha) grad J (``"armijo"``).
    eps_r : float
        Stopping tolerance on the relative change of J (``"paper"``).
    tol : float
        Stopping tolerance on the relative change of J (``"armijo"``, and scipy's
        ``ftol`` for ``"lbfgsb"``).
    max_iter : int
        Most gain updates.
    bounds : sequence of (low, high), optional
        Gain bounds for ``"lbfgsb"``, in the order of the gain vector. Default:
        [0.25, 4] x the start gain, and P gains above 1.001 x the gain where the
        static stiffness at the bearing's node (k_y + kappa kp and the passive
        supports' k there) vanishes, but not above the start (and none for a start
        below that gain: the rotor is then held elsewhere).
    full_margin : bool
        Also compute the largest Re lambda of all modes of the full model at the
        final gains (a dense eigen-solve). Its stability is checked in any case.
    callback : callable, optional
        Called with each history record (for ``"lbfgsb"`` from the thread that
        runs scipy, after the start's record).
    start_modes : _core.TrackedModes, optional
        The retained modes at the start gains (see :class:`PerformanceIndex`).
    max_sensitivity : float, optional
        Upper limit (> 1) on the ISO 14839-3 sensitivity peak of every control axis
        (e.g. 3.0, the zone A/B boundary), kept by ``"constrained"``.
    sensitivity_speeds_rpm : sequence of float, optional
        Speeds [rpm] where the limit holds (default: the design speed).
    band_hz : (low, high)
        Frequencies searched for the peaks [Hz].
    params : sequence of str or str, optional
        The free gains: kinds ("kp", "kd", "ki": every bearing's) or single gains
        ("kp1", "ki2"), or a comma-separated string; the others stay at their
        start. Default: kp and kd (the paper's).
    alpha_i : float
        Step of the integral gains, like alpha_p (``"paper"``, ``"armijo"``).
    corners : mapping, optional
        Start values [Hz] of free controller corners by name (default: the
        model's). Freed in ``params`` (e.g. ``"kp,kd,amplifier_hz"``), they are
        optimized by ``"lbfgsb"`` (the default then) or ``"constrained"``; the
        result's :attr:`~OptimizationResult.corners` are the tuned values.

    Raises
    ------
    UnstableSystemError
        If the start gains are unstable (retained modes or the full model).
    NumericalError
        If a solve fails.
    ValueError
        For bad arguments.
    """
    settings = Settings.checked(
        system, method=method, n_modes=n_modes, control=control, z0=z0,
        alpha_p=alpha_p, alpha_d=alpha_d, eps_r=eps_r, tol=tol, max_iter=max_iter,
        max_sensitivity=max_sensitivity, band_hz=band_hz,
        sensitivity_speeds_rpm=sensitivity_speeds_rpm, params=params, alpha_i=alpha_i,
    )  # fmt: skip
    run = Optimization(
        system, speed_rpm, system.gains(kp, kd, ki, corners), weights, settings,
        start_modes=start_modes, bounds=bounds, full_margin=full_margin,
        callback=callback,
    )  # fmt: skip
    drive([run])
    if run.error is not None:
        raise run.error
    assert run.result is not None
    return run.result


def _bounds(
    system: RotorSystem,
    g0: np.ndarray,
    bounds: Sequence[tuple[float, float]] | None,
) -> np.ndarray:
    nb, n = system.n_bearings, system.n_gains
    if bounds is None:
        # [0.25, 4] x the start gain; a zero start gain gets [0, 4 x] the largest
        # start gain of its kind (P, D or I); integral gains all zero get [0, 4 x
        # 2 pi 10 Hz x] the largest P gain (an integral corner up to 40 Hz); a
        # free corner (> 0) [0.25, 4] x its start
        size = np.abs(g0).copy()
        for k in range((n - len(system.corner_names)) // max(nb, 1)):
            part = slice(k * nb, (k + 1) * nb)
            zero = size[part] == 0
            fallback = (1.0, 1e-3, 2 * np.pi * 10 * (np.abs(g0[:nb]).max() or 1.0))[k]
            size[part][zero] = np.abs(g0[part]).max() or fallback
        low = np.where(g0 == 0, 0.0, 0.25 * size)
        high = 4.0 * size
        # P gains above 1.001 x where the static stiffness at the bearing's node,
        # k_y + kappa kp plus the passive supports' k there, vanishes (not above
        # the start; none if the start is below it: the rotor is then held
        # elsewhere, and the start is stable)
        passive = system.model.passive_bearings
        for b, bearing in enumerate(system.model.bearings):
            k_static = bearing.position_stiffness + sum(
                _static_stiffness(s) for s in passive if s.node == bearing.node
            )
            kp_zero = -k_static / bearing.kappa
            if k_static < 0 and g0[b] > kp_zero:
                low[b] = max(low[b], min(1.001 * kp_zero, g0[b]))
        out = np.column_stack([low, high])
    else:
        try:
            out = np.array(bounds, dtype=float)
        except (TypeError, ValueError):
            out = np.zeros((0, 0))
        if out.shape != (n, 2) or not np.all(np.isfinite(out)):
            raise ValueError(
                f"bounds must be {n} finite (low, high) pairs, got {bounds!r}"
            )
    if not np.all(out[:, 0] < out[:, 1]):
        raise ValueError(f"bounds need low < high, got {out.tolist()}")
    if not np.all((out[:, 0] <= g0) & (g0 <= out[:, 1])):
        raise ValueError(
            f"start gains {g0.tolist()} must lie within the bounds {out.tolist()}"
        )
    return out
