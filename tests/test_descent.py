"""The descent steppers (ambopt.descent) on analytic objectives, independent of the
rotor: each driven by hand through ask/tell, checked against the closed-form
iterates of the method or against scipy run directly on the same function."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from ambopt.descent import ArmijoStep, LbfgsbStep, PaperStep
from ambopt.objective import Evaluation
from scipy.optimize import minimize

A = np.diag([4.0, 1.0, 0.5, 2.0])  # J = 1/2 x^T A x + 1, minimum J = 1 at 0
X0 = np.array([1.0, -2.0, 0.5, 1.5])


def quadratic(x, unstable_beyond=math.inf):
    """An Evaluation of the quadratic; "unstable" (J inf) where |x| is too large."""
    x = np.asarray(x, float)
    if np.linalg.norm(x) > unstable_beyond:
        return Evaluation(0.0, x, math.inf, None, 1.0, "unstable here", None)
    return Evaluation(0.0, x, 0.5 * x @ A @ x + 1.0, A @ x, -1.0, "", None)


def drive(stepper, f=quadratic):
    evaluations = 0
    while not stepper.done:
        stepper.tell(f(stepper.ask()))
        evaluations += 1
    return evaluations


def test_paper_step_follows_the_closed_form_iterates_and_stops_by_eps_r():
    alpha = np.array([0.1, 0.1, 0.2, 0.2])
    notes = []
    step = PaperStep(quadratic(X0), alpha, 1e-3, 1000, lambda i, ev: notes.append(i))
    drive(step)
    # x(i) = (I - diag(alpha) A)^i x0; stop at the first i with |dJ| <= eps_R |J|
    x, J, i = X0.copy(), quadratic(X0).J, 0
    while True:
        i += 1
        x_new = x - alpha * (A @ x)
        J_new = quadratic(x_new).J
        if abs(J_new - J) <= 1e-3 * abs(J):
            break
        x, J = x_new, J_new
    assert step.converged and step.iterations == i and notes == list(range(1, i + 1))
    np.testing.assert_array_equal(step.best.gains, x_new)
    assert "eps_R = 0.001" in step.reason


def test_paper_step_ends_at_the_last_stable_iterate_when_a_step_leaves():
    step = PaperStep(quadratic(X0), np.full(4, 0.6), 1e-6, 1000, lambda i, ev: None)
    drive(step, lambda x: quadratic(x, unstable_beyond=3.0))
    # steps of 0.6 on the eigenvalue 4 diverge: |1 - 2.4| > 1
    assert (
        not step.converged and "left the stable region (unstable here)" in step.reason
    )
    assert np.linalg.norm(step.best.gains) <= 3.0


def test_paper_step_stops_at_max_iter():
    step = PaperStep(quadratic(X0), np.full(4, 1e-3), 1e-12, 5, lambda i, ev: None)
    assert drive(step) == 5
    assert not step.converged and step.reason == "max_iter = 5 reached"


def test_armijo_step_decreases_sufficiently_and_converges_to_the_minimum():
    accepted = []
    step = ArmijoStep(
        quadratic(X0), np.ones(4), 1e-14, 1000, lambda i, ev: accepted.append(ev)
    )
    drive(step, lambda x: quadratic(x, unstable_beyond=4.0))
    assert step.converged
    J = [quadratic(X0).J] + [ev.J for ev in accepted]
    assert all(b < a for a, b in zip(J, J[1:]))  # monotone
    np.testing.assert_allclose(step.best.gains, 0.0, atol=1e-6)
    assert pytest.approx(1.0, rel=1e-12) == step.best.J


def test_armijo_step_gives_up_after_60_halvings():
    step = ArmijoStep(quadratic(X0), np.ones(4), 1e-14, 1000, lambda i, ev: None)
    evaluations = drive(step, lambda x: quadratic(x, unstable_beyond=0.0))
    assert evaluations == 60 and not step.converged
    assert step.reason == "line search found no decrease" and step.iterations == 0


def test_lbfgsb_step_equals_scipy_run_directly_on_the_same_function():
    bounds = np.column_stack([X0 - 3.0, X0 + 3.0])
    step = LbfgsbStep(quadratic(X0), bounds, 1e-12, 200, lambda i, ev: None)
    drive(step)
    s = np.abs(X0)
    direct = minimize(
        lambda x: (quadratic(x * s).J, quadratic(x * s).gradient * s),
        X0 / s,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds / s[:, None],
        options={"maxiter": 200, "ftol": 1e-12, "gtol": 1e-12},
    )
    assert step.converged == direct.success
    np.testing.assert_allclose(step.best.gains, direct.x * s, rtol=0, atol=1e-12)
    assert step.reason == f"scipy: {direct.message}"


def test_lbfgsb_step_close_ends_its_thread_and_errors_reach_the_driver():
    before = threading.active_count()
    bounds = np.column_stack([X0 - 3.0, X0 + 3.0])
    step = LbfgsbStep(quadratic(X0), bounds, 1e-12, 200, lambda i, ev: None)
    step.tell(quadratic(step.ask()))
    assert threading.active_count() == before + 1 and not step.done
    step.close()
    assert threading.active_count() == before

    def note(i, ev):
        raise KeyboardInterrupt  # e.g. a user's callback

    step = LbfgsbStep(quadratic(X0), bounds, 1e-12, 200, note)
    with pytest.raises(KeyboardInterrupt):
        drive(step)
    assert threading.active_count() == before


def test_an_interrupt_while_the_lbfgsb_stepper_starts_leaves_no_thread(monkeypatch):
    """A KeyboardInterrupt while the constructor waits for scipy's first ask (the
    driver does not hold the stepper yet) stops its thread and unpins BLAS
    (found by an independent review)."""
    import signal
    import time

    from ambopt import descent

    real = LbfgsbStep._minimize

    def slow(self):
        time.sleep(0.3)
        real(self)

    def interrupt(*_):
        raise KeyboardInterrupt

    monkeypatch.setattr(LbfgsbStep, "_minimize", slow)
    bounds = np.column_stack([X0 - 3.0, X0 + 3.0])
    before = threading.active_count()
    old = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.1)
    try:
        with pytest.raises(KeyboardInterrupt):
            LbfgsbStep(quadratic(X0), bounds, 1e-12, 200, lambda i, ev: None)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert threading.active_count() == before
    assert descent._ONE_BLAS_THREAD._holders == 0
