"""Shift-invert Arnoldi with pedestals (arnoldi.cpp ShiftInvert): the pedestals'
DOFs in the Krylov operator, so that models with pedestals have their lowest modes
and their stability check beyond the dense limit (issue 15; before, both refused
such models beyond 1000 DOF).

Checked against the real-coordinate state space of ``test_pedestals`` (pedestal
DOFs explicit, the controllers from ``reference_controllers``: code written apart
from the core's), against a half-as-fine mesh solved densely, and by the residual
of T(lambda) u with the pedestal's Z = B P / (B + P) formed here.
"""

from __future__ import annotations

import dataclasses
import math

import ambopt
import numpy as np
import pytest
import reference_controllers as rc
from ambopt import Pedestal, _core
from ambopt.margins import peaks
from ambopt.optimize import optimize
from ambopt.unbalance import Unbalance, unbalance_response
from test_pedestals import BUILT, ETA, KD, KP, PEDESTALS, on_pedestals, real_state_space

RPM = math.pi / 30.0
KI = np.array([1.5, 1.2])
NO_KI = np.zeros(2)
SUPPORTS = (  # a damper with cross-coupling on a pedestal, a plain bearing on another
    ambopt.PassiveBearing(8, 2e6, 400.0, 3e5, 20.0, pedestal=Pedestal(6.0, 3e7, 500.0)),
    ambopt.PassiveBearing(20, 1e6, 100.0, pedestal=Pedestal(4.0, 2e7)),
)


@pytest.fixture(scope="module")
def flywheel():
    return ambopt.load_model("flywheel")


def cases(flywheel):
    """name -> (model, controller dict for the reference or None, ki)."""
    built = on_pedestals(flywheel, controller=BUILT, structural_damping=ETA)
    with_supports = dataclasses.replace(
        on_pedestals(flywheel, (PEDESTALS[0], None)), passive_bearings=SUPPORTS
    )
    return {
        "PD": (on_pedestals(flywheel), None, NO_KI),
        "PD, supports on pedestals": (with_supports, None, NO_KI),
        "built": (built, BUILT, NO_KI),
        "built PID": (built, BUILT, KI),
    }


def gains(system, controller, ki):
    if controller is None:
        return system.gains(KP, KD)
    return system.gains(KP, KD, ki=ki)


def reference_eigenvalues(model, speed_rpm, controller, ki):
    """The real model's eigenvalues with Im > 0 or on the axis (its spectrum is
    lambda and conj(lambda) of the complex model's)."""
    ctl = controller.to_dict() if controller is not None else None
    A, _, _ = real_state_space(model, speed_rpm, KP, KD, ki=ki, controller=ctl)
    return np.linalg.eigvals(A)


def pedestal_residual(system, speed_rpm, controller, ki, lam, u):
    """||T(lambda) u|| / (scale ||u||) over the rotor's DOFs: the core's M, D, K
    (k_y at the bearings without a pedestal; nothing at those on one) plus each
    bearing's kappa C(lambda), or Z = B P / (B + P) on a pedestal with B = k_y +
    kappa C(lambda) (reference_controllers) and P = m lambda^2 + c lambda + k, and
    each support on a pedestal's Z of its k + c lambda (complex: -j k_yz)."""
    model = system.model
    if controller is None:
        M, D, K = system.matrices(speed_rpm, KP, KD)
    else:
        M, D, K = system.matrices(speed_rpm, KP, KD, ki=ki)
    norms = [np.abs(X).sum(axis=0).max() for X in (M, D, K)]
    r = lam**2 * (M @ u) + lam * (D @ u) + K @ u
    scale = abs(lam) ** 2 * norms[0] + abs(lam) * norms[1] + norms[2]
    ctl = controller.to_dict() if controller is not None else {}
    for b, brg in enumerate(model.bearings):
        c = brg.kappa * rc.controller_tf(ctl, KP[b], KD[b], ki[b], lam)
        if brg.pedestal is not None:
            B = brg.position_stiffness + c
            p = brg.pedestal
            P = p.mass * lam**2 + p.damping * lam + p.stiffness
            c = B * P / (B + P)
        r[2 * brg.node] += c * u[2 * brg.node]
        scale += abs(c)
    for sp in model.passive_bearings:
        if sp.pedestal is None:
            continue  # (in K and D)
        B = (sp.stiffness - 1j * sp.cross_stiffness) + (
            sp.damping - 1j * sp.cross_damping
        ) * lam
        p = sp.pedestal
        P = p.mass * lam**2 + p.damping * lam + p.stiffness
        r[2 * sp.node] += B * P / (B + P) * u[2 * sp.node]
    return np.linalg.norm(r) / (scale * np.linalg.norm(u))


NAMES = ["PD", "PD, supports on pedestals", "built", "built PID"]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("speed", [0.0, 8000.0])
def test_arnoldi_modes_on_pedestals_are_the_real_models(flywheel, name, speed):
    """Each unrefined Ritz value next to its own eigenvalue of the real model, the
    twelve lowest all found (the pedestals' modes among them), and each Ritz
    vector's rotor part nearly solving T(lambda) u = 0."""
    model, controller, ki = cases(flywheel)[name]
    system = model.assemble()
    g = gains(system, controller, ki)
    values, vectors, ok = _core.arnoldi_modes(system._core, speed * RPM, g, 12)
    assert ok
    ref = reference_eigenvalues(model, speed, controller, ki)
    nearest = [int(np.argmin(np.abs(ref - lam))) for lam in values]
    np.testing.assert_allclose(values, ref[nearest], rtol=1e-6)
    assert len(set(nearest)) == 12
    # the twelve of smallest |lambda| (the real model has each conjugate too)
    lowest = np.sort(np.abs(ref))[::2][:12] if speed == 0.0 else None
    if lowest is not None:
        np.testing.assert_allclose(np.sort(np.abs(values)), lowest, rtol=1e-6)
    for lam, u in zip(values, vectors.T):
        assert pedestal_residual(system, speed, controller, ki, lam, u) < 1e-6


def test_the_pedestal_modes_are_found(flywheel):
    """Pedestals stiff enough that their own modes (y-z: the complex model has one
    per pedestal and sign) sit among the rotor's lowest: the Krylov set holds them
    (a Ritz vector's rotor part is small there) as the real model does."""
    model = on_pedestals(flywheel, (Pedestal(40.0, 2e7, 2e3), Pedestal(30.0, 2e7, 0.0)))
    system = model.assemble()
    g = system.gains(KP, KD)
    values, _, ok = _core.arnoldi_modes(system._core, 3000.0 * RPM, g, 16)
    assert ok
    ref = reference_eigenvalues(model, 3000.0, None, NO_KI)
    # (pedestal modes near sqrt(k / m) = 707 and 816 rad/s: between the rotor's)
    for w in (math.sqrt(2e7 / 40.0), math.sqrt(2e7 / 30.0)):
        near = ref[np.argmin(np.abs(np.abs(ref) - w))]
        assert np.min(np.abs(values - near)) <= 1e-6 * abs(near)


@pytest.fixture(scope="module")
def big_and_half(flywheel):
    out = {}
    for name in ("PD, supports on pedestals", "built"):
        model = cases(flywheel)[name][0]
        out[name] = model.refined(25).assemble(), model.refined(12).assemble()
        assert out[name][0].n_dof > _core.MAX_DENSE_DOF >= out[name][1].n_dof
    return out


@pytest.mark.parametrize(
    ("name", "ki"),
    [("PD, supports on pedestals", NO_KI), ("built", NO_KI), ("built", KI)],
)
def test_a_model_on_pedestals_beyond_the_dense_limit_gives_its_lowest_modes(
    flywheel, big_and_half, name, ki
):
    """Refused before ("a model with pedestals is solved densely"); now the x25
    mesh's modes against the x12 mesh solved densely, to the mesh, and each
    refined pair solves T(lambda) u = 0 with the Z formed here."""
    _, controller, _ = cases(flywheel)[name]
    big, half = big_and_half[name]
    kw = {"ki": ki} if controller is not None else {}
    modes = big.modes(5000.0, KP, KD, n_modes=12, **kw)
    dense = half.modes(5000.0, KP, KD, n_modes=12, **kw)
    assert list(modes.labels) == list(dense.labels)
    np.testing.assert_allclose(modes.eigenvalues, dense.eigenvalues, rtol=1e-7)
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        assert pedestal_residual(big, 5000.0, controller, ki, lam, u) < 1e-11


@pytest.mark.parametrize("name", ["PD, supports on pedestals", "built PID"])
def test_the_stability_check_by_krylov_on_pedestals(flywheel, name):
    """The Krylov check (forced at the flywheel's size) finds the largest Re lambda
    of the real model's modes within its band; before, it refused pedestals."""
    model, controller, ki = cases(flywheel)[name]
    system = model.assemble()
    g = gains(system, controller, ki)
    out = _core.stability_margin(system._core, 8000.0 * RPM, g, 3000.0, True)
    ref = reference_eigenvalues(model, 8000.0, controller, ki)
    inside = ref[np.abs(ref) <= out.radius]
    assert out.max_real == pytest.approx(inside.real.max(), rel=1e-9, abs=1e-9)
    # every mode found is one of the real model's
    for lam in out.values:
        assert np.min(np.abs(ref - lam)) <= 1e-8 * abs(lam)


def test_the_stability_check_beyond_the_dense_limit_on_pedestals(big_and_half):
    """x25 (beyond the limit, the check by Krylov) against x12's dense modes in the
    same band."""
    big, half = big_and_half["built"]
    g = big.gains(KP, KD, ki=KI)
    out = _core.stability_margin(big._core, 5000.0 * RPM, g, 3000.0, False)
    assert math.isfinite(out.radius)  # (Krylov: a band, not all modes)
    lam = half.eigenvalues(5000.0, KP, KD, ki=KI).eigenvalues
    inside = lam[np.abs(lam) <= out.radius]
    assert out.max_real == pytest.approx(inside.real.max(), rel=1e-6)


def test_a_descent_on_pedestals_beyond_the_dense_limit(flywheel, big_and_half):
    """The paper's descent on the flywheel with built controllers on pedestals
    split 25 times (1052 DOF): it ran only within the dense limit before; its
    optimum is the x4 mesh's (170 DOF), to the mesh."""
    model = cases(flywheel)["built"][0]
    big = big_and_half["built"][0]
    fine = optimize(big, 5000.0)
    coarse = optimize(model.refined(4).assemble(), 5000.0)
    assert fine.converged and coarse.converged and fine.stable_full
    np.testing.assert_allclose(fine.gains, coarse.gains, rtol=1e-7, atol=1e-12)
    assert abs(fine.J - coarse.J) <= 1e-7 * coarse.J


@pytest.mark.parametrize("pedestals", [True, False], ids=["on pedestals", "grounded"])
def test_margins_and_unbalance_of_a_controlled_model_beyond_the_dense_limit(
    flywheel, big_and_half, pedestals
):
    """ISO 14839-3 peaks and the unbalance response of the built controllers, with
    and without pedestals, at 1052 DOF: both stopped at their stability check
    (dense: "the full eigen-solve is dense ... limited to 1000 DOF"); now the
    Krylov check of the descents. Against the x4 mesh (170 DOF), to the mesh."""
    if pedestals:
        model, big = cases(flywheel)["built"][0], big_and_half["built"][0]
    else:
        model = dataclasses.replace(
            flywheel,
            bearings=[
                dataclasses.replace(b, controller=BUILT) for b in flywheel.bearings
            ],
            structural_damping=ETA,
        )
        big = model.refined(25).assemble()
    small = model.refined(4).assemble()
    speeds = np.array([3000.0, 8000.0])
    found = {}
    for system, factor in ((big, 25), (small, 4)):
        g = np.tile(system.gains(KP, KD, ki=NO_KI), (speeds.size, 1))
        p = peaks(system, speeds, g)
        u = unbalance_response(
            system, np.linspace(1000.0, 10000.0, 5), Unbalance(10 * factor, 1e-4),
            KP, KD, ki=NO_KI,
        )  # fmt: skip
        found[factor] = np.asarray(p.peak), np.asarray(p.frequency), u.amplitude
    # (a peak's frequency, where |S| is flat, follows the mesh more than its value)
    for a, b, tol in zip(found[25], found[4], (2e-6, 1e-4, 2e-6)):
        np.testing.assert_allclose(a, b, rtol=tol)
