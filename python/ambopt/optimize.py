"""PD-gain optimization on the performance index J (paper Section 3.2 and 4).

Three methods share one objective (:class:`~ambopt.objective.PerformanceIndex`,
whose retained modes are continued from iterate to iterate):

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
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt.errors import UnstableSystemError
from ambopt.objective import Evaluation, PerformanceIndex, Weights

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["METHODS", "OptimizationResult", "optimize"]

METHODS = ("paper", "armijo", "lbfgsb")


@dataclass(frozen=True)
class OptimizationResult:
    """Outcome of one PD-gain optimization.

    Attributes
    ----------
    method : str
    speed_rpm : float
    gains : ndarray
        Final gains [kp_1 .. kp_nb, kd_1 .. kd_nb] (kd in s).
    J, J_start : float
        Performance index at the final and at the start gains.
    gradient : ndarray
        dJ/dk at the final gains.
    iterations : int
        Gain updates made (for ``"paper"``: before its stopping test passed).
    evaluations : int
        Evaluations of J (each with its gradient) at distinct gains.
    full_solves : int
        Full eigen-solves (the start, fallbacks of the mode continuation, and the
        stability checks of the full model at the start and the end).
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

    @property
    def kp(self) -> np.ndarray:
        return self.gains[: len(self.gains) // 2]

    @property
    def kd(self) -> np.ndarray:
        return self.gains[len(self.gains) // 2 :]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: "kp", "kd", "J", "iterations", "evaluations", "converged",
        "reason", "history" and the other attributes."""
        return {
            "method": self.method,
            "speed_rpm": self.speed_rpm,
            "kp": [float(x) for x in self.kp],
            "kd": [float(x) for x in self.kd],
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
            lines.append(
                f"  bearing {i + 1}: kp {start['kp'][i]:.4g} -> {self.kp[i]:.4g}, "
                f"kd {start['kd'][i]:.4g} -> {self.kd[i]:.4g} s"
            )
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
        from ambopt.plot import plot_convergence

        return plot_convergence(self, directory, reference)


def _record(i: int, ev: Evaluation, nb: int) -> dict[str, Any]:
    return {
        "iteration": i,
        "J": float(ev.J),
        "kp": [float(x) for x in ev.gains[:nb]],
        "kd": [float(x) for x in ev.gains[nb:]],
    }


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number > 0, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0, got {v}")
    return v


def _count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if not 1 <= int(value) <= 1_000_000:
        raise ValueError(f"{name} must be in [1, 1000000], got {value}")
    return int(value)


def optimize(
    system: RotorSystem,
    speed_rpm: float,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    method: str = "paper",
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
    _batch: Callable[..., Any] | None = None,
) -> OptimizationResult:
    """Optimize the PD gains at one speed by minimizing J (eq. 3-4).

    Parameters
    ----------
    system : RotorSystem
    speed_rpm : float
        Rotor speed [rpm].
    kp, kd : sequences, optional
        Start gains per bearing (default: the model's nominal gains).
    method : {"paper", "armijo", "lbfgsb"}
        See the module docstring.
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
        bearing stiffness k_y + kappa kp vanishes.
    full_margin : bool
        Also compute the largest Re lambda of all modes of the full model at the
        final gains (a dense eigen-solve). Its stability is checked in any case.
    callback : callable, optional
        Called with each history record.
    start_modes : _core.TrackedModes, optional
        The retained modes at the start gains (see :class:`PerformanceIndex`).

    Raises
    ------
    UnstableSystemError
        If the start gains are unstable (retained modes or the full model).
    ValueError
        For bad arguments.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    alpha_p = _positive("alpha_p", alpha_p)
    alpha_d = _positive("alpha_d", alpha_d)
    eps_r = _positive("eps_r", eps_r)
    tol = _positive("tol", tol)
    max_iter = _count("max_iter", max_iter)
    objective = PerformanceIndex(
        system, speed_rpm, weights, n_modes, control, z0, kp=kp, kd=kd,
        start_modes=start_modes, batch=_batch,
    )  # fmt: skip
    nb = system.n_bearings
    g0 = system.gains(kp, kd)
    start = objective.evaluate(g0)
    if not start.stable:
        raise UnstableSystemError(f"start gains are unstable: {start.reason}")
    scale = np.concatenate([np.full(nb, alpha_p), np.full(nb, alpha_d)])
    history = [_record(0, start, nb)]
    if callback is not None:
        callback(history[0])

    def note(i: int, ev: Evaluation) -> None:
        history.append(_record(i, ev, nb))
        if callback is not None:
            callback(history[-1])

    settings: dict[str, Any] = {
        "weights": objective.weights.to_dict(),
        "n_modes": objective.n_modes,
        "control": control,
        "z0": z0,
        "max_iter": max_iter,
    }
    if method == "paper":
        settings.update(alpha_p=alpha_p, alpha_d=alpha_d, eps_r=eps_r)
    elif method == "armijo":
        settings.update(alpha_p=alpha_p, alpha_d=alpha_d, tol=tol)
    else:
        b = _bounds(system, g0, bounds)
        settings.update(tol=tol, bounds=b.tolist())
    iterations, restarts = 0, 0
    while True:
        left = max_iter - iterations
        if method == "paper":
            best, its, converged, reason = _paper(
                objective, start, scale, eps_r, left, note, iterations
            )
        elif method == "armijo":
            best, its, converged, reason = _armijo(
                objective, start, scale, tol, left, note, iterations
            )
        else:
            best, its, converged, reason = _lbfgsb(
                objective, start, b, tol, left, note, iterations
            )
        iterations += its
        # The retained modes were continued from iterate to iterate: check that
        # they are still the lowest at the end (a mode may have crossed into the
        # lowest n_modes). If not, go on from here with the new set.
        if objective.retained_set_is_current(best) or restarts >= 3 or its == 0:
            break
        restarts += 1
        objective = PerformanceIndex(
            system, speed_rpm, weights, n_modes, control, z0,
            kp=best.gains[:nb], kd=best.gains[nb:], batch=_batch,
        )  # fmt: skip
        start = objective.evaluate(best.gains)
        if not start.stable or iterations >= max_iter:
            break
    settings["restarts"] = restarts
    # The full model: the energy certificate (O(n)), or its eigenvalues.
    full: float | None = None
    stable_full = system.energy_stable(best.gains[:nb], best.gains[nb:])
    if full_margin or not stable_full:
        full = objective.full_max_real(best.gains)
        stable_full = full < 0
    if not stable_full:
        converged = False
        reason += (
            f"; but the full model is unstable at the final gains "
            f"(max Re lambda = {full:.6g} 1/s)"
        )
    assert best.gradient is not None
    return OptimizationResult(
        method=method,
        speed_rpm=objective.speed_rpm,
        gains=best.gains.copy(),
        J=best.J,
        J_start=start.J,
        gradient=best.gradient.copy(),
        iterations=iterations,
        evaluations=objective.n_evaluations,
        full_solves=objective.n_full_solves,
        converged=converged,
        reason=reason,
        history=history,
        max_real=best.max_real,
        stable_full=stable_full,
        max_real_full=full,
        settings=settings,
    )


Note = Callable[[int, Evaluation], None]


def _paper(
    f: PerformanceIndex,
    start: Evaluation,
    scale: np.ndarray,
    eps_r: float,
    max_iter: int,
    note: Note,
    offset: int = 0,
) -> tuple[Evaluation, int, bool, str]:
    """Section 3.2: k(i+1) = k(i) - alpha grad J(k(i)) until the relative change
    of J is at most eps_R."""
    ev = start
    for i in range(1, max_iter + 1):
        assert ev.gradient is not None
        new = f.evaluate(ev.gains - scale * ev.gradient)
        if not new.stable:
            return (
                ev,
                i - 1,
                False,
                f"step {offset + i} left the stable region ({new.reason})",
            )
        note(offset + i, new)
        if abs(new.J - ev.J) <= eps_r * abs(ev.J):
            return new, i, True, f"|J(i) - J(i-1)| / |J(i-1)| <= eps_R = {eps_r:g}"
        ev = new
    return ev, max_iter, False, f"max_iter = {max_iter} reached"


def _armijo(
    f: PerformanceIndex,
    start: Evaluation,
    scale: np.ndarray,
    tol: float,
    max_iter: int,
    note: Note,
    offset: int = 0,
) -> tuple[Evaluation, int, bool, str]:
    """Scaled steepest descent with backtracking: a step is accepted only at a stable
    point with J(k + t d) <= J(k) + 1e-4 t grad J . d."""
    ev, t = start, 1.0
    for i in range(1, max_iter + 1):
        assert ev.gradient is not None
        d = -scale * ev.gradient
        slope = float(ev.gradient @ d)
        if not slope < 0:
            return ev, i - 1, True, "the gradient vanishes"
        t = min(2.0 * t, 1e6)  # try a longer step than the last accepted one
        for _ in range(60):
            new = f.evaluate(ev.gains + t * d)
            if new.stable and ev.J + 1e-4 * t * slope >= new.J:
                break
            t *= 0.5
        else:
            return ev, i - 1, False, "line search found no decrease"
        if new.J == ev.J:
            return ev, i - 1, True, "no further decrease (round-off)"
        note(offset + i, new)
        change = abs(new.J - ev.J) / abs(ev.J)
        ev = new
        if change <= tol:
            return ev, i, True, f"relative change of J <= tol = {tol:g}"
    return ev, max_iter, False, f"max_iter = {max_iter} reached"


class _OneBlasThread:
    """BLAS on one thread while any holder is inside (process-wide, so counted: the
    first to enter sets the limit, the last to leave restores what was there, also
    when optimizations on several Python threads enter and leave interleaved)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holders = 0
        self._limiter: Any = None

    def __enter__(self) -> None:
        with self._lock:
            if self._holders == 0:
                import scipy.optimize  # noqa: F401  (loads scipy's BLAS first)
                from threadpoolctl import threadpool_limits

                self._limiter = threadpool_limits(limits=1, user_api="blas")
            self._holders += 1

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._holders -= 1
            if self._holders == 0:
                self._limiter.restore_original_limits()
                self._limiter = None


_ONE_BLAS_THREAD = _OneBlasThread()


def one_blas_thread() -> _OneBlasThread:
    """A context with BLAS on one thread. scipy's L-BFGS-B makes many tiny BLAS
    calls, each ~6x slower with a multi-threaded OpenBLAS on a 2-core machine
    (thread wake-ups): 112 ms against 18 ms for one optimization here."""
    return _ONE_BLAS_THREAD


def _bounds(
    system: RotorSystem,
    g0: np.ndarray,
    bounds: Sequence[tuple[float, float]] | None,
) -> np.ndarray:
    nb = system.n_bearings
    if bounds is None:
        # [0.25, 4] x the start gain; a zero start gain gets [0, 4 x] the largest
        # start gain of its kind (P or D)
        size = np.abs(g0).copy()
        for part in (slice(0, nb), slice(nb, 2 * nb)):
            zero = size[part] == 0
            size[part][zero] = np.abs(g0[part]).max() or (
                1.0 if part.start == 0 else 1e-3
            )
        low = np.where(g0 == 0, 0.0, 0.25 * size)
        high = 4.0 * size
        for b, bearing in enumerate(system.model.bearings):
            if bearing.position_stiffness < 0:
                kp_zero = -bearing.position_stiffness / bearing.kappa
                low[b] = max(low[b], 1.001 * kp_zero)
        out = np.column_stack([low, high])
    else:
        try:
            out = np.array(bounds, dtype=float)
        except (TypeError, ValueError):
            out = np.zeros((0, 0))
        if out.shape != (2 * nb, 2) or not np.all(np.isfinite(out)):
            raise ValueError(
                f"bounds must be {2 * nb} finite (low, high) pairs, got {bounds!r}"
            )
    if not np.all(out[:, 0] < out[:, 1]):
        raise ValueError(f"bounds need low < high, got {out.tolist()}")
    if not np.all((out[:, 0] <= g0) & (g0 <= out[:, 1])):
        raise ValueError(
            f"start gains {g0.tolist()} must lie within the bounds {out.tolist()}"
        )
    return out


def _lbfgsb(
    f: PerformanceIndex,
    start: Evaluation,
    bounds: np.ndarray,
    tol: float,
    max_iter: int,
    note: Note,
    offset: int = 0,
) -> tuple[Evaluation, int, bool, str]:
    """scipy's L-BFGS-B on x = k / |k0|. An unstable trial point (J = inf) is
    answered with a steep quadratic wall around the last stable point, which makes
    the line search backtrack; the result is the best stable point evaluated."""
    from scipy.optimize import minimize

    # scaled variables x = k / s: the start gains, or the bound widths for zeros
    s = np.where(
        start.gains != 0, np.abs(start.gains), (bounds[:, 1] - bounds[:, 0]) / 4
    )
    best = [start]
    stable = [start]

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        ev = f.evaluate(x * s)
        if ev.stable:
            assert ev.gradient is not None
            stable[0] = ev
            if ev.J < best[0].J:
                best[0] = ev
            return ev.J, ev.gradient * s
        anchor = stable[0]
        dx = x - anchor.gains / s
        wall = 10.0 * abs(anchor.J) + 1.0
        c = wall / max(float(dx @ dx), 1e-300)
        return anchor.J + c * float(dx @ dx), 2.0 * c * dx

    iterations = [0]

    def record(x: np.ndarray) -> None:
        iterations[0] += 1
        ev = f.evaluate(x * s)
        note(offset + iterations[0], ev)

    with one_blas_thread():
        res = minimize(
            fun,
            start.gains / s,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds / s[:, None],
            callback=record,
            options={"maxiter": max_iter, "ftol": tol, "gtol": 1e-12},
        )
    return best[0], iterations[0], bool(res.success), f"scipy: {res.message}"
