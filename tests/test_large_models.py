"""Models beyond the dense eigen-solve's limit, end to end (issue 15).

The flywheel's elements split 50 (1050 elements, 2102 DOF) and 100 times: every
command that asks for a subset of modes works (Krylov on the band system, the
energy certificate for the full model's stability); asking for all modes says how
to ask for a subset. Numbers are checked against the 21-element model (mesh
convergence) and, where a dense solve is possible (x10), against LAPACK.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import reference_models as rm
from ambopt import RotorModel, _core, load_model
from ambopt.cli import main
from ambopt.objective import PerformanceIndex
from ambopt.optimize import optimize
from ambopt.sweep import sweep

RPM = np.pi / 30.0


def split(factor: int) -> RotorModel:
    """The flywheel with every element split ``factor`` times."""
    return load_model("flywheel").refined(factor)


@pytest.fixture(scope="module")
def fine():
    return split(50).assemble()


@pytest.fixture(scope="module")
def fine_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("large") / "x50.toml"
    split(50).save(path)
    return str(path)


def test_the_certificate_holds_for_fine_meshes():
    """K > 0 is proven from the structure (net bearing stiffnesses > 0 at two
    nodes); the numerical test it replaces refused meshes this fine. Where a dense
    check is possible (x10) LAPACK agrees: K > 0, and no mode grows."""
    x10 = split(10).assemble()
    assert x10.energy_stable() and split(100).assemble().energy_stable()
    assert rm.scaled_min_eigenvalue(x10.matrices(5000.0)[2]) > 0
    x4 = split(4).assemble()  # (x10's 844 dense eigenvalues take ~30 s)
    assert x4.energy_stable()
    assert x4.eigenvalues(5000.0).eigenvalues.real.max() < 0
    # below the critical kp (a net bearing stiffness < 0): not certified
    b = x10.model.bearings[0]
    kp_zero = -b.position_stiffness / b.kappa
    assert not split(100).assemble().energy_stable([0.99 * kp_zero, 0.4])


def test_krylov_refines_the_rigid_modes_of_a_fine_mesh():
    """At these gains (a sweep's trial point) the rigid modes' Ritz values on the
    2100-element mesh are off by 3e-3 and Newton needs ~9 steps from there: the
    lowest 10 and 20 modes failed with 8 (the sweep point ended in an error). Now
    every count works, the lowest 10 are the first 10 of the lowest 20, and each
    has a tiny residual."""
    big = split(100).assemble()
    g = np.array([0.3827403175196149, 0.5454431917667661, 0.0017886, 0.0021746])
    omega = 5000.0 * RPM
    s10 = _core.rotor_modes(big._core, omega, g, True, 10)
    s20 = _core.rotor_modes(big._core, omega, g, True, 20)
    low20 = np.asarray(s20.values)[np.argsort(np.abs(np.asarray(s20.values)))][:10]
    np.testing.assert_allclose(
        np.sort_complex(np.asarray(s10.values)), np.sort_complex(low20), rtol=1e-6
    )  # seen 2.2e-7: on this mesh the rigid modes are ill-conditioned, and two
    # refinements from different Ritz vectors agree to cond x residual
    for lam, u in zip(np.asarray(s20.values), np.asarray(s20.vectors).T):
        assert _core.refine_mode(big._core, omega, g, lam, u)[4] < 1e-12


def test_sensitivities_and_gradient_on_the_mesh_split_100_times():
    """The bordered solves of eq. 2-23 where cond(B) ~ 3e15 (2100 elements): a
    solve in double alone is no better than ~0.2 there, and a descent on this mesh
    left the stable region at its second step. Refined (refine.hpp solve_refined:
    GMRES preconditioned by the band LU, Kc's products in twice the precision).
    Checked against what the bordered solve does not use: d lambda against its
    closed form -u^T T_,m u (eq. 2-21 with u^T T' u = 1, from the refined
    eigenvector alone), and d u at the bearings and the gradient of J against the
    mesh split 4 times (mesh-converged: seen 5e-7, 4e-7, 1e-6 and 6e-6..5e-5; the
    rigid modes' eigenpairs themselves are good to ~2e-7 on this mesh)."""
    kp, kd = (0.4, 0.4), (0.001, 0.001)
    coarse, big = split(4).assemble(), split(100).assemble()
    es = {m: m.sensitivities(5000.0, kp, kd) for m in (coarse, big)}
    e = es[big]
    u, lam = e.modes.vectors, e.modes.eigenvalues
    closed = np.empty_like(e.dlambda)
    for m, (which, dof, kappa) in enumerate(big.gain_derivatives()):
        closed[:, m] = -(1.0 if which == "K" else lam) * kappa * u[dof] ** 2
    scale = np.abs(closed).max(axis=0)
    assert np.abs(e.dlambda - closed).max(axis=0) / scale == pytest.approx(0, abs=5e-6)
    c = es[coarse]
    np.testing.assert_allclose(e.modes.eigenvalues, c.modes.eigenvalues, rtol=1e-6)
    assert np.abs(e.dlambda - c.dlambda).max(axis=0) / scale == pytest.approx(
        0, abs=5e-6
    )
    du, du_coarse = e.dvectors[big.bearing_dofs], c.dvectors[coarse.bearing_dofs]
    assert np.abs(du - du_coarse).max() / np.abs(du_coarse).max() < 1e-5
    evs = [
        PerformanceIndex(s, 5000.0, kp=kp, kd=kd).evaluate(s.gains(kp, kd))
        for s in (coarse, big)
    ]
    np.testing.assert_allclose(evs[1].gradient, evs[0].gradient, rtol=3e-4)


def test_refined_sensitivities_against_a_double_double_solve():
    """The mesh split 100 times: ambopt's du and d lambda (band LU in double,
    GMRES-IR with Kc's products in twice the precision) against scipy's sparse LU
    refined with residuals in double-double (reference_models.bordered_solve_dd,
    ~1e-16), for a rigid mode and a flexible one. Seen: du 4e-14..3.4e-10 and
    d lambda 3e-14..7e-10 for the rigid, du 5e-14..6e-13 and d lambda 7e-14..2e-12
    for the flexible; with the products in long double (before) du 4e-8..8e-7 and
    d lambda 5e-8..6e-7 for the rigid, du 1.4e-10..5.9e-10 and d lambda
    2.5e-10..3.7e-9 for the flexible; GMRES trusting its own residual estimate (an
    earlier version) left du at 4e-9..1.2e-8 there."""
    big = split(100).assemble()
    kp, kd = (0.4, 0.4), (0.001, 0.001)
    e = big.sensitivities(5000.0, kp, kd, n_modes=6)
    core, g, n = big._core, big.gains(kp, kd), big.n_dof
    bands = {k: np.asarray(core.band(k)) for k in ("M", "Cc", "G", "Kc")}
    k_b, c_b = core.bearing_stiffness(g), core.bearing_damping(g)
    # 1B (rigid), the first flexible mode: (k, du, d lambda) tolerances
    for k, tol_du, tol_dlam in ((0, 3e-9, 5e-9), (4, 1e-11, 2e-11)):
        lam, u = e.modes.eigenvalues[k], e.modes.vectors[:, k]
        F = np.zeros((n + 1, 4), complex)
        for m, (which, dof, kappa) in enumerate(big.gain_derivatives()):
            if which == "K":
                F[dof, m] = -kappa * u[dof]
            else:  # (kd also changes T' and with it the normalization's row)
                F[dof, m] = -lam * kappa * u[dof]
                F[n, m] = -0.5 * kappa * u[dof] ** 2
        X = rm.bordered_solve_dd(
            bands, 5000.0 * RPM, k_b, c_b, big.bearing_dofs, lam, u, F
        )
        du = e.dvectors[:, k, :]
        err_du = np.abs(du - X[:n]).max(axis=0) / np.abs(X[:n]).max(axis=0)
        err_dlam = np.abs(e.dlambda[k] - X[n]) / np.abs(X[n])
        assert err_du.max() < tol_du and err_dlam.max() < tol_dlam, (
            k,
            err_du,
            err_dlam,
        )


def test_cli_subset_commands_on_a_model_beyond_the_dense_limit(capsys, fine_file):
    coarse = load_model("flywheel").assemble().modes(5000.0, n_modes=4)
    assert main(["modes", fine_file, "--speed", "5000", "--modes", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    f = [m["frequency_hz"] for m in out["modes"]]
    np.testing.assert_allclose(f, coarse.frequency_hz, rtol=1e-4)
    assert main(["modes", fine_file, "--speed", "5000"]) == 0  # text: lowest 10
    assert "5F" in capsys.readouterr().out
    assert main(["sensitivity", fine_file, "--speed", "5000", "--modes", "4"]) == 0
    assert "dlambda/dkp1" in capsys.readouterr().out
    # all modes: the dense solve, refused with the way out
    assert main(["modes", fine_file, "--speed", "5000", "--json"]) == 2
    err = capsys.readouterr().err
    assert "limited to 1000 DOF" in err and "--modes N" in err


def test_optimize_and_cost_on_a_model_beyond_the_dense_limit(fine):
    coarse = optimize(load_model("flywheel").assemble(), 5000.0, max_iter=5)
    r = optimize(fine, 5000.0, max_iter=5)
    assert r.stable_full and r.max_real_full is None  # the certificate, no solve
    assert pytest.approx(coarse.J, rel=1e-3) == r.J  # mesh-converged J
    # (5 fixed steps: the mesh's 1e-4 in the gradient moves the gains by ~5e-3)
    np.testing.assert_allclose(r.gains, coarse.gains, rtol=2e-2)
    assert r.J_start > r.J


def test_sweep_on_a_model_beyond_the_dense_limit(fine):
    s = sweep(fine, [4000.0, 5000.0], max_iter=4)
    for row in s.rows:
        assert row["J"] is not None and row["iterations"] == 4, row["reason"]


def test_reduction_beyond_the_dense_limit(capsys, fine, fine_file):
    """A reduced modal model needs only its modes (Krylov); the H2 table compares
    with the full model (all modes): refused with the reason."""
    reduced = fine.modal_model(5000.0, n_modes=10)
    coarse = load_model("flywheel").assemble().modal_model(5000.0, n_modes=10)
    np.testing.assert_allclose(
        np.sort(np.abs(reduced.modes.eigenvalues)),
        np.sort(np.abs(coarse.modes.eigenvalues)),
        rtol=1e-4,
    )  # fmt: skip
    with pytest.raises(ValueError, match="needs all 4204 modes: a dense solve"):
        fine.h2_table(5000.0)
    assert main(["reduce", fine_file, "--speed", "5000"]) == 2
    assert "limited to 1000 DOF (this model has 2102)" in capsys.readouterr().err


def test_refined_moves_everything_with_its_node():
    """refined(f): node i -> f i for disks, rings, point masses, bearings and
    sensors; the same rotor (its lowest frequencies converge, 4th order)."""
    import dataclasses

    from ambopt.controllers import Controller

    base = load_model("flywheel")
    ctl = Controller(amplifier_hz=3000.0, sensor_node=base.bearings[0].node + 1)
    m = dataclasses.replace(
        base, bearings=(dataclasses.replace(base.bearings[0], controller=ctl),
                        base.bearings[1]),
    )  # fmt: skip
    r = m.refined(3)
    assert r.n_elements == 3 * m.n_elements
    assert [d.node for d in r.disks] == [3 * d.node for d in m.disks]
    assert [x.node for x in r.rings] == [3 * x.node for x in m.rings]
    assert [b.node for b in r.bearings] == [3 * b.node for b in m.bearings]
    assert r.bearings[0].controller.sensor_node == 3 * ctl.sensor_node
    np.testing.assert_allclose(r.node_positions[::3], m.node_positions, rtol=1e-14)
    f1 = base.assemble().modes(5000.0, n_modes=6).frequency_hz
    f3 = base.refined(3).assemble().modes(5000.0, n_modes=6).frequency_hz
    np.testing.assert_allclose(f3, f1, rtol=1e-4)
    with pytest.raises(ValueError, match="factor must be in"):
        base.refined(0)


def test_level1_beyond_the_dense_limit(fine):
    """API 617 Level I on 2102 DOF (node 500 = the coarse model's node 10): Q0 as on
    the 21-element mesh (mesh convergence), and at Q0 a fresh Krylov solve of the
    model with that cross-coupling has the 1F mode on the stability edge (the bug
    fixed: the guard's floor was below these eigenvalues' accuracy, and the search
    ended just short of the root)."""
    from ambopt import PassiveBearing

    coarse = load_model("flywheel").assemble().level1(5000.0, [10], [0.0])
    r = fine.level1(5000.0, [500], [0.0, 1e5])
    assert r.q0 is not None and coarse.q0 is not None
    assert r.q0 == pytest.approx(coarse.q0, rel=1e-6)
    at_q0 = split(50).with_passive_bearings([PassiveBearing(500, cross_stiffness=r.q0)])
    modes = at_q0.assemble().modes(5000.0, n_modes=6)
    lam = modes.eigenvalues[modes.index("1F")]
    assert abs(lam.real) < 1e-7 * abs(lam)


# Past ~3000 elements the solves in double fall short of the lowest modes
# themselves: the shift-invert operator's first correction is 15 % of its solution
# at x150 (the rigid modes' Ritz values 2-3 % off, and Newton failed from there;
# x150..x1000 ended in "shift-invert Arnoldi did not converge"), Newton's Jacobian in
# double converges linearly, and the refined sensitivity solves can stop on a
# preconditioned residual that says 1e-12 while d lambda is 1e-3 off. Kc's products
# are now in twice the precision (compensated, refine.cpp), the operator's solves
# refined to convergence where the first correction says so (arnoldi.cpp), Newton
# refined where it goes linear, and each sensitivity solve checked against the
# first-order d lambda (sensitivity.cpp).


def nearest(values: np.ndarray, x: complex) -> complex:
    return values[np.argmin(np.abs(values - x))]


def lowest_dense(model: RotorModel, speed: float, n: int) -> np.ndarray:
    lam = model.assemble().eigenvalues(speed).eigenvalues
    return lam[np.argsort(np.abs(lam))][:n]


def test_the_lowest_modes_of_21000_elements():
    """The flywheel split 1000 times (21000 elements, 42002 DOF). Each eigenvalue
    against the assembled model's own, by a first-order correction from a residual
    summed in double-double (reference_models.eigenvalue_correction_dd; seen
    1e-13..1e-11), and against the mesh split 8 times solved densely by LAPACK
    (338 DOF), each mode its own (seen 9.4e-9; x4 against x8 differ by 2.9e-8).
    The second bound is the assembled model's, not the solver's: Kc rounded to
    double gives the rigid rotation a spurious stiffness, 4e-6 of the bearings'
    at x600 (an independent review's count), 1.5e-8 on this mesh."""
    dense = lowest_dense(split(8), 5000.0, 10)
    big = split(1000).assemble()
    modes = big.modes(5000.0, n_modes=10)
    lam = modes.eigenvalues
    assert len(set(np.argmin(np.abs(dense[None, :] - lam[:, None]), axis=1))) == 10
    err = [np.min(np.abs(dense - x)) / abs(x) for x in lam]
    assert max(err) < 1e-7, err
    core, g = big._core, big.gains()
    bands = {k: np.asarray(core.band(k)) for k in ("M", "Cc", "G", "Kc")}
    k_b, c_b = core.bearing_stiffness(g), core.bearing_damping(g)
    for x, u in zip(lam, modes.vectors.T):
        d = rm.eigenvalue_correction_dd(
            bands, 5000.0 * RPM, k_b, c_b, big.bearing_dofs, x, u
        )
        assert abs(d) < 1e-10 * abs(x), (x, d)


def test_the_lowest_modes_of_2100_elements_to_the_assembled_models():
    """The mesh split 100 times, 0 and 12000 rpm: each of the lowest 10 eigenvalues
    within 1e-10 of the assembled model's, by the double-double correction above
    (seen <= 1.5e-11; with Kc's products in long double the rigid modes were
    5e-8..7e-8 off)."""
    big = split(100).assemble()
    core, g = big._core, big.gains()
    bands = {k: np.asarray(core.band(k)) for k in ("M", "Cc", "G", "Kc")}
    k_b, c_b = core.bearing_stiffness(g), core.bearing_damping(g)
    for speed in (0.0, 12000.0):
        modes = big.modes(speed, n_modes=10)
        for x, u in zip(modes.eigenvalues, modes.vectors.T):
            d = rm.eigenvalue_correction_dd(
                bands, speed * RPM, k_b, c_b, big.bearing_dofs, x, u
            )
            assert abs(d) < 1e-10 * abs(x), (speed, x, d)


def test_sensitivities_on_6300_elements():
    """The mesh split 300 times, at a descent's first iterate: d lambda against
    central differences of exact solves (kd1, the gain whose column went wrong) and,
    for every gain, d lambda / d kd = lambda d lambda / d kp (T_,kd = lambda T_,kp
    for PD), which the bordered solve does not know; d u at the bearings against
    the mesh split 4 times. Seen before the check: the second rigid mode's
    d lambda / d kd 1.6e-3 off (the identity 1.6e-3, du 6e-3); after: the identity
    ~1e-11, the differences 1.2e-6 (their own error: the eigenvalues on this mesh
    are good to ~5e-7), du 4e-6 (the mesh)."""
    kp, kd = (0.41197793, 0.45988411), (0.0010796035, 0.0012876768)
    big = split(300).assemble()
    e = big.sensitivities(5000.0, kp, kd, n_modes=6)
    lam = e.modes.eigenvalues
    identity = lam[:, None] * e.dlambda[:, :2]
    np.testing.assert_allclose(e.dlambda[:, 2:], identity, rtol=1e-9)
    h = 1e-4 * kd[0]
    up, down = (
        big.modes(5000.0, kp, (kd[0] + s, kd[1]), n_modes=6).eigenvalues
        for s in (h, -h)
    )
    fd = [(nearest(up, x) - nearest(down, x)) / (2 * h) for x in lam]
    np.testing.assert_allclose(e.dlambda[:, 2], fd, rtol=1e-5)
    coarse = split(4).assemble().sensitivities(5000.0, kp, kd, n_modes=6)
    du = e.dvectors[big.bearing_dofs]
    du_coarse = coarse.dvectors[split(4).assemble().bearing_dofs]
    assert np.abs(du - du_coarse).max() / np.abs(du_coarse).max() < 3e-5


def test_the_descent_on_4200_elements():
    """The Section-4 optimization on the mesh split 200 times reaches the gains and
    J of the mesh split 8 times (mesh-converged: x1 differs from x8 by 3e-6 in J);
    before, its modes did not solve (and with the solves fixed but not the
    sensitivity check, its gradient was 0.3 % off and the descent went elsewhere)."""
    coarse = optimize(split(8).assemble(), 5000.0)
    r = optimize(split(200).assemble(), 5000.0)
    assert r.converged and r.iterations == coarse.iterations
    assert pytest.approx(coarse.J, rel=1e-6) == r.J
    np.testing.assert_allclose(r.gains, coarse.gains, rtol=1e-5)


def test_sensitivities_on_21000_elements_at_12000_rpm():
    """The flywheel split 1000 times at 12000 rpm, where the bordered solves in
    double were refused (an independent review: both solves of the rigid modes
    wrong, the check right to refuse them; NumericalError). T(lambda) factored in
    double-double (ExtendedBorderedLU): d lambda / d kd = lambda d lambda / d kp
    for every mode (which the solve does not know; seen <= 5e-12), and for the
    four rigid modes d lambda / d kp1 and du at the bearings against central
    differences of exact solves, h = 3e-5 kp1 (the vectors normalized by eq. 2-13
    as the solve's). Seen: d lambda 1.3e-8..1e-7 and du 7e-9..3e-7, the
    differences' own truncation error (it falls as h^2 from h = 1e-3 kp1; the
    flexible modes' d lambda are too small for differences to resolve)."""
    kp, kd = (0.4, 0.4), (0.001, 0.001)
    big = split(1000).assemble()
    e = big.sensitivities(12000.0, kp, kd, n_modes=6)
    lam, dofs = e.modes.eigenvalues, big.bearing_dofs
    identity = lam[:, None] * e.dlambda[:, :2]
    np.testing.assert_allclose(e.dlambda[:, 2:], identity, rtol=1e-9)
    h = 3e-5 * kp[0]
    sides = [big.modes(12000.0, (kp[0] + s, kp[1]), kd, n_modes=6) for s in (h, -h)]
    rigid = [k for k in range(6) if abs(lam[k]) < 500.0]
    assert len(rigid) == 4
    for k in rigid:
        picks = [int(np.argmin(np.abs(m.eigenvalues - lam[k]))) for m in sides]
        up, down = (m.eigenvalues[i] for m, i in zip(sides, picks))
        dlam = e.dlambda[k, 0]
        assert abs((up - down) / (2 * h) - dlam) < 5e-7 * abs(dlam), k
        u = e.modes.vectors[:, k]
        vu, vd = (m.vectors[:, i] for m, i in zip(sides, picks))
        vu, vd = (v * np.sign((v @ u.conj()).real) for v in (vu, vd))
        fd = (vu[dofs] - vd[dofs]) / (2 * h)
        du = e.dvectors[dofs, k, 0]
        assert np.abs(fd - du).max() < 1e-5 * np.abs(du).max(), (k, fd, du)


def test_the_lowest_modes_of_12600_elements_with_structural_damping():
    """The flywheel split 600 times with stiffness-proportional structural damping
    (Cc = eta Kc, eta = 2e-7 s as the controlled tests use): Cc u cancels along the
    shaft as Kc u does, so its products are compensated too and lambda Cc enters the
    double-double pencil exactly. Each eigenvalue against the assembled model's
    (reference_models.eigenvalue_correction_dd, Cc u in double-double too; seen
    3e-14..8e-14; an independent review's quad-precision Newton step agreed).
    Before: NumericalError (modes() did not converge), and 1.1e-7..1.7e-7 off at
    x300 with built controllers."""
    big = dataclasses.replace(split(600), structural_damping=2e-7).assemble()
    modes = big.modes(5000.0, n_modes=8)
    core, g = big._core, big.gains()
    bands = {k: np.asarray(core.band(k)) for k in ("M", "Cc", "G", "Kc")}
    k_b, c_b = core.bearing_stiffness(g), core.bearing_damping(g)
    for x, u in zip(modes.eigenvalues, modes.vectors.T):
        d = rm.eigenvalue_correction_dd(
            bands, 5000.0 * RPM, k_b, c_b, big.bearing_dofs, x, u
        )
        assert abs(d) < 1e-10 * abs(x), (x, d)


def test_built_controllers_with_structural_damping_on_6300_elements():
    """The mesh split 300 times with the controllers as built and Cc = eta Kc: the
    rigid modes' d lambda / d kd1 against Richardson-extrapolated central
    differences of exact solves (h = 1e-3 kd1 and 2h: truncation O(h^4)). The
    border T'(lambda) u of the sensitivity system holds Cc u, which cancels as
    Kc u does: formed in double it left 3.6e-8..1.4e-7 here (an independent
    review's quad-precision formula saw 1.5e-7), compensated 3e-11..8e-11; before
    Cc u was compensated anywhere, NumericalError."""
    from test_controllers import BUILT, ETA, KD, KP, with_controllers

    big = with_controllers(load_model("flywheel"), BUILT, structural_damping=ETA)
    big = big.refined(300).assemble()
    e = big.sensitivities(5000.0, KP, KD, n_modes=4)
    lam = e.modes.eigenvalues

    def central(h: float) -> np.ndarray:
        up, down = (
            big.modes(5000.0, KP, (KD[0] + s, KD[1]), n_modes=4).eigenvalues
            for s in (h, -h)
        )
        return np.array([(nearest(up, x) - nearest(down, x)) / (2 * h) for x in lam])

    h = 1e-3 * KD[0]
    richardson = (4 * central(h) - central(2 * h)) / 3
    np.testing.assert_allclose(e.dlambda[:, 2], richardson, rtol=1e-9)
