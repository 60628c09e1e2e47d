"""Eigenpairs of the flywheel: residuals, normalization, labels, dense cross-check."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from ambopt import _core
from conftest import START_KD, START_KP, match_error
from reference_models import (
    condition,
    quadratic_eigenpairs,
    quadratic_eigenvalues,
    scaled_min_eigenvalue,
)

SPEEDS = [0.0, 5000.0, 20000.0, -7000.0]


def relative_residuals(system, modes):
    M, D, K = system.matrices(modes.speed_rpm, *np.split(modes.gains, 2))
    norms = [np.linalg.norm(A, np.inf) for A in (M, D, K)]
    out = []
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        r = (lam * lam * M + lam * D + K) @ u
        scale = abs(lam) ** 2 * norms[0] + abs(lam) * norms[1] + norms[2]
        out.append(np.linalg.norm(r, np.inf) / (scale * np.linalg.norm(u, np.inf)))
    return np.array(out)


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize(
    ("kp", "kd"), [(START_KP, START_KD), ((1.5, 0.2), (4e-3, 1e-4))]
)
def test_residual_and_normalization_hold_for_every_mode(flywheel_system, speed, kp, kd):
    modes = flywheel_system.modes(speed, kp, kd)
    assert len(modes) == 2 * flywheel_system.n_dof
    assert relative_residuals(flywheel_system, modes).max() < 1e-12
    M, D, _ = flywheel_system.matrices(speed, kp, kd)
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        assert abs(u @ ((2 * lam * M + D) @ u) - 1) < 1e-10  # eq. 2-13, transpose


@pytest.mark.parametrize("speed", SPEEDS)
def test_eigenvalues_match_dense_lapack_solver_of_first_order_form(
    flywheel_system, speed
):
    # First-order form of eq. 2-11, w = [p; p'], solved by LAPACK (zgeev, balanced).
    M, D, K = flywheel_system.matrices(speed, START_KP, START_KD)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])
    expected = scipy.linalg.eigvals(A)
    got = flywheel_system.modes(speed, START_KP, START_KD).eigenvalues
    assert match_error(got, expected) < 1e-8  # the dense solve's own accuracy here


def test_labels_follow_whirl_and_frequency_order(flywheel_system):
    modes = flywheel_system.modes(12000.0)
    lam = modes.eigenvalues
    for whirl, sign in (("B", -1), ("F", 1)):
        idx = [i for i, lab in enumerate(modes.labels) if lab.endswith(whirl)]
        assert np.all(np.sign(lam[idx].imag) == sign)
        assert [modes.labels[i] for i in idx] == [
            f"{k + 1}{whirl}" for k in range(len(idx))
        ]
        assert np.all(np.diff(np.abs(lam[idx].imag)) >= 0)
    assert modes.labels[:6] == ["1B", "1F", "2B", "2F", "3B", "3F"]


def test_flywheel_first_flexible_pair_near_389_hz(flywheel_system):
    modes = flywheel_system.modes(0.0, START_KP, START_KD)
    for label in ("3B", "3F"):
        assert abs(modes.frequency_hz[modes.index(label)] - 389.0) < 2.0
    # the two lower pairs are the rigid-body modes on the soft AMBs
    assert modes.frequency_hz[modes.index("2F")] < 50.0
    assert modes.is_stable


def test_phase_rule_is_deterministic(flywheel_system):
    a = flywheel_system.modes(5000.0)
    b = flywheel_system.modes(5000.0)
    np.testing.assert_array_equal(a.vectors, b.vectors)
    for u in a.vectors.T:
        k = int(np.argmax(np.abs(u) >= (1 - 1e-8) * np.abs(u).max()))
        assert u[k].real > 0


def test_negative_position_stiffness_without_gains_is_unstable(flywheel_system):
    modes = flywheel_system.modes(0.0, (0.0, 0.0), (0.0, 0.0))
    assert not modes.is_stable  # k_y < 0 alone cannot levitate the rotor
    assert "1R" in modes.labels  # the unstable modes do not oscillate


def test_refinement_beats_unrefined_companion_solution(flywheel_system):
    # The companion-matrix eigenvalues of the rigid modes carry ~1e-9 relative error;
    # the refined ones must satisfy the residual to round-off of the pieces.
    M, D, K = flywheel_system.matrices(5000.0, START_KP, START_KD)
    raw, _ = _core.solve_quadratic(M, D, K, False)
    refined = flywheel_system.modes(5000.0).eigenvalues
    assert match_error(raw, refined) < 1e-7


# --- regressions from the independent review of the foundation -------------------


@pytest.mark.parametrize("speed", [0.0, 1.0, 5000.0])
def test_overdamped_modes_stay_non_oscillating_at_speed(flywheel_system, speed):
    modes = flywheel_system.modes(speed, START_KP, (0.05, 0.05))
    assert modes.labels[-4:] == ["1R", "2R", "3R", "4R"]
    # the lowest oscillating pair is the same physical mode at every speed
    assert modes.labels[:2] == ["1B", "1F"]
    assert abs(modes.frequency_hz[0] - 293.6) < 10.0


def test_overdamped_campbell_has_no_spurious_critical_speeds(flywheel_system):
    diagram = flywheel_system.campbell(
        np.linspace(0, 20000, 41), START_KP, (0.05, 0.05)
    )
    for crossings in diagram.critical_speeds().values():
        assert min(crossings) > 10000.0  # only flexible modes, at high speed


@pytest.mark.parametrize(("kp", "stable"), [(0.2486, True), (0.2485, False)])
def test_small_real_eigenvalues_near_the_stability_edge_are_kept(
    flywheel_system, kp, stable
):
    # the two rigid modes have |lambda| ~ 0.03-0.07 rad/s here: not rigid-body zeros
    modes = flywheel_system.modes(0.0, (kp, kp), START_KD)
    assert modes.is_stable is stable
    assert flywheel_system.eigenvalues(0.0, (kp, kp), START_KD).is_stable is stable
    assert relative_residuals(flywheel_system, modes).max() < 1e-10
    smallest = modes.eigenvalues[np.argmin(np.abs(modes.eigenvalues))]
    assert 1e-3 < abs(smallest) < 0.1


def test_very_large_derivative_gain_is_fine(flywheel_system):
    modes = flywheel_system.modes(0.0, START_KP, (2.0, 2.0))
    assert modes.is_stable
    assert relative_residuals(flywheel_system, modes).max() < 1e-10


def test_critical_speeds_mirror_at_negative_speed(flywheel_system):
    plus = flywheel_system.campbell(np.arange(0, 20001, 200)).critical_speeds()
    minus = flywheel_system.campbell(np.arange(-20000, 1, 200)).critical_speeds()
    a = sorted(v for vs in plus.values() for v in vs)
    b = sorted(-v for vs in minus.values() for v in vs)
    np.testing.assert_allclose(a, b, rtol=1e-6)


@pytest.mark.parametrize(
    ("speed", "kp", "kd"),
    [
        (0.0, (0.4, 0.4), (0.001, 0.001)),
        (5000.0, (0.4, 0.4), (0.001, 0.001)),
        (20000.0, (0.3, 0.6), (0.003, 0.0005)),
        (5000.0, (2.0, 2.0), (0.02, 0.02)),  # stiff and heavily damped bearings
        (-8000.0, (0.26, 0.9), (0.0001, 0.004)),
    ],
)
def test_lowest_modes_by_arnoldi_equal_the_dense_solve(flywheel_system, speed, kp, kd):
    """modes(n_modes=10) takes the Krylov path (shift-invert Arnoldi, then Newton);
    it must give exactly the lowest 10 of the dense solve, labels included."""
    few = flywheel_system.modes(speed, kp, kd, n_modes=10)
    full = flywheel_system.modes(speed, kp, kd).retained(n_modes=10)
    assert few.labels == full.labels
    np.testing.assert_allclose(few.eigenvalues, full.eigenvalues, rtol=1e-12)
    np.testing.assert_allclose(few.vectors, full.vectors, atol=1e-9)


def test_lowest_modes_of_a_model_beyond_the_dense_limit():
    """2100 elements (4202 DOF, beyond the dense solve's 1000): the Krylov path gives
    the lowest modes, refined to a tiny residual, converged in the mesh against the
    21-element model (the flywheel's elements split 100 times)."""
    import ambopt
    from ambopt import _core

    def split(factor):
        return ambopt.load_model("flywheel").refined(factor).assemble()

    fine, coarse = split(100), split(1)
    assert fine.n_dof > 1000
    modes = fine.modes(5000.0, n_modes=10)
    ref = coarse.modes(5000.0, n_modes=10)
    assert modes.labels == ref.labels
    np.testing.assert_allclose(modes.frequency_hz, ref.frequency_hz, rtol=2e-5)
    g = fine.gains()
    for lam, u in zip(modes.eigenvalues, modes.vectors.T):
        res = _core.refine_mode(fine._core, 5000.0 * np.pi / 30, g, lam, u)[4]
        assert res < 1e-12
    with pytest.raises(ValueError, match="dense"):
        fine.modes(5000.0)  # all 8404 modes: still refused


def test_lowest_modes_are_the_smallest_moduli_with_structural_damping():
    """Regression (review): with structural damping a heavily damped mode can come
    early in label order though its |lambda| is large; the lowest modes are those
    of smallest |lambda|, and the Krylov and dense paths must agree on them."""
    import ambopt

    data = ambopt.load_model("flywheel").to_dict()
    data["structural_damping"] = 1e-4
    system = ambopt.RotorModel.from_dict(data).assemble()
    rng = np.random.default_rng(7)
    for _ in range(12):
        speed = float(rng.uniform(-20000, 20000))
        kp = rng.uniform(0.26, 40.0, 2)
        kd = 10 ** rng.uniform(-5, -0.5, 2)
        every = system.modes(speed, kp, kd)
        moduli = np.sort(np.abs(every.eigenvalues))
        for n_modes in (3, 10):
            # Cc = eta Kc makes the high modes overdamped with one eigenvalue near
            # -1/eta each: a cluster in which "the lowest n" is ambiguous. Compare
            # only where the n-th and the next are clearly apart.
            if moduli[n_modes] < (1 + 1e-4) * moduli[n_modes - 1]:
                continue
            few = system.modes(speed, kp, kd, n_modes=n_modes)
            full = every.retained(n_modes=n_modes)
            np.testing.assert_allclose(few.eigenvalues, full.eigenvalues, rtol=1e-9)
            assert np.abs(few.eigenvalues).max() < moduli[n_modes]


def test_a_slow_overdamped_mode_is_not_taken_for_a_rigid_body_zero():
    """Regression (property tests): soft, heavily damped bearings give two slow
    real eigenvalues (~ -0.24 rad/s, against ~1e6 for the highest mode); below
    1e-7 of that scale they were taken for the defective zero of a free rotor and
    modes() raised. With K positive definite there is no zero eigenvalue."""
    import ambopt

    data = {
        "name": "soft",
        "sections": [
            {"length": 0.5, "outer_radius": 0.03125, "elements": 2,
             "youngs_modulus": 7e10, "density": 2500.0}
        ],
        "bearings": [
            {"node": n, "current_stiffness": 52.3, "position_stiffness": -1000.0,
             "sensor_gain": 5000.0, "amplifier_gain": 2.0}
            for n in (0, 1)
        ],
    }  # fmt: skip
    system = ambopt.RotorModel.from_dict(data).assemble()
    kp, kd = np.array([0.0038240917782026767] * 2), np.array([0.0078125] * 2)
    for f in (1.0, 1 + 1e-5, 1 - 1e-5):  # also the differences' neighbours
        modes = system.modes(0.0, kp * f, kd)
        slow = modes.eigenvalues[np.abs(modes.eigenvalues) < 1.0]
        assert len(slow) == 2 and np.all(slow.real < 0)
        assert np.abs(slow.imag).max() < 1e-9


@pytest.mark.parametrize("n_modes", [None, 4])
def test_a_nearly_double_eigenvalue_gives_two_distinct_modes(n_modes):
    """Regression (property tests): a stiff shaft on identical soft, heavily damped
    bearings at both ends has two slow overdamped modes, translation and tilt,
    both at ~ -k/c (3.7e-7 apart). Their null vectors both found the same
    direction and modes() returned the tilt twice. Now: two modes that span the
    eigenspace of a dense LAPACK solve, bi-orthogonal (eq. 2-13)."""
    import ambopt

    data = {
        "name": "symmetric",
        "sections": [
            {"length": 0.0625, "outer_radius": 0.03, "elements": 2,
             "youngs_modulus": 2e11, "density": 7800.0}
        ],
        "bearings": [
            {"node": n, "current_stiffness": 52.3, "position_stiffness": -2e4,
             "sensor_gain": 5000.0, "amplifier_gain": 2.0}
            for n in (0, 2)
        ],
    }  # fmt: skip
    system = ambopt.RotorModel.from_dict(data).assemble()
    kp, kd = [(2e4 + 1e3) / 523e3] * 2, [0.01] * 2  # net 1e3 N/m, c = 5230 N s/m
    modes = system.modes(0.0, kp, kd, n_modes=n_modes)
    lam, U = modes.eigenvalues, modes.vectors
    slow = np.argsort(np.abs(lam))[:2]
    assert np.allclose(lam[slow], -1e3 / 5230, rtol=1e-3)
    M, D, K = system.matrices(0.0, kp, kd)
    a, b = U[:, slow[0]], U[:, slow[1]]
    # bi-orthogonal: 0 for two modes, 1 for the same one twice (to the accuracy
    # of eigenvectors 1e-5 apart in lambda: 2e-7 seen)
    assert abs(a @ ((lam[slow[0]] + lam[slow[1]]) * M + D) @ b) < 1e-5
    for k in slow:
        u = U[:, k]
        assert abs(u @ ((2 * lam[k] * M + D) @ u) - 1) < 1e-10
        P = lam[k] ** 2 * M + lam[k] * D + K
        assert np.linalg.norm(P @ u) < 1e-12 * np.linalg.norm(K, 2) * np.linalg.norm(u)
    # the eigenspace of the dense first-order solve (scipy/LAPACK QZ)
    w, V = quadratic_eigenpairs(M, D, K)
    ref = V[:, np.argsort(np.abs(w))[:2]]
    ref = ref / np.linalg.norm(ref, axis=0)
    assert np.linalg.matrix_rank(np.column_stack([ref, a, b]), tol=1e-6) == 2
    assert np.linalg.matrix_rank(np.column_stack([a, b]), tol=1e-6) == 2


def test_soft_bearings_close_together_on_a_stiff_shaft_are_certified():
    """Regression (property tests): bearings 18 mm apart at the end of a 1.05 m
    shaft, 1e3 N/m each: the tilt stiffness k d^2 is ~1e-12 of the shaft's. The
    band Cholesky of the unscaled K fell below its floor, so the energy certificate
    was not given and modes() took the slow tilt pair for a free rotor's zero.
    With K scaled to a unit diagonal it is certified; checked here against the
    eigenvalues of the scaled K (numpy) and all modes of a dense LAPACK solve."""
    import ambopt

    def section(length, radius, elements, density):
        return {"length": length, "outer_radius": radius, "elements": elements,
                "youngs_modulus": 7e10, "density": density}  # fmt: skip

    data = {
        "name": "close",
        "sections": [section(0.5, 0.03125, 2, 3961.0), section(0.5, 0.03125, 4, 2500.0),
                     section(0.0546875, 0.046875, 6, 2500.0)],
        "bearings": [
            {"node": n, "current_stiffness": 52.3, "position_stiffness": -2e4,
             "sensor_gain": 5000.0, "amplifier_gain": 2.0}
            for n in (10, 12)
        ],
    }  # fmt: skip
    system = ambopt.RotorModel.from_dict(data).assemble()
    kp, kd = [(2e4 + 1e3) / 523e3] * 2, [0.01] * 2  # net 1e3 N/m
    M, D, K = system.matrices(0.0, kp, kd)
    assert scaled_min_eigenvalue(K) > 1e-12  # K > 0, scaled
    assert system.energy_stable(kp, kd)
    modes = system.modes(0.0, kp, kd)  # raised NumericalError ("rigid-body")
    reference = quadratic_eigenvalues(M, D, K)
    for k in np.argsort(np.abs(modes.eigenvalues))[:3]:  # the slow tilt pair, a real
        lam, u = modes.eigenvalues[k], modes.vectors[:, k]
        # both solves are good to eps times the condition number (Tisseur); the
        # slow tilt pair's is ~20 % of it here, the real mode's ~1e-4
        cond = condition(M, D, K, lam, u)
        assert np.abs(reference - lam).min() <= 10 * 2.2e-16 * cond
    assert modes.eigenvalues.real.max() < 0


@pytest.mark.parametrize(
    ("sections", "nodes"),
    [
        # 1.0 m shaft of 3 sections on 3 bearings, each of zero net stiffness
        ([(1.4365, 0.0998, 18, 2.54e10), (0.6472, 0.0461, 29, 1.06e11),
          (0.7113, 0.00622, 28, 1.49e10)], [10, 48, 67]),
        # one bearing of zero net stiffness: free in translation and tilt
        ([(0.1271, 0.1515, 10, 6.03e10), (0.6625, 0.00457, 23, 7.76e10)], [0]),
    ],
)  # fmt: skip
def test_a_singular_stiffness_is_never_certified(sections, nodes):
    """Regression (independent review): with K scaled to a unit diagonal, positive
    Cholesky pivots alone certified these singular K (scaled condition ~1e16), and
    modes() then returned the rigid-body zeros as genuine modes. The certificate
    now also needs the smallest eigenvalue (inverse iteration) well above the
    factor's backward error."""
    import ambopt

    data = {
        "name": "free",
        "sections": [
            {"length": L, "outer_radius": r, "elements": e, "youngs_modulus": E,
             "density": 7800.0}
            for L, r, e, E in sections
        ],
        "bearings": [
            {"node": n, "current_stiffness": 52.3, "position_stiffness": -2e4,
             "sensor_gain": 5000.0, "amplifier_gain": 2.0}
            for n in nodes
        ],
    }  # fmt: skip
    system = ambopt.RotorModel.from_dict(data).assemble()
    kp, kd = [2e4 / 523e3] * len(nodes), [1e-3] * len(nodes)  # net ~0 N/m
    K = system.matrices(0.0, kp, kd)[2]
    assert abs(scaled_min_eigenvalue(K)) < 1e-14  # singular (LAPACK)
    assert not system.energy_stable(kp, kd)
    # The net stiffness is zero to working precision: exact zeros (issue 16,
    # ambopt/slow_modes.hpp), never genuine-looking noise of either sign.
    values = np.asarray(system.eigenvalues(0.0, kp, kd).eigenvalues)
    assert np.all(values[np.abs(values) < 1.0] == 0.0)  # |lambda| < 1: zeros only
    if len(nodes) > 1:  # translation and tilt damped: two simple zeros, normalizable
        assert np.all(values[values != 0.0].real < 0)
        assert np.count_nonzero(values == 0.0) == 2
        modes = system.modes(0.0, kp, kd)
        assert np.count_nonzero(modes.eigenvalues == 0.0) == 2
        assert not modes.is_stable
    else:  # the tilt about the one bearing is undamped: a defective double zero
        assert np.count_nonzero(values == 0.0) == 3
        with pytest.raises(ambopt.NumericalError, match="rigid-body"):
            system.modes(0.0, kp, kd)


def test_the_flywheel_is_certified_down_to_its_critical_gain(flywheel_system):
    """The certificate is given wherever K > 0 by a margin that double precision can
    tell: at the nominal gains, and 1e-3 above the kp where a bearing's net
    stiffness k_y + kappa kp vanishes; refused below it (numpy eigvalsh agrees)."""
    bearing = flywheel_system.model.bearings[0]
    critical = -bearing.position_stiffness / bearing.kappa
    for kp1, expected in (
        (0.4, True),
        (critical * 1.001, True),
        (critical * 0.999, False),
    ):
        kp, kd = [kp1, 0.4], [0.001, 0.001]
        K = flywheel_system.matrices(0.0, kp, kd)[2]
        assert (scaled_min_eigenvalue(K) > 0) == expected
        assert flywheel_system.energy_stable(kp, kd) == expected
