"""Numerical failure cases: each a clear exception or a documented result.

What is covered elsewhere and not repeated here: a non-Hurwitz A in both Lyapunov
solvers (test_lyapunov.py), unstable gains giving J = inf with a reason and
``jac`` raising (test_objective.py), free rotors that cannot be normalized and a
non-positive-definite M (test_errors.py), J and its gradient at 0 rpm against
central differences (test_objective.py).

Findings of the audit (issue 7):

- The Lyapunov solvers returned inf/NaN silently for a Hurwitz A with Re lambda
  within underflow of 0 or a Q near overflow (and h2_norm returned NaN): they now
  raise NumericalError (cpp/src/lyapunov.cpp, require_finite_solution); the
  performance index raises it too if J or its gradient is not finite
  (cpp/src/objective.cpp); label_modes and normalize_modes reject NaN eigenvalues
  with a ValueError instead of labelling or reporting them as defective.
- At 0 rpm the backward and forward modes do not coincide in complex coordinates:
  M, D, K are real there, so (conj lambda, conj u) is the partner of (lambda, u),
  a distinct eigenvalue, and the bordered matrices are regular. The sensitivities
  are correct (checked below against eq. 2-15 and the conjugate symmetry).
- A genuinely repeated eigenvalue is an exceptional point (EP): at 0 rpm a
  damped pair turns into two real eigenvalues at a critical kd, where the
  eigenvector is self-orthogonal, u^T (2 lambda M + D) u = 0. Near it the modes
  and the eigenvalue sensitivities are still correct (they grow like
  |kd - kd*|^-1/2, checked below), but J and above all its gradient lose accuracy:
  the modal terms of eq. 3-4 grow like the eigenvector norms to the fourth power
  and cancel. On the tiny rotor below, at a relative distance 1e-8 from the EP
  the gradient is wrong by a factor ~1e4 (J by ~1e-6), at 1e-10 J by ~2e-3.
  This is a limitation of the diagonal modal form (eq. 3-5), recorded by a strict
  xfail below; it needs kd tuned to ~1e-6 of a critical value at 0 rpm (at speed
  the gyroscopic coupling makes exact EPs non-generic).
"""

from __future__ import annotations

import math

import ambopt
import numpy as np
import pytest
from ambopt import _core
from ambopt.objective import PerformanceIndex
from ambopt.optimize import optimize
from ambopt.weights import Weights

RPM = math.pi / 30
KP = np.array([0.4, 0.4])


def tiny_rotor(elements: int = 2, ky: float = -1e5) -> ambopt.RotorSystem:
    """A 0.3 m steel shaft of a few elements on two AMBs at its ends."""
    return ambopt.RotorModel.from_dict(
        {
            "name": "tiny",
            "sections": [
                {
                    "length": 0.3,
                    "outer_radius": 0.02,
                    "inner_radius": 0.0,
                    "elements": elements,
                    "youngs_modulus": 2.1e11,
                    "density": 7850.0,
                }
            ],
            "bearings": [
                {
                    "node": node,
                    "current_stiffness": 52.3,
                    "position_stiffness": ky,
                    "sensor_gain": 5000.0,
                    "amplifier_gain": 2.0,
                }
                for node in (0, elements)
            ],
        }
    ).assemble()


def analytic_dlambda(system, speed, g, lam, u):
    """Eq. 2-15 corrected, for complex symmetric M, D, K (left = right vectors):
    dlambda/dk = -u^T (lambda dD/dk + dK/dk) u / u^T (2 lambda M + D) u, with
    dK/dkp_b = dD/dkd_b = kappa_b e_b e_b^T (eq. 2-22)."""
    nb = system.n_bearings
    M, D, _ = system.matrices(speed, g[:nb], g[nb:])
    norm = u @ (2 * lam * (M @ u) + D @ u)
    return np.array(
        [
            -(1.0 if which == "K" else lam) * kappa * u[dof] ** 2 / norm
            for which, dof, kappa in system.gain_derivatives()
        ]
    )


# --- (a) eigen-solver non-convergence and the Krylov path ----------------------


def test_dense_qr_non_convergence_is_a_numerical_error():
    # finite, symmetric, M > 0, but K / M overflows in the companion matrix
    with pytest.raises(ambopt.NumericalError, match="did not converge"):
        _core.solve_quadratic(
            1e-300 * np.eye(2), np.eye(2) + 0j, 1e300 * np.eye(2) + 0j
        )


def test_krylov_failure_on_a_free_rotor_falls_back_to_the_dense_solve():
    free = ambopt.RotorModel.from_dict(
        {
            "name": "free",
            "sections": [
                {
                    "length": 0.6,
                    "outer_radius": 0.02,
                    "inner_radius": 0.0,
                    "elements": 12,
                    "youngs_modulus": 2.1e11,
                    "density": 7850.0,
                }
            ],
        }
    ).assemble()
    g = np.zeros(0)
    # K is singular: shift-invert at 0 cannot start, Arnoldi reports failure
    assert not _core.arnoldi_modes(free._core, 0.0, g, 4)[2]
    # the dense fallback then finds the four rigid-body zeros (2 translation,
    # 2 tilt, each a defective double zero) ...
    values = _core.rotor_modes(free._core, 0.0, g, False, 4).values
    np.testing.assert_array_equal(values, np.zeros(4))
    dense = np.sort(np.abs(free.eigenvalues(0.0).eigenvalues))[:4]
    assert np.all(dense == 0.0)
    # ... whose eigenvectors cannot be normalized: a clear error, not NaN
    with pytest.raises(ambopt.NumericalError, match="rigid-body modes"):
        free.modes(0.0, n_modes=4)


def test_krylov_with_a_singular_bearing_gives_a_marginal_mode_and_infinite_j():
    """Net stiffness 0 at one bearing (k_y + kappa kp = 0): K is singular, the
    rotor can tilt about the other bearing. The zero is simple (the damper at the
    soft bearing acts on it): Krylov and dense agree, and J = inf with a reason."""
    system = tiny_rotor(elements=12, ky=-523000.0 * 0.4)
    kp, kd = [0.4, 0.5], [1e-3, 1e-3]
    assert not system.energy_stable(kp, kd)
    few = system.modes(0.0, kp, kd, n_modes=4)  # Krylov path (4 of 52 modes)
    every = system.modes(0.0, kp, kd).retained(n_modes=4)  # dense
    scale = np.abs(every.eigenvalues).max()
    np.testing.assert_allclose(few.eigenvalues, every.eigenvalues, atol=1e-8 * scale)
    assert abs(few.eigenvalues[np.argmin(np.abs(few.eigenvalues))]) < 1e-6
    ev = PerformanceIndex(system, 0.0, kp=kp, kd=kd, n_modes=4).evaluate(kp + kd)
    assert math.inf == ev.J and ev.gradient is None
    assert "unstable" in ev.reason


# --- (b) repeated eigenvalues: 0 rpm and an exceptional point --------------------


def test_sensitivities_at_rest_are_correct_and_conjugate_symmetric(flywheel_system):
    """At 0 rpm M, D, K are real: B and F are conjugate partners (distinct
    eigenvalues), so the bordered matrices are regular. The partners' eigenvalue
    and eigenvector sensitivities are conjugate (the normalization eq. 2-13 and the
    sign rule keep u_F = +-conj(u_B))."""
    g = np.array([0.45, 0.5, 0.0012, 0.0016])
    sens = flywheel_system.sensitivities(0.0, g[:2], g[2:], n_modes=10)
    lam, U = sens.modes.eigenvalues, sens.modes.vectors
    assert sens.labels[:2] == ["1B", "1F"]
    assert np.all(np.isfinite(sens.dlambda)) and np.all(np.isfinite(sens.dvectors))
    for k in range(len(lam)):
        ref = analytic_dlambda(flywheel_system, 0.0, g, lam[k], U[:, k])
        np.testing.assert_allclose(sens.dlambda[k], ref, rtol=1e-9)
    for b, f in zip(range(0, 10, 2), range(1, 10, 2)):
        assert abs(lam[b] - lam[f].conj()) <= 1e-10 * abs(lam[b])
        scale = np.abs(sens.dlambda[b]).max()
        np.testing.assert_allclose(
            sens.dlambda[b], sens.dlambda[f].conj(), rtol=0, atol=1e-9 * scale
        )
        sign = 1 if np.abs(U[:, b] - U[:, f].conj()).max() < 1e-6 else -1
        du_b, du_f = sens.dvectors[:, b], sens.dvectors[:, f]
        np.testing.assert_allclose(
            du_b, sign * du_f.conj(), rtol=0, atol=1e-8 * np.abs(du_b).max()
        )


def test_optimization_at_rest_decreases_j(flywheel_system):
    result = optimize(flywheel_system, 0.0, max_iter=3)
    start = PerformanceIndex(flywheel_system, 0.0).fun(flywheel_system.gains())
    assert math.isfinite(result.J) and start > result.J


def exceptional_point(system):
    """kd (both bearings) at which a damped pair of the tiny rotor at 0 rpm turns
    into two real eigenvalues (the first such pair of Re ~ -270 1/s), by bisection
    on the imaginary part of that pair."""

    def pair_is_complex(kd):
        lam = system.eigenvalues(0.0, KP, [kd, kd]).eigenvalues
        near = lam[(lam.real < -200) & (lam.real > -340) & (np.abs(lam.imag) < 100)]
        return np.abs(near.imag).max() > 1e-12 * 270

    lo, hi = 1.50e-3, 1.56e-3
    assert pair_is_complex(lo) and not pair_is_complex(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if pair_is_complex(mid) else (lo, mid)
    return hi


@pytest.fixture(scope="module")
def near_ep():
    system = tiny_rotor()
    return system, exceptional_point(system)


def test_modes_and_sensitivities_near_an_exceptional_point(near_ep):
    system, kd0 = near_ep
    growth = []
    for distance in (1e-6, 1e-8):
        kd = kd0 * (1 + distance)
        g = np.array([*KP, kd, kd])
        sens = system.sensitivities(0.0, KP, [kd, kd], n_modes=12)
        lam, U = sens.modes.eigenvalues, sens.modes.vectors
        M, D, K = system.matrices(0.0, KP, [kd, kd])
        for k in range(len(lam)):
            u = U[:, k]
            P = lam[k] ** 2 * M + lam[k] * D + K
            residual = np.linalg.norm(P @ u) / (np.linalg.norm(P) * np.linalg.norm(u))
            assert residual <= 1e-12
            assert abs(u @ (2 * lam[k] * (M @ u) + D @ u) - 1) < 1e-9
            ref = analytic_dlambda(system, 0.0, g, lam[k], u)
            # Both sides divide by u^T (2 lambda M + D) u, which vanishes like
            # sqrt(distance) at the EP while ||u||^2 grows like its inverse: their
            # round-off grows like eps / distance (3e-6 seen at 1e-8).
            np.testing.assert_allclose(
                sens.dlambda[k], ref, rtol=1e-12 / distance, atol=0
            )
        growth.append(np.abs(sens.dlambda).max())
    # a square-root branch point: 100x closer, 10x larger sensitivities
    assert 8 < growth[1] / growth[0] < 12


@pytest.mark.xfail(
    strict=True,
    reason="limitation: the modal form of J (eq. 3-4, 3-5) cancels catastrophically "
    "next to an exceptional point (see the module docstring)",
)
def test_gradient_of_j_right_next_to_an_exceptional_point(near_ep):
    system, kd0 = near_ep
    g = np.array([KP[0], KP[1], kd0 * (1 + 1e-8), kd0 * (1 + 1e-8)])
    # reference: a central difference far enough from the EP (J is smooth there)
    h = 1e-4 * kd0
    far = np.array([KP[0], KP[1], kd0 * (1 + 1e-3), kd0 * (1 + 1e-3)])

    def J(x):
        return PerformanceIndex(system, 0.0, kp=x[:2], kd=x[2:], n_modes=6).fun(x)

    e = np.array([0, 0, h, 0])
    fd = (J(far + e) - J(far - e)) / (2 * h)
    grad = PerformanceIndex(system, 0.0, kp=g[:2], kd=g[2:], n_modes=6).jac(g)
    # kd0 (1 + 1e-3) and kd0 (1 + 1e-8) are 1e-3 apart: dJ/dkd1 changes by < 10 %
    assert abs(grad[2] - fd) <= 0.1 * abs(fd)


# --- (c) unstable gains ----------------------------------------------------------


def test_an_unstable_start_is_rejected_by_the_optimizer(flywheel_system):
    with pytest.raises(ambopt.UnstableSystemError, match="start gains are unstable"):
        optimize(flywheel_system, 5000.0, kp=[0.2, 0.4], kd=[1e-3, 1e-3])


def test_batch_evaluation_of_unstable_gains_is_flagged_not_a_number(flywheel_system):
    """evaluate_batch documents J = NaN as "continuation failed, fall back" (the
    sweep then evaluates the point carefully): for unstable gains it must come with
    a failed status or a missing stability certificate, never look like a result."""
    start = PerformanceIndex(flywheel_system, 5000.0)._start
    w = Weights.paper()
    gains = np.array([[0.2, 0.4, 1e-3, 1e-3], [0.4, 0.4, 1e-3, 1e-3]])
    out = _core.evaluate_batch(
        flywheel_system._core, [start] * 2, np.full(2, 5000.0 * RPM), gains,
        [w.S1] * 2, [w.S2] * 2, [w.T] * 2, True, True, 1,
    )  # fmt: skip
    first = out[0]
    J, certified = first.cost.J, first.certified
    assert not certified and first.error == ""
    assert math.isnan(J) or math.inf == J
    if math.isnan(J):
        assert not first.modes.ok.all() or not certified
    J_ok = out[1].cost.J
    assert J_ok == pytest.approx(
        PerformanceIndex(flywheel_system, 5000.0).fun(gains[1])
    )


# --- (d) Lyapunov equations that cannot be solved in double precision ------------


@pytest.mark.parametrize("solver", ["diagonal", "schur"])
def test_lyapunov_underflowing_stability_margin_raises(solver):
    lam = np.array([-1.0 + 2j, -1e-320 + 3j])  # Hurwitz, Re within underflow of 0
    Q = np.eye(2, dtype=complex)
    solve = {
        "diagonal": lambda: _core.lyapunov_diagonal(lam, Q),
        "schur": lambda: _core.lyapunov_schur(np.diag(lam), Q),
    }[solver]
    with pytest.raises(ambopt.NumericalError, match="not finite"):
        solve()


def test_lyapunov_overflow_raises():
    A = np.array([[-0.1 + 1j, 1e300], [0.0, -0.1]])
    with pytest.raises(ambopt.NumericalError, match="not finite"):
        _core.lyapunov_schur(A, 1e10 * np.eye(2, dtype=complex))
    with pytest.raises(ambopt.NumericalError, match="not finite"):
        _core.lyapunov_diagonal(np.array([-0.1 + 1j]), 1e308 * np.eye(1, dtype=complex))


def test_h2_norm_of_a_nearly_marginal_model_raises_instead_of_nan():
    one = np.ones((1, 1), complex)
    with pytest.raises(ambopt.NumericalError, match="not finite"):
        _core.h2_norm(np.array([-1e-320 + 1j]), one, one)
    # a small but representable margin is fine: ||1/(s - lam)||_2^2 = 1/(2 |Re lam|)
    assert _core.h2_norm(np.array([-1e-300 + 1j]), one, one) == pytest.approx(
        math.sqrt(0.5e300), rel=1e-12
    )


def test_nan_eigenvalues_are_rejected_not_labelled():
    with pytest.raises(ValueError, match="values must be finite"):
        _core.label_modes(np.array([np.nan + 0j, -1.0 + 2j]))
    with pytest.raises(ValueError, match="values must be finite"):
        _core.normalize_modes(
            np.eye(2), np.eye(2) + 0j, np.array([np.nan + 0j, 1.0]), np.eye(2) + 0j
        )
