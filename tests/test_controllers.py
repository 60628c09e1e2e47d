"""Adversarial tests of the bearing controllers (ambopt.controllers) and of ki /
controllers through the model files, the analyses, J, optimize and the CLI.

Every check compares against something computed here independently: the paper's
PD path (the uncontrolled model), the factor formulas of C(s) written out below,
dense solves of T(lambda) = lambda^2 M + lambda D + K + kappa C(lambda) e e^T with
C from ``Controller.transfer_function``, and finite differences of exact
re-evaluations (a new PerformanceIndex at every perturbed point).

The one test marked xfail(strict=True) documents a limitation (J is not
differentiable at ki = 0, where the integrator's mode is born; optimize refuses a
free ki that starts at 0).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import ambopt
import numpy as np
import pytest
from ambopt.cli import main
from ambopt.controllers import Controller, Lowpass, Notch, pade_coefficients
from ambopt.errors import ModelError
from ambopt.model import RotorModel
from ambopt.objective import PerformanceIndex
from ambopt.optimize import optimize
from ambopt.unbalance import Unbalance

TWO_PI = 2.0 * math.pi
RPM = math.pi / 30.0
ETA = 2e-7  # structural damping [s]: the filters' lag destabilizes undamped modes
KP = np.array([0.4, 0.45])
KD = np.array([0.001, 0.0012])
KI = np.array([1.5, 1.2])
G = np.concatenate([KP, KD, KI])
# The loop as built: filtered derivative, amplifier, 2nd-order low-pass, a 20 dB
# notch and a 20 us delay as a (3, 3) Pade approximant.
BUILT = Controller(
    derivative_filter_hz=1500.0,
    amplifier_hz=2000.0,
    lowpass=(Lowpass(8000.0, 2),),
    notch=(Notch(3000.0, 300.0, 20.0),),
    delay_s=2e-5,
)
N_F = 1 + 2 + 2 + 3  # states of F: amplifier, low-pass, notch, Pade(3, 3)
# The same with a lead (s / 2000 + 1) / (s / 3000 + 1) and a first-order
# state-space low-pass at 8e4 rad/s (exercises "transfer" and "state_space").
EXTENDED = dataclasses.replace(
    BUILT,
    transfer={"num": [1 / 2000, 1.0], "den": [1 / 3000, 1.0]},
    state_space={"a": [[-8e4]], "b": [1.0], "c": [8e4], "d": 0.0},
)


def with_controllers(model, controllers, **changes):
    """``model`` with ``controllers`` (one, or one per bearing) on its bearings."""
    if controllers is None or isinstance(controllers, Controller):
        controllers = [controllers] * len(model.bearings)
    bearings = [
        dataclasses.replace(b, controller=c)
        for b, c in zip(model.bearings, controllers)
    ]
    return dataclasses.replace(model, bearings=bearings, **changes)


def parts(system, g):
    """kp, kd (and ki for a controlled system) of a gain vector, as keywords."""
    nb = system.n_bearings
    out = {"kp": g[:nb], "kd": g[nb : 2 * nb]}
    if system.controlled:
        out["ki"] = g[2 * nb :]
    return out


def evaluate(system, speed, g, n_modes=10):
    """J at g from a PerformanceIndex started at g (no history: exact)."""
    g = np.asarray(g, dtype=float)
    index = PerformanceIndex(system, speed, n_modes=n_modes, **parts(system, g))
    return index.evaluate(g)


def controller_of(system, b):
    return system.model.bearings[b].controller or Controller()


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b) / np.abs(b)))


@pytest.fixture(scope="module")
def pd_model():
    return ambopt.load_model("flywheel")


@pytest.fixture(scope="module")
def pd_system(pd_model):
    return pd_model.assemble()


@pytest.fixture(scope="module")
def built_model(pd_model):
    return with_controllers(pd_model, BUILT, structural_damping=ETA)


@pytest.fixture(scope="module")
def built(built_model):
    return built_model.assemble()


@pytest.fixture(scope="module")
def ideal(pd_model):
    return with_controllers(pd_model, Controller()).assemble()


# --- 1. the PD limit ------------------------------------------------------------


def pd_limit_models(model):
    """Controlled models that must act exactly as the PD model at ki = 0."""
    gains = {**model.gains, "ki": (0.0, 0.0)}
    return {
        "ideal controllers": with_controllers(model, Controller()),
        "gains.ki only": dataclasses.replace(model, gains=gains),
        "one ideal controller": with_controllers(model, [Controller(), None]),
        "own sensor node": with_controllers(
            model, [Controller(sensor_node=b.node) for b in model.bearings]
        ),
    }


@pytest.mark.parametrize(
    "variant",
    ["ideal controllers", "gains.ki only", "one ideal controller", "own sensor node"],
)
def test_ideal_pid_at_zero_ki_is_the_pd_model(pd_model, pd_system, variant):
    model = pd_limit_models(pd_model)[variant]
    assert model.controlled
    system = model.assemble()
    assert system.controlled and system.n_gains == 6
    assert system.gain_names == ["kp1", "kp2", "kd1", "kd2", "ki1", "ki2"]
    zero = np.zeros(2)
    np.testing.assert_array_equal(system.gains(KP, KD), np.r_[KP, KD, zero])
    for speed in (0.0, 5000.0):
        pd = pd_system.modes(speed, KP, KD)
        ours = system.modes(speed, KP, KD, ki=zero)
        assert ours.labels == pd.labels  # no controller mode at all
        assert rel(ours.eigenvalues, pd.eigenvalues) < 1e-10
    a = evaluate(pd_system, 5000.0, np.r_[KP, KD])
    b = evaluate(system, 5000.0, np.r_[KP, KD, zero])
    assert abs(b.J - a.J) <= 1e-8 * a.J
    assert b.gradient.shape == (6,)
    assert rel(b.gradient[:4], a.gradient) < 1e-8
    assert b.modes.labels == a.modes.labels
    m_pd = pd_system.sensitivity_margins(5000.0, KP, KD)[0]
    m_ours = system.sensitivity_margins(5000.0, KP, KD, ki=zero)[0]
    assert rel([x.peak for x in m_ours.axes], [x.peak for x in m_pd.axes]) < 1e-9
    f = np.array([5.0, 60.0, 400.0, 3000.0])
    s_pd = pd_system.axis_responses(5000.0, KP, KD, frequency_hz=f).S
    s_ours = system.axis_responses(5000.0, KP, KD, frequency_hz=f, ki=zero).S
    assert rel(s_ours, s_pd) < 1e-10
    ub = Unbalance(14, 1e-5, 30.0)
    u_pd = pd_system.unbalance_response([3000.0, 9000.0], ub, KP, KD)
    u_ours = system.unbalance_response([3000.0, 9000.0], ub, KP, KD, ki=zero)
    assert rel(u_ours.U, u_pd.U) < 1e-10
    assert rel(u_ours.force, u_pd.force) < 1e-10


def test_fast_filters_converge_to_pd_at_first_order(pd_model, pd_system):
    """Derivative filter and amplifier at w: C = (kp + kd s)(1 + O(s / w)), so J
    moves by O(|lambda| / w) relative. Bound: 2 max|lambda| (retained) / w (both
    lags together) and first-order convergence (error ~ 1/w: a decade in w gives
    a factor 10 in the error)."""
    g = np.r_[KP, KD]
    pd = evaluate(pd_system, 5000.0, g)
    lam_max = np.abs(pd.modes.eigenvalues).max()
    errors = {}
    for hz in (1e6, 1e7):
        ctl = Controller(derivative_filter_hz=hz, amplifier_hz=hz)
        system = with_controllers(pd_model, ctl).assemble()
        ev = evaluate(system, 5000.0, np.r_[g, 0.0, 0.0])
        assert ev.stable
        errors[hz] = abs(ev.J - pd.J) / pd.J
        bound = 2.0 * lam_max / (TWO_PI * hz)
        assert errors[hz] <= bound
        assert rel(ev.gradient[:4], pd.gradient) <= 10 * bound
    assert 8.0 < errors[1e6] / errors[1e7] < 12.0
    assert errors[1e7] < 1e-4


# --- 2. the exact gradient ------------------------------------------------------


@pytest.mark.parametrize(
    ("speed", "controllers"),
    [(0.0, "built"), (12000.0, "built"), (5000.0, "built + extended")],
)
def test_gradient_over_all_six_gains_matches_central_differences(
    pd_model, speed, controllers
):
    ctl = BUILT if controllers == "built" else [BUILT, EXTENDED]
    system = with_controllers(pd_model, ctl, structural_damping=ETA).assemble()
    ev = evaluate(system, speed, G)
    assert ev.stable and ev.gradient.shape == (6,)
    fd = np.empty(6)
    for m in range(6):
        h = 1e-4 * abs(G[m])
        step = np.zeros(6)
        step[m] = h
        up, down = evaluate(system, speed, G + step), evaluate(system, speed, G - step)
        fd[m] = (up.J - down.J) / (2 * h)
    # FD truncation ~ 2e-7 relative at this step; each entry on its own scale
    np.testing.assert_allclose(ev.gradient, fd, rtol=1e-5, atol=0)
    assert np.all(ev.gradient[4:] != 0.0)


@pytest.mark.xfail(
    strict=True,
    reason="limitation: at ki = 0 the realization drops the integrator state, so "
    "dJ/dki "
    "misses the integrator modes that appear for ki > 0: with every mode retained "
    "the reported dJ/dki1 is 0.00182 while J's right derivative is 0.00085",
)
def test_ki_gradient_at_zero_ki_is_the_right_derivative(pd_model):
    system = with_controllers(pd_model, Controller(), structural_damping=ETA).assemble()
    g0 = np.r_[KP, KD, 0.0, 0.0]
    n_all = len(system.eigenvalues(5000.0, KP, KD, ki=[0.0, 0.0]))
    at_zero = evaluate(system, 5000.0, g0, n_modes=n_all)
    h = 1e-3
    g1 = g0.copy()
    g1[4] = h
    forward = (evaluate(system, 5000.0, g1, n_modes=n_all).J - at_zero.J) / h
    assert at_zero.gradient[4] == pytest.approx(forward, rel=1e-2)


# --- 3. eigenpairs of the rational eigenproblem ------------------------------------


def check_eigenpairs(system, speed, g):
    """Residual of T(lambda) u and u^T T'(lambda) u = 1 for every mode, with
    C_b(lambda) from Controller.transfer_function (C' by a 4-point difference
    scaled to the distance to C's nearest pole)."""
    nb = system.n_bearings
    kp, kd, ki = g[:nb], g[nb : 2 * nb], g[2 * nb :]
    modes = system.modes(speed, kp, kd, ki=ki)
    M, D, K = system.matrices(speed, kp, kd, ki=ki)
    dofs = system.bearing_dofs
    kappa = [b.kappa for b in system.model.bearings]
    poles = []
    for b in range(nb):
        w_d, A, _, _, _ = controller_of(system, b).realization()
        extra = [0.0] + ([] if math.isinf(w_d) else [-w_d])
        poles.append(np.concatenate([np.linalg.eigvals(A), extra]))
    norm_m, norm_d, norm_k = (np.linalg.norm(X, 2) for X in (M, D, K))
    worst = {"residual": 0.0, "rotor": 0.0, "controller": 0.0}
    for lam, u, label in zip(modes.eigenvalues, modes.vectors.T, modes.labels):
        T = lam**2 * M + lam * D + K
        dT = 2 * lam * M + D
        scale = abs(lam) ** 2 * norm_m + abs(lam) * norm_d + norm_k
        for b in range(nb):
            ctl = controller_of(system, b)

            def C(s, b=b, ctl=ctl):
                return ctl.transfer_function(s, kp[b], kd[b], ki[b])[0]

            h = 1e-3 * np.min(np.abs(poles[b] - lam))
            dC = (8 * (C(lam + h) - C(lam - h)) - (C(lam + 2 * h) - C(lam - 2 * h))) / (
                12 * h
            )
            T[dofs[b], dofs[b]] += kappa[b] * C(lam)
            dT[dofs[b], dofs[b]] += kappa[b] * dC
            scale += abs(kappa[b] * C(lam))
        r = np.linalg.norm(T @ u) / (scale * np.linalg.norm(u))
        worst["residual"] = max(worst["residual"], r)
        key = "controller" if label.endswith("C") else "rotor"
        worst[key] = max(worst[key], abs(u @ dT @ u - 1.0))
    return modes, worst


@pytest.mark.parametrize("which", ["built", "ideal"])
def test_eigenpairs_solve_the_rational_problem_and_are_normalized(built, ideal, which):
    system = built if which == "built" else ideal
    modes, worst = check_eigenpairs(system, 5000.0, G)
    assert worst["residual"] < 1e-10
    assert worst["rotor"] < 1e-8
    # C' near a filter pole (a few tenths of a rad/s away) limits the check
    assert worst["controller"] < 1e-5
    assert modes.is_stable


def controller_labels(modes):
    return [lab for lab in modes.labels if lab.endswith("C")]


@pytest.mark.parametrize(
    ("which", "kd", "ki", "expected"),
    [
        ("built", KD, KI, 2 * (N_F + 2)),  # F, integrator, derivative filter
        ("built", KD, [0.0, 0.0], 2 * (N_F + 1)),
        ("built", KD, [1.5, 0.0], 2 * (N_F + 1) + 1),
        ("built", [0.0, 0.0], [0.0, 0.0], 2 * N_F),  # no derivative filter state
        ("ideal", KD, KI, 2),
        ("ideal", KD, [0.0, 1.2], 1),
        ("ideal", KD, [0.0, 0.0], 0),
    ],
)
def test_controller_modes_are_the_controller_states(
    built, ideal, which, kd, ki, expected
):
    system = built if which == "built" else ideal
    modes = system.modes(5000.0, KP, kd, ki=ki)
    labels = controller_labels(modes)
    assert len(labels) == expected
    assert len(modes) == 2 * system.n_dof + expected
    assert labels == [f"{k}C" for k in range(1, expected + 1)]
    # listed last, whirl code 2, numbered by |lambda|
    assert modes.labels[len(modes) - expected :] == labels
    c = np.asarray(modes.whirl) == 2
    assert c.sum() == expected
    assert np.all(np.diff(np.abs(modes.eigenvalues[c])) >= 0)
    # integrator modes: slow (|lambda| < 2 pi 10 Hz), one per bearing with ki != 0
    slow = np.abs(modes.eigenvalues[c]) < TWO_PI * 10.0
    assert slow.sum() == np.count_nonzero(ki)
    if np.count_nonzero(ki):
        assert np.all(np.abs(modes.eigenvalues[c][slow].imag) < 1.0)
        assert np.all(modes.eigenvalues[c][slow].real < 0)


def test_negative_ki_destabilizes_and_is_reported(built):
    ev = PerformanceIndex(built, 5000.0, kp=KP, kd=KD, ki=KI).evaluate(
        np.r_[KP, KD, -0.5, 1.2]
    )
    assert not ev.stable and ev.gradient is None
    assert "unstable" in ev.reason


# --- 4. the realization against the factor formulas ----------------------------

S_POINTS = np.array(
    [
        TWO_PI * 100j,
        TWO_PI * 2900j,
        -500 + 2000j,
        1e4 + 1e4j,
        3e5j,
        -1e3 - 5e4j,
    ]
)


def f_amp(s, hz):
    w = TWO_PI * hz
    return w / (s + w)


BUTTERWORTH = 1 / math.sqrt(2)


def f_lowpass(s, hz, order, zeta=BUTTERWORTH):
    w = TWO_PI * hz
    return w / (s + w) if order == 1 else w * w / (s * s + 2 * zeta * w * s + w * w)


def f_notch(s, hz, width, depth=None):
    w, zeta = TWO_PI * hz, width / (2 * hz)
    g = 0.0 if depth is None else 10 ** (-depth / 20)
    return (s * s + 2 * zeta * g * w * s + w * w) / (s * s + 2 * zeta * w * s + w * w)


def f_pade(s, tau, n):
    f = math.factorial
    c = [f(2 * n - k) * f(n) / (f(2 * n) * f(k) * f(n - k)) for k in range(n + 1)]
    x = s * tau
    return sum(ck * (-x) ** k for k, ck in enumerate(c)) / sum(
        ck * x**k for k, ck in enumerate(c)
    )


def f_pid(s, kp, kd, ki, w_d=None):
    return kp + ki / s + kd * (s if w_d is None else s * w_d / (s + w_d))


FACTORS = {
    "ideal": (Controller(), lambda s: 1.0),
    "amplifier": (Controller(amplifier_hz=2000.0), lambda s: f_amp(s, 2000.0)),
    "lowpass 1": (
        Controller(lowpass=[Lowpass(800.0, 1)]),
        lambda s: f_lowpass(s, 800.0, 1),
    ),
    "lowpass 2": (
        Controller(lowpass=[Lowpass(8000.0, 2, 0.3)]),
        lambda s: f_lowpass(s, 8000.0, 2, 0.3),
    ),
    "notch": (
        Controller(notch=[Notch(3000.0, 300.0, 20.0)]),
        lambda s: f_notch(s, 3000.0, 300.0, 20.0),
    ),
    "full notch": (
        Controller(notch=[Notch(3000.0, 300.0)]),
        lambda s: f_notch(s, 3000.0, 300.0),
    ),
    "pade 1": (
        Controller(delay_s=1e-6, pade_order=1),
        lambda s: f_pade(s, 1e-6, 1),
    ),
    "pade 3": (Controller(delay_s=2e-5), lambda s: f_pade(s, 2e-5, 3)),
    "pade 8": (
        Controller(delay_s=1e-4, pade_order=8),
        lambda s: f_pade(s, 1e-4, 8),
    ),
    "zero delay": (Controller(delay_s=0.0), lambda s: 1.0),
    "transfer": (
        Controller(transfer={"num": [0.0, 3.0, 2000.0], "den": [2.0, 3000.0, 4e6]}),
        lambda s: (3 * s + 2000) / (2 * s * s + 3000 * s + 4e6),
    ),
    "transfer with integrator": (
        Controller(transfer={"num": [1.0, 100.0], "den": [1.0, 0.0]}),
        lambda s: (s + 100) / s,
    ),
    "unstable transfer": (
        Controller(transfer={"num": [1.0], "den": [1.0, -100.0]}),
        lambda s: 1 / (s - 100),
    ),
    "state space": (
        Controller(
            state_space={
                "a": [[0.0, 1.0], [-4e8, -2e4]],
                "b": [0.0, 1.0],
                "c": [4e8, 0.0],
                "d": 0.25,
            }
        ),
        lambda s: 4e8 / (s * s + 2e4 * s + 4e8) + 0.25,
    ),
    "derivative filter": (
        Controller(derivative_filter_hz=1500.0),
        lambda s: 1.0,
    ),
    "everything": (
        dataclasses.replace(
            EXTENDED,
            lowpass=(Lowpass(8000.0, 2), Lowpass(20000.0, 1)),
            notch=(Notch(3000.0, 300.0, 20.0), Notch(5000.0, 100.0)),
        ),
        lambda s: (
            f_amp(s, 2000.0)
            * f_lowpass(s, 8000.0, 2)
            * f_lowpass(s, 20000.0, 1)
            * f_notch(s, 3000.0, 300.0, 20.0)
            * f_notch(s, 5000.0, 100.0)
            * f_pade(s, 2e-5, 3)
            * (s / 2000 + 1)
            / (s / 3000 + 1)
            * 8e4
            / (s + 8e4)
        ),
    ),
}


@pytest.mark.parametrize("name", list(FACTORS))
def test_transfer_function_is_the_product_of_the_factor_formulas(name):
    ctl, F = FACTORS[name]
    w_d = (
        None if ctl.derivative_filter_hz is None else TWO_PI * ctl.derivative_filter_hz
    )
    kp, kd, ki = 0.4, 1e-3, 1.5
    got = ctl.transfer_function(S_POINTS, kp, kd, ki)
    assert got.shape == S_POINTS.shape
    want = np.array([F(s) * f_pid(s, kp, kd, ki, w_d) for s in S_POINTS])
    scale = np.abs(want) + np.abs([f_pid(s, kp, kd, ki, w_d) for s in S_POINTS])
    assert np.all(np.abs(got - want) <= 1e-12 * scale)
    # the realization itself: F = c (sI - A)^-1 b + d, w_d the filter's corner
    w, A, b, c, d = ctl.realization()
    assert w == (math.inf if w_d is None else w_d)
    for s in S_POINTS:
        Fs = d + (c @ np.linalg.solve(s * np.eye(A.shape[0]) - A, b) if A.size else 0)
        assert abs(Fs - F(s)) <= 1e-11 * (abs(F(s)) + 1e-3)
    # F(infinity) = d: 1 for a notch, (-1)^n for Pade(n, n), 0 for a low-pass
    assert d == pytest.approx(F(1e15 + 0j).real, abs=1e-6)


def test_realization_poles_are_the_factor_poles():
    ctl = FACTORS["everything"][0]
    _, A, _, _, _ = ctl.realization()
    want = [
        np.roots([1.0, TWO_PI * 2000.0]),
        np.roots([1.0, 2 / math.sqrt(2) * TWO_PI * 8000.0, (TWO_PI * 8000.0) ** 2]),
        np.roots([1.0, TWO_PI * 20000.0]),
        np.roots([1.0, TWO_PI * 300.0, (TWO_PI * 3000.0) ** 2]),
        np.roots([1.0, TWO_PI * 100.0, (TWO_PI * 5000.0) ** 2]),
        np.roots((pade_coefficients(3) * (2e-5) ** np.arange(4))[::-1]),
        np.array([-3000.0]),
        np.array([-8e4]),
    ]
    want = np.sort_complex(np.concatenate(want))
    got = np.sort_complex(np.linalg.eigvals(A))
    assert A.shape == (want.size, want.size)
    assert rel(got, want) < 1e-8


def test_pade_coefficients_are_the_known_approximants():
    np.testing.assert_allclose(pade_coefficients(1), [1, 1 / 2], rtol=1e-15)
    np.testing.assert_allclose(pade_coefficients(2), [1, 1 / 2, 1 / 12], rtol=1e-15)
    np.testing.assert_allclose(
        pade_coefficients(3), [1, 1 / 2, 1 / 10, 1 / 120], rtol=1e-15
    )
    # exp(-x) - N(-x)/N(x) = (-1)^(n+1) (n!)^2 / ((2n)! (2n+1)!) x^(2n+1) (1 + O(x))
    f = math.factorial
    for n, x in ((2, 0.02), (3, 0.05)):
        c = pade_coefficients(n)
        num = sum(ck * (-x) ** k for k, ck in enumerate(c))
        den = sum(ck * x**k for k, ck in enumerate(c))
        lead = (
            (-1) ** (n + 1) * f(n) ** 2 / (f(2 * n) * f(2 * n + 1)) * x ** (2 * n + 1)
        )
        assert (math.exp(-x) - num / den) / lead == pytest.approx(1.0, abs=1.5 * x)


def test_delay_is_all_pass_with_the_right_low_frequency_phase():
    tau = 2e-5
    ctl = Controller(delay_s=tau)
    w = TWO_PI * np.array([10.0, 300.0, 3000.0, 30000.0])
    F = ctl.transfer_function(1j * w, 1.0, 0.0)
    np.testing.assert_allclose(np.abs(F), 1.0, rtol=1e-13)
    assert np.angle(F[0]) == pytest.approx(-w[0] * tau, rel=1e-9)
    assert np.angle(F[1]) == pytest.approx(-w[1] * tau, rel=1e-6)


def test_notch_and_lowpass_gains_at_their_frequencies():
    f0, width, depth = 3000.0, 300.0, 20.0
    F = Controller(notch=[Notch(f0, width, depth)]).transfer_function
    assert abs(F(TWO_PI * f0 * 1j, 1.0, 0.0)[0]) == pytest.approx(0.1, rel=1e-12)
    full = Controller(notch=[Notch(f0, width)]).transfer_function
    assert abs(full(TWO_PI * f0 * 1j, 1.0, 0.0)[0]) < 1e-12
    # a full notch is -3 dB at the two frequencies width apart around the centre
    zeta = width / (2 * f0)
    lo, hi = f0 * (math.sqrt(1 + zeta**2) - zeta), f0 * (math.sqrt(1 + zeta**2) + zeta)
    assert hi - lo == pytest.approx(width, rel=1e-12)
    gains = np.abs(full(TWO_PI * np.array([lo, hi]) * 1j, 1.0, 0.0))
    np.testing.assert_allclose(gains, 1 / math.sqrt(2), rtol=1e-10)
    lp = Controller(lowpass=[Lowpass(800.0, 2, 0.3)]).transfer_function
    assert abs(lp(TWO_PI * 800j, 1.0, 0.0)[0]) == pytest.approx(1 / 0.6, rel=1e-12)
    first = Controller(lowpass=[Lowpass(800.0, 1)]).transfer_function(
        TWO_PI * 800j, 1.0, 0.0
    )[0]
    assert abs(first) == pytest.approx(1 / math.sqrt(2), rel=1e-12)
    assert np.angle(first) == pytest.approx(-math.pi / 4, rel=1e-12)


# --- independent checks of analyses with a controller -------------------------------


def direct_receptance(system, speed, g, s):
    """E^T T(s)^-1 E at the bearings: a dense solve with C_b from
    Controller.transfer_function."""
    kw = parts(system, g)
    M, D, K = system.matrices(speed, **kw)
    T = s * s * M + s * D + K
    dofs = system.bearing_dofs
    C = []
    for b, dof in enumerate(dofs):
        c = controller_of(system, b).transfer_function(
            s, kw["kp"][b], kw["kd"][b], kw["ki"][b]
        )[0]
        C.append(c)
        T[dof, dof] += system.model.bearings[b].kappa * c
    return T, np.array(C)


def test_axis_sensitivity_matches_a_direct_closed_loop_solve(built):
    """S_b = 1 - A_cl(b, b) kappa_b C_b(s), A_cl = (H + conj(H(conj s))) / 2 of the
    closed-loop receptance H (the real-axis receptance of a complex rotor)."""
    f = np.array([3.0, 50.0, 180.0, 700.0, 2900.0, 3000.0])
    S = built.axis_responses(5000.0, KP, KD, frequency_hz=f, ki=KI).S
    assert S.shape == (f.size, 2)
    dofs = built.bearing_dofs
    for i, fi in enumerate(f):
        s = TWO_PI * fi * 1j
        T, C = direct_receptance(built, 5000.0, G, s)
        Tc, _ = direct_receptance(built, 5000.0, G, np.conj(s))
        A = (np.linalg.inv(T) + np.conj(np.linalg.inv(Tc))) / 2
        for b in range(2):
            want = 1 - A[dofs[b], dofs[b]] * built.model.bearings[b].kappa * C[b]
            assert abs(S[i, b] - want) <= 1e-8 * abs(want)


def test_unbalance_orbits_match_a_direct_solve(built):
    speeds = [3000.0, 9000.0, 20000.0]
    ub = Unbalance(14, 1e-5, 30.0)
    r = built.unbalance_response(speeds, ub, KP, KD, nodes=[14, 4, 18], ki=KI)
    np.testing.assert_array_equal(r.gains, G)
    for i, n in enumerate(speeds):
        W = n * RPM
        T, _ = direct_receptance(built, n, G, 1j * W)
        f = np.zeros(built.n_dof, complex)
        f[2 * 14] = 1e-5 * W**2 * np.exp(1j * math.radians(30.0))
        U = np.linalg.solve(T, f)[[28, 8, 36]]
        assert rel(r.U[i], U) < 1e-8


def test_unbalance_force_and_current_use_the_controller(built):
    speeds = [3000.0, 9000.0, 20000.0]
    r = built.unbalance_response(speeds, Unbalance(14, 1e-5), KP, KD, ki=KI)
    for i, n in enumerate(speeds):
        W = n * RPM
        T, C = direct_receptance(built, n, G, 1j * W)
        f = np.zeros(built.n_dof, complex)
        f[28] = 1e-5 * W**2
        Ub = np.abs(np.linalg.solve(T, f)[built.bearing_dofs])
        for b, brg in enumerate(built.model.bearings):
            force = abs(brg.position_stiffness + brg.kappa * C[b]) * Ub[b]
            current = brg.sensor_gain * brg.amplifier_gain * abs(C[b]) * Ub[b]
            assert r.force[i, b] == pytest.approx(force, rel=1e-8)
            assert r.current[i, b] == pytest.approx(current, rel=1e-8)


def test_continuation_and_campbell_carry_ki(built):
    g1 = G * np.array([1.05, 0.97, 1.03, 0.98, 1.2, 0.8])
    low = built.modes(5000.0, KP, KD, ki=KI).retained(n_modes=10)
    moved = built.continue_modes(low, 6000.0, g1[:2], g1[2:4], ki=g1[4:])
    fresh = built.modes(6000.0, g1[:2], g1[2:4], ki=g1[4:])
    np.testing.assert_array_equal(moved.gains, g1)
    assert "1C" in moved.labels and "2C" in moved.labels
    for lab, lam in zip(moved.labels, moved.eigenvalues):
        assert abs(lam - fresh.eigenvalues[fresh.index(lab)]) < 1e-9 * abs(lam)
    diagram = built.campbell([0.0, 8000.0], KP, KD, n_modes=6, ki=KI)
    np.testing.assert_array_equal(diagram.gains, G)
    # the 6 smallest |lambda| at rest (the integrator modes 1C, 2C among them),
    # continued to 8000 rpm: each an eigenvalue of the full solve there
    assert diagram.labels() == ["1B", "1F", "2B", "2F", "1C", "2C"]
    for i, speed in enumerate([0.0, 8000.0]):
        want = built.modes(speed, KP, KD, ki=KI).eigenvalues
        for lam in diagram.eigenvalues[i]:
            assert np.min(np.abs(want - lam)) < 1e-7 * abs(lam)


def test_eigenvalue_sensitivities_with_ki_match_first_order_formula(built_model):
    """d lambda / d g_m = -kappa phi_m(lambda) u_b^2 (u^T T' u = 1), phi the
    derivative of C in the gain: F, F s w_d / (s + w_d), F / s. (The model's
    nominal gains are G: see the xfail below for ki= itself.)"""
    gains = {"kp": tuple(KP), "kd": tuple(KD), "ki": tuple(KI)}
    system = dataclasses.replace(built_model, gains=gains).assemble()
    sens = system.sensitivities(5000.0, n_modes=10)
    np.testing.assert_array_equal(sens.modes.gains, G)
    assert sens.dlambda.shape == (10, 6) and "1C" in sens.labels
    want = np.empty((10, 6), complex)
    unit = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
    for i, (lam, u) in enumerate(zip(sens.modes.eigenvalues, sens.modes.vectors.T)):
        for b, dof in enumerate(system.bearing_dofs):
            kappa = system.model.bearings[b].kappa
            for k, (p, d, q) in enumerate(unit):
                phi = BUILT.transfer_function(lam, p, d, q)[0]
                want[i, 2 * k + b] = -kappa * phi * u[dof] ** 2
    assert rel(sens.dlambda, want) < 1e-6


@pytest.mark.parametrize("analysis", ["sensitivities", "modal_model", "h2_table"])
def test_analyses_use_the_ki_they_are_given(built, analysis):
    if analysis == "sensitivities":
        gains = built.sensitivities(5000.0, KP, KD, n_modes=10, ki=KI).modes.gains
    elif analysis == "modal_model":
        model = built.modal_model(5000.0, KP, KD, n_modes=10, ki=KI)
        want = built.modes(5000.0, KP, KD, ki=KI).retained(n_modes=10)
        assert rel(model.modes.eigenvalues, want.eigenvalues) < 1e-10
        gains = model.modes.gains
    else:
        gains = built.h2_table(5000.0, KP, KD, max_modes=4, ki=KI).gains
    np.testing.assert_array_equal(gains, G)


@pytest.mark.parametrize("analysis", ["sensitivities", "modal_model", "h2_table"])
def test_analyses_reject_ki_on_an_uncontrolled_model(pd_system, analysis):
    with pytest.raises(ValueError, match="ki"):
        getattr(pd_system, analysis)(5000.0, KP, KD, ki=[1.0, 1.0])


def test_gains_and_ki_defaults(pd_model, pd_system, built):
    np.testing.assert_array_equal(built.gains(KP, KD), np.r_[KP, KD, 0.0, 0.0])
    np.testing.assert_array_equal(built.gains(KP, KD, KI), G)
    with_ki = dataclasses.replace(
        pd_model, gains={**pd_model.gains, "ki": (2.0, 3.0)}
    ).assemble()
    np.testing.assert_array_equal(with_ki.gains(KP, KD), np.r_[KP, KD, 2.0, 3.0])
    assert not pd_system.controlled and pd_system.n_gains == 4
    with pytest.raises(ValueError, match="ki"):
        pd_system.gains(KP, KD, KI)
    with pytest.raises(ValueError, match="ki"):
        pd_system.modes(5000.0, KP, KD, ki=KI)
    with pytest.raises(ValueError, match="ki"):
        built.gains(KP, KD, [1.0])
    with pytest.raises(ValueError, match="ki"):
        built.gains(KP, KD, [1.0, math.nan])


# --- 5. model validation and files --------------------------------------------------

BAD_CONTROLLERS = [
    ({"derivative_filter_hz": -1.0}, "derivative_filter_hz must be > 0"),
    ({"derivative_filter_hz": 0.0}, "derivative_filter_hz must be > 0"),
    ({"derivative_filter_hz": math.nan}, "derivative_filter_hz must be finite"),
    ({"derivative_filter_hz": math.inf}, "derivative_filter_hz must be finite"),
    ({"derivative_filter_hz": "100"}, "derivative_filter_hz must be a number"),
    ({"derivative_filter_hz": True}, "derivative_filter_hz must be a number"),
    ({"amplifier_hz": 0}, "amplifier_hz must be > 0"),
    ({"amplifier_hz": math.nan}, "amplifier_hz must be finite"),
    ({"delay_s": -1e-5}, "delay_s must be >= 0"),
    ({"delay_s": math.nan}, "delay_s must be finite"),
    ({"delay_s": "2e-5"}, "delay_s must be a number"),
    ({"pade_order": 0}, "pade_order must be in [1, 8]"),
    ({"pade_order": 9}, "pade_order must be in [1, 8]"),
    ({"pade_order": 2.0}, "pade_order must be an integer"),
    ({"pade_order": True}, "pade_order must be an integer"),
    ({"sensor_node": -1}, "sensor_node must be in [0, 21]"),
    ({"sensor_node": 22}, "sensor_node must be in [0, 21]"),
    ({"sensor_node": 4.0}, "sensor_node must be an integer"),
    ({"lowpass": [Lowpass(0.0, 2)]}, "lowpass[0].hz must be > 0"),
    ({"lowpass": [Lowpass(-5.0, 1)]}, "lowpass[0].hz must be > 0"),
    ({"lowpass": [Lowpass(math.nan, 1)]}, "lowpass[0].hz must be finite"),
    ({"lowpass": [Lowpass(1e3, 2), Lowpass(1e3, 3)]}, "lowpass[1].order must be in"),
    ({"lowpass": [Lowpass(1e3, 0)]}, "lowpass[0].order must be in [1, 2]"),
    ({"lowpass": [Lowpass(1e3, 1.0)]}, "lowpass[0].order must be an integer"),
    ({"lowpass": [Lowpass(1e3, 2, 0.0)]}, "lowpass[0].damping must be > 0"),
    ({"lowpass": [Lowpass(1e3, 2, -0.5)]}, "lowpass[0].damping must be > 0"),
    ({"lowpass": [Lowpass(1e3, 2, math.nan)]}, "lowpass[0].damping must be finite"),
    ({"lowpass": [100.0]}, "lowpass[0] must be a Lowpass"),
    ({"notch": [Notch(0.0, 10.0)]}, "notch[0].hz must be > 0"),
    ({"notch": [Notch(100.0, -1.0)]}, "notch[0].width_hz must be > 0"),
    ({"notch": [Notch(100.0, 0.0)]}, "notch[0].width_hz must be > 0"),
    ({"notch": [Notch(100.0, 10.0, 0.0)]}, "notch[0].depth must be > 0"),
    ({"notch": [Notch(100.0, 10.0, -3.0)]}, "notch[0].depth must be > 0"),
    ({"notch": [Notch(100.0, 10.0, math.nan)]}, "notch[0].depth must be finite"),
    ({"notch": [Lowpass(100.0, 2)]}, "notch[0] must be a Notch"),
    ({"transfer": {"num": [1, 0, 0], "den": [1, 1]}}, "transfer must be proper"),
    ({"transfer": {"num": [1], "den": [0, 0]}}, "transfer.den must not be all zero"),
    ({"transfer": {"num": [1]}}, "transfer: missing key(s) den"),
    ({"transfer": {"num": [1], "den": [1], "x": 1}}, "transfer: unknown key(s) x"),
    ({"transfer": {"num": "1", "den": [1]}}, "transfer.num must be a non-empty list"),
    ({"transfer": {"num": [], "den": [1]}}, "transfer.num must be a non-empty list"),
    ({"transfer": {"num": [1], "den": [1, math.nan]}}, "transfer.den[1] must be"),
    ({"transfer": {"num": [1, "a"], "den": [1, 1]}}, "transfer.num[1] must be"),
    ({"transfer": [1, 2]}, "transfer must be a table"),
    (
        {"state_space": {"a": [[0, 1]], "b": [0, 1], "c": [1, 0]}},
        "state_space must have a (n x n)",
    ),
    (
        {"state_space": {"a": [[-1]], "b": [1, 2], "c": [1]}},
        "state_space must have a (n x n)",
    ),
    (
        {"state_space": {"a": [[math.nan]], "b": [1], "c": [1]}},
        "state_space must be finite",
    ),
    ({"state_space": {"a": [[-1]], "b": [1]}}, "state_space: missing key(s) c"),
    (
        {"state_space": {"a": [[-1]], "b": [1], "c": [1], "e": 1}},
        "state_space: unknown key(s) e",
    ),
    (
        {"state_space": {"a": [["x"]], "b": [1], "c": [1]}},
        "state_space: a, b, c, d must be numbers",
    ),
    ({"lowpass": [Lowpass(1e3, 2)] * 21}, "the filters have 42 states"),
]


@pytest.mark.parametrize(("fields", "message"), BAD_CONTROLLERS)
def test_bad_controller_fields_name_the_field(pd_model, fields, message):
    where = re.escape("bearings[1].controller") + r"(\.|: )"
    with pytest.raises(ModelError, match=where + re.escape(message)):
        with_controllers(pd_model, [None, Controller(**fields)])


def test_bad_controller_message_and_sensor_elsewhere(pd_model):
    with pytest.raises(ModelError) as info:
        with_controllers(pd_model, [Controller(amplifier_hz=-1.0), None])
    assert str(info.value) == (
        "bearings[0].controller.amplifier_hz must be > 0 [Hz], got -1.0"
    )
    # a sensor beside its actuator is a model like any other (tests/test_closed_loop)
    with_controllers(pd_model, [Controller(sensor_node=5), None])
    # at its own node the sensor is fine; 40 filter states are allowed
    with_controllers(pd_model, [Controller(sensor_node=4), Controller(sensor_node=18)])
    with_controllers(pd_model, Controller(lowpass=[Lowpass(1e4, 2)] * 20))
    with pytest.raises(ModelError, match=re.escape("bearings[0].controller must be")):
        with_controllers(pd_model, [{"amplifier_hz": 1000.0}, None])


BAD_TABLES = [
    ({"amplifier_hz": 1000, "foo": 1}, "controller: unknown key(s) foo"),
    ({"amplifier_hz": "fast"}, "controller.amplifier_hz must be a number"),
    ({"lowpass": {"hz": 100, "order": 2}}, "controller.lowpass must be a list"),
    ({"notch": {"hz": 100, "width_hz": 2}}, "controller.notch must be a list"),
    ({"lowpass": [{"hz": 100, "order": 2, "q": 1}]}, "lowpass[0]: unknown key(s) q"),
    ({"lowpass": [{"order": 2}]}, "controller.lowpass[0]: missing key(s) hz"),
    ({"notch": [{"hz": 100}]}, "controller.notch[0]: missing key(s) width_hz"),
    ({"notch": [5.0]}, "controller.notch[0] must be a table"),
    ({"lowpass": [{"hz": -1, "order": 2}]}, "controller.lowpass[0].hz must be > 0"),
    ({"transfer": {"num": [1, 2, 3], "den": [1, 2]}}, "transfer must be proper"),
    (5, "controller must be a table"),
]


@pytest.mark.parametrize(("table", "message"), BAD_TABLES)
def test_bad_controller_tables_in_files_name_the_field(pd_model, table, message):
    data = pd_model.to_dict()
    data["bearings"][0]["controller"] = table
    with pytest.raises(ModelError, match=re.escape(message)) as info:
        RotorModel.from_dict(data)
    assert str(info.value).startswith("bearings[0].controller")


@pytest.mark.parametrize(
    ("ki", "message"),
    [
        ([1.0], "gains.ki must list 2 numbers"),
        ("12", "gains.ki must list 2 numbers"),
        ([1.0, "a"], "gains.ki[1] must be a number"),
        ([math.nan, 1.0], "gains.ki[0] must be finite"),
    ],
)
def test_bad_integral_gains_name_the_field(pd_model, ki, message):
    data = pd_model.to_dict()
    data["gains"]["ki"] = ki
    with pytest.raises(ModelError, match=re.escape(message)):
        RotorModel.from_dict(data)


@pytest.mark.parametrize(
    "fields",
    [{"lowpass": Lowpass(1e3, 2)}, {"notch": Notch(1e3, 10.0)}, {"lowpass": None}],
)
def test_a_single_filter_instead_of_a_list_is_a_model_error(pd_model, fields):
    key = next(iter(fields))
    with pytest.raises(ModelError, match=key):
        with_controllers(pd_model, Controller(**fields))


def rich_model(model):
    first = Controller(
        derivative_filter_hz=1500.0,
        amplifier_hz=2000.0,
        delay_s=2e-5,
        pade_order=4,
        sensor_node=4,
        lowpass=(Lowpass(8000.0, 2, 0.6), Lowpass(20000.0, 1)),
        notch=(Notch(3000.0, 300.0, 20.0), Notch(5000.0, 100.0)),
        transfer={"num": [1.0, 2000.0], "den": [1.0, 3000.0, 4.0e6]},
        state_space={
            "a": [[0.0, 1.0], [-1.0e8, -2.0e4]],
            "b": [0.0, 1.0],
            "c": [1.0e8, 0.0],
            "d": 0.5,
        },
    )
    gains = {**model.gains, "ki": (1.5, 1.2)}
    return with_controllers(
        model, [first, Controller(amplifier_hz=2500)], structural_damping=ETA
    ), dataclasses.replace(with_controllers(model, [Controller(), None]), gains=gains)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_files_round_trip_controllers_and_ki(pd_model, tmp_path, suffix):
    for i, model in enumerate(rich_model(pd_model)):
        path = tmp_path / f"model{i}{suffix}"
        model.save(path)
        back = RotorModel.load(path)
        assert back == model
        assert back.controlled
        assert RotorModel.from_dict(model.to_dict()) == model
        assert RotorModel.from_dict(json.loads(json.dumps(model.to_dict()))) == model
    # and the loaded model computes the same thing
    model = rich_model(pd_model)[0]
    a = model.bearings[0].controller.transfer_function(S_POINTS, 0.4, 1e-3, 1.5)
    b = back_first = RotorModel.load(tmp_path / f"model0{suffix}")
    b = back_first.bearings[0].controller.transfer_function(S_POINTS, 0.4, 1e-3, 1.5)
    np.testing.assert_array_equal(a, b)


def test_hand_written_toml_with_controller_sub_tables(pd_model, tmp_path):
    path = tmp_path / "plain.toml"
    pd_model.save(path)
    head, first, second = path.read_text().split("[[bearings]]")
    first = first.rstrip("\n") + (
        "\n\n[bearings.controller]\namplifier_hz = 2000.0\n"
        "derivative_filter_hz = 1500\n\n[[bearings.controller.lowpass]]\n"
        "hz = 8000.0\norder = 2\n\n[[bearings.controller.notch]]\nhz = 3000.0\n"
        "width_hz = 300.0\ndepth = 20.0\n\n"
    )
    text = head + "[[bearings]]" + first + "[[bearings]]" + second
    path.write_text(text.replace("[gains]\n", "[gains]\nki = [1.5, 1.2]\n"))
    model = RotorModel.load(path)
    assert model.bearings[0].controller == Controller(
        amplifier_hz=2000.0,
        derivative_filter_hz=1500,
        lowpass=[Lowpass(8000.0, 2)],
        notch=[Notch(3000.0, 300.0, 20.0)],
    )
    assert model.bearings[1].controller is None
    assert model.gains["ki"] == (1.5, 1.2) and model.controlled
    np.testing.assert_array_equal(
        model.assemble().gains(), [0.4, 0.4, 1e-3, 1e-3, 1.5, 1.2]
    )


@pytest.mark.parametrize(
    "controller",
    [
        Controller(pade_order=5),
        Controller(state_space={"a": [[-100.0]], "b": [1.0], "c": [100.0]}),
        Controller(transfer={"num": (1.0,), "den": (1.0, 1.0)}),
    ],
    ids=["pade_order without delay", "state_space without d", "transfer as tuples"],
)
def test_round_trip_keeps_every_controller_as_given(pd_model, tmp_path, controller):
    model = with_controllers(pd_model, [controller, None])
    model.save(tmp_path / "m.json")
    assert RotorModel.load(tmp_path / "m.json") == model


# --- 6. optimize ---------------------------------------------------------------------


def test_optimize_keeps_fixed_gains_exactly(built):
    r = optimize(built, 5000.0, KP, KD, ki=KI, method="lbfgsb", params=["kp1", "kd2"])
    fixed = [1, 2, 4, 5]  # kp2, kd1, ki1, ki2
    np.testing.assert_array_equal(r.gains[fixed], G[fixed])
    assert r.gains[0] != G[0] and r.gains[3] != G[3]
    assert r.J_start > r.J
    r = optimize(built, 5000.0, KP, KD, ki=KI, method="paper", params="ki", max_iter=5)
    np.testing.assert_array_equal(r.gains[:4], G[:4])
    assert np.all(r.ki != KI)
    r = optimize(built, 5000.0, KP, KD, ki=KI, method="paper", max_iter=5)
    np.testing.assert_array_equal(r.ki, KI)  # default params: kp and kd
    with pytest.raises(ValueError, match="params"):
        optimize(built, 5000.0, KP, KD, ki=KI, params="kp,kx")


def test_lbfgsb_over_kp_kd_ki_lowers_j(built):
    r = optimize(built, 5000.0, KP, KD, ki=KI, method="lbfgsb", params="kp,kd,ki")
    start = evaluate(built, 5000.0, G)
    assert r.J_start == pytest.approx(start.J, rel=1e-10)
    final = evaluate(built, 5000.0, r.gains)
    assert final.J < 0.95 * start.J
    j_final = final.J
    assert j_final == pytest.approx(r.J, rel=1e-8)
    assert np.all(r.ki != KI)
    out = r.to_dict()
    assert out["ki"] == [float(x) for x in r.ki] and len(out["ki"]) == 2
    assert out["kp"] == list(r.kp) and out["kd"] == list(r.kd)
    assert json.loads(json.dumps(out))["ki"] == out["ki"]


def test_uncontrolled_result_has_no_ki(pd_system):
    r = optimize(pd_system, 5000.0, method="paper", max_iter=2)
    assert r.ki is None and "ki" not in r.to_dict()
    with pytest.raises(ValueError, match="ki"):
        optimize(pd_system, 5000.0, params="kp,ki")


# --- 7. the command line ---------------------------------------------------------


def run(capsys, *args):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def built_file(built_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "built.toml"
    built_model.save(path)
    return path


def test_cli_cost_json_is_the_performance_index(capsys, built_file):
    gains = ["--kp", *KP, "--kd", *KD, "--ki", *KI]
    code, out, err = run(capsys, "cost", built_file, "--speed", 5000, *gains, "--json")
    assert code == 0, err
    data = json.loads(out)
    assert set(data) == {
        "speed_rpm",
        "kp",
        "kd",
        "ki",
        "n_modes",
        "J",
        "gradient",
        "max_real",
    }
    system = RotorModel.load(built_file).assemble()
    ev = evaluate(system, 5000.0, G)
    assert data["kp"] == list(KP) and data["kd"] == list(KD) and data["ki"] == list(KI)
    assert data["speed_rpm"] == 5000.0 and data["n_modes"] == 10
    assert data["J"] == pytest.approx(ev.J, rel=1e-12)
    assert list(data["gradient"]) == system.gain_names
    np.testing.assert_allclose(list(data["gradient"].values()), ev.gradient, rtol=1e-12)
    assert data["max_real"] == pytest.approx(ev.max_real, rel=1e-12)
    # the uncontrolled flywheel: no ki anywhere
    code, out, _ = run(capsys, "cost", "flywheel", "--speed", 5000, "--json")
    data = json.loads(out)
    assert code == 0 and "ki" not in data
    assert list(data["gradient"]) == ["kp1", "kp2", "kd1", "kd2"]


def test_cli_cost_all_modes(capsys, pd_model, tmp_path):
    model = with_controllers(
        pd_model,
        Controller(amplifier_hz=2000.0, derivative_filter_hz=3000.0),
        structural_damping=ETA,
    )
    path = tmp_path / "amp.json"
    model.save(path)
    code, out, err = run(
        capsys, "cost", path, "--speed", 5000, "--ki", *KI, "--modes", "all", "--json"
    )
    assert code == 0, err
    data = json.loads(out)
    system = model.assemble()
    g = system.gains(ki=KI)
    n_all = len(system.modes(5000.0, ki=KI))
    assert data["n_modes"] == n_all == 2 * system.n_dof + 2 * 3
    assert data["J"] == pytest.approx(evaluate(system, 5000.0, g, n_all).J, rel=1e-12)
    code, _, err = run(capsys, "cost", path, "--speed", 5000, "--modes", "some")
    assert code == 2 and "--modes" in err and err.count("\n") == 1


def test_cli_cost_all_modes_with_identical_delayed_controllers(capsys, built_file):
    code, _, err = run(
        capsys, "cost", built_file, "--speed", 5000, "--ki", *KI, "--modes", "all"
    )
    assert code == 0, err


@pytest.mark.parametrize(
    "args",
    [
        ["cost", "flywheel", "--speed", "5000"],
        ["modes", "flywheel", "--speed", "5000"],
        ["campbell", "flywheel", "--speeds", "0:100:2"],
        ["margin", "flywheel", "--speed", "5000"],
        [
            "unbalance",
            "flywheel",
            "--node",
            "14",
            "--amount",
            "1e-5",
            "--speeds",
            "100:900:3",
        ],
        ["optimize", "flywheel", "--speed", "5000"],
        ["sweep", "flywheel", "--speeds", "0:1000:2"],
        pytest.param(["reduce", "flywheel", "--speed", "5000"]),
        pytest.param(["sensitivity", "flywheel", "--speed", "5000"]),
    ],
    ids=lambda a: a[0],
)
def test_cli_ki_on_an_uncontrolled_model_is_a_one_line_error(capsys, args):
    code, out, err = run(capsys, *args, "--ki", "1", "1")
    assert code == 2
    assert "ki" in err and err.count("\n") == 1 and "Traceback" not in err
    assert out == ""


def test_cli_params_and_ki_reach_optimize(capsys, built_file):
    code, out, err = run(
        capsys,
        "optimize",
        built_file,
        "--speed",
        5000,
        "--kp",
        *KP,
        "--kd",
        *KD,
        "--ki",
        *KI,
        "--params",
        "kd1,ki",
        "--method",
        "lbfgsb",
        "--max-iter",
        5,
        "--json",
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["kp"] == list(KP) and data["kd"][1] == KD[1]
    assert data["ki"] != list(KI) and data["J"] < data["J_start"]
    code, _, err = run(
        capsys, "optimize", built_file, "--speed", 5000, "--params", "kz"
    )
    assert code == 2 and "params" in err


def test_optimize_refuses_a_free_integral_gain_at_zero(built_model):
    """J is not differentiable at ki = 0 (the integrator's mode is born there):
    a free ki must start > 0 and keep a positive lower bound."""
    system = built_model.assemble()
    with pytest.raises(ValueError, match=r"ki1 = 0: a free integral gain must start"):
        optimize(system, 5000.0, ki=[0.0, 1.0], params="ki", method="lbfgsb")
    bounds = [(0.2, 1.0), (0.2, 1.0), (5e-4, 3e-3), (5e-4, 3e-3), (0.0, 4.0), (0.5, 4)]
    with pytest.raises(ValueError, match=r"low bound of ki1 must be > 0"):
        optimize(
            system, 5000.0, ki=[1.0, 1.0], params="ki", method="lbfgsb", bounds=bounds
        )
    # fixed at 0 it is just a PD-with-filters loop: fine
    r = optimize(system, 5000.0, ki=[0.0, 0.0], method="lbfgsb", max_iter=3)
    assert np.all(r.ki == 0.0)


def test_a_realization_that_overflows_is_a_model_error(pd_model):
    with pytest.raises(ModelError, match=r"the filters' realization is not finite"):
        with_controllers(
            pd_model, Controller(transfer={"num": [1e308, 1e308], "den": [1e-308, 1]})
        )
