"""API 617 Level I on the flywheel at 5000 rpm: Q0 (the applied cross-coupling at
node 10 where the first forward mode's log decrement is zero) by ambopt's
continuation in Q, against a plain numpy/scipy screening that re-solves the dense
quadratic eigenproblem at every Q of a 200-point grid (0 .. 4e5 N/m), follows 1F by
nearness from one Q to the next and interpolates the sign change of Re lambda
linearly.

ambopt's time includes everything: the retained modes at Q = 0 and Newton in Q. The
two must agree to the grid's interpolation error (1e-3 relative); tests/
test_level1.py checks ambopt's Q0 to far tighter tolerances against exact dense
roots.
"""

from __future__ import annotations

import math

import ambopt
import numpy as np
import pytest
import scipy.linalg

SPEED = 5000.0
NODE = 10
GRID = np.linspace(0.0, 4e5, 200)


def numpy_q0(M: np.ndarray, D: np.ndarray, K: np.ndarray, start: complex) -> float:
    """Q0 by dense re-solves on GRID: the companion eigenvalues at every Q."""
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    lam_prev, re_prev, q_prev = start, None, None
    for q in GRID:
        Kq = K.copy()
        Kq[2 * NODE, 2 * NODE] -= 1j * q
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ Kq, -Minv @ D]])
        lam = scipy.linalg.eigvals(A, check_finite=False)
        lam1 = lam[np.argmin(np.abs(lam - lam_prev))]
        if re_prev is not None and re_prev < 0.0 <= lam1.real:
            t = -re_prev / (lam1.real - re_prev)
            return float(q_prev + t * (q - q_prev))
        lam_prev, re_prev, q_prev = lam1, lam1.real, q
    return math.nan


@pytest.fixture(scope="module")
def system():
    return ambopt.load_model("flywheel").assemble()


def test_level1_q0_ambopt(benchmark, system):
    result = benchmark(system.level1, SPEED, [NODE], [0.0])
    modes = system.modes(SPEED, n_modes=6)
    M, D, K = system.matrices(SPEED)
    reference = numpy_q0(M, D, K, modes.eigenvalues[modes.index("1F")])
    assert result.q0 == pytest.approx(reference, rel=1e-3)


def test_level1_q0_numpy_grid(benchmark, system):
    modes = system.modes(SPEED, n_modes=6)
    M, D, K = system.matrices(SPEED)
    q0 = benchmark(numpy_q0, M, D, K, modes.eigenvalues[modes.index("1F")])
    assert q0 == pytest.approx(system.level1(SPEED, [NODE], [0.0]).q0, rel=1e-3)
