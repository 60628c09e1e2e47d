"""The whole Section-4 optimization (paper's steepest descent, flywheel, 5000 rpm):
ambopt against a plain numpy/scipy implementation of the same algorithm.

The numpy/scipy side does what the method says at every iteration, the obvious way:
a full eigen-solve of the first-order matrix (LAPACK), normalization and selection
of the 10 retained modes, the bordered sensitivity systems of eq. 2-23 by dense
solves, and J and its gradient by dense Lyapunov solves of eq. 3-5 and 3-9 with the
paper's Q_f1 + Q_f2 + Q_f3 (typos corrected). ambopt continues the retained modes
from iterate to iterate (Newton on band matrices) and evaluates J and its gradient
in one compiled call. Both must reach the same gains in the same iterations.
"""

from __future__ import annotations

import math

import ambopt
import numpy as np
import pytest
import scipy.linalg as sla
from ambopt.optimize import optimize

SPEED = 5000.0
START = np.array([0.4, 0.4, 0.001, 0.001])
S1, S2, T = np.diag([2e3, 1e4]), np.diag([10.0, 50.0]), np.diag([0.2e-4, 1e-4])
ALPHA = np.array([0.7, 0.7, 5e-6, 5e-6])
EPS_R = 1e-3


class NumpyPaperMethod:
    """Section 3.2 with numpy/scipy only (the FE matrices come from ambopt)."""

    def __init__(self, system, speed_rpm, n_modes=10):
        self.omega = speed_rpm * math.pi / 30
        core = system._core
        self.M = core.M()
        self.Cc, self.G, self.Kc = core.Cc(), core.G(), core.Kc()
        self.dofs = system.bearing_dofs
        self.kappa = np.array([b.kappa for b in system.model.bearings])
        self.ky = np.array([b.position_stiffness for b in system.model.bearings])
        self.n_modes = n_modes

    def matrices(self, g):
        nb = len(self.dofs)
        D = self.Cc - 1j * self.omega * self.G
        K = self.Kc.astype(complex)
        D[self.dofs, self.dofs] += self.kappa * g[nb:]
        K[self.dofs, self.dofs] += self.ky + self.kappa * g[:nb]
        return D, K

    def retained_modes(self, g):
        M = self.M
        D, K = self.matrices(g)
        n = M.shape[0]
        Minv = np.linalg.inv(M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])
        lam, V = sla.eig(A)
        U = V[:n]
        # eq. 2-13: u^T (2 lambda M + D) u = 1
        U = U / np.sqrt(np.einsum("ik,ik->k", U, (2 * M) @ U * lam + D @ U))
        # the retained modes: the n_modes of smallest |lambda|
        order = np.argsort(np.abs(lam), kind="stable")[: self.n_modes]
        return lam[order], U[:, order], D, K

    def sensitivities(self, lam, U, D, K):
        """eq. 2-23 by dense solves of the bordered system, gains kp1, kp2, kd1, kd2."""
        M, nb, n = self.M, len(self.dofs), self.M.shape[0]
        dlam = np.empty((len(lam), 2 * nb), complex)
        dU = np.empty((n, len(lam), 2 * nb), complex)
        for k, (l, u) in enumerate(zip(lam, U.T)):
            w = (2 * l * M + D) @ u
            B = np.zeros((n + 1, n + 1), complex)
            B[:n, :n] = l * l * M + l * D + K
            B[:n, n] = w
            B[n, :n] = w
            B[n, n] = u @ M @ u
            rhs = np.zeros((n + 1, 2 * nb), complex)
            for m in range(2 * nb):
                b, dof = m % nb, self.dofs[m % nb]
                if m < nb:  # K_,m = kappa e e^T
                    rhs[dof, m] = -self.kappa[b] * u[dof]
                else:  # D_,m = kappa e e^T
                    rhs[dof, m] = -l * self.kappa[b] * u[dof]
                    rhs[n, m] = -0.5 * self.kappa[b] * u[dof] ** 2
            x = np.linalg.solve(B, rhs)
            dU[:, k, :], dlam[k] = x[:n], x[n]
        return dlam, dU

    def J_and_gradient(self, g):
        lam, U, D, K = self.retained_modes(g)
        dlam, dU = self.sensitivities(lam, U, D, K)
        nb = len(self.dofs)
        H = lambda X: X.conj().T  # noqa: E731
        A = np.diag(lam)
        C = U[self.dofs]

        def Q_of(A, C, g):
            Kp, Kd = np.diag(self.kappa * g[:nb]), np.diag(self.kappa * g[nb:])
            return (
                H(C) @ (S1 + Kp @ T @ Kp) @ C
                + H(A) @ H(C) @ (S2 + Kd @ T @ Kd) @ C @ A
                + H(C) @ Kp @ T @ Kd @ C @ A
                + H(A) @ H(C) @ Kd @ T @ Kp @ C
            )

        Q = Q_of(A, C, g)
        P = sla.solve_continuous_lyapunov(H(A), -Q)
        Z0 = C.T @ C.conj()
        J = np.trace(P @ Z0).real
        grad = np.empty(2 * nb)
        for m in range(2 * nb):
            dA, dC = np.diag(dlam[:, m]), dU[self.dofs, :, m]
            e = np.zeros(2 * nb)
            e[m] = 1.0
            # dQ by the product rule, with Q = Y^* W Y, Y = [C; C A]
            Kp, Kd = np.diag(self.kappa * g[:nb]), np.diag(self.kappa * g[nb:])
            dKp = np.diag(self.kappa * e[:nb])
            dKd = np.diag(self.kappa * e[nb:])
            Y = np.vstack([C, C @ A])
            dY = np.vstack([dC, dC @ A + C @ dA])
            Gm, dGm = np.hstack([Kp, Kd]), np.hstack([dKp, dKd])
            W = sla.block_diag(S1, S2) + Gm.T @ T @ Gm
            dW = dGm.T @ T @ Gm + Gm.T @ T @ dGm
            dQ = H(dY) @ W @ Y + H(Y) @ W @ dY + H(Y) @ dW @ Y
            dP = sla.solve_continuous_lyapunov(H(A), -(H(dA) @ P + P @ dA + dQ))
            dZ0 = dC.T @ C.conj() + C.T @ dC.conj()
            grad[m] = np.trace(dP @ Z0 + P @ dZ0).real
        return J, grad

    def optimize(self, g=START, max_iter=1000):
        J, grad = self.J_and_gradient(g)
        for i in range(1, max_iter + 1):
            g = g - ALPHA * grad
            J_new, grad = self.J_and_gradient(g)
            if abs(J_new - J) <= EPS_R * abs(J):
                return g, J_new, i
            J = J_new
        raise RuntimeError("no convergence")


@pytest.fixture(scope="module")
def system():
    return ambopt.load_model("flywheel").assemble()


@pytest.fixture(scope="module")
def reference(system):
    return optimize(system, SPEED, method="paper")


@pytest.mark.benchmark(group="Section-4 optimization (paper's descent, 5000 rpm)")
def test_ambopt_paper_optimization(benchmark, system):
    result = benchmark(optimize, system, SPEED, method="paper")
    assert result.converged


@pytest.mark.benchmark(group="Section-4 optimization (paper's descent, 5000 rpm)")
def test_numpy_scipy_paper_optimization(benchmark, system, reference):
    plain = NumpyPaperMethod(system, SPEED)
    gains, J, iterations = benchmark.pedantic(plain.optimize, rounds=3, iterations=1)
    assert iterations == reference.iterations
    np.testing.assert_allclose(gains, reference.gains, rtol=1e-7)
    assert pytest.approx(reference.J, rel=1e-9) == J


@pytest.mark.benchmark(group="one evaluation of J and its gradient (10 modes)")
def test_ambopt_one_evaluation(benchmark, system):
    from ambopt.objective import PerformanceIndex

    f = PerformanceIndex(system, SPEED)
    steps = iter(START * (1 + 1e-4 * np.arange(1, 10**6)[:, None]))
    benchmark(lambda: f.evaluate(next(steps)))


@pytest.mark.benchmark(group="one evaluation of J and its gradient (10 modes)")
def test_numpy_scipy_one_evaluation(benchmark, system, reference):
    plain = NumpyPaperMethod(system, SPEED)
    J, _grad = benchmark(plain.J_and_gradient, START)
    assert pytest.approx(reference.J_start, rel=1e-9) == J


# The same optimization on the flywheel's mesh split 10, 100 and 1000 times (210 to
# 21000 elements, the bearings and disks at the matching nodes): linear in the
# number of elements is a time per element within 1.3x of the 21-element model's
# (issue 15), and 21000 elements within 2 minutes on the 2-core machine (past
# ~3000 elements T(lambda) is factored in double-double: ~4x the factorization's
# cost, so x1000 is not linear in time).
# Each size also reports the peak memory of a fresh process running it once
# (extra_info "peak_rss_MB", resident set size: the core's allocations included).
GROWTH = "Section-4 optimization per element: mesh x1 .. x1000 (21-21000 elements)"
PEAK_SCRIPT = """
import resource
import ambopt
from ambopt.optimize import optimize
def status(key):  # [MB] from /proc/self/status (Linux), else the peak so far
    try:
        with open("/proc/self/status") as f:
            line = next(x for x in f if x.startswith(key + ":"))
        return float(line.split()[1]) / 1024
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
system = ambopt.load_model("flywheel").refined({factor}).assemble()
optimize(ambopt.load_model("flywheel").assemble(), {speed}, method="paper")
try:  # the peak from here on (VmHWM reset to the current size)
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
except OSError:
    pass
before = status("VmRSS")
optimize(system, {speed}, method="paper")
print(before, status("VmHWM"))
"""


def peak_rss(factor: int) -> tuple[float, float]:
    """Resident memory [MB] of a fresh process after assembly, and its peak after
    the optimization (the difference is the optimization's own)."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", PEAK_SCRIPT.format(factor=factor, speed=SPEED)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return float(out[0]), float(out[1])


@pytest.mark.parametrize("factor", [1, 10, 100, 1000])
@pytest.mark.benchmark(group=GROWTH)
def test_ambopt_paper_optimization_per_element(benchmark, factor, reference):
    system = ambopt.load_model("flywheel").refined(factor).assemble()
    elements = 21 * factor
    result = benchmark.pedantic(
        optimize,
        (system, SPEED),
        {"method": "paper"},
        rounds={100: 3, 1000: 1}.get(factor, 10),
    )
    # mesh-converged: the x1 model's J and gains (the discretization moves them by
    # ~3e-7 and ~5e-6; the descent's stopping rule is eps_R = 1e-3 on J)
    assert result.converged and result.iterations == reference.iterations
    assert pytest.approx(reference.J, rel=1e-5) == result.J
    np.testing.assert_allclose(result.gains, reference.gains, rtol=1e-4)
    before, after = peak_rss(factor)
    benchmark.extra_info.update(
        elements=elements,
        dof=system.n_dof,
        peak_rss_MB=round(after, 1),
        optimization_rss_MB=round(after - before, 1),
    )
