"""The complex-coordinate closed loop with bearing controllers (ambopt's rational
eigenproblem T(lambda), its modes, J and sensitivity functions) against the
independent dense real-coordinate closed loop of tests/reference_controllers.py
(4 DOF per node, two copies of every controller's states, dense eigenvalues,
a dense Lyapunov J, S = (I + G K)^-1 in the frequency domain)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import reference_controllers as rc
import scipy.linalg
from ambopt import load_model
from ambopt.controllers import Controller
from ambopt.objective import PerformanceIndex
from ambopt.weights import Weights
from conftest import match_error

RPM = math.pi / 30.0
ETA = 1e-6  # structural damping [s]: the filters' lag needs some (see below)
# Every factor, and on bearing 2 also a general transfer-function and state-space
# entry: a lead (s / 2000 + 1) / (s / 3000 + 1) and a low-pass at 8e4 rad/s.
BUILT = {
    "derivative_filter_hz": 3000.0,
    "amplifier_hz": 2000.0,
    "delay_s": 2e-5,
    "pade_order": 3,
    "lowpass": [{"hz": 5000.0, "order": 2}],
    "notch": [{"hz": 1500.0, "width_hz": 300.0, "depth": 20.0}],
}
EXTRA = {
    "transfer": {"num": [1 / 2000, 1.0], "den": [1 / 3000, 1.0]},
    "state_space": {"a": [[-8e4]], "b": [1.0], "c": [8e4], "d": 0.0},
}
TABLES = [BUILT, {**BUILT, **EXTRA}]
GAINS = np.array([0.4, 0.4, 0.001, 0.001, 5.0, 5.0])


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def system():
    m = load_model("flywheel")
    bearings = [
        dataclasses.replace(b, controller=Controller.from_dict(t))
        for b, t in zip(m.bearings, TABLES)
    ]
    return dataclasses.replace(m, bearings=bearings, structural_damping=ETA).assemble()


@pytest.fixture(scope="module")
def reference():
    model = rc.load_reference_model("flywheel", structural_damping=ETA)
    return model.with_controllers(TABLES)


def kwargs(g):
    return {"kp": g[:2], "kd": g[2:4], "ki": g[4:]}


@pytest.mark.parametrize("speed", [0.0, 5000.0])
def test_every_closed_loop_eigenvalue_matches_the_dense_real_model(
    system, reference, speed
):
    ours = system.eigenvalues(speed, **kwargs(GAINS)).eigenvalues
    ref = rc.complex_model_eigenvalues(
        reference.matrices, reference.bearings, speed * RPM, GAINS, refine=6
    )
    # 2 n rotor modes and the controller states (8 of F, integrator and derivative
    # filter per bearing; bearing 2's extra entries 2 more)
    assert ours.size == ref.size == 2 * system.n_dof + 10 + 12
    assert ours.real.max() < 0
    assert match_error(ours, ref) < 1e-10  # seen: 1.7e-11


def test_controller_modes_are_labelled_c(system):
    modes = system.modes(5000.0, **kwargs(GAINS))
    labels = modes.labels
    c = [lab for lab in labels if lab.endswith("C")]
    # the two integrator modes are the slowest controller modes, real, ~ -ki
    # kappa / k_bearing, and their rotor share is small
    assert len(c) >= 2
    slow = modes.eigenvalues[labels.index("1C")]
    assert abs(slow.imag) < 1e-3 * abs(slow.real) and -100 < slow.real < 0
    # rotor modes keep their names: 1B .. 5F are the paper's
    assert labels[:10] == ["1B", "1F", "2B", "2F", "3B", "3F", "4B", "4F", "5B", "5F"]


def test_j_with_every_mode_equals_the_dense_lyapunov_cost(system, reference):
    w = Weights.paper()
    n = int(system._core.n_modes(GAINS))
    ev = PerformanceIndex(system, 5000.0, w, n_modes=n, **kwargs(GAINS)).evaluate(GAINS)
    ref = rc.closed_loop_cost(
        reference.matrices, reference.bearings, 5000.0 * RPM, GAINS, w.S1, w.S2, w.T
    )
    assert ev.stable
    assert pytest.approx(ref, rel=1e-9) == ev.J  # seen: 2e-10


def test_j_of_the_retained_modes_converges_to_the_full_cost(system, reference):
    """More retained modes bring the modal J to the dense one (the reduced model's
    error, eq. 2-5, with the controller modes among the retained)."""
    w = Weights.paper()
    ref = rc.closed_loop_cost(
        reference.matrices, reference.bearings, 5000.0 * RPM, GAINS, w.S1, w.S2, w.T
    )
    errors = []
    for n in (10, 20, 40):
        ev = PerformanceIndex(system, 5000.0, w, n_modes=n, **kwargs(GAINS))
        errors.append(abs(ev.evaluate(GAINS).J / ref - 1))
    assert errors[2] < errors[0]
    assert errors[2] < 0.05


@pytest.mark.parametrize("bearing", [0, 1])
def test_axis_sensitivity_is_one_over_one_plus_g_c(system, reference, bearing):
    f = np.array([5.0, 30.0, 120.0, 700.0, 1500.0, 2600.0, 6000.0])
    ours = system.axis_responses(5000.0, frequency_hz=f, **kwargs(GAINS)).S[:, bearing]
    ref = rc.axis_sensitivity(
        reference.matrices, reference.bearings, 5000.0 * RPM, GAINS, bearing, f
    )
    np.testing.assert_allclose(ours, ref, rtol=1e-10)  # seen: 8e-12


def test_sensitivity_peak_of_the_built_loop_is_found(system, reference):
    """The ISO 14839-3 peak (scan, pole-refined grid, Brent) is the maximum of the
    reference |S| on a fine grid, and no smaller than any grid value."""
    margins = system.sensitivity_margins(5000.0, **kwargs(GAINS))[0]
    for bearing in (0, 1):
        f = np.geomspace(1.0, 10_000.0, 4000)
        ref = np.abs(
            rc.axis_sensitivity(
                reference.matrices, reference.bearings, 5000.0 * RPM, GAINS, bearing, f
            )
        )
        peak = next(a.peak for a in margins.axes if a.bearing == bearing + 1)
        assert peak >= ref.max() * (1 - 1e-9)
        assert peak == pytest.approx(ref.max(), rel=1e-3)


def test_the_lags_destabilize_an_undamped_flywheel():
    """Without structural damping, a 5 kHz second-order low-pass makes the
    lightly damped high flexible modes unstable, as the reference says: reported,
    not hidden."""
    m = load_model("flywheel")
    ctl = Controller.from_dict({"lowpass": [{"hz": 5000.0, "order": 2}]})
    s = dataclasses.replace(
        m, bearings=[dataclasses.replace(b, controller=ctl) for b in m.bearings]
    ).assemble()
    values = s.eigenvalues(5000.0).eigenvalues
    ref_model = rc.load_reference_model("flywheel").with_controllers(
        [{"lowpass": [{"hz": 5000.0, "order": 2}]}] * 2
    )
    g = s.gains()
    ref = rc.complex_model_eigenvalues(
        ref_model.matrices, ref_model.bearings, 5000.0 * RPM, g, refine=4
    )
    assert values.real.max() > 0 and ref.real.max() > 0
    assert match_error(values, ref) < 1e-9
    ev = PerformanceIndex(s, 5000.0).evaluate(g)
    assert not ev.stable and "unstable" in ev.reason


@pytest.mark.parametrize("scenario", ["step", "impulse"])
def test_time_response_with_controller_states_equals_the_real_state_space(
    system, reference, scenario
):
    """Modal superposition with the controllers' states at rest at t = 0 (the
    left eigenvectors' controller part and the static state of the force) against
    the exact solution of the real closed loop x' = A x + B w by matrix
    exponentials."""
    from ambopt.simulate import impulse, step

    t = np.linspace(0.0, 0.05, 11)
    speed = 5000.0
    if scenario == "step":
        r = step(system, speed, bearing=1, force=10.0, samples=t.size,
                 duration=t[-1], **kwargs(GAINS))  # fmt: skip
    else:
        r = impulse(system, speed, bearing=2, impulse=0.1, samples=t.size,
                    duration=t[-1], **kwargs(GAINS))  # fmt: skip
    cl = rc.closed_loop_state_space(
        reference.matrices, reference.bearings, speed * RPM, GAINS
    )
    nb = cl.nb
    w = np.zeros(2 * nb)
    x0 = np.zeros(cl.n_states)
    if scenario == "step":
        w[0] = 10.0  # y of bearing 1
        xs = -np.linalg.solve(cl.A, cl.B @ w)
    else:
        xs = np.zeros(cl.n_states)
        x0 = 0.1 * cl.B[:, 1]  # an impulse on y of bearing 2: x(0+) = B I
    # expm of the balanced A (a plain expm loses ~1e-3 here: the FE entries ~1e10
    # beside the controller states')
    _, (d, _) = scipy.linalg.matrix_balance(cl.A, permute=False, separate=True)
    Ab = cl.A / d[:, None] * d[None, :]
    X = np.array(
        [d * (scipy.linalg.expm(Ab * ti) @ ((x0 - xs) / d)) + xs for ti in t]
    ).T
    disp = cl.C_disp @ X
    p_ref = disp[:nb] + 1j * disp[nb:]
    u = cl.C_force @ X
    u_ref = u[:nb] + 1j * u[nb:]
    scale = np.abs(p_ref).max()
    np.testing.assert_allclose(r.displacement, p_ref, atol=1e-8 * scale)
    ky = np.array([b.position_stiffness for b in system.model.bearings])
    u_ours = r.force - ky[:, None] * r.displacement  # kappa v = k_i i
    np.testing.assert_allclose(u_ours, u_ref, atol=1e-8 * np.abs(u_ref).max())
    if scenario == "step":
        # the integrators hold both bearings at the centre in the steady state
        assert np.abs(r.final).max() < 1e-12 * scale


# --- sensors beside the actuators (non-collocated): T(lambda) is not symmetric ---

BESIDE = [
    {**BUILT, "sensor_node": 5},  # bearing 1 at node 4: one node inboard
    {**BUILT, **EXTRA, "sensor_node": 17},  # bearing 2 at node 18
]


@pytest.fixture(scope="module")
def beside():
    m = load_model("flywheel")
    bearings = [
        dataclasses.replace(b, controller=Controller.from_dict(t))
        for b, t in zip(m.bearings, BESIDE)
    ]
    system = dataclasses.replace(
        m, bearings=bearings, structural_damping=ETA
    ).assemble()
    reference = rc.load_reference_model("flywheel", structural_damping=ETA)
    return system, reference.with_controllers(BESIDE)


def test_sensors_beside_the_actuators_modes_j_and_s(beside):
    system, reference = beside
    assert not system._core.symmetric
    speed = 5000.0
    ours = system.eigenvalues(speed, **kwargs(GAINS)).eigenvalues
    ref = rc.complex_model_eigenvalues(
        reference.matrices, reference.bearings, speed * RPM, GAINS, refine=6
    )
    assert ours.size == ref.size
    # the two bearings' Pade modes are a near-double pair (3e-7 apart) that the
    # reference's refinement does not resolve (its value there is 4e-6 from
    # singular); ambopt's are roots of the reference's own det T(s), below
    assert match_error(ours, ref) < 1e-6
    for lam in ours:
        T = rc.characteristic_matrix(
            reference.matrices, reference.bearings, speed * RPM, GAINS, lam
        )
        sv = np.linalg.svd(T, compute_uv=False)
        # (seen: <= 1e-13; the reference's unresolved value is 4e-6 from singular)
        assert sv[-1] < 1e-11 * sv[0]
    w = Weights.paper()
    n = int(system._core.n_modes(GAINS))
    ev = PerformanceIndex(system, speed, w, n_modes=n, **kwargs(GAINS)).evaluate(GAINS)
    J = rc.closed_loop_cost(
        reference.matrices, reference.bearings, speed * RPM, GAINS, w.S1, w.S2, w.T
    )
    assert pytest.approx(J, rel=1e-8) == ev.J
    f = np.array([5.0, 30.0, 120.0, 700.0, 1500.0, 2600.0])
    S = system.axis_responses(speed, frequency_hz=f, **kwargs(GAINS)).S
    for b in (0, 1):
        ref_s = rc.axis_sensitivity(
            reference.matrices, reference.bearings, speed * RPM, GAINS, b, f
        )
        np.testing.assert_allclose(S[:, b], ref_s, rtol=1e-9)
    # the modes carry left eigenvectors: w^T T' u = 1 with T = the dense pencil
    modes = system.modes(speed, n_modes=6, **kwargs(GAINS))
    assert modes.left is not None
    M, D, K = system.matrices(speed, **kwargs(GAINS))
    a, s = system.bearing_dofs, np.asarray(system._core.sensor_dofs)
    for lam, u, wl in zip(modes.eigenvalues, modes.vectors.T, modes.left.T):
        T, dT = lam * lam * M + lam * D + K, 2 * lam * M + D
        for b in range(2):
            c = system._core.controller_transfer(b, GAINS, complex(lam))
            T[a[b], s[b]] += c[0]
            dT[a[b], s[b]] += c[1]
        assert np.abs(wl @ T).max() < 1e-12 * np.abs(K).max() * np.abs(wl).max()
        assert abs(wl @ dT @ u - 1) < 1e-10


def test_sensors_beside_the_actuators_gradient_against_differences(beside):
    """dJ/dk of the retained modes (left and right eigenvector sensitivities, two
    bordered systems) against central differences of exact re-evaluations."""
    system, _ = beside
    ev = PerformanceIndex(system, 5000.0, **kwargs(GAINS)).evaluate(GAINS)
    for m in range(6):
        h = 1e-5 * abs(GAINS[m])
        J = []
        for sign in (1, -1):
            g = GAINS.copy()
            g[m] += sign * h
            J.append(PerformanceIndex(system, 5000.0, **kwargs(g)).evaluate(g).J)
        fd = (J[0] - J[1]) / (2 * h)
        assert fd == pytest.approx(ev.gradient[m], rel=1e-6)  # seen: 4e-8


def test_sensors_beside_the_actuators_eigenvalue_sensitivities(beside):
    """RotorSystem.sensitivities (both bordered systems, left and right vectors)
    against central differences of fresh solves. Before: the one-sided system
    (w = u) gave bearing 2's up to 78 % off (found by review)."""
    system, _ = beside
    sens = system.sensitivities(5000.0, n_modes=10, **kwargs(GAINS))
    lam = sens.modes.eigenvalues
    for m in range(6):
        h = 1e-5 * abs(GAINS[m])
        fresh = []
        for sign in (1, -1):
            g = GAINS.copy()
            g[m] += sign * h
            fresh.append(system.eigenvalues(5000.0, **kwargs(g)).eigenvalues)
        for i, mu in enumerate(lam):
            a, b = (f[np.argmin(np.abs(f - mu))] for f in fresh)
            fd = (a - b) / (2 * h)
            assert abs(sens.dlambda[i, m] - fd) <= 1e-5 * abs(fd) + 1e-7 * abs(
                mu
            ) / abs(GAINS[m]), (i, m)


def test_sensors_beside_the_actuators_time_response(beside):
    from ambopt.simulate import step

    system, reference = beside
    t = np.linspace(0.0, 0.05, 11)
    r = step(system, 5000.0, bearing=1, force=10.0, samples=t.size, duration=t[-1],
             **kwargs(GAINS))  # fmt: skip
    cl = rc.closed_loop_state_space(
        reference.matrices, reference.bearings, 5000.0 * RPM, GAINS
    )
    w = np.zeros(2 * cl.nb)
    w[0] = 10.0
    xs = -np.linalg.solve(cl.A, cl.B @ w)
    _, (d, _) = scipy.linalg.matrix_balance(cl.A, permute=False, separate=True)
    Ab = cl.A / d[:, None] * d[None, :]
    X = np.array([d * (scipy.linalg.expm(Ab * ti) @ (-xs / d)) + xs for ti in t]).T
    disp, u = cl.C_disp @ X, cl.C_force @ X
    p_ref = disp[: cl.nb] + 1j * disp[cl.nb :]
    u_ref = u[: cl.nb] + 1j * u[cl.nb :]
    np.testing.assert_allclose(r.displacement, p_ref, atol=1e-8 * np.abs(p_ref).max())
    ky = np.array([b.position_stiffness for b in system.model.bearings])
    np.testing.assert_allclose(
        r.force - ky[:, None] * r.displacement, u_ref, atol=1e-8 * np.abs(u_ref).max()
    )
