"""Complex Lyapunov solvers: residuals, scipy, closed form vs Bartels-Stewart."""

from __future__ import annotations

import ambopt
import numpy as np
import pytest
import scipy.linalg
from ambopt import _core


def stable_matrix(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
    return A - (np.abs(np.linalg.eigvals(A).real).max() + 0.5) * np.eye(n)


def psd(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3)) + 1j * rng.normal(size=(n, 3))
    return X @ X.conj().T


@pytest.mark.parametrize(("n", "seed"), [(1, 0), (5, 1), (30, 2), (88, 3)])
def test_bartels_stewart_residual_and_scipy(n, seed):
    A, Q = stable_matrix(n, seed), psd(n, seed + 10)
    X = _core.lyapunov_schur(A, Q)
    scale = np.abs(A).max() * np.abs(X).max() + np.abs(Q).max()
    assert np.abs(A @ X + X @ A.conj().T + Q).max() < 1e-13 * scale
    ref = scipy.linalg.solve_continuous_lyapunov(A, -Q)
    assert np.abs(X - ref).max() < 1e-10 * np.abs(ref).max()
    np.testing.assert_allclose(X, X.conj().T, atol=1e-12 * np.abs(X).max())


def test_closed_form_matches_bartels_stewart_for_diagonal_a():
    rng = np.random.default_rng(5)
    lam = -rng.uniform(0.01, 3.0, 12) + 1j * rng.normal(scale=100, size=12)
    Q = psd(12, 6)
    X = _core.lyapunov_diagonal(lam, Q)
    A = np.diag(lam)
    assert np.abs(A @ X + X @ A.conj().T + Q).max() < 1e-13 * np.abs(Q).max()
    np.testing.assert_allclose(
        X, _core.lyapunov_schur(A, Q), rtol=1e-11, atol=1e-13 * np.abs(X).max()
    )


@pytest.mark.parametrize("solver", ["diagonal", "schur"])
def test_non_hurwitz_names_the_eigenvalue(solver):
    lam = np.array([-1.0 + 2j, 0.5 - 3j, -2.0])
    Q = np.eye(3, dtype=complex)
    solve = {
        "diagonal": lambda: _core.lyapunov_diagonal(lam, Q),
        "schur": lambda: _core.lyapunov_schur(np.diag(lam), Q),
    }[solver]
    with pytest.raises(ambopt.UnstableSystemError, match=r"eigenvalue 1 = \(0\.5"):
        solve()
    assert issubclass(ambopt.UnstableSystemError, ValueError)


def test_marginally_stable_is_rejected():
    with pytest.raises(ambopt.UnstableSystemError):
        _core.lyapunov_diagonal(np.array([0.0 + 5j]), np.eye(1, dtype=complex))


@pytest.mark.parametrize(
    ("A", "Q"),
    [
        (np.eye(3), np.eye(2)),
        (np.ones((2, 3)), np.eye(2)),
        (np.zeros((0, 0)), np.zeros((0, 0))),
    ],
)
def test_shapes_are_checked(A, Q):
    with pytest.raises(ValueError, match=r"must have shape|must not be empty"):
        _core.lyapunov_schur(-A.astype(complex), Q.astype(complex))
