"""The full model's stability margin beyond the dense limit (issue 15):
``_core.stability_margin`` covers 0 and the imaginary axis with disks of
shift-invert Arnoldi on the closed loop (arnoldi.hpp ``modes_within``), each mode
refined by Newton.

Checked against the dense closed loop (``solve_closed_loop`` through
``rotor_modes``: a QR iteration on all 2 n + n_x eigenvalues, its own code) on the
flywheel and its mesh split 12 times, forcing the Krylov path with
``krylov=True``; every value found is an eigenvalue of T(lambda) built with numpy
and the independent ``reference_controllers.controller_tf``; every dense
eigenvalue of the region the disks cover is found; and beyond the dense limit the
mesh split 25 times agrees with the x12 mesh solved densely. The lag of the
amplifier, filters and delay destabilizes the flywheel's ~4.3 kHz modes when the
rotor has no structural damping (ETA = 0): the check must see that instability.
"""

from __future__ import annotations

import dataclasses
import math

import ambopt
import numpy as np
import pytest
import reference_controllers as rc
from ambopt import _core
from ambopt.controllers import Controller
from ambopt.objective import PerformanceIndex
from ambopt.optimize import optimize
from test_controllers import BUILT, ETA, EXTENDED, KD, KI, KP, with_controllers

RPM = math.pi / 30.0
NO_KI = np.zeros(2)
SPEED = 5000.0
FLOOR = 6000.0  # [rad/s], twice the highest of the flywheel's ten lowest modes


@pytest.fixture(scope="module")
def flywheel():
    return ambopt.load_model("flywheel")


CONTROLLERS = {"built": BUILT, "extended": EXTENDED, "ideal PID": Controller()}


def model(flywheel, name, eta):
    if name == "sensor beside":  # each bearing's sensor one node outboard
        beside = [
            dataclasses.replace(BUILT, sensor_node=b.node + 1)
            for b in flywheel.bearings
        ]
        return with_controllers(flywheel, beside, structural_damping=eta)
    return with_controllers(flywheel, CONTROLLERS[name], structural_damping=eta)


def smallest_singular_value(system, lam, ki, speed=SPEED):
    """sigma_min(T(lambda)) / ||T(lambda)|| with T from the dense matrices and
    the reference C(s)."""
    M, D, K = system.matrices(speed, KP, KD, ki=ki)
    T = lam**2 * M + lam * D + K
    for b, brg in enumerate(system.model.bearings):
        ctl = brg.controller.to_dict() if brg.controller is not None else {}
        sensor = brg.node
        if brg.controller is not None and brg.controller.sensor_node is not None:
            sensor = brg.controller.sensor_node
        T[2 * brg.node, 2 * sensor] += brg.kappa * rc.controller_tf(
            ctl, KP[b], KD[b], ki[b], lam
        )
    s = np.linalg.svd(T, compute_uv=False)
    return s[-1] / s[0]


def covered(values, margin):
    """The dense eigenvalues in the region the disks cover (modal.hpp)."""
    r0 = min(margin.radius, max(FLOOR, margin.radius / 64.0))
    a = np.abs(values)
    near_axis = (np.abs(values.imag) <= margin.radius) & (
        values.real >= -0.2 * np.abs(values.imag)
    )
    return values[(a <= 0.8 * r0) | near_axis]


CASES = [
    (name, eta, ki, speed)
    for name in [*CONTROLLERS, "sensor beside"]
    for eta in (ETA, 0.0)
    for ki in (NO_KI, KI)
    for speed in (0.0, SPEED)
    if speed == SPEED or (eta == ETA and ki is KI)
]


@pytest.mark.parametrize(
    ("name", "eta", "ki", "speed"),
    CASES,
    ids=[
        f"{n}-{'damped' if e else 'undamped'}-{'PID' if k is KI else 'PD'}-{s:g}rpm"
        for n, e, k, s in CASES
    ],
)
def test_the_margin_by_krylov_is_the_dense_one(flywheel, name, eta, ki, speed):
    system = model(flywheel, name, eta).assemble()
    g = system.gains(KP, KD, ki=ki)
    margin = _core.stability_margin(system._core, speed * RPM, g, FLOOR, True)
    dense = np.asarray(
        _core.rotor_modes(system._core, speed * RPM, g, False, -1).values
    )
    found = np.asarray(margin.values)
    # every value found is a mode (the reference T), once
    nearest = [int(np.argmin(np.abs(dense - lam))) for lam in found]
    np.testing.assert_allclose(found, dense[nearest], rtol=1e-9, atol=1e-9)
    assert len(set(nearest)) == len(found)
    for lam in found[:: max(1, len(found) // 8)]:
        assert smallest_singular_value(system, lam, ki, speed) < 1e-11
    # every mode of the covered region is found
    for lam in covered(dense, margin):
        assert np.min(np.abs(found - lam)) <= 1e-8 * abs(lam)
    # the margin: the largest Re of those (at least the covered region's); the
    # dense one wherever the rightmost mode is in the band (not for the ideal PID
    # on an undamped rotor, whose highest FE modes are undamped)
    assert margin.max_real == pytest.approx(
        dense[nearest].real.max(), rel=1e-9, abs=1e-9
    )
    assert margin.max_real >= covered(dense, margin).real.max() - 1e-9
    if name != "ideal PID":
        assert margin.max_real == pytest.approx(dense.real.max(), rel=1e-7)
    if name != "ideal PID" and eta == 0.0:
        assert margin.max_real > 5.0  # the spillover instability, seen


@pytest.mark.parametrize(
    ("eta", "ki"), [(ETA, NO_KI), (0.0, KI)], ids=["damped PD", "undamped PID"]
)
def test_beyond_the_dense_limit_the_margin_is_the_half_meshs(flywheel, eta, ki):
    m = model(flywheel, "extended", eta)
    big, half = m.refined(25).assemble(), m.refined(12).assemble()
    assert big.n_dof > _core.MAX_DENSE_DOF >= half.n_dof
    g = big.gains(KP, KD, ki=ki)
    margin = _core.stability_margin(big._core, SPEED * RPM, g, FLOOR)
    assert math.isfinite(margin.radius)  # (the Krylov path)
    dense = np.asarray(_core.rotor_modes(half._core, SPEED * RPM, g, False, -1).values)
    assert margin.max_real == pytest.approx(dense.real.max(), rel=1e-5)
    # the modes found: those of the half mesh (to the mesh: 1e-5 at 100 kHz),
    # every covered one
    found = np.asarray(margin.values)
    for lam in found:
        assert np.min(np.abs(dense - lam)) <= 1e-4 * abs(lam)
    for lam in covered(dense, margin):
        assert np.min(np.abs(found - lam)) <= 1e-4 * abs(lam)


def test_the_dense_path_for_small_models(flywheel):
    system = model(flywheel, "built", ETA).assemble()
    assert system.n_dof <= _core.MAX_DENSE_CHECK_DOF
    g = system.gains(KP, KD, ki=KI)
    margin = _core.stability_margin(system._core, SPEED * RPM, g)
    assert margin.radius == math.inf and len(margin.values) == 0
    assert (
        margin.max_real
        == _core.rotor_modes(system._core, SPEED * RPM, g, False, 0).max_real
    )


@pytest.mark.parametrize("name", ["built", "sensor beside"])
@pytest.mark.parametrize("ki", [NO_KI, KI], ids=["PD", "PID"])
def test_unrefined_ritz_values_about_points_of_the_axis(flywheel, name, ki):
    """modes_within alone (no Newton to hide an operator error): each Ritz value
    about a complex shift next to its own dense eigenvalue, none missing."""
    system = model(flywheel, name, ETA).assemble()
    g = system.gains(KP, KD, ki=ki)
    dense = np.asarray(
        _core.rotor_modes(system._core, SPEED * RPM, g, False, -1).values
    )
    for center, radius in [(0.0, 3000.0), (8000j, 4000.0), (-32000j, 16000.0)]:
        w = _core.modes_within(system._core, SPEED * RPM, g, center, radius)
        assert w.ok
        inside = dense[np.abs(dense - center) <= 0.9 * radius]
        values = np.asarray(w.values)
        assert len(values) >= len(inside) > 0
        for lam in values:
            assert np.min(np.abs(dense - lam)) <= 1e-5 * abs(lam)
        for lam in inside:
            assert np.min(np.abs(values - lam)) <= 1e-5 * abs(lam)


def test_a_pd_rotor_with_negative_net_stiffness(flywheel):
    """No controllers, kp below the AMBs' negative stiffness: two real roots grow
    (divergence); the band is then the floor's."""
    system = flywheel.assemble()
    g = system.gains(np.array([0.1, 0.1]), KD)
    dense = _core.rotor_modes(system._core, 0.0, g, False, 0).max_real
    margin = _core.stability_margin(system._core, 0.0, g, FLOOR, True)
    assert dense > 50.0
    assert margin.max_real == pytest.approx(dense, rel=1e-7)
    with pytest.raises(ValueError, match=r"floor must be > 0 \[rad/s\] for a model"):
        _core.stability_margin(system._core, 0.0, g, 0.0, True)


def test_bad_arguments_say_which(flywheel):
    core = model(flywheel, "built", ETA).assemble()._core
    g = np.concatenate([KP, KD, KI])
    with pytest.raises(ValueError, match="floor must be finite and >= 0"):
        _core.stability_margin(core, 0.0, g, -1.0)
    with pytest.raises(ValueError, match="radius must be finite and > 0"):
        _core.modes_within(core, 0.0, g, 0.0, 0.0)
    with pytest.raises(ValueError, match="center must be finite"):
        _core.modes_within(core, 0.0, g, complex(math.nan, 0.0), 1.0)


def test_a_controlled_descent_beyond_the_dense_limit(flywheel):
    """The paper's descent on a controlled model of 1052 DOF: before, every
    evaluation's stability check was the dense closed loop, refused beyond 1000
    DOF. As on the mesh split 4 times (solved densely), the kd steps end in the
    filters' spillover instability of a ~4.3 kHz mode at the same step, the margin
    found alike; the gains to 1e-6 (before the sensitivities were refined in long
    double, 5e-4: test_the_gradient_on_fine_meshes)."""
    m = model(flywheel, "built", ETA)
    fine = m.refined(25).assemble()
    for ki in (NO_KI, KI):
        coarse_r = optimize(m.refined(4).assemble(), SPEED, KP, KD, ki=ki, max_iter=40)
        fine_r = optimize(fine, SPEED, KP, KD, ki=ki, max_iter=40)
        assert fine_r.iterations == coarse_r.iterations
        for r in (fine_r, coarse_r):
            assert "left the stable region (the full model is unstable" in r.reason
        assert pytest.approx(coarse_r.J, rel=1e-7) == fine_r.J
        np.testing.assert_allclose(fine_r.gains, coarse_r.gains, rtol=1e-6)
        assert fine_r.max_real_full == pytest.approx(coarse_r.max_real_full, rel=1e-4)
        assert fine_r.max_real_full < 0


def test_the_gradient_on_fine_meshes(flywheel):
    """The PD flywheel: the gradient on the mesh split 50 times against the mesh
    split 4 times. Bug fixed: the eigenpair sensitivities were solved in double
    only, accurate to eps cond(B), and cond(B) grows as l_e^-4 (7e9 at x4, 2e14 at
    x50): dJ/dkp1 was 3e-3 off at x25 and 7 % at x50 (the rigid modes' du mix
    strongly and dJ is a small remainder of cancelling terms). Now refined with
    long-double residuals (refine.hpp solve_refined): 1.5e-6 at x50. (J itself
    jitters by ~2e-8 on such meshes: the eigenvalues' own conditioning.)"""
    coarse, fine = flywheel.refined(4).assemble(), flywheel.refined(50).assemble()
    evs = [
        PerformanceIndex(s, SPEED, kp=KP, kd=KD).evaluate(s.gains(KP, KD))
        for s in (coarse, fine)
    ]
    assert pytest.approx(evs[0].J, rel=5e-8) == evs[1].J
    np.testing.assert_allclose(evs[1].gradient, evs[0].gradient, rtol=1e-5)


def test_an_unstable_full_model_beyond_the_dense_limit_is_refused(flywheel):
    """No structural damping: the retained modes are stable but a 4.3 kHz mode
    grows (the filters' lag); the evaluation says so, beyond the dense limit."""
    fine = model(flywheel, "built", 0.0).refined(25).assemble()
    f = PerformanceIndex(fine, SPEED, kp=KP, kd=KD, ki=NO_KI)
    ev = f.evaluate(fine.gains(KP, KD, ki=NO_KI))
    assert not ev.stable
    assert "the full model is unstable" in ev.reason
    assert ev.max_real == pytest.approx(20.94, rel=1e-3)


def test_mid_size_models_take_the_krylov_check(flywheel):
    """Beyond MAX_DENSE_CHECK_DOF (the flywheel split 4 times, 170 DOF) the check
    of every evaluation is the Krylov one (the dense closed loop cost 8.4 s at 506
    DOF against 50 ms; 23 evaluations of a descent on the x12 mesh on pedestals
    took 190 s), with the dense modes' margin in its band; the dense solve stands
    in where that check has no band (floor 0 without controller poles) or no
    operator (a factor's pole at 0)."""
    system = model(flywheel, "built", ETA).refined(4).assemble()
    assert _core.MAX_DENSE_CHECK_DOF < system.n_dof <= _core.MAX_DENSE_DOF
    g = system.gains(KP, KD, ki=KI)
    margin = _core.stability_margin(system._core, SPEED * RPM, g, FLOOR)
    assert math.isfinite(margin.radius)
    dense = np.asarray(
        _core.rotor_modes(system._core, SPEED * RPM, g, False, -1).values
    )
    inside = dense[np.abs(dense) <= margin.radius]
    assert margin.max_real == pytest.approx(inside.real.max(), rel=1e-7)
    ideal = model(flywheel, "ideal PID", ETA).refined(4).assemble()
    g = ideal.gains(KP, KD, ki=NO_KI)
    margin = _core.stability_margin(ideal._core, SPEED * RPM, g, 0.0)
    assert margin.radius == math.inf
    full = _core.rotor_modes(ideal._core, SPEED * RPM, g, False, 0).max_real
    assert margin.max_real == full
    pole = Controller(transfer={"num": [1.0, 100.0], "den": [1.0, 0.0]})
    at_zero = with_controllers(flywheel, pole, structural_damping=ETA).refined(4)
    system = at_zero.assemble()
    g = system.gains(KP, KD, ki=NO_KI)
    margin = _core.stability_margin(system._core, SPEED * RPM, g, FLOOR)
    assert margin.radius == math.inf
    full = _core.rotor_modes(system._core, SPEED * RPM, g, False, 0).max_real
    assert margin.max_real == full


def test_a_sensor_beside_its_actuator_keeps_the_dense_check(flywheel):
    """Within the dense limit a non-collocated loop (or circulatory cross-coupling)
    keeps the all-modes check: an ideal PID whose sensor is 2 nodes beside its
    actuator destabilizes an undamped mode at |lambda| = 5.9e5 rad/s (Re lambda =
    +17 1/s), far beyond the band (1.3e4 rad/s) of the Krylov check, which missed
    it at 170 DOF (found by an independent review)."""
    base = flywheel.refined(4)
    sensor = Controller(sensor_node=base.bearings[0].node + 2)
    m = with_controllers(base, [sensor, Controller()], structural_damping=0.0)
    system = m.assemble()
    assert _core.MAX_DENSE_CHECK_DOF < system.n_dof <= _core.MAX_DENSE_DOF
    g = system.gains(KP, KD, ki=NO_KI)
    lam = system.eigenvalues(8000.0, KP, KD, ki=NO_KI).eigenvalues
    assert lam.real.max() > 10.0 and abs(lam[np.argmax(lam.real)]) > 1e5
    margin = _core.stability_margin(system._core, 8000.0 * RPM, g, 12656.0)
    assert margin.radius == math.inf
    assert margin.max_real == pytest.approx(lam.real.max(), rel=1e-9)
    # (the Krylov check, forced, sees only its band)
    forced = _core.stability_margin(system._core, 8000.0 * RPM, g, 12656.0, True)
    assert forced.max_real < 0


def test_a_negative_kd_keeps_the_dense_check(flywheel):
    """A negative kd (negative damping at the bearing) can destabilize modes far
    above any band (up to 1e6 rad/s at 44 DOF, an independent review): within the
    dense limit the check stays dense for it, collocated or not."""
    system = model(flywheel, "ideal PID", ETA).refined(4).assemble()
    kd = np.array([-2e-4, KD[1]])
    g = system.gains(KP, kd, ki=NO_KI)
    margin = _core.stability_margin(system._core, SPEED * RPM, g, FLOOR)
    assert margin.radius == math.inf
    full = _core.rotor_modes(system._core, SPEED * RPM, g, False, 0).max_real
    assert margin.max_real == full > 0
    g = system.gains(KP, KD, ki=NO_KI)  # (kd >= 0: the band)
    assert math.isfinite(
        _core.stability_margin(system._core, SPEED * RPM, g, FLOOR).radius
    )
