"""Bearings on pedestals (a support mass on a spring and a damper to ground, issue
16) against a real-coordinate model that carries the pedestals' DOFs explicitly.

The core eliminates each pedestal (Z = B P / (B + P) at the bearing's node); the
reference here does not: it appends the pedestal's y and z to the real
four-DOF-per-node model of ``reference_models`` and puts the bearing between the
rotor node and the pedestal, as it is built.
"""

from __future__ import annotations

import dataclasses
import math

import ambopt
import numpy as np
import pytest
import reference_controllers as rc
import reference_models as rm
import scipy.linalg
from ambopt import Pedestal
from ambopt.controllers import Controller, Lowpass
from ambopt.errors import ModelError
from ambopt.unbalance import Unbalance
from conftest import START_KD, START_KP, match_error
from test_real_model import reference_input

RPM = math.pi / 30.0
KP = np.array(START_KP)
KD = np.array(START_KD)
# Pedestal modes near 200 and 290 Hz: among the rotor's, and well damped or not.
PEDESTALS = (Pedestal(25.0, 4e7, 3e3), Pedestal(18.0, 6e7, 1e2))
ETA = 2e-7  # structural damping [s] for the controlled rotor (filters lag)
BUILT = Controller(derivative_filter_hz=1500.0, amplifier_hz=2000.0,
                   lowpass=(Lowpass(8000.0, 2),))  # fmt: skip


def on_pedestals(model, pedestals=PEDESTALS, controller=None, **changes):
    bearings = [
        dataclasses.replace(b, pedestal=p, controller=controller)
        for b, p in zip(model.bearings, pedestals)
    ]
    return dataclasses.replace(model, bearings=bearings, **changes)


@pytest.fixture(scope="module")
def pd_model(flywheel):
    return on_pedestals(flywheel)


@pytest.fixture(scope="module")
def pd_system(pd_model):
    return pd_model.assemble()


@pytest.fixture(scope="module")
def built_system(flywheel):
    return on_pedestals(flywheel, controller=BUILT, structural_damping=ETA).assemble()


def extended_model(model, speed_rpm, kp, kd, controlled=False):
    """(M, D, K, axes): the real model with the pedestals' (y, z) after the rotor's
    DOFs (the bearings', then the passive supports'); a PD bearing (k_y + kappa kp,
    kappa kd; k_y alone if ``controlled``) or a passive support acts between its
    node and its pedestal. ``axes[b]`` = (e_y, e_z): the relative
    displacement p - q of bearing b's axes (the rotor's own without a pedestal)."""
    elements, disks, _, n_nodes = reference_input(model, kp, kd)
    ref = rm.real_rotor_matrices(elements, disks, [], n_nodes)
    n = ref["M"].shape[0]
    parts = (*model.bearings, *model.passive_bearings)
    total = n + 2 * sum(b.pedestal is not None for b in parts)
    M, C, G, K = (np.zeros((total, total)) for _ in range(4))
    for big, small in ((M, "M"), (C, "C"), (G, "G"), (K, "K")):
        big[:n, :n] = ref[small]
    C[:n, :n] += model.structural_damping * ref["K"]
    q = n
    axes = []
    for b, p, d in zip(model.bearings, kp, kd):
        k = b.position_stiffness + (0.0 if controlled else b.kappa * p)
        c = 0.0 if controlled else b.kappa * d
        pair = []
        for axis in (0, 1):
            e = np.zeros(total)
            e[4 * b.node + axis] = 1.0
            if b.pedestal is not None:
                j = q + axis
                e[j] = -1.0
                M[j, j] += b.pedestal.mass
                K[j, j] += b.pedestal.stiffness
                C[j, j] += b.pedestal.damping
            K += k * np.outer(e, e)
            C += c * np.outer(e, e)
            pair.append(e)
        axes.append(pair)
        q += 2 if b.pedestal is not None else 0
    for sp in model.passive_bearings:
        # f_y = -(k y + k_yz z + ..), f_z = -(-k_yz y + k z + ..) on p - q
        k2 = np.array([[sp.stiffness, sp.cross_stiffness],
                       [-sp.cross_stiffness, sp.stiffness]])  # fmt: skip
        c2 = np.array([[sp.damping, sp.cross_damping],
                       [-sp.cross_damping, sp.damping]])  # fmt: skip
        E = np.zeros((total, 2))
        E[4 * sp.node, 0] = E[4 * sp.node + 1, 1] = 1.0
        if sp.pedestal is not None:
            E[q, 0] = E[q + 1, 1] = -1.0
            for j in (q, q + 1):
                M[j, j] += sp.pedestal.mass
                K[j, j] += sp.pedestal.stiffness
                C[j, j] += sp.pedestal.damping
            q += 2
        K += E @ k2 @ E.T
        C += E @ c2 @ E.T
    return M, C + speed_rpm * RPM * G, K, axes


# --- the eigenvalues ----------------------------------------------------------------


@pytest.mark.parametrize("speed_rpm", [0.0, 20000.0])
def test_eigenvalues_equal_a_real_model_with_the_pedestal_dofs(
    pd_model, pd_system, speed_rpm
):
    M, D, K, _ = extended_model(pd_model, speed_rpm, KP, KD)
    s, X = rm.quadratic_eigenpairs(M, D, K)
    s = rm.refine_eigenvalues(M, D, K, s, X)
    lam = pd_system.eigenvalues(speed_rpm, KP, KD).eigenvalues
    assert lam.size == 2 * pd_system.n_dof + 4 == pd_system.max_modes
    # the real model's spectrum is the complex model's and its conjugate
    assert match_error(s, np.concatenate([lam, lam.conj()])) < 1e-9
    modes = pd_system.modes(speed_rpm, KP, KD)
    assert match_error(modes.eigenvalues, lam) < 1e-9
    assert not any("C" in label for label in modes.labels)  # structural modes


@pytest.mark.parametrize("speed_rpm", [0.0, 15000.0])
def test_passive_supports_on_pedestals_equal_the_real_model(flywheel, speed_rpm):
    """A damper with cross-coupling on a pedestal and a plain bearing on another,
    beside the magnetic bearings (one of them on a pedestal too)."""
    supports = (
        ambopt.PassiveBearing(
            8, 2e6, 400.0, 3e5, 20.0, pedestal=Pedestal(6.0, 3e7, 500.0)
        ),
        ambopt.PassiveBearing(20, 1e6, 100.0, pedestal=Pedestal(4.0, 2e7)),
        ambopt.PassiveBearing(12, 5e5, 50.0),
    )
    model = dataclasses.replace(
        on_pedestals(flywheel, (PEDESTALS[0], None)), passive_bearings=supports
    )
    system = model.assemble()
    M, D, K, _ = extended_model(model, speed_rpm, KP, KD)
    s, X = rm.quadratic_eigenpairs(M, D, K)
    s = rm.refine_eigenvalues(M, D, K, s, X)
    lam = system.eigenvalues(speed_rpm, KP, KD).eigenvalues
    assert lam.size == 2 * system.n_dof + 6
    assert match_error(s, np.concatenate([lam, lam.conj()])) < 1e-9
    modes = system.modes(speed_rpm, KP, KD, n_modes=12)
    low = lam[np.argsort(np.abs(lam))]
    for mu in modes.eigenvalues:
        assert np.min(np.abs(low - mu)) <= 1e-9 * abs(mu)


def test_the_pedestal_modes_move_with_the_pedestal(flywheel):
    """A stiffer pedestal raises exactly the modes it owns (the one near its own
    frequency sqrt(k / m)); compare both with the real model."""
    for k in (4e7, 1.6e8):
        model = on_pedestals(flywheel, (Pedestal(25.0, k, 0.0), Pedestal(25.0, k, 0.0)))
        M, D, K, _ = extended_model(model, 0.0, KP, KD)
        s, X = rm.quadratic_eigenpairs(M, D, K)
        s = rm.refine_eigenvalues(M, D, K, s, X)
        lam = model.assemble().eigenvalues(0.0, KP, KD).eigenvalues
        assert match_error(s, np.concatenate([lam, lam.conj()])) < 1e-9


def test_a_light_stiff_pedestal_is_the_rigid_support(flywheel, flywheel_system):
    """m -> 0, k -> infinity: Z = B P / (B + P) -> B, the pedestal's own modes go
    to sqrt(k / m) (far above); the rotor's come back to 1e-6."""
    model = on_pedestals(flywheel, (Pedestal(1e-2, 1e13, 0.0),) * 2)
    rigid = flywheel_system.modes(12000.0, KP, KD, n_modes=12)
    light = model.assemble().modes(12000.0, KP, KD, n_modes=12)
    assert list(light.labels) == list(rigid.labels)
    assert match_error(light.eigenvalues, rigid.eigenvalues) < 1e-6


def test_a_controlled_rotor_on_pedestals_solves_the_real_characteristic_matrix(
    built_system, flywheel
):
    """Every eigenvalue makes the real model (pedestal DOFs explicit, the filtered
    PD's C(s) from reference_controllers between rotor and pedestal) singular, and
    there are 2 n_dof + the controllers' states + 2 per pedestal of them."""
    model = built_system.model
    M, D, K, axes = extended_model(model, 8000.0, KP, KD, controlled=True)
    lam = built_system.eigenvalues(8000.0, KP, KD, ki=[0.0, 0.0]).eigenvalues
    n_states = 4  # amplifier, the 2nd-order low-pass, the derivative filter
    assert lam.size == 2 * built_system.n_dof + 2 * n_states + 4
    ctl = BUILT.to_dict()
    scale = np.sqrt(np.abs(np.diag(M)))
    worst = 0.0
    for mu in lam[np.argsort(np.abs(lam))[:40]]:
        T = mu * mu * M + mu * D + K
        for b, brg in enumerate(model.bearings):
            c = brg.kappa * rc.controller_tf(ctl, KP[b], KD[b], 0.0, mu)
            for e in axes[b]:
                T = T + c * np.outer(e, e)
        Ts = T / scale[:, None] / scale[None, :]
        sv = np.linalg.svd(Ts, compute_uv=False)
        worst = max(worst, sv[-1] / sv[0])
    assert worst < 1e-12


# --- sensitivities and the performance index -----------------------------------------


def fresh(system, speed, g):
    nb = system.n_bearings
    kw = {"ki": g[2 * nb :]} if system.controlled else {}
    return system.eigenvalues(speed, g[:nb], g[nb : 2 * nb], **kw).eigenvalues


@pytest.mark.parametrize("which", ["pd", "built"])
def test_eigenvalue_sensitivities_match_differences_of_fresh_solves(
    pd_system, built_system, which
):
    system = pd_system if which == "pd" else built_system
    g = np.r_[KP, KD] if which == "pd" else np.r_[KP, KD, 0.5, 0.4]
    nb = system.n_bearings
    kw = {"ki": g[2 * nb :]} if system.controlled else {}
    sens = system.sensitivities(6000.0, g[:nb], g[nb : 2 * nb], n_modes=10, **kw)
    lam = sens.modes.eigenvalues
    for m in range(g.size):
        h = 1e-6 * abs(g[m])
        up, down = g.copy(), g.copy()
        up[m] += h
        down[m] -= h
        a, b = fresh(system, 6000.0, up), fresh(system, 6000.0, down)
        for i, mu in enumerate(lam):
            fd = (a[np.argmin(abs(a - mu))] - b[np.argmin(abs(b - mu))]) / (2 * h)
            err = abs(sens.dlambda[i, m] - fd)
            assert err <= 1e-5 * abs(mu) / abs(g[m]) + 1e-6 * abs(fd), (i, m)


def test_the_performance_index_gradient_matches_central_differences(pd_system):
    from ambopt.objective import PerformanceIndex

    g0 = np.r_[KP, KD]

    def evaluate(g):
        index = PerformanceIndex(pd_system, 6000.0, n_modes=10, kp=g[:2], kd=g[2:])
        return index.evaluate(g)

    ev = evaluate(g0)
    assert ev.stable
    fd = np.empty(4)
    for m in range(4):
        h = 1e-4 * abs(g0[m])
        step = np.zeros(4)
        step[m] = h
        fd[m] = (evaluate(g0 + step).J - evaluate(g0 - step).J) / (2 * h)
    np.testing.assert_allclose(ev.gradient, fd, rtol=1e-5, atol=0)


def test_optimize_descends_on_pedestals_within_a_sensitivity_limit(pd_model, pd_system):
    from ambopt.objective import PerformanceIndex
    from ambopt.optimize import optimize

    start = PerformanceIndex(pd_system, 6000.0, n_modes=10).evaluate(np.r_[KP, KD])
    result = optimize(pd_system, 6000.0, n_modes=10, max_sensitivity=3.0)
    assert result.J < 0.9 * start.J
    assert pd_system.modes(6000.0, result.kp, result.kd).is_stable
    # the limit holds on the independent S of the broken loop (a dense scan)
    w = 2 * math.pi * np.geomspace(1.0, 10000.0, 400)
    for b in range(2):
        S = [open_loop_sensitivity(pd_model, 6000.0, result.kp, result.kd, b, x)
             for x in w]  # fmt: skip
        assert np.abs(S).max() <= 3.0 * (1 + 1e-6)


# --- frequency responses -----------------------------------------------------------


def open_loop_sensitivity(model, speed_rpm, kp, kd, b, w):
    """S_b(j w) = 1 / (1 + kappa C G_r) of bearing b's y axis with its loop broken
    (its kappa (kp + kd s) taken out, k_y kept), every other loop closed (its own z
    axis too), G_r the relative displacement p - q per unit actuator force pair:
    from the real model."""
    M, D, K, axes = extended_model(model, speed_rpm, kp, kd)
    e = axes[b][0]
    kappa = model.bearings[b].kappa
    K = K - kappa * kp[b] * np.outer(e, e)
    D = D - kappa * kd[b] * np.outer(e, e)
    s = 1j * w
    Gr = e @ np.linalg.solve(s * s * M + s * D + K, e)
    return 1.0 / (1.0 + kappa * (kp[b] + kd[b] * s) * Gr)


def test_axis_sensitivity_is_the_loop_broken_at_the_controller(pd_model, pd_system):
    f = np.array([5.0, 60.0, 201.0, 290.0, 800.0, 2500.0])
    S = pd_system.axis_responses(9000.0, KP, KD, frequency_hz=f).S
    for i, fi in enumerate(f):
        for b in range(2):
            want = open_loop_sensitivity(pd_model, 9000.0, KP, KD, b, 2 * math.pi * fi)
            assert abs(S[i, b] - want) <= 1e-8 * abs(want), (fi, b)


def test_sensitivity_peak_gradient_matches_central_differences(pd_system):
    from ambopt.margins import peaks

    g = np.r_[KP, KD]
    speeds = np.array([9000.0])
    out = peaks(pd_system, speeds, g, gradient=True)
    grad = np.asarray(out.gradient[0])
    for m in range(4):
        h = 1e-5 * abs(g[m])
        up, down = g.copy(), g.copy()
        up[m] += h
        down[m] -= h
        a = np.asarray(peaks(pd_system, speeds, up).peak[0])
        b = np.asarray(peaks(pd_system, speeds, down).peak[0])
        fd = (a - b) / (2 * h)
        np.testing.assert_allclose(grad[:, m], fd, rtol=1e-4, atol=1e-7 / abs(g[m]))


def test_unbalance_response_matches_the_real_model(pd_model, pd_system):
    """Orbits at the nodes, the bearing force on the rotor k_y (p - q) + kappa C (p
    - q) and the coil current k_s k_c |C (p - q)|, against the real model driven
    by the rotating unbalance force (f_y, f_z) = m e W^2 (1, -j)."""
    speeds = [3000.0, 9000.0, 20000.0]
    ub = Unbalance(14, 1e-5)
    r = pd_system.unbalance_response(speeds, ub, KP, KD, nodes=[14, 4])
    for i, n in enumerate(speeds):
        W = n * RPM
        M, D, K, axes = extended_model(pd_model, n, KP, KD)
        f = np.zeros(M.shape[0], complex)
        f[4 * 14] = 1e-5 * W**2
        f[4 * 14 + 1] = -1j * 1e-5 * W**2
        s = 1j * W
        x = np.linalg.solve(s * s * M + s * D + K, f)
        orbit = np.abs(x[[4 * 14, 4 * 4]])
        np.testing.assert_allclose(np.abs(r.U[i]), orbit, rtol=1e-8)
        for b, brg in enumerate(pd_model.bearings):
            rel = axes[b][0] @ x
            c = KP[b] + KD[b] * s
            force = abs((brg.position_stiffness + brg.kappa * c) * rel)
            current = brg.sensor_gain * brg.amplifier_gain * abs(c * rel)
            assert r.force[i, b] == pytest.approx(force, rel=1e-8)
            assert r.current[i, b] == pytest.approx(current, rel=1e-8)


# --- the model ----------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_model_files_round_trip_pedestals(pd_model, tmp_path, suffix):
    path = tmp_path / f"m{suffix}"
    pd_model.save(path)
    back = ambopt.RotorModel.load(path)
    assert back.bearings[0].pedestal == PEDESTALS[0]
    assert back.bearings[1].pedestal == PEDESTALS[1]
    assert back == pd_model


def test_hand_written_pedestal_tables(flywheel, tmp_path):
    data = flywheel.to_dict()
    data["bearings"][0]["pedestal"] = {"mass": 25.0, "stiffness": 4e7}
    data["passive_bearings"] = [
        {"node": 9, "stiffness": 1e6, "pedestal": {"mass": 3.0, "stiffness": 1e7}}
    ]
    model = ambopt.RotorModel.from_dict(data)
    assert model.bearings[0].pedestal == Pedestal(25.0, 4e7, 0.0)
    assert model.passive_bearings[0].pedestal == Pedestal(3.0, 1e7, 0.0)
    system = model.assemble()
    assert system.max_modes == 2 * system.n_dof + 4 and system.rational
    path = tmp_path / "m.toml"
    model.save(path)
    assert ambopt.RotorModel.load(path) == model


@pytest.mark.parametrize(
    ("pedestal", "message"),
    [
        (Pedestal(0.0, 4e7), r"bearings\[0\]\.pedestal\.mass must be > 0"),
        (Pedestal(25.0, -1.0), r"bearings\[0\]\.pedestal\.stiffness must be > 0"),
        (Pedestal(25.0, 4e7, -3.0), r"bearings\[0\]\.pedestal\.damping must be >= 0"),
        (Pedestal(25.0, 1e15), r"pedestal\.stiffness must be in \(0, 1e\+14\]"),
        (Pedestal(math.nan, 4e7), r"bearings\[0\]\.pedestal\.mass"),
        (Pedestal(1e-9, 1e14), r"pedestal: stiffness / mass must be <= 1e\+16 1/s"),
    ],
)
def test_bad_pedestals_name_the_field(flywheel, pedestal, message):
    with pytest.raises(ModelError, match=message):
        on_pedestals(flywheel, (pedestal, None))


def test_a_bad_support_pedestal_names_the_field(flywheel):
    with pytest.raises(ModelError, match=r"passive_bearings\[0\]\.pedestal\.mass"):
        dataclasses.replace(
            flywheel,
            passive_bearings=(ambopt.PassiveBearing(3, 1e6, pedestal=Pedestal(-1, 1)),),
        )


def test_bad_pedestal_tables_name_the_field(flywheel):
    data = flywheel.to_dict()
    data["bearings"][0]["pedestal"] = {"mass": 25.0}
    with pytest.raises(ModelError, match=r"bearings\[0\]\.pedestal.*stiffness"):
        ambopt.RotorModel.from_dict(data)
    data["bearings"][0]["pedestal"] = {"mass": 25.0, "stiffness": 1e7, "k": 1.0}
    with pytest.raises(ModelError, match=r"bearings\[0\]\.pedestal.*k"):
        ambopt.RotorModel.from_dict(data)


def test_a_sensor_beside_the_actuator_on_a_pedestal_is_refused(flywheel):
    with pytest.raises(ModelError, match=r"sensor_node must be the bearing's node 4"):
        on_pedestals(flywheel, controller=Controller(sensor_node=5))


def test_the_core_refuses_bad_pedestals_with_a_message():
    from ambopt import _core

    elements = np.array([[0.1, 0.02, 0.0, 2e11, 7800.0, 8e10]] * 4)
    bearings = np.array([[1, -1e5, 1e5, 0.0, 0.0, 0.0], [3, -1e5, 1e5, 2.0, 1e7, 0.0]])
    bad = bearings.copy()
    bad[1, 4] = -5.0
    with pytest.raises(ValueError, match=r"bearing 1 pedestal stiffness \[N/m\] must "):
        _core.Rotor(elements, np.zeros((0, 4)), bad)
    bad = bearings.copy()
    bad[1, 3] = 1e-12  # a rigid support, in effect
    with pytest.raises(
        ValueError, match=r"bearing 1 pedestal stiffness / mass must be"
    ):
        _core.Rotor(elements, np.zeros((0, 4)), bad)
    with pytest.raises(ValueError, match=r"bearings must have 3 or 6 columns"):
        _core.Rotor(elements, np.zeros((0, 4)), bearings[:, :5])
    bad = bearings.copy()
    bad[0, 4] = 1e7  # a spring without a mass
    with pytest.raises(ValueError, match=r"bearing 0 pedestal mass \[kg\] must be in "):
        _core.Rotor(elements, np.zeros((0, 4)), bad)
    assert _core.Rotor(elements, np.zeros((0, 4)), bearings).n_pedestals == 1


# --- time responses -------------------------------------------------------------------


def real_state_space(model, speed_rpm, kp, kd, ki=None, controller=None):
    """x' = A x of the real model with the pedestal DOFs explicit, x = [z, z', x_c]:
    PD bearings as springs and dampers between node and pedestal, or (with
    ``controller``) k_y there and each axis' controller (``reference_controllers``,
    inputs e = e_axis^T z and e', output v) pushing kappa v on the pair."""
    controlled = controller is not None
    M, D, K, axes = extended_model(model, speed_rpm, kp, kd, controlled=controlled)
    N = M.shape[0]
    Minv = np.linalg.inv(M)
    blocks = []
    if controlled:
        for b, brg in enumerate(model.bearings):
            a, bb, c, d = rc.controller_realization(controller, kp[b], kd[b], ki[b])
            for e in axes[b]:
                blocks.append((brg.kappa, e, a, bb, c, d))
    nx = sum(blk[2].shape[0] for blk in blocks)
    A = np.zeros((2 * N + nx, 2 * N + nx))
    A[:N, N : 2 * N] = np.eye(N)
    A[N : 2 * N, :N] = -Minv @ K
    A[N : 2 * N, N : 2 * N] = -Minv @ D
    at = 2 * N
    for kappa, e, a, bb, c, d in blocks:
        k = a.shape[0]
        # v = c x + d0 e^T z + d1 e^T z'; force -kappa v e
        A[N : 2 * N, :N] -= kappa * d[0, 0] * Minv @ np.outer(e, e)
        A[N : 2 * N, N : 2 * N] -= kappa * d[0, 1] * Minv @ np.outer(e, e)
        A[N : 2 * N, at : at + k] = -kappa * Minv @ np.outer(e, c[0])
        A[at : at + k, :N] = np.outer(bb[:, 0], e)
        A[at : at + k, N : 2 * N] = np.outer(bb[:, 1], e)
        A[at : at + k, at : at + k] = a
        at += k
    return A, M, axes


def real_step(A, M, axes, node, force, t):
    """The step response to a constant force [N] in y at ``node``, from rest in
    the static state of no force, by balanced matrix exponentials: (p at the
    bearing nodes, p - q of each bearing), complex y + j z."""
    N = M.shape[0]
    w = np.zeros(A.shape[0])
    f = np.zeros(N)
    f[4 * node] = force
    w[N : 2 * N] = np.linalg.solve(M, f)
    xs = -np.linalg.solve(A, w)
    _, (d, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab = A / d[:, None] * d[None, :]
    X = np.array([d * (scipy.linalg.expm(Ab * ti) @ (-xs / d)) + xs for ti in t]).T
    Z, dZ = X[:N], X[N : 2 * N]

    def rel(Y):
        return np.array([a[0] @ Y + 1j * (a[1] @ Y) for a in axes])

    return Z, rel(Z), rel(dZ)


@pytest.mark.parametrize("which", ["pd", "built"])
def test_step_response_equals_the_real_state_space(
    flywheel, pd_system, built_system, which
):
    """Modal superposition with the pedestals' states (q = sigma p at the
    pedestal's node, the static state of the force) against the exact solution of
    the real model with the pedestal DOFs explicit: displacements, and the bearing
    force k_i i + k_y (p - q)."""
    from ambopt.simulate import step

    system = pd_system if which == "pd" else built_system
    ki = np.array([0.5, 0.4])
    kw = {} if which == "pd" else {"ki": ki}
    t = np.linspace(0.0, 0.04, 9)
    r = step(system, 6000.0, KP, KD, bearing=1, force=10.0, samples=t.size,
             duration=t[-1], **kw)  # fmt: skip
    ctl = None if which == "pd" else BUILT.to_dict()
    A, M, axes = real_state_space(system.model, 6000.0, KP, KD, ki, ctl)
    Z, gap, dgap = real_step(A, M, axes, 4, 10.0, t)
    nodes = [4 * b.node for b in system.model.bearings]
    p_ref = Z[nodes] + 1j * Z[[i + 1 for i in nodes]]
    scale = np.abs(p_ref).max()
    np.testing.assert_allclose(r.displacement, p_ref, atol=1e-8 * scale)
    # the bearing force on the rotor k_i i + k_y (p - q): its k_y part from the real
    # p - q, its k_i i = kappa v part as the current reports it
    brg = system.model.bearings
    ky = np.array([b.position_stiffness for b in brg])
    ki_i = np.array([b.current_stiffness for b in brg])[:, None] * r.current
    np.testing.assert_allclose(
        r.force, ki_i + ky[:, None] * gap, atol=1e-8 * np.abs(r.force).max()
    )
    if which == "pd":  # and kappa v = kappa (kp (p - q) + kd (p - q)') itself
        kappa = np.array([b.kappa for b in brg])[:, None]
        want = kappa * (KP[:, None] * gap + KD[:, None] * dgap)
        np.testing.assert_allclose(ki_i, want, atol=1e-8 * np.abs(want).max())


def test_time_responses_carry_passive_supports_on_pedestals(flywheel):
    """Before: simulate ran without a passive support on a pedestal (its k and c are
    only in Z(s)); found by review. Now its static deflection is the real model's."""
    from ambopt.simulate import step

    support = ambopt.PassiveBearing(
        8, 2e6, 400.0, 3e5, pedestal=Pedestal(6.0, 3e7, 500.0)
    )
    model = dataclasses.replace(flywheel, passive_bearings=(support,))
    r = step(model.assemble(), 0.0, KP, KD, bearing=1, force=10.0, samples=3,
             duration=0.01)  # fmt: skip
    M, _, K, _ = extended_model(model, 0.0, KP, KD)
    f = np.zeros(M.shape[0])
    f[4 * 4] = 10.0
    x = np.linalg.solve(K, f)
    want = np.array([x[4 * b.node] + 1j * x[4 * b.node + 1] for b in model.bearings])
    np.testing.assert_allclose(r.final, want, rtol=1e-9)


def test_beyond_the_dense_limit_the_message_says_why(pd_model):
    """All modes of a model with pedestals beyond the dense limit: the message
    says to ask for the lowest (a Krylov solve with the pedestals' states, which
    test_krylov_pedestals checks; before, such models were refused at any
    n_modes)."""
    fine = pd_model.refined(25).assemble()
    assert fine.n_dof > ambopt._core.MAX_DENSE_DOF
    with pytest.raises(ValueError, match=r"ask for the lowest modes only \(n_modes=N"):
        fine.modes(0.0, KP, KD)
    assert fine.modes(0.0, KP, KD, n_modes=6).eigenvalues.size == 6
