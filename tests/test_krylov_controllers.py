"""Shift-invert Arnoldi with the controllers' states (arnoldi.hpp): the lowest
modes of a controlled rotor without a dense solve, and so beyond the dense limit.

Checked against the dense closed loop (``solve_closed_loop``, its own code) on the
flywheel, against a half-as-fine mesh solved densely, and by the residual of the
rational problem T(lambda) u = 0 with C(s) from the independent
``reference_controllers.controller_tf``. Before the controller states were in the
operator, ``arnoldi_modes`` returned ok with wrong values for a controlled rotor
(1B at 122.1 instead of 124.2 rad/s for BUILT, the controller modes missing), and
the retained-set check of every descent compared against them.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import ambopt
import numpy as np
import pytest
import reference_controllers as rc
import scipy.linalg
from ambopt import _core
from ambopt.controllers import Controller, Notch
from ambopt.objective import tracked_are_lowest
from scipy.optimize import linear_sum_assignment
from test_controllers import BUILT, ETA, EXTENDED, KD, KI, KP, with_controllers

RPM = math.pi / 30.0
NO_KI = np.zeros(2)


@pytest.fixture(scope="module")
def flywheel():
    return ambopt.load_model("flywheel")


def lowest_abs(values, n):
    return np.sort(np.abs(np.asarray(values)))[:n]


def variants(flywheel):
    beside = [
        dataclasses.replace(BUILT, sensor_node=b.node + 1) for b in flywheel.bearings
    ]
    return {
        "built": with_controllers(flywheel, BUILT, structural_damping=ETA),
        "extended": with_controllers(flywheel, EXTENDED, structural_damping=ETA),
        "ideal PD": with_controllers(flywheel, Controller()),
        "one controlled": with_controllers(
            flywheel, [BUILT, None], structural_damping=ETA
        ),
        "sensor beside": with_controllers(flywheel, beside, structural_damping=ETA),
    }


@pytest.mark.parametrize(
    "name", ["built", "extended", "ideal PD", "one controlled", "sensor beside"]
)
@pytest.mark.parametrize("speed", [0.0, 8000.0])
@pytest.mark.parametrize("ki", [NO_KI, KI], ids=["PD", "PID"])
def test_arnoldi_modes_are_the_closed_loop_ones(flywheel, name, speed, ki):
    """With ki != 0 the integrators' states are borders of the band system (their
    pole is at the shift 0); their modes 1C, 2C are among the ten."""
    system = variants(flywheel)[name].assemble()
    g = system.gains(KP, KD, ki=ki)
    values, vectors, ok = _core.arnoldi_modes(system._core, speed * RPM, g, 10)
    assert ok
    dense = _core.rotor_modes(system._core, speed * RPM, g, False, 14).values
    # (unrefined Ritz values: the controller modes' to ~1e-6; the old operator
    # without the controller states was off by 1e-2 and missed modes) -- each
    # complex value next to its own dense one, the ten lowest all found
    nearest = [int(np.argmin(np.abs(dense - lam))) for lam in values]
    np.testing.assert_allclose(values, dense[nearest], rtol=1e-5)
    assert len(set(nearest)) == 10
    np.testing.assert_allclose(lowest_abs(values, 10), lowest_abs(dense, 10), rtol=1e-5)
    # and each Ritz vector nearly solves T(lambda) u = 0 (the reference's C(s))
    M, D, K = system.matrices(speed, KP, KD, ki=ki)
    for lam, u in zip(values, vectors.T):
        assert residual(system, M, D, K, lam, u, ki) < 1e-6
    if ki is KI:  # the integrators' modes solve T with ki, not without it
        for k in np.argsort(np.abs(values))[:2]:
            lam, u = values[k], vectors[:, k]
            assert residual(system, M, D, K, lam, u, NO_KI) > 1e3 * residual(
                system, M, D, K, lam, u, ki
            )


def residual(system, M, D, K, lam, u, ki=NO_KI, kp=KP, kd=KD):
    """||T(lambda) u|| / ((|lambda|^2 ||M|| + |lambda| ||D|| + ||K|| + |kappa C|)
    ||u||), with C(s) from reference_controllers (gains kp, kd, ki)."""
    norms = [np.abs(X).sum(axis=0).max() for X in (M, D, K)]
    r = lam**2 * (M @ u) + lam * (D @ u) + K @ u
    scale = abs(lam) ** 2 * norms[0] + abs(lam) * norms[1] + norms[2]
    for b, brg in enumerate(system.model.bearings):
        ctl = brg.controller.to_dict() if brg.controller is not None else {}
        c = brg.kappa * rc.controller_tf(ctl, kp[b], kd[b], ki[b], lam)
        sensor = system.model.bearings[b].controller
        node = (
            brg.node
            if sensor is None or sensor.sensor_node is None
            else (sensor.sensor_node)
        )
        r[2 * brg.node] += c * u[2 * node]
        scale += abs(c)
    return np.linalg.norm(r) / (scale * np.linalg.norm(u))


POLE_AT_ZERO = Controller(transfer={"num": [1.0, 100.0], "den": [1.0, 0.0]})


def test_no_operator_at_a_factors_pole_at_zero(flywheel):
    """A user's factor with a pole at 0 (not the integrator, whose state is a
    border): no shift there, ``ok`` is false (the callers then solve densely).
    (Pedestals, refused here before, are in the operator: test_krylov_pedestals.)"""
    system = with_controllers(flywheel, POLE_AT_ZERO).assemble()
    for ki in (NO_KI, KI):
        _, _, ok = _core.arnoldi_modes(
            system._core, 0.0, system.gains(KP, KD, ki=ki), 10
        )
        assert not ok


def test_the_retained_set_check_of_a_controlled_rotor_holds_at_its_own_modes(flywheel):
    """The check behind every descent's restart decision: its own lowest modes are
    the lowest (with the wrong operator this compared against wrong Ritz values)."""
    system = variants(flywheel)["extended"].assemble()
    g = system.gains(KP, KD, ki=NO_KI)
    sol = _core.rotor_modes(system._core, 5000.0 * RPM, g, True, 10)
    tracked = _core.correct_modes(
        system._core, 5000.0 * RPM, g, sol.values, sol.vectors, False
    )
    assert tracked_are_lowest(system._core, tracked, 10)


@pytest.fixture(scope="module")
def big_and_half(flywheel):
    out = {}
    for name in ("built", "extended", "ideal PD"):
        model = variants(flywheel)[name]
        out[name] = model.refined(25).assemble(), model.refined(12).assemble()
        assert out[name][0].n_dof > _core.MAX_DENSE_DOF >= out[name][1].n_dof
    return out


@pytest.mark.parametrize("name", ["built", "extended", "ideal PD"])
@pytest.mark.parametrize("ki", [NO_KI, KI], ids=["PD", "PID"])
def test_a_controlled_model_beyond_the_dense_limit_gives_its_lowest_modes(
    big_and_half, name, ki
):
    big, half = big_and_half[name]
    modes = big.modes(5000.0, KP, KD, ki=ki, n_modes=10)
    dense = half.modes(5000.0, KP, KD, ki=ki, n_modes=10)  # (dense: below the limit)
    assert list(modes.labels) == list(dense.labels)
    # the same modes, up to the finer mesh
    np.testing.assert_allclose(modes.eigenvalues, dense.eigenvalues, rtol=1e-7)
    # T(lambda) u = 0 with C(s) of the independent reference
    # (the integrators' slow modes 1C, 2C, |lambda| ~ 6 1/s against ||K|| ~ 2e14:
    # 2e-12 after Newton)
    M, D, K = big.matrices(5000.0, KP, KD, ki=ki)
    tol = 1e-11 if ki is KI else 1e-12
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        assert residual(big, M, D, K, lam, u, ki) < tol


def test_the_integrators_modes_on_a_fine_mesh(flywheel, big_and_half):
    """The mesh split 100 times (4202 DOF): with the integrators eliminated at a
    small shift instead of kept as borders, their modes were 1e-3 .. 3e-2 off
    here; now every mode agrees with the x12 mesh solved densely to the mesh."""
    model = variants(flywheel)["built"]
    fine = model.refined(100).assemble()
    _, half = big_and_half["built"]
    modes = fine.modes(5000.0, KP, KD, ki=KI, n_modes=10)
    dense = half.modes(5000.0, KP, KD, ki=KI, n_modes=10)
    assert list(modes.labels) == list(dense.labels)
    assert {"1C", "2C"} <= set(modes.labels)
    np.testing.assert_allclose(modes.eigenvalues, dense.eigenvalues, rtol=1e-6)


def test_beyond_the_dense_limit_a_factors_pole_at_zero_says_why(flywheel):
    big = with_controllers(flywheel, POLE_AT_ZERO).refined(25).assemble()
    with pytest.raises(ValueError, match=r"a controller factor with a pole at 0 is"):
        big.modes(5000.0, KP, KD, ki=KI, n_modes=10)


@pytest.mark.parametrize("ki", [NO_KI, KI], ids=["PD", "PID"])
def test_a_sensor_beside_its_actuator_beyond_the_dense_limit(flywheel, ki):
    """Two-sided Newton on the Ritz pairs: the right and left vectors (T^T w = 0,
    w^T T' u = 1) of a non-symmetric rotor; before, beyond the dense limit, it was
    refused. Against the x12 mesh solved densely, and the residuals of T(lambda) u
    and T(lambda)^T w with the reference C(s)."""
    model = variants(flywheel)["sensor beside"]
    big, half = model.refined(25).assemble(), model.refined(12).assemble()
    modes = big.modes(5000.0, KP, KD, ki=ki, n_modes=10)
    dense = half.modes(5000.0, KP, KD, ki=ki, n_modes=10)
    assert list(modes.labels) == list(dense.labels)
    np.testing.assert_allclose(modes.eigenvalues, dense.eigenvalues, rtol=1e-7)
    assert modes.left is not None
    M, D, K = big.matrices(5000.0, KP, KD, ki=ki)
    for lam, u, w in zip(modes.eigenvalues, modes.vectors.T, modes.left.T):
        T = lam**2 * M + lam * D + K
        Td = 2 * lam * M + D
        for b, brg in enumerate(big.model.bearings):
            ctl = brg.controller.to_dict()
            c = brg.kappa * rc.controller_tf(ctl, KP[b], KD[b], ki[b], lam)
            h = 1e-6 * abs(lam)
            dc = (
                brg.kappa
                * (
                    rc.controller_tf(ctl, KP[b], KD[b], ki[b], lam + h)
                    - rc.controller_tf(ctl, KP[b], KD[b], ki[b], lam - h)
                )
                / (2 * h)
            )
            a, sn = 2 * brg.node, 2 * brg.controller.sensor_node
            T[a, sn] += c
            Td[a, sn] += dc
        scale = np.abs(T).sum(axis=0).max()
        assert np.linalg.norm(T @ u) / (scale * np.linalg.norm(u)) < 1e-11
        assert np.linalg.norm(T.T @ w) / (scale * np.linalg.norm(w)) < 1e-11
        assert w @ Td @ u == pytest.approx(1.0, abs=1e-6)


def test_a_sensor_far_beside_its_actuator_sensitivities_against_differences(flywheel):
    """A sensor one coarse node beside its actuator is 300 DOF from it on the mesh
    split 150 times: its controller term is a rank-one update of the band
    (Sherman-Morrison-Woodbury, bordered.hpp LowRankUpdate), where before it
    widened the band to 300 (cubic in the mesh: ~130 s for these sensitivities).
    The lowest modes' T(lambda) is factored in double-double here (needs_extended),
    the update applied in double. d lambda of the six lowest modes (the bordered
    solves of eq. 2-23 with the update) against Richardson-extrapolated central
    differences of exact eigen-solves (h = 1e-3 and 2e-3 of each gain). What bounds
    the comparison is the eigen-solves' own accuracy on this mesh, which depends on
    the rounding of the build: the sensitivities of the release and the sanitizer
    builds agree to 1e-13, but the perturbed eigenvalues differ by up to 1.6e-9,
    and the differences by up to 1.2e-6 (release) and 2.7e-5 (sanitizers; the
    integrators' mode 2C). A wrong update is off by O(1) (the one-sided
    sensitivities of such a rotor were 78 % off)."""
    model = variants(flywheel)["sensor beside"]
    big = model.refined(150).assemble()
    b1 = big.model.bearings[0]
    assert b1.controller.sensor_node - b1.node == 150
    e = big.sensitivities(5000.0, KP, KD, n_modes=6, ki=KI)
    g0 = np.concatenate([KP, KD, KI])
    fd = np.empty_like(e.dlambda)
    for m in range(g0.size):
        central = []
        for h in (1e-3 * g0[m], 2e-3 * g0[m]):
            lam = []
            for step in (h, -h):
                g = g0.copy()
                g[m] += step
                modes = big.modes(5000.0, g[0:2], g[2:4], n_modes=6, ki=g[4:6])
                assert list(modes.labels) == list(e.modes.labels)
                lam.append(modes.eigenvalues)
            central.append((lam[0] - lam[1]) / (2 * h))
        fd[:, m] = (4 * central[0] - central[1]) / 3
    error = np.abs(e.dlambda - fd).max(axis=0) / np.abs(fd).max(axis=0)
    assert error.max() < 1e-4


@pytest.mark.parametrize(("factor", "tol"), [(4, 1e-10), (25, 1e-8)])
def test_a_sensor_far_beside_its_actuator_receptance_against_a_dense_solve(
    flywheel, factor, tol
):
    """The frequency responses' band LU (frequency.cpp ShiftedBand) with the sensor
    8 and 50 DOF from its actuator: the rank-one update as in the eigen-solves,
    where before the band was widened to the gap (34 s for the sensitivity margins
    of the mesh split 100 times, now 3 s). The closed-loop receptance at the
    bearings against a dense LU of T(s) with the reference C(s), refined with its
    residual in long double (a plain dense solve is good to only ~1e-8 at x4 and
    1e-4 at x25). Seen 5e-12 at x4; at x25 1.8e-9 (1.4e-8 with the response's one
    refinement step before, as collocated sensors there: 8.7e-9; now it refines
    until the correction is below 1e-7 of the response)."""
    model = variants(flywheel)["sensor beside"]
    big = model.refined(factor).assemble()
    speed = 5000.0
    g = big.gains(KP, KD, ki=KI)
    M, D, K = big.matrices(speed, KP, KD, ki=KI)
    rows = big.bearing_dofs
    E = np.zeros((M.shape[0], rows.size), complex)
    E[rows, np.arange(rows.size)] = 1.0
    for s in [2j * math.pi * 20, 2j * math.pi * 400, -30 + 2j * math.pi * 1000]:
        H = np.asarray(_core.bearing_receptance(big._core, speed * RPM, g, s, True))
        sl = np.clongdouble(s)
        T = sl**2 * M.astype(np.clongdouble) + sl * D.astype(np.clongdouble) + K
        for b, brg in enumerate(big.model.bearings):
            ctl = brg.controller.to_dict()
            T[2 * brg.node, 2 * brg.controller.sensor_node] += brg.kappa * (
                rc.controller_tf(ctl, KP[b], KD[b], KI[b], s)
            )
        lu = scipy.linalg.lu_factor(T.astype(complex))
        x = scipy.linalg.lu_solve(lu, E)
        for _ in range(3):
            r = (E - T @ x.astype(np.clongdouble)).astype(complex)
            x = x + scipy.linalg.lu_solve(lu, r)
        ref = x[rows]
        assert np.abs(H - ref).max() < tol * np.abs(ref).max()


def test_an_integrators_slow_mode_inside_the_slow_radius(flywheel):
    """A stiff passive support beside PID bearings slows the integrators' modes:
    one at |lambda| = 0.70 1/s, inside the slow-mode radius of the mesh split 25
    times, where Ritz values were taken for rigid-body zeros that the reduction
    (which does not take integrators) must resolve, and the modes failed ("could
    not be computed", found by an independent review). Now Newton refines them:
    against the x12 mesh solved densely and by the residual with the reference
    C(s)."""
    model = dataclasses.replace(
        variants(flywheel)["built"],
        passive_bearings=(ambopt.PassiveBearing(10, 2e6, 400.0),),
    )
    big, half = model.refined(25).assemble(), model.refined(12).assemble()
    modes = big.modes(9000.0, KP, KD, ki=KI, n_modes=8)
    dense = half.modes(9000.0, KP, KD, ki=KI, n_modes=8)
    assert list(modes.labels) == list(dense.labels)
    assert np.abs(modes.eigenvalues).min() < 1.0  # (the slower integrator mode)
    np.testing.assert_allclose(modes.eigenvalues, dense.eigenvalues, rtol=1e-7)
    M, D, K = big.matrices(9000.0, KP, KD, ki=KI)
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        assert residual(big, M, D, K, lam, u, KI) < 1e-11


AMPLIFIER = Controller(amplifier_hz=2000.0)


def test_ritz_values_of_a_controller_with_states_on_a_fine_mesh(flywheel):
    """The band solve's error (eps cond(P_E), along the lowest modes) spread through
    the controller states into every mode: unrefined Ritz values of the flywheel
    x12 with a 2 kHz amplifier, or the built controllers, were up to 4e-4 .. 5e-4
    off at |lambda| ~ 2e5 (the rotor without controllers: 3e-6). With one step of
    refinement in the operator: 1e-5 at most; with the velocities scaled as well
    (z = [u; lambda u / gamma]): 1.1e-8 at most (seen), against the dense solve."""
    for controller in (AMPLIFIER, BUILT):
        system = with_controllers(flywheel, controller, structural_damping=ETA)
        system = system.refined(12).assemble()
        g = system.gains(KP, KD, ki=NO_KI)
        values, _, ok = _core.arnoldi_modes(system._core, 0.0, g, 44)
        assert ok
        dense = _core.rotor_modes(system._core, 0.0, g, False, 60).values
        nearest = [int(np.argmin(np.abs(dense - lam))) for lam in values]
        assert len(set(nearest)) == 44
        np.testing.assert_allclose(values, dense[nearest], rtol=1e-7)


NOTCH = Controller(amplifier_hz=3000.0, notch=(Notch(2500.0, 50.0, 0.3),), delay_s=1e-5)


@pytest.mark.parametrize("controller", [None, NOTCH], ids=["rotor", "notch"])
def test_ritz_values_at_the_top_of_the_selection(flywheel, controller):
    """With z = [u; lambda u] unscaled, the Ritz values of modes far above the lowest
    were off by ~eps cond |lambda| (z nearly all velocity): 1e-5 at |lambda| ~ 4e5
    on the flywheel itself (44 DOF), 4e-4 on a 4 times finer mesh, more than the
    modes' spacing (Newton took neighbours, and a mode beyond the 56th was taken
    for one below it). The velocities scaled by the geometric mean of the |lambda|
    wanted: 3e-9 at most (seen). Against the dense solve, 56 modes at rest."""
    model = (
        flywheel
        if controller is None
        else with_controllers(flywheel, controller, structural_damping=ETA)
    )
    system = model.assemble()
    g = system.gains(KP, KD) if controller is None else system.gains(KP, KD, ki=NO_KI)
    values, _, ok = _core.arnoldi_modes(system._core, 0.0, g, 56)
    assert ok
    dense = _core.rotor_modes(system._core, 0.0, g, False, -1).values
    nearest = [int(np.argmin(np.abs(dense - lam))) for lam in values]
    assert len(set(nearest)) == 56
    assert np.max(np.abs(values)) > 3.5e5  # (the top of the selection is that high)
    np.testing.assert_allclose(values, dense[nearest], rtol=3e-8)


def test_modes_within_a_disk_on_a_fine_mesh(flywheel):
    """The disks of the stability check (modes_within), their shift on the
    imaginary axis: with the velocities scaled by |center| the Ritz values of the
    flywheel x12 with the built controllers are 2e-8 right at most (seen; unscaled
    1e-6), and each disk holds exactly the dense solve's eigenvalues."""
    system = with_controllers(flywheel, BUILT, structural_damping=ETA).refined(12)
    system = system.assemble()
    g = system.gains(KP, KD, ki=NO_KI)
    dense = _core.rotor_modes(system._core, 0.0, g, False, -1).values
    for w0 in (2e3, 1e4, 3e4, 9.6e4, 2e5):
        center, radius = 1j * w0, 0.5 * w0
        w = _core.modes_within(system._core, 0.0, g, center, radius)
        assert w.ok
        inside = dense[np.abs(dense - center) <= radius]
        assert len(w.values) == len(inside)
        for lam in w.values:
            if abs(lam - center) < 0.8 * radius:
                assert np.min(np.abs(inside - lam)) <= 1e-7 * abs(lam)


@pytest.mark.parametrize("speed", [0.0, 5000.0])
@pytest.mark.parametrize("ki", [NO_KI, KI], ids=["PD", "PID"])
def test_forty_modes_of_a_controller_with_states_beyond_the_dense_limit(
    flywheel, speed, ki
):
    """40 modes (up to |lambda| ~ 2.3e5) of the flywheel x25 with a 2 kHz amplifier:
    they failed ("could not be computed"; Ritz values 1e-2 off, Newton took one
    onto its neighbour), and at rest the Krylov space doubled to its full size (50
    s) behind a pair of spurious Ritz values. Against the x12 mesh solved densely
    (the mesh's own difference: 6e-7) and by the residual with the reference C(s)."""
    model = with_controllers(flywheel, AMPLIFIER, structural_damping=ETA)
    like_the_half_mesh(model, speed, ki, 40)


def like_the_half_mesh(model, speed, ki, n_modes):
    """The n_modes of ``model`` split 25 times (Krylov) against the x12 mesh solved
    densely (labels; the meshes' own difference: 6e-7) and by the residual with the
    reference C(s); the modes."""
    big, half = model.refined(25).assemble(), model.refined(12).assemble()
    modes = big.modes(speed, KP, KD, ki=ki, n_modes=n_modes)
    dense = half.modes(speed, KP, KD, ki=ki, n_modes=n_modes)
    assert list(modes.labels) == list(dense.labels)
    # (each its own, one to one: at rest a conjugate pair of controller modes is a
    # tie, in either order within its labels, seen in the sanitizer build; and a
    # double eigenvalue is two modes)
    dense_values = dense.eigenvalues
    distance = np.abs(modes.eigenvalues[:, None] - dense_values[None, :])
    rows, cols = linear_sum_assignment(distance)
    np.testing.assert_allclose(
        modes.eigenvalues[rows], dense_values[cols], rtol=2e-6, atol=0.0
    )
    M, D, K = big.matrices(speed, KP, KD, ki=ki)
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        assert residual(big, M, D, K, lam, u, ki) < 1e-11
    return modes


@pytest.mark.parametrize("speed", [0.0, 5000.0])
def test_a_cluster_of_controller_modes_beyond_the_dense_limit(flywheel, speed):
    """60 modes of the flywheel x25 with the built controllers and integrators: two
    controller modes, one per bearing, lie 0.29 rad/s apart at |lambda| = 2.3e5,
    their Ritz values 4 rad/s off; each refined value had to lie within 0.3 of the
    gap to the other Ritz value, and the modes failed ("could not be computed").
    Now a cluster refines as a group (no two onto one eigenvalue). Against the x12
    mesh solved densely and by the residual with the reference C(s)."""
    model = with_controllers(flywheel, BUILT, structural_damping=ETA)
    modes = like_the_half_mesh(model, speed, KI, 60)
    cluster = np.abs(modes.eigenvalues + 2.32217e5) < 1.0
    assert cluster.sum() == 2  # (both modes of the cluster, distinct)


@pytest.mark.parametrize("n_modes", [57, 58, 59])
def test_the_lowest_modes_across_a_cluster_at_the_cut(flywheel, n_modes):
    """The cut at n_modes falls inside a cluster (the Pade pairs of the two bearings'
    identical controllers, -183890.27 +- 175438.02j and -183890.35 +- 175438.03j,
    2.5e-7 apart in |lambda|; found by an independent review): the Ritz values
    below the cut refined onto the members beyond it and were taken for the lowest
    (n_modes = 58 on cbf2f93). The modes returned are the n_modes of smallest
    |lambda| of the x12 mesh solved densely (these controller modes are the same
    on both meshes to far better than their gap)."""
    model = with_controllers(flywheel, BUILT, structural_damping=ETA)
    big, half = model.refined(25).assemble(), model.refined(12).assemble()
    g = half.gains(KP, KD, ki=KI)
    dense = _core.rotor_modes(half._core, 5000.0 * RPM, g, False, -1).values
    dense = dense[np.argsort(np.abs(dense))]
    modes = big.modes(5000.0, KP, KD, ki=KI, n_modes=n_modes)
    taken = sorted(int(np.argmin(np.abs(dense - lam))) for lam in modes.eigenvalues)
    assert taken == list(range(n_modes))


SYMMETRIC = Path(__file__).resolve().parent / "data" / "symmetric_rotor.toml"


def test_the_symmetric_rotor_with_identical_controllers():
    """A rotor symmetric about its middle with the built controllers, the same at
    both bearings, split 4 times (170 DOF): the two bearings' controller modes lie
    close (Pade pairs 3e-7 apart; with integrators a pair 2e-12 apart). 59 modes
    at rest fell back to the dense solve (the Krylov solve failed: Ritz values 4e-4
    off at the top, and Newton from two Ritz values of a pair found one); beyond
    1000 DOF that is an error. Against the dense solve, one to one, 1e-8; the
    values are not the dense ones (no fallback)."""
    model = with_controllers(
        ambopt.load_model(SYMMETRIC), BUILT, structural_damping=ETA
    )
    like_the_dense_solve(model.refined(4).assemble(), KP, KD, 59)


def like_the_dense_solve(system, kp, kd, n_modes):
    """The n_modes at rest (Krylov) against the same system solved densely, one to
    one, 1e-8, and not bit for bit the dense solve's (no fallback); the modes. (At
    rest a conjugate pair at the cut is a tie: either member may be the n-th, seen
    in the sanitizer build; those tied with the n-th are candidates too, and every
    mode below it must be taken.)"""
    modes = system.modes(0.0, kp, kd, ki=NO_KI, n_modes=n_modes)
    g = system.gains(kp, kd, ki=NO_KI)
    dense = _core.rotor_modes(system._core, 0.0, g, False, -1).values
    dense = dense[np.argsort(np.abs(dense), kind="stable")]
    cut = abs(dense[n_modes - 1])
    candidates = dense[np.abs(dense) <= cut * (1 + 1e-9)]
    rows, cols = linear_sum_assignment(np.abs(modes.eigenvalues[:, None] - candidates))
    np.testing.assert_allclose(
        modes.eigenvalues[rows], candidates[cols], rtol=1e-8, atol=0
    )
    left = np.delete(candidates, cols)
    assert np.all(np.abs(left) >= cut * (1 - 1e-9))  # (none below the cut missed)
    assert np.any(modes.eigenvalues[rows] != candidates[cols])  # (not the fallback)
    return modes


EQUAL_KP, EQUAL_KD, EQUAL_KI = np.full(2, 0.4), np.full(2, 0.001), np.full(2, 1.5)


@pytest.mark.parametrize("ki", [NO_KI, EQUAL_KI], ids=["PD", "PID"])
def test_a_double_eigenvalue_beyond_the_dense_limit(ki):
    """The symmetric rotor with the built controllers and equal gains at both
    bearings, split 25 times (1052 DOF): modes of the two controllers are double
    (one value to 1e-14). Newton from both Ritz values of such a pair found the one
    value and the 60 lowest modes could not be computed. The second is now the
    eigenspace's other vector (the Ritz vector deflated of the first, backward
    error <= 1e-12). Against the x12 mesh solved densely, one to one (the meshes'
    own difference: 6e-7), each vector a mode, the two of a pair independent."""
    model = with_controllers(
        ambopt.load_model(SYMMETRIC), BUILT, structural_damping=ETA
    )
    big, half = model.refined(25).assemble(), model.refined(12).assemble()
    modes = big.modes(0.0, EQUAL_KP, EQUAL_KD, ki=ki, n_modes=60)
    dense = half.modes(0.0, EQUAL_KP, EQUAL_KD, ki=ki, n_modes=60).eigenvalues
    rows, cols = linear_sum_assignment(np.abs(modes.eigenvalues[:, None] - dense))
    np.testing.assert_allclose(modes.eigenvalues[rows], dense[cols], rtol=2e-6, atol=0)
    values, vectors = modes.eigenvalues, modes.vectors
    M, D, K = big.matrices(0.0, EQUAL_KP, EQUAL_KD, ki=ki)
    for lam, u in zip(values, vectors.T):
        assert residual(big, M, D, K, lam, u, ki, EQUAL_KP, EQUAL_KD) < 1e-11
    double = [
        (i, j)
        for i in range(len(values))
        for j in range(i + 1, len(values))
        if abs(values[i] - values[j]) < 1e-10 * abs(values[i])
    ]
    assert double  # (the case)
    for i, j in double:
        u, v = vectors[:, i], vectors[:, j]
        assert abs(np.vdot(u, v)) < 0.99 * np.linalg.norm(u) * np.linalg.norm(v)


def test_a_double_real_pole_of_two_notch_controllers():
    """The symmetric rotor with the notch controller at both bearings, equal gains,
    split 4 times (170 DOF): a real pole of the two controllers is double
    (-464882.5 1/s). Newton's Jacobian is singular there (the other eigenvector is
    its null vector): it did not converge from either Ritz value and the Krylov
    solve fell back to the dense one (beyond 1000 DOF an error; at 1052 DOF the
    checked Newton solves' dense LUs took 2.4 s first). The cluster is now refined
    together (block inverse iteration and the projected problem). Against the
    dense solve, one to one, 1e-8, not the fallback; both vectors modes and
    independent."""
    model = with_controllers(
        ambopt.load_model(SYMMETRIC), NOTCH, structural_damping=ETA
    )
    system = model.refined(4).assemble()
    modes = like_the_dense_solve(system, EQUAL_KP, EQUAL_KD, 64)
    values, vectors = modes.eigenvalues, modes.vectors
    pole = [k for k, lam in enumerate(values) if abs(lam + 464882.5) < 1.0]
    assert len(pole) == 2 and np.all(np.abs(values[pole].imag) < 1e-6)
    M, D, K = system.matrices(0.0, EQUAL_KP, EQUAL_KD, ki=NO_KI)
    for k in pole:
        u = vectors[:, k]
        assert (
            residual(system, M, D, K, values[k], u, NO_KI, EQUAL_KP, EQUAL_KD) < 1e-10
        )
    u, v = vectors[:, pole[0]], vectors[:, pole[1]]
    assert abs(np.vdot(u, v)) < 0.99 * np.linalg.norm(u) * np.linalg.norm(v)
