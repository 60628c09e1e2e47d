"""The descent methods over the gains, each written once as an ask/tell stepper.

A stepper starts from a stable :class:`~ambopt.objective.Evaluation`, proposes the
next trial gains (:meth:`ask`) and is told their evaluation (:meth:`tell`), until
it is ``done``; then ``best`` is its result, ``iterations`` the gain updates made,
``converged`` and ``reason`` why it stopped. Accepted iterates are reported to the
``note(iteration, evaluation)`` callable it was given. Steppers do not evaluate
anything themselves, so one optimization drives one stepper and a sweep drives
many, their trial points evaluated together in one batched call of the core
(:mod:`ambopt.lockstep`).

- :class:`PaperStep`: the paper's steepest descent (Section 3.2) with fixed steps.
- :class:`ArmijoStep`: the same scaled direction with a backtracking line search
  that accepts only stable points of sufficient decrease.
- :class:`LbfgsbStep`: scipy's L-BFGS-B, which keeps its own control flow: it runs
  on a thread of its own, and each of its evaluations is handed over as an ask.
- :class:`SlsqpStep`: scipy's SLSQP the same way, under inequality constraints (the
  ISO 14839-3 sensitivity limit of ``optimize(max_sensitivity=...)``).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ambopt.objective import Evaluation

__all__ = [
    "ArmijoStep",
    "LbfgsbStep",
    "PaperStep",
    "SlsqpStep",
    "Stepper",
    "one_blas_thread",
]

Note = Callable[[int, Evaluation], None]


class Stepper(Protocol):
    """What a descent method offers its driver."""

    done: bool
    converged: bool
    reason: str
    best: Evaluation
    iterations: int

    def ask(self) -> np.ndarray:
        """The next trial gains (only while not ``done``)."""
        ...

    def tell(self, ev: Evaluation) -> None:
        """The evaluation at the gains of the last :meth:`ask`."""
        ...

    def close(self) -> None:
        """Stop early (an interrupted sweep); a no-op when done."""
        ...


class _Finish:
    """The common end of the steppers: result, iteration count, reason."""

    done = False
    converged = False
    reason = ""
    iterations = 0

    def _finish(self, best: Evaluation, its: int, converged: bool, reason: str) -> None:
        self.best, self.iterations = best, its
        self.converged, self.reason, self.done = converged, reason, True

    def close(self) -> None:
        pass


class PaperStep(_Finish):
    """Section 3.2: k(i+1) = k(i) - alpha grad J(k(i)) (alpha_p for the P gains,
    alpha_d for the D gains, ``scale``) until the relative change of J is at most
    eps_R. No safeguard: a step into instability ends the run, with the last stable
    iterate as the result.

    ``offset`` is the number of iterations made before (the iteration numbers of
    ``note`` and of the reasons continue from it after a restart).
    """

    def __init__(
        self,
        start: Evaluation,
        scale: np.ndarray,
        eps_r: float,
        max_iter: int,
        note: Note,
        offset: int = 0,
    ) -> None:
        self.best = self._ev = start
        self._scale, self._eps_r, self._max_iter = scale, eps_r, max_iter
        self._note, self._offset = note, offset
        self._i = 1  # the iteration whose step is being tried

    def ask(self) -> np.ndarray:
        assert self._ev.gradient is not None
        return self._ev.gains - self._scale * self._ev.gradient

    def tell(self, new: Evaluation) -> None:
        ev, i = self._ev, self._i
        if not new.stable:
            reason = f"step {self._offset + i} left the stable region ({new.reason})"
            self._finish(ev, i - 1, False, reason)
            return
        self._note(self._offset + i, new)
        if abs(new.J - ev.J) <= self._eps_r * abs(ev.J):
            reason = f"|J(i) - J(i-1)| / |J(i-1)| <= eps_R = {self._eps_r:g}"
            self._finish(new, i, True, reason)
        elif i == self._max_iter:
            self._finish(new, i, False, f"max_iter = {self._max_iter} reached")
        else:
            self._ev, self._i = new, i + 1


class ArmijoStep(_Finish):
    """Scaled steepest descent d = -diag(alpha) grad J with backtracking: a step is
    accepted only at a stable point with J(k + t d) <= J(k) + 1e-4 t grad J . d;
    each iteration first tries twice the last accepted step (at most 1e6), and gives
    up after 60 halvings."""

    MAX_HALVINGS = 60
    MAX_STEP = 1e6
    SUFFICIENT_DECREASE = 1e-4

    def __init__(
        self,
        start: Evaluation,
        scale: np.ndarray,
        tol: float,
        max_iter: int,
        note: Note,
        offset: int = 0,
    ) -> None:
        self.best = self._ev = start
        self._scale, self._tol, self._max_iter = scale, tol, max_iter
        self._note, self._offset = note, offset
        self._i, self._t = 0, 1.0
        self._begin_iteration()

    def _begin_iteration(self) -> None:
        ev = self._ev
        assert ev.gradient is not None
        self._i += 1
        self._d = -self._scale * ev.gradient
        self._slope = float(ev.gradient @ self._d)
        if not math.isfinite(self._slope):
            self._finish(ev, self._i - 1, False, "the gradient is not finite")
            return
        if not self._slope < 0:
            self._finish(ev, self._i - 1, True, "the gradient vanishes")
            return
        self._t = min(2.0 * self._t, self.MAX_STEP)  # longer than the last accepted
        self._halvings = 0

    def ask(self) -> np.ndarray:
        return self._ev.gains + self._t * self._d

    def tell(self, new: Evaluation) -> None:
        ev, i = self._ev, self._i
        if not (
            new.stable
            and ev.J + self.SUFFICIENT_DECREASE * self._t * self._slope >= new.J
        ):
            self._t *= 0.5  # backtrack
            self._halvings += 1
            if self._halvings == self.MAX_HALVINGS:
                self._finish(ev, i - 1, False, "line search found no decrease")
            return
        if new.J == ev.J:
            self._finish(ev, i - 1, True, "no further decrease (round-off)")
            return
        self._note(self._offset + i, new)
        change = abs(new.J - ev.J) / abs(ev.J)
        self._ev = new
        if change <= self._tol:
            self._finish(new, i, True, f"relative change of J <= tol = {self._tol:g}")
        elif i == self._max_iter:
            self._finish(new, i, False, f"max_iter = {self._max_iter} reached")
        else:
            self._begin_iteration()


class _StoppedError(Exception):
    """Raised in an L-BFGS-B thread whose stepper was closed."""


class _ScipyStep(_Finish):
    """A scipy minimizer on x = k / s (s: the start gains, or a quarter of the bound
    width for zero gains), with gain bounds.

    scipy keeps its own control flow, so it runs on a thread of this stepper: each
    evaluation it asks for is handed to the driver as an :meth:`ask`, and the thread
    waits until :meth:`tell` answers (one thread runs at a time: the hand-over is
    synchronous). An unstable trial point (J = inf) is answered with a steep
    quadratic wall around the last stable point, which makes the line search
    backtrack. Subclasses name the method, its options and how the result is chosen.
    """

    METHOD = ""

    def __init__(
        self,
        start: Evaluation,
        bounds: np.ndarray,
        tol: float,
        max_iter: int,
        note: Note,
        offset: int = 0,
    ) -> None:
        self.best = start
        self._start, self._bounds = start, bounds
        self._tol, self._max_iter = tol, max_iter
        self._note, self._offset = note, offset
        self._ask: np.ndarray | None = None
        self._answer: Evaluation | None = None
        self._error: BaseException | None = None
        self._stop = False
        self._main_turn = threading.Event()  # the thread waits for an answer, or ended
        self._thread_turn = threading.Event()  # an answer (or the stop) is there
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        try:
            self._wait_for_thread()
        except BaseException:  # an interrupt before the driver holds this stepper
            self.close()
            raise

    def ask(self) -> np.ndarray:
        assert self._ask is not None
        return self._ask

    def tell(self, ev: Evaluation) -> None:
        self._answer = ev
        self._thread_turn.set()
        self._wait_for_thread()

    def close(self) -> None:
        if self._thread.is_alive():
            self._stop = True
            self._thread_turn.set()
            self._thread.join()

    def _wait_for_thread(self) -> None:
        self._main_turn.wait()
        self._main_turn.clear()
        if self._error is not None:  # raised in the thread (e.g. by a callback)
            error, self._error = self._error, None
            self._thread.join()
            raise error

    def _evaluate(self, gains: np.ndarray) -> Evaluation:
        """On the thread: hand ``gains`` to the driver and wait for the answer."""
        if self._answer is not None and np.array_equal(self._answer.gains, gains):
            return self._answer  # scipy's callback asks for the last point again
        self._ask = gains
        self._main_turn.set()
        self._thread_turn.wait()
        self._thread_turn.clear()
        if self._stop:
            raise _StoppedError
        assert self._answer is not None
        return self._answer

    def _run(self) -> None:
        try:
            with one_blas_thread():
                self._minimize()
        except _StoppedError:
            pass
        except BaseException as error:  # re-raised on the driver's thread
            self._error = error
        finally:
            self._main_turn.set()

    def _options(self) -> dict[str, Any]:
        raise NotImplementedError

    def _extra(self, s: np.ndarray) -> dict[str, Any]:
        """More keywords of ``minimize`` (constraints), in scaled variables."""
        return {}

    def _result(self, res: Any, s: np.ndarray, stable: Evaluation) -> Evaluation:
        """The stepper's result once scipy has stopped."""
        return self.best

    def _minimize(self) -> None:
        from scipy.optimize import minimize

        start, bounds = self._start, self._bounds
        width = bounds[:, 1] - bounds[:, 0]  # 0 for a fixed gain (low = high)
        s = np.where(
            start.gains != 0, np.abs(start.gains), np.where(width > 0, width / 4, 1.0)
        )
        scale = self._objective_scale()
        stable = [start]

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            ev = self._evaluate(x * s)
            if ev.stable:
                assert ev.gradient is not None
                stable[0] = ev
                if ev.J < self.best.J:
                    self.best = ev
                return ev.J / scale, ev.gradient * s / scale
            anchor = stable[0]
            dx = x - anchor.gains / s
            wall = 10.0 * abs(anchor.J / scale) + 1.0
            c = wall / max(float(dx @ dx), 1e-300)
            return anchor.J / scale + c * float(dx @ dx), 2.0 * c * dx

        iterations = [0]

        def record(x: np.ndarray) -> None:
            iterations[0] += 1
            self._note(self._offset + iterations[0], self._evaluate(x * s))

        res = minimize(
            fun,
            start.gains / s,
            jac=True,
            method=self.METHOD,
            bounds=bounds / s[:, None],
            callback=record,
            options=self._options(),
            **self._extra(s),
        )
        best = self._result(res, s, stable[0])
        self._finish(best, iterations[0], bool(res.success), f"scipy: {res.message}")

    def _objective_scale(self) -> float:
        return 1.0


class LbfgsbStep(_ScipyStep):
    """scipy's L-BFGS-B (see :class:`_ScipyStep`); the result is the best stable
    point evaluated."""

    METHOD = "L-BFGS-B"

    def _options(self) -> dict[str, Any]:
        return {"maxiter": self._max_iter, "ftol": self._tol, "gtol": 1e-12}


Constraints = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class SlsqpStep(_ScipyStep):
    """scipy's SLSQP on J / J(start) subject to ``constraints(gains) >= 0``, which
    returns (values (m,), jacobian (m, n_gains)) at gains: here
    1 - peak |S| / limit per axis and speed, with its exact gradient. The result is
    SLSQP's final point (a feasible one when it converged), or the last stable
    point evaluated if that one is unstable."""

    METHOD = "SLSQP"

    def __init__(
        self,
        start: Evaluation,
        bounds: np.ndarray,
        tol: float,
        max_iter: int,
        note: Note,
        offset: int = 0,
        *,
        constraints: Constraints,
    ) -> None:
        self._constraints = constraints
        super().__init__(start, bounds, tol, max_iter, note, offset)

    def _objective_scale(self) -> float:
        return abs(self._start.J) or 1.0

    def _options(self) -> dict[str, Any]:
        return {"maxiter": self._max_iter, "ftol": self._tol}

    def _extra(self, s: np.ndarray) -> dict[str, Any]:
        def values(x: np.ndarray) -> np.ndarray:
            return self._constraints(x * s)[0]

        def jacobian(x: np.ndarray) -> np.ndarray:
            return self._constraints(x * s)[1] * s

        return {"constraints": [{"type": "ineq", "fun": values, "jac": jacobian}]}

    def _result(self, res: Any, s: np.ndarray, stable: Evaluation) -> Evaluation:
        final = self._evaluate(res.x * s)
        return final if final.stable else stable


class _OneBlasThread:
    """BLAS on one thread while any holder is inside (process-wide, so counted: the
    first to enter sets the limit, the last to leave restores what was there, also
    when optimizations on several threads enter and leave interleaved)."""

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
