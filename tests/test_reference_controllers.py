"""Self-tests of the independent controller reference (tests/reference_controllers.py).

Only the reference is tested here (it must be right before the package is checked
against it); ambopt is used only for its existing PD features (modes, J with every
mode retained, the ISO sensitivity) and for the model data.  The checks:

* every factor of C(s) against its textbook property (Pade vs exp(-s tau), notch
  depth and -3 dB width, lowpass and amplifier corners, the PD/PID limits);
* the state-space realization of the controllers against the direct formula;
* a single mass with a PID: the closed-loop eigenvalues are the roots of the
  polynomial written down by hand, the whirl sense of the complex model and the
  cost of the PD case in closed form;
* the ideal PD limit on the flywheel against the existing reference (quadratic
  pencil of reference_models) and against ambopt's complex model and J;
* with dynamic controllers: eigenvalues of A are the zeros of det T(s) built from
  C(s) directly, the sensitivity S = (I + G K)^-1 from the frequency domain equals
  1 - H_wu of the closed-loop state space, the Lyapunov J equals a direct time
  integral of the impulse responses and the modal J.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import reference_controllers as rc
import reference_models as rm
import scipy.linalg
from ambopt.objective import PerformanceIndex
from ambopt.weights import Weights
from conftest import START_KD, START_KP, match_error
from scipy.integrate import simpson
from test_real_model import reference_input

RPM = math.pi / 30.0
SPEED = 5000.0  # rpm

# A controller with every optional factor (mild enough that the flywheel with a
# little structural damping stays stable).
KITCHEN_SINK = {
    "derivative_filter_hz": 3000.0,
    "amplifier_hz": 2000.0,
    "delay_s": 2e-5,
    "pade_order": 3,
    "lowpass": [{"hz": 5000.0, "order": 2}],
    "notch": [{"hz": 1500.0, "width_hz": 300.0, "depth": 20.0}],
}
# Transfer and state-space factors: a lead (s / 2000 + 1) / (s / 3000 + 1) and a
# first-order lowpass at 8e4 rad/s.
EXTRA = {
    "transfer": {"num": [1 / 2000, 1.0], "den": [1 / 3000, 1.0]},
    "state_space": {"a": [[-8e4]], "b": [[1.0]], "c": [[8e4]], "d": 0.0},
}
DYN_GAINS = np.array([0.4, 0.4, 0.001, 0.001, 5.0, 5.0])
ETA = 1e-6  # structural damping [s] for the dynamic-controller flywheel cases


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """The matrices here are small: one BLAS thread is faster than two, and the
    machine's cores are shared."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        yield
        return
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def fly() -> rc.ReferenceModel:
    return rc.load_reference_model("flywheel")


@pytest.fixture(scope="module")
def fly_damped() -> rc.ReferenceModel:
    model = rc.load_reference_model("flywheel", structural_damping=ETA)
    return model.with_controllers([KITCHEN_SINK, {**KITCHEN_SINK, **EXTRA}])


def jw(f_hz):
    return 2j * np.pi * np.asarray(f_hz, dtype=float)


# ---------------------------------------------------------------------------
# Transfer functions of the factors
# ---------------------------------------------------------------------------
def test_pade_coefficients():
    np.testing.assert_allclose(
        rc.pade_coefficients(3), [1, 1 / 2, 1 / 10, 1 / 120], rtol=1e-15
    )
    np.testing.assert_allclose(rc.pade_coefficients(1), [1, 1 / 2], rtol=1e-15)
    np.testing.assert_allclose(rc.pade_coefficients(2), [1, 1 / 2, 1 / 12], rtol=1e-15)
    for n in range(6):
        c = rc.pade_coefficients(n)
        assert c[0] == 1.0
        assert c[-1] == pytest.approx(math.factorial(n) / math.factorial(2 * n))


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
def test_pade_approximates_the_delay(order):
    tau = 1e-4
    # all-pass: |N(-j x)| = |N(j x)| on the imaginary axis
    w = np.geomspace(1.0, 1e6, 50)
    assert np.abs(np.abs(rc.pade_delay(1j * w, tau, order)) - 1).max() < 1e-14
    # error of the [n/n] approximant: (n!)^2 / ((2n)! (2n+1)!) x^(2n+1) + ...
    f = math.factorial
    const = f(order) ** 2 / (f(2 * order) * f(2 * order + 1))
    for x in (0.02, 0.05, 0.1):
        s = np.array([1j * x / tau, x / tau, (0.6 + 0.8j) * x / tau])
        err = np.abs(rc.pade_delay(s, tau, order) - np.exp(-s * tau))
        lead = const * x ** (2 * order + 1)
        if lead > 1e-13:
            np.testing.assert_allclose(err / lead, 1.0, atol=0.2)
        else:
            assert np.all(err < 2 * lead + 1e-15)
    # order 0: no delay at all
    assert rc.pade_delay(1j * 1e4, tau, 0) == 1.0
    # through a controller, default order 3
    s = 1j * np.array([100.0, 1000.0])
    np.testing.assert_allclose(
        rc.filter_tf({"delay_s": tau}, s), rc.pade_delay(s, tau, 3), rtol=1e-15
    )


def test_notch():
    hz, width = 1500.0, 300.0
    w0 = 2 * np.pi * hz
    for depth, g in ((20.0, 0.1), (40.0, 0.01), (None, 0.0)):
        notch = {"hz": hz, "width_hz": width}
        if depth is not None:
            notch["depth"] = depth
        ctl = {"notch": [notch]}
        assert abs(rc.filter_tf(ctl, 1j * w0)) == pytest.approx(g, abs=1e-14)
        # unit gain far from the centre (and exactly at 0)
        assert rc.filter_tf(ctl, 0.0) == pytest.approx(1.0, abs=1e-15)
        assert abs(rc.filter_tf(ctl, 1j * w0 * 1e4)) == pytest.approx(1.0, abs=1e-4)
    # full notch: -3 dB at the band edges, which are width_hz apart
    zeta_w = 2 * np.pi * width / 2
    edges = np.sqrt(w0**2 + zeta_w**2) + np.array([-zeta_w, zeta_w])
    assert edges[1] - edges[0] == pytest.approx(2 * np.pi * width)
    gain = np.abs(rc.filter_tf({"notch": [{"hz": hz, "width_hz": width}]}, 1j * edges))
    np.testing.assert_allclose(gain, 1 / np.sqrt(2), rtol=1e-13)


def test_lowpass_and_amplifier_corners():
    hz = 800.0
    wc = 2 * np.pi * hz
    h = rc.filter_tf({"amplifier_hz": hz}, 1j * wc)
    assert h == pytest.approx((1 - 1j) / 2, abs=1e-15)  # -3 dB, -45 deg
    h1 = rc.filter_tf({"lowpass": [{"hz": hz, "order": 1}]}, 1j * wc)
    assert h1 == pytest.approx(h, abs=1e-15)
    h2 = rc.filter_tf({"lowpass": [{"hz": hz, "order": 2}]}, 1j * wc)
    assert h2 == pytest.approx(-1j / np.sqrt(2), abs=1e-15)  # Butterworth, -90 deg
    h3 = rc.filter_tf({"lowpass": [{"hz": hz, "order": 2, "damping": 0.3}]}, 1j * wc)
    assert h3 == pytest.approx(-1j / 0.6, abs=1e-14)  # 1 / (2 zeta j)
    # the lowpass order defaults to 1 (the specification leaves it open)
    assert rc.filter_tf({"lowpass": [{"hz": hz}]}, 1j * wc) == pytest.approx(h)
    both = rc.filter_tf(
        {"amplifier_hz": hz, "lowpass": [{"hz": hz, "order": 2}]}, 1j * wc
    )
    assert both == pytest.approx(h * h2, abs=1e-15)
    with pytest.raises(ValueError, match="order"):
        rc.filter_tf({"lowpass": [{"hz": hz, "order": 3}]}, 1j)


def test_pd_and_pid_limits_of_the_formula():
    s = np.array([1j, 10j, 1e3j, 3e4j, -5.0 + 20j])
    kp, kd, ki = 0.4, 1e-3, 7.0
    np.testing.assert_allclose(
        rc.controller_tf({}, kp, kd, 0.0, s), kp + kd * s, rtol=1e-15
    )
    np.testing.assert_allclose(
        rc.controller_tf(None, kp, kd, ki, s), kp + kd * s + ki / s, rtol=1e-15
    )
    # the derivative filter tends to the ideal derivative
    far = rc.controller_tf({"derivative_filter_hz": 1e12}, kp, kd, ki, s)
    np.testing.assert_allclose(far, kp + kd * s + ki / s, rtol=1e-8)
    wd = 2 * np.pi * 1000.0
    filt = rc.controller_tf({"derivative_filter_hz": 1000.0}, kp, kd, 0.0, s)
    np.testing.assert_allclose(filt, kp + kd * s * wd / (s + wd), rtol=1e-15)


def test_transfer_and_state_space_factors_agree():
    s = jw(np.geomspace(1, 1e5, 40))
    tf = rc.filter_tf({"transfer": {"num": [2.0, 3.0e3], "den": [1.0, 50.0, 4e6]}}, s)
    ss = rc.filter_tf(
        {
            "state_space": {
                "a": [[0.0, 1.0], [-4e6, -50.0]],
                "b": [0.0, 1.0],
                "c": [3.0e3, 2.0],
                "d": 0.0,
            }
        },
        s,
    )
    np.testing.assert_allclose(ss, tf, rtol=1e-12)
    np.testing.assert_allclose(tf, (2 * s + 3e3) / (s**2 + 50 * s + 4e6), rtol=1e-14)
    with pytest.raises(ValueError, match="proper"):
        rc.filter_tf({"transfer": {"num": [1.0, 0.0, 1.0], "den": [1.0, 1.0]}}, s)
    with pytest.raises(ValueError, match="unknown controller keys"):
        rc.controller_tf({"amplifier": 1000.0}, 1.0, 0.0, 0.0, s)
    with pytest.raises(ValueError, match="unknown notch keys"):
        rc.controller_tf({"notch": [{"hz": 1.0, "width": 1.0}]}, 1.0, 0.0, 0.0, s)


# ---------------------------------------------------------------------------
# The realization against the formula
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("controller", "gains", "n_states"),
    [
        ({}, (0.4, 1e-3, 0.0), 0),
        ({}, (0.4, 1e-3, 5.0), 1),
        ({"derivative_filter_hz": 2000.0}, (0.4, 1e-3, 0.0), 1),
        ({"amplifier_hz": 1500.0}, (0.4, 1e-3, 2.0), 2),
        (KITCHEN_SINK, (0.4, 1e-3, 5.0), 1 + 1 + 1 + 2 + 2 + 3),
        ({**KITCHEN_SINK, **EXTRA}, (0.5, 2e-3, 3.0), 10 + 1 + 1),
        ({"delay_s": 1e-4, "pade_order": 5}, (0.3, 1e-3, 0.0), 5),
    ],
)
def test_realization_equals_the_formula(controller, gains, n_states):
    real = rc.controller_realization(controller, *gains)
    assert real[0].shape == (n_states, n_states)
    s = np.concatenate([jw(np.geomspace(0.1, 1e5, 200)), [-300.0 + 4000j, 50 - 1j]])
    want = rc.controller_tf(controller, *gains, s)
    got = rc.realization_tf(real, s)
    np.testing.assert_allclose(got, want, rtol=1e-11)


def test_realization_poles_are_the_filter_poles():
    a = rc.controller_realization(KITCHEN_SINK, 0.4, 1e-3, 5.0)[0]
    poles = np.linalg.eigvals(a)
    w = 2 * np.pi * np.array([2000.0, 3000.0, 5000.0, 1500.0])
    z = 1 / np.sqrt(2)
    lp = w[2] * (-z + 1j * z)
    zeta_n = 300.0 / (2 * 1500.0)
    notch = w[3] * (-zeta_n + 1j * np.sqrt(1 - zeta_n**2))
    pade = np.roots(rc.pade_coefficients(3)[::-1]) / 2e-5
    want = np.concatenate(
        [[0.0, -w[0], -w[1], lp, lp.conj(), notch, notch.conj()], pade]
    )
    assert match_error(poles, want) < 1e-12


# ---------------------------------------------------------------------------
# A single mass on one bearing: closed form
# ---------------------------------------------------------------------------
MASS, IP = 2.0, 0.3
KY, KAPPA = -1.0e4, 1.0e5


def one_mass(omega_spin=0.0):
    """One node: translations of mass MASS on the bearing, rotations with unit
    diametral inertia, unit stiffness, polar inertia IP (decoupled from the
    translations)."""
    M = np.diag([MASS, MASS, 1.0, 1.0])
    K = np.diag([0.0, 0.0, 1.0, 1.0])
    G = np.zeros((4, 4))
    G[2, 3], G[3, 2] = IP, -IP
    return {"M": M, "C": np.zeros((4, 4)), "G": G, "K": K}


@pytest.mark.parametrize("filtered", [False, True])
def test_one_mass_pid_eigenvalues_are_the_roots_of_the_hand_polynomial(filtered):
    kp, kd, ki = 0.3, 1e-3, 3.0
    omega = 400.0
    if filtered:
        fa, fd = 500.0, 1000.0
        wa, wd = 2 * np.pi * fa, 2 * np.pi * fd
        ctl = {"amplifier_hz": fa, "derivative_filter_hz": fd}
        # s (s + wa)(s + wd)(m s^2 + k_y)
        #   + kappa wa (kp s (s + wd) + ki (s + wd) + kd wd s^2) = 0
        base = np.polymul(
            np.polymul([1, 0], np.polymul([1, wa], [1, wd])), [MASS, 0, KY]
        )
        ctrl = (
            KAPPA
            * wa
            * (
                np.polyadd(
                    np.polyadd(kp * np.array([1, wd, 0]), ki * np.array([0, 1, wd])),
                    kd * wd * np.array([1, 0, 0]),
                )
            )
        )
        poly = np.polyadd(base, ctrl)
    else:
        ctl = {}
        # m s^3 + kappa kd s^2 + (k_y + kappa kp) s + kappa ki = 0
        poly = [MASS, KAPPA * kd, KY + KAPPA * kp, KAPPA * ki]
    trans = np.roots(poly)
    bearings = [{"node": 0, "k_y": KY, "kappa": KAPPA, "controller": ctl}]
    # rotations: det((s^2 + 1) I + s omega G) = 0, i.e. s^2 -/+ j omega Ip s + 1 = 0
    r = omega * IP
    rot_c = 1j * (r + np.array([1, -1]) * np.sqrt(r * r + 4)) / 2  # s^2 - j r s + 1
    rot = np.concatenate([rot_c, rot_c.conj()])
    lam = rc.closed_loop_eigenvalues(one_mass(), bearings, omega, [kp, kd, ki])
    assert lam.size == 2 * trans.size + 4
    assert match_error(lam, np.concatenate([trans, trans, rot])) < 1e-12
    assert np.all(trans.real < 0)
    # the complex model holds each translational root once and the rotations'
    # complex roots: s^2 - j omega Ip s + 1 (forward whirl s = +j w stiffens)
    lc = rc.complex_model_eigenvalues(one_mass(), bearings, omega, [kp, kd, ki])
    assert match_error(lc, np.concatenate([trans, rot_c])) < 1e-12
    forward = rot_c[np.argmax(rot_c.imag)]
    assert forward.imag > 1.0  # above the rotations' natural frequency 1 rad/s
    # refinement on det T(s) = 0 keeps them
    lr = rc.complex_model_eigenvalues(
        one_mass(), bearings, omega, [kp, kd, ki], refine=4
    )
    assert match_error(lr, lc) < 1e-12


def test_one_mass_pd_cost_in_closed_form():
    """m y'' + c y' + k y = delta: int y^2 = 1 / (2 c k), int y'^2 = 1 / (2 c m),
    int y y' = 0; u = kappa (kp y + kd y')."""
    kp, kd = 0.3, 2e-3
    S1, S2, T = 2e3, 10.0, 2e-5
    c, k = KAPPA * kd, KY + KAPPA * kp
    y2, v2 = 1 / (2 * c * k), 1 / (2 * c * MASS)
    want = S1 * y2 + S2 * v2 + T * KAPPA**2 * (kp**2 * y2 + kd**2 * v2)
    bearings = [{"node": 0, "k_y": KY, "kappa": KAPPA, "controller": {}}]
    mats = one_mass()
    mats["C"] = np.diag([0.0, 0.0, 0.2, 0.2])  # rotations damped (not weighted)
    for method in ("lyapunov", "modal"):
        J = rc.closed_loop_cost(
            mats, bearings, 300.0, [kp, kd], [[S1]], [[S2]], [[T]], method=method
        )
        assert pytest.approx(want, rel=1e-12) == J
    with pytest.raises(rc.UnstableClosedLoopError, match="unstable"):
        rc.closed_loop_cost(mats, bearings, 300.0, [0.05, kd], [S1], [S2], [T])
    # an integrator state with ki = 0 is a pole at 0: not asymptotically stable
    with pytest.raises(rc.UnstableClosedLoopError):
        rc.closed_loop_cost(
            mats, bearings, 300.0, [kp, kd], [S1], [S2], [T], keep_integrator=True
        )


# ---------------------------------------------------------------------------
# A small flexible rotor: time integral of the impulse responses
# ---------------------------------------------------------------------------
def small_rotor():
    el = [{"length": 0.3, "ro": 0.008, "ri": 0.0, "E": 2.0e11, "rho": 7800.0}]
    disks = [
        {"node": 0, "m": 1.0, "Ip": 2e-3, "Id": 1.2e-3},
        {"node": 1, "m": 1.5, "Ip": 3e-3, "Id": 1.8e-3},
    ]
    mats = rm.real_rotor_matrices(el, disks, [], 2)
    mats["C"] = 2e-5 * mats["K"]
    ctl = {
        "derivative_filter_hz": 1000.0,
        "amplifier_hz": 600.0,
        "delay_s": 1e-4,
        "pade_order": 2,
        "lowpass": [{"hz": 1500.0, "order": 2, "damping": 0.6}],
        "notch": [{"hz": 400.0, "width_hz": 80.0, "depth": 12.0}],
    }
    bearings = [
        {"node": 0, "k_y": -4e3, "kappa": 1e5, "controller": ctl},
        {"node": 1, "k_y": -5e3, "kappa": 1.2e5, "controller": ctl},
    ]
    return mats, bearings, [0.3, 0.25, 3e-3, 2.5e-3, 3.0, 2.0]


def impulse_time_integral(cl, S1, S2, T, dt):
    """sum_b int (y^T S1 y + z^T S1 z + ... + u^T T u) dt for x(0) = B e_{y_b},
    x(t) = expm(A t) x(0) sampled exactly every dt, Simpson's rule.  Returns the
    total and the part of the z axes."""
    nb = cl.nb
    parts = []
    for rows in (slice(0, 2 * nb), slice(nb, 2 * nb)):
        W = [np.zeros((2 * nb, 2 * nb)) for _ in range(3)]
        for Wk, Sk in zip(W, (S1, S2, T)):
            Wk[rows, rows] = np.kron(np.eye(2), Sk)[rows, rows]
        parts.append(
            cl.C_disp.T @ W[0] @ cl.C_disp
            + cl.C_vel.T @ W[1] @ cl.C_vel
            + cl.C_force.T @ W[2] @ cl.C_force
        )
    lam = np.linalg.eigvals(cl.A)
    t_end = 20.0 / np.min(-lam.real)  # integrand ~ exp(-40)
    m = int(np.ceil(np.sqrt(t_end / dt)))
    X0 = cl.B[:, :nb]
    Phi = scipy.linalg.expm(cl.A * dt)
    inner = [X0]
    for _ in range(m - 1):
        inner.append(Phi @ inner[-1])
    inner = np.array(inner)  # (m, n, nb): t = 0 .. (m-1) dt
    step = np.linalg.matrix_power(Phi, m)
    blocks = [inner]
    for _ in range(m):
        blocks.append(np.einsum("ij,tjb->tib", step, blocks[-1]))
    X = np.concatenate(blocks)[: m * m + 1 - (m * m) % 2]  # odd count for Simpson
    return tuple(simpson(np.einsum("tib,ij,tjb->t", X, Q, X), dx=dt) for Q in parts)


def test_lyapunov_cost_equals_the_time_integral_of_the_impulse_responses():
    mats, bearings, gains = small_rotor()
    S1 = np.array([[2e3, 5e2], [5e2, 1e3]])
    S2 = np.array([[10.0, 2.0], [2.0, 5.0]])
    T = np.array([[2e-5, 5e-6], [5e-6, 1e-5]])
    omega = 3000.0
    cl = rc.closed_loop_state_space(mats, bearings, omega, gains)
    J = rc.closed_loop_cost(mats, bearings, omega, gains, S1, S2, T)
    modal = rc.closed_loop_cost(mats, bearings, omega, gains, S1, S2, T, method="modal")
    assert pytest.approx(modal, rel=1e-12) == J
    integral, z_part = impulse_time_integral(cl, S1, S2, T, dt=4e-5)
    assert pytest.approx(J, rel=1e-8) == integral  # measured 3e-10 (Simpson)
    # the z axes, moved by the gyroscopic coupling only, take part
    assert z_part > 1e-3 * J


def test_non_collocated_sensor():
    """Sensor of bearing 2 at node 0: det T(s) vanishes at the eigenvalues and the
    frequency-domain S equals 1 - H_wu of the state space."""
    mats, bearings, gains = small_rotor()
    bearings[1] = {**bearings[1], "controller": {**bearings[1]["controller"]}}
    bearings[1]["controller"]["sensor_node"] = 0
    gains = [0.3, 0.25, 3e-3, 2.5e-3, 0.0, 0.0]
    omega = 1000.0
    cl = rc.closed_loop_state_space(mats, bearings, omega, gains)
    assert list(cl.sensor_dofs) == [0, 0, 1, 1]
    lam = rc.closed_loop_eigenvalues(mats, bearings, omega, gains)
    lr = rc.closed_loop_eigenvalues(mats, bearings, omega, gains, refine=5)
    assert match_error(lam, lr) < 1e-10
    Tfun = rc.characteristic_function(mats, bearings, omega, gains)
    for s in lr[np.argsort(np.abs(lr))][:12:2]:
        sv = np.linalg.svd(Tfun(s), compute_uv=False)
        assert sv[-1] < 1e-13 * sv[0]
    f = np.geomspace(1.0, 3000.0, 25)
    H = cl.frequency_response(jw(f), "force")
    for bearing, axis, i in ((0, "y", 0), (1, "y", 1), (1, "z", 3)):
        S = rc.axis_sensitivity(mats, bearings, omega, gains, bearing, f, axis=axis)
        np.testing.assert_allclose(S, 1 - H[:, i, i], rtol=1e-9)


# ---------------------------------------------------------------------------
# The flywheel: model input
# ---------------------------------------------------------------------------
def test_loader_matches_the_package_model(fly, flywheel):
    assert fly.n_nodes == flywheel.n_nodes == 22
    for r in flywheel.rings:
        np.testing.assert_allclose(
            rc.ring_inertia(r.outer_radius, r.inner_radius, r.length, r.density),
            r.inertia(),
            rtol=1e-14,
        )
    zero = (0.0,) * len(flywheel.bearings)
    # reference_input puts k = k_y + kappa kp = k_y on the bearing axes
    ref = rm.real_rotor_matrices(*reference_input(flywheel, zero, zero))
    K = fly.matrices["K"].copy()
    for d in rm.axis_dofs([b.node for b in flywheel.bearings]):
        K[d, d] += -1.3e5
    np.testing.assert_array_equal(K, ref["K"])
    for k in "MCG":  # (ring and disk masses summed in another order: 1 ulp)
        np.testing.assert_allclose(fly.matrices[k], ref[k], rtol=1e-15, atol=0)
    assert [b["node"] for b in fly.bearings] == [b.node for b in flywheel.bearings]
    assert [b["kappa"] for b in fly.bearings] == pytest.approx(
        [b.kappa for b in flywheel.bearings], rel=1e-15
    )
    assert [b["k_y"] for b in fly.bearings] == [-1.3e5, -1.3e5]
    np.testing.assert_array_equal(fly.gains, [*START_KP, *START_KD, 0.0, 0.0])
    assert all(b["controller"] == {} for b in fly.bearings)


def test_structural_damping_is_eta_times_the_rotor_stiffness(flywheel):
    eta = 3e-6
    model = rc.load_reference_model("flywheel", structural_damping=eta)
    np.testing.assert_array_equal(model.matrices["C"], eta * model.matrices["K"])
    system = dataclasses.replace(flywheel, structural_damping=eta).assemble()
    got = rc.complex_model_eigenvalues(model, model.bearings, SPEED * RPM, model.gains)
    assert match_error(got, system.modes(SPEED, START_KP, START_KD).eigenvalues) < 5e-9


# ---------------------------------------------------------------------------
# The flywheel: ideal PD limit against the existing references
# ---------------------------------------------------------------------------
def pd_quadratic_reference(fly, omega, kp, kd):
    bearings = [
        {"node": b["node"], "k": b["k_y"] + b["kappa"] * p, "c": b["kappa"] * d}
        for b, p, d in zip(fly.bearings, kp, kd)
    ]
    ref = rm.real_rotor_matrices(fly.elements, fly.disks, bearings, fly.n_nodes)
    D = ref["C"] + omega * ref["G"]
    s, X = rm.quadratic_eigenpairs(ref["M"], D, ref["K"])
    return rm.refine_eigenvalues(ref["M"], D, ref["K"], s, X)


@pytest.mark.parametrize("speed", [0.0, SPEED, 20000.0])
def test_pd_limit_eigenvalues_equal_the_quadratic_reference(fly, speed):
    omega = speed * RPM
    kp, kd = (0.45, 0.5), (0.0012, 0.0016)
    want = pd_quadratic_reference(fly, omega, kp, kd)
    gains = [*kp, *kd]
    lam = rc.closed_loop_eigenvalues(fly, fly.bearings, omega, gains)
    assert lam.size == want.size == 176
    assert match_error(lam, want) < 2e-9  # measured 1.7e-10 (plain LAPACK)
    lr = rc.closed_loop_eigenvalues(fly, fly.bearings, omega, gains, refine=6)
    assert match_error(lr, want) < 1e-12  # measured 7e-14


def test_pd_limit_complex_model_equals_ambopt(fly, flywheel_system):
    omega = SPEED * RPM
    modes = flywheel_system.modes(SPEED, START_KP, START_KD)
    gains = [*START_KP, *START_KD]
    lc = rc.complex_model_eigenvalues(fly, fly.bearings, omega, gains)
    assert match_error(lc, modes.eigenvalues) < 5e-9  # measured 7e-10
    lr = rc.complex_model_eigenvalues(fly, fly.bearings, omega, gains, refine=6)
    assert match_error(lr, modes.eigenvalues) < 1e-10  # measured 8e-12
    # the eigenvector split picks the same half; union with conj = real spectrum
    cl = rc.closed_loop_state_space(fly, fly.bearings, omega, gains)
    mine, other = rc.split_real_spectrum(cl)
    assert match_error(mine, modes.eigenvalues) < 5e-9
    assert match_error(other, modes.eigenvalues.conj()) < 5e-9
    full = rc.closed_loop_eigenvalues(fly, fly.bearings, omega, gains)
    assert match_error(np.concatenate([lc, lc.conj()]), full) < 5e-9
    # forward modes of ambopt (labels ...F, oscillating) have Im lambda > 0
    for lab, lam in zip(modes.labels, modes.eigenvalues):
        if lab.endswith("F") and abs(lam.imag) > 1.0:
            assert lam.imag > 0


def test_pd_limit_cost_equals_the_papers_J_with_every_mode(fly, flywheel_system):
    w = Weights.paper()
    g = np.array([0.45, 0.5, 0.0012, 0.0016])
    J = rc.closed_loop_cost(fly, fly.bearings, SPEED * RPM, g, w.S1, w.S2, w.T)
    ev = PerformanceIndex(
        flywheel_system, SPEED, w, n_modes=2 * flywheel_system.n_dof, kp=g[:2], kd=g[2:]
    ).evaluate(g)
    assert pytest.approx(ev.J, rel=5e-10) == J  # measured 5e-11
    Jm = rc.closed_loop_cost(
        fly, fly.bearings, SPEED * RPM, g, w.S1, w.S2, w.T, method="modal"
    )
    assert pytest.approx(Jm, rel=1e-9) == J  # measured 2e-10
    # zero ki in the gains vector changes nothing
    J3 = rc.closed_loop_cost(
        fly, fly.bearings, SPEED * RPM, [*g, 0, 0], w.S1, w.S2, w.T
    )
    assert J3 == J


def test_pd_limit_sensitivity_equals_the_existing_reference(fly, flywheel_system):
    f = np.geomspace(1.0, 1e4, 60)
    omega = SPEED * RPM
    gains = [*START_KP, *START_KD]
    axes = rm.axis_dofs([b["node"] for b in fly.bearings])
    M, C, G, K = (fly.matrices[k].copy() for k in "MCGK")
    for d in axes:
        K[d, d] += -1.3e5
    plant = rm.real_receptance(M, C + omega * G, K, axes, jw(f), refine=2)
    kappa = [b["kappa"] for b in fly.bearings]
    S_ref = rm.loop_sensitivity(
        plant, rm.pd_axis_gains(kappa, START_KP, START_KD, jw(f))
    )
    S = rc.sensitivity_matrices(fly, fly.bearings, omega, gains, f)
    np.testing.assert_allclose(S, S_ref, rtol=1e-13, atol=1e-13)
    # and against ambopt's ISO 14839-3 sensitivity (existing PD feature)
    from ambopt.margins import axis_responses

    got = axis_responses(flywheel_system, SPEED, START_KP, START_KD, frequency_hz=f).S
    for b in range(2):
        mine = rc.axis_sensitivity(fly, fly.bearings, omega, gains, b, f)
        np.testing.assert_allclose(mine, got[:, b], rtol=1e-9)
        assert np.allclose(
            rc.axis_sensitivity(fly, fly.bearings, omega, gains, b, f, axis="z"),
            mine,
            rtol=1e-12,
        )


# ---------------------------------------------------------------------------
# The flywheel with dynamic controllers
# ---------------------------------------------------------------------------
def test_dynamic_closed_loop_structure(fly_damped):
    cl = rc.closed_loop_state_space(
        fly_damped, fly_damped.bearings, SPEED * RPM, DYN_GAINS
    )
    n1, n2 = 10, 12
    assert cl.n_dof == 88 and cl.n_states == 176 + 2 * (n1 + n2)
    assert [s.stop - s.start for s in cl.controller_slices] == [n1, n2, n1, n2]
    Ac = rc.complex_closed_loop_matrix(cl)  # raises unless isotropic
    assert Ac.shape == (cl.n_states // 2,) * 2
    # filtered derivatives: the control forces do not depend on q' directly
    assert not cl.C_force[:, 88:176].any()
    assert not cl.C_force[:, :88][:, np.setdiff1d(np.arange(88), cl.sensor_dofs)].any()


def test_dynamic_eigenvalues_are_the_zeros_of_the_characteristic_matrix(fly_damped):
    omega = SPEED * RPM
    lam = rc.closed_loop_eigenvalues(fly_damped, fly_damped.bearings, omega, DYN_GAINS)
    assert lam.real.max() < -20.0  # stable (measured -22.3 1/s)
    lr = rc.closed_loop_eigenvalues(
        fly_damped, fly_damped.bearings, omega, DYN_GAINS, refine=6
    )
    # plain LAPACK is off by 1.7e-7 on the rigid modes (the refined ones make
    # T(s) 1e3 times closer to singular)
    assert match_error(lam, lr) < 1e-6
    Tfun = rc.characteristic_function(fly_damped, fly_damped.bearings, omega, DYN_GAINS)
    low = lr[np.argsort(np.abs(lr))][:40:2]  # rigid, flexible and controller modes
    for s in low:
        T = Tfun(s)
        d = 1 / np.sqrt(np.abs(np.diag(T)))
        sv = np.linalg.svd(d[:, None] * T * d[None, :], compute_uv=False)
        assert sv[-1] < 1e-14 * sv[0]
    # complex model: half of the real spectrum, its conjugate the other half
    lc = rc.complex_model_eigenvalues(
        fly_damped, fly_damped.bearings, omega, DYN_GAINS, refine=6
    )
    assert match_error(np.concatenate([lc, lc.conj()]), lr) < 1e-10
    # at rest the complex model (y + j z, theta_z - j theta_y) is real: the
    # closed loop of one plane
    cl0 = rc.closed_loop_state_space(fly_damped, fly_damped.bearings, 0.0, DYN_GAINS)
    assert not rc.complex_closed_loop_matrix(cl0).imag.any()
    cl = rc.closed_loop_state_space(fly_damped, fly_damped.bearings, omega, DYN_GAINS)
    assert rc.complex_closed_loop_matrix(cl).imag.any()


def test_dynamic_sensitivity_equals_the_closed_loop_state_space(fly_damped):
    """S = (I + G K)^-1 from the plant receptance and C(jw) (frequency-domain
    product G C) against 1 - H_wu, H_wu the closed-loop transfer from the external
    forces to the control forces of the state-space model (input sensitivity
    (I + K G)^-1 = I - H_wu has the same diagonal)."""
    omega = SPEED * RPM
    f = np.geomspace(1.0, 1e4, 40)
    cl = rc.closed_loop_state_space(fly_damped, fly_damped.bearings, omega, DYN_GAINS)
    H = cl.frequency_response(jw(f), "force")
    S = rc.sensitivity_matrices(fly_damped, fly_damped.bearings, omega, DYN_GAINS, f)
    for i in range(4):
        np.testing.assert_allclose(S[:, i, i], 1 - H[:, i, i], rtol=1e-8)  # 1e-9
    Sy = rc.axis_sensitivity(fly_damped, fly_damped.bearings, omega, DYN_GAINS, 1, f)
    np.testing.assert_array_equal(Sy, S[:, 1, 1])
    # the dynamics matter: far from the PD values
    pd_model = fly_damped.with_controllers([{}, {}])
    pd = rc.axis_sensitivity(pd_model, pd_model.bearings, omega, DYN_GAINS[:4], 1, f)
    assert np.abs(np.abs(Sy) - np.abs(pd)).max() > 0.1


def test_dynamic_cost_lyapunov_equals_modal(fly_damped):
    """With the Pade delay the closed loop's eigenvectors are ill-conditioned
    (cond V ~ 1.6e8): the plain Lyapunov solve is good to ~1e-6 only (and changes
    with the BLAS threads); its iterative refinement converges to 1e-13 and the
    modal sum is within 1.3e-7 of it."""
    w = Weights.paper()
    omega = SPEED * RPM
    args = (fly_damped, fly_damped.bearings, omega, DYN_GAINS, w.S1, w.S2, w.T)
    J = rc.closed_loop_cost(*args)
    assert pytest.approx(rc.closed_loop_cost(*args, refine=4), rel=1e-12) == J
    assert pytest.approx(rc.closed_loop_cost(*args, refine=0), rel=2e-5) == J
    assert pytest.approx(rc.closed_loop_cost(*args, method="modal"), rel=1e-6) == J
    # the value first computed (numpy 1.26): LAPACK builds move it by ~2e-10
    assert pytest.approx(0.1515945991742, rel=1e-9) == J


def test_lags_destabilize_the_undamped_flywheels_top_modes(fly):
    """Without structural damping the highest FE modes (~130 kHz) are damped by
    the bearings only, with the PD's phase lead near 90 deg: a second-order
    lowpass even at 40 kHz makes them unstable (the reason for ETA above)."""
    ctl = {"lowpass": [{"hz": 40000.0, "order": 2}]}
    model = fly.with_controllers([ctl, ctl])
    lam = rc.closed_loop_eigenvalues(model, model.bearings, SPEED * RPM, DYN_GAINS)
    assert lam.real.max() > 0
    w = Weights.paper()
    with pytest.raises(rc.UnstableClosedLoopError):
        rc.closed_loop_cost(
            model, model.bearings, SPEED * RPM, DYN_GAINS, w.S1, w.S2, w.T
        )
