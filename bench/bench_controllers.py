"""One evaluation of J and its exact gradient with a controller as built (filtered
PID, 2 kHz amplifier, 8 kHz second-order low-pass, 3 kHz notch, 20 us delay as a
(3, 3) Pade approximant) on the flywheel at 5000 rpm, 10 retained modes: ambopt
against a plain numpy/scipy implementation of the same step.

The numpy/scipy side does it the obvious way on the dense closed loop: the
first-order matrix with the rotor (2 n states) and both bearings' controller
states, a full eigen-solve with left and right eigenvectors (LAPACK), the 10
retained modes, J = tr(P Z0) from the modal Lyapunov equation, and the gradient
over the six gains [kp1, kp2, kd1, kd2, ki1, ki2] from the eigenvalue and
eigenvector derivatives of the dense eigen-decomposition (every eigenpair enters
each eigenvector derivative). ambopt continues the retained modes of the rational
eigenproblem T(lambda) (Newton on the band system) and evaluates J and its gradient
in one compiled call; its evaluation also checks the whole closed loop's stability
(all eigenvalues: a dense solve, the energy certificate does not apply to a
dynamic controller), which the numpy side gets for free from its full solve.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg as sla
from ambopt import _core, load_model
from ambopt.controllers import Controller, Lowpass, Notch
from ambopt.objective import PerformanceIndex

SPEED = 5000.0
S1, S2, T = np.diag([2e3, 1e4]), np.diag([10.0, 50.0]), np.diag([0.2e-4, 1e-4])
START = np.array([0.4, 0.4, 0.001, 0.001, 1.0, 2.0])
GROUP = "J + gradient, PID + filters + amplifier + delay (10 modes)"
CONTROLLER = Controller(
    derivative_filter_hz=1500,
    amplifier_hz=2000,
    lowpass=[Lowpass(8000, 2)],
    notch=[Notch(3000, 300, 20)],
    delay_s=2e-5,
)


def controlled_flywheel():
    m = load_model("flywheel")
    return dataclasses.replace(
        m,
        structural_damping=2e-7,  # the filters' lag needs some to keep 6F, 7B stable
        bearings=[dataclasses.replace(b, controller=CONTROLLER) for b in m.bearings],
    )


class NumpyClosedLoop:
    """J and dJ/dk of a dynamic controller on the dense closed loop, numpy/scipy
    only (the FE matrices and F's realization come from ambopt)."""

    def __init__(self, system, speed_rpm, n_modes=10):
        core = system._core
        self.omega = speed_rpm * math.pi / 30
        self.M, self.Cc, self.G, self.Kc = core.M(), core.Cc(), core.G(), core.Kc()
        self.dofs = np.asarray(system.bearing_dofs)
        self.kappa = np.array([b.kappa for b in system.model.bearings])
        self.ky = np.array([b.position_stiffness for b in system.model.bearings])
        self.F = [b.controller.realization() for b in system.model.bearings]
        self.n_modes = n_modes

    def controller(self, b, kp, kd, ki):
        """(A, b, c, d0) of C_b(s) = F(s) (kp + ki / s + kd s w / (s + w)) and
        dc/dk, dd0/dk for k = kp, kd, ki; states: F's, integrator, filter."""
        w, Af, bf, cf, df = self.F[b]
        nf = Af.shape[0]
        n = nf + 2
        A = np.zeros((n, n))
        A[:nf, :nf] = Af
        A[nf, :nf], A[nf + 1, :nf] = cf, w * cf
        A[nf + 1, nf + 1] = -w
        bvec = np.concatenate([bf, [df, w * df]])
        # v = kp y + ki x_i + kd w (y - x_d), y = cf x_F + df p
        dc = {
            "kp": np.concatenate([cf, [0.0, 0.0]]),
            "kd": np.concatenate([w * cf, [0.0, -w]]),
            "ki": np.concatenate([np.zeros(nf), [1.0, 0.0]]),
        }
        dd = {"kp": df, "kd": w * df, "ki": 0.0}
        c = kp * dc["kp"] + kd * dc["kd"] + ki * dc["ki"]
        d0 = kp * dd["kp"] + kd * dd["kd"]
        return A, bvec, c, d0, dc, dd

    def closed_loop(self, g):
        """First-order matrix of [p, p', x_1, x_2], its derivatives by the gains,
        the input (unit forces at the bearings) and the outputs [p_b; p_b'; u]."""
        n, nb = self.M.shape[0], len(self.dofs)
        ctl = [self.controller(b, g[b], g[nb + b], g[2 * nb + b]) for b in range(nb)]
        nx = sum(c[0].shape[0] for c in ctl)
        N = 2 * n + nx
        Minv = np.linalg.inv(self.M)
        D = self.Cc - 1j * self.omega * self.G
        K = self.Kc.astype(complex)
        K[self.dofs, self.dofs] += self.ky
        A = np.zeros((N, N), complex)
        A[:n, n : 2 * n] = np.eye(n)
        A[n : 2 * n, :n] = -Minv @ K
        A[n : 2 * n, n : 2 * n] = -Minv @ D
        B = np.zeros((N, nb), complex)
        Cout = np.zeros((3 * nb, N), complex)
        dA = [np.zeros((N, N), complex) for _ in range(3 * nb)]
        dCout = [np.zeros((3 * nb, N), complex) for _ in range(3 * nb)]
        at = 2 * n
        for b, (Ab, bb, cb, d0, dc, dd) in enumerate(ctl):
            k, e = Ab.shape[0], self.dofs[b]
            sl = slice(at, at + k)
            # M p'' + ... = -kappa (c x + d0 p_b) e_b
            A[n : 2 * n, sl] -= self.kappa[b] * np.outer(Minv[:, e], cb)
            A[n : 2 * n, e] -= self.kappa[b] * d0 * Minv[:, e]
            A[sl, e] = bb
            A[sl, sl] = Ab
            B[n : 2 * n, b] = Minv[:, e]
            Cout[b, e], Cout[nb + b, n + e] = 1.0, 1.0
            Cout[2 * nb + b, sl] = self.kappa[b] * cb
            Cout[2 * nb + b, e] = self.kappa[b] * d0
            for j, kind in enumerate(("kp", "kd", "ki")):
                m = j * nb + b
                dA[m][n : 2 * n, sl] = -self.kappa[b] * np.outer(Minv[:, e], dc[kind])
                dA[m][n : 2 * n, e] = -self.kappa[b] * dd[kind] * Minv[:, e]
                dCout[m][2 * nb + b, sl] = self.kappa[b] * dc[kind]
                dCout[m][2 * nb + b, e] = self.kappa[b] * dd[kind]
            at += k
        return A, dA, B, Cout, dCout

    def J_and_gradient(self, g):
        nb = len(self.dofs)
        A, dA, B, Cout, dCout = self.closed_loop(g)
        lam, WL, V = sla.eig(A, left=True, right=True)
        WL = WL.conj()  # left eigenvectors w_k^T A = lambda_k w_k^T
        WL = WL / np.einsum("ik,ik->k", WL, V)  # w_k^T v_k = 1
        keep = np.argsort(np.abs(lam), kind="stable")[: self.n_modes]
        if not np.all(lam.real < 0):
            raise ValueError("unstable")
        H = lambda X: X.conj().T  # noqa: E731
        W = sla.block_diag(S1, S2, T)
        L = lam[keep]
        Y = Cout @ V[:, keep]
        BR = WL[:, keep].T @ B
        Z0 = BR @ H(BR)
        Q = H(Y) @ W @ Y
        P = sla.solve_continuous_lyapunov(H(np.diag(L)), -Q)
        J = np.trace(P @ Z0).real
        gap = lam[None, :] - lam[:, None]  # lambda_j - lambda_k at (k, j)
        np.fill_diagonal(gap, np.inf)
        grad = np.empty(3 * nb)
        for m in range(3 * nb):
            X = WL.T @ dA[m] @ V  # w_j^T A_m v_k at (j, k)
            dL = np.diag(X)[keep]
            # dv_k = sum_{j != k} X[j, k] / (lambda_k - lambda_j) v_j
            dV = V @ (X[:, keep] / -gap[keep, :].T)
            # dw_k^T = sum_{j != k} X[k, j] / (lambda_k - lambda_j) w_j^T
            dWL = WL @ (X[keep, :].T / -gap[keep, :].T)
            dY = dCout[m] @ V[:, keep] + Cout @ dV
            dBR = dWL.T @ B
            dQ = H(dY) @ W @ Y + H(Y) @ W @ dY
            dP = sla.solve_continuous_lyapunov(
                H(np.diag(L)), -(H(np.diag(dL)) @ P + P @ np.diag(dL) + dQ)
            )
            dZ0 = dBR @ H(BR) + BR @ H(dBR)
            grad[m] = np.trace(dP @ Z0 + P @ dZ0).real
        return J, grad


@pytest.fixture(scope="module")
def system():
    return controlled_flywheel().assemble()


@pytest.fixture(scope="module")
def reference(system):
    f = PerformanceIndex(system, SPEED, ki=START[4:])
    return f.evaluate(START)


def steps():
    return iter(START * (1 + 1e-4 * np.arange(1, 10**6)[:, None]))


@pytest.mark.benchmark(group=GROUP)
def test_ambopt_controller_evaluation(benchmark, system):
    f = PerformanceIndex(system, SPEED, ki=START[4:])
    trial = steps()
    ev = benchmark(lambda: f.evaluate(next(trial)))
    assert ev.stable


@pytest.mark.benchmark(group=GROUP)
def test_ambopt_controller_evaluation_core(benchmark, system, reference):
    """The evaluation proper, without the whole closed loop's stability check
    (continuation of the retained modes, J and its gradient)."""
    core, omega = system._core, SPEED * math.pi / 30
    start = reference.tracked
    trial = steps()

    def evaluate():
        g = next(trial)
        tracked = _core.track_modes(core, start, omega, g)
        return _core.performance_index(core, tracked, S1, S2, T, True, True, True)

    cost = benchmark(evaluate)
    assert math.isfinite(cost.J)


@pytest.mark.benchmark(group=GROUP)
def test_numpy_scipy_controller_evaluation(benchmark, system, reference):
    plain = NumpyClosedLoop(system, SPEED)
    J, grad = benchmark(plain.J_and_gradient, START)
    # the same J and gradient (a different algorithm: dense modal derivatives)
    assert pytest.approx(reference.J, rel=1e-7) == J
    # (the dense side is the less accurate: its eigenvector basis has cond ~1e8)
    np.testing.assert_allclose(grad, reference.gradient, rtol=1e-5)


# --- the whole closed loop's stability, the step a descent takes at every
# evaluation: ambopt's Krylov check (stability_margin: disks along the imaginary
# axis, Newton-refined, linear in the DOF) against all eigenvalues of the dense
# closed loop (numpy/LAPACK), on the flywheel split 12 times (506 DOF, 1036 states)
MARGIN_GROUP = "whole-loop stability, PID + filters, flywheel x12 (506 DOF)"


@pytest.fixture(scope="module")
def fine_system():
    return controlled_flywheel().refined(12).assemble()


@pytest.fixture(scope="module")
def dense_margin(fine_system):
    A = NumpyClosedLoop(fine_system, SPEED).closed_loop(START)[0]
    return float(np.linalg.eigvals(A).real.max())


@pytest.mark.benchmark(group=MARGIN_GROUP)
def test_ambopt_stability_margin(benchmark, fine_system, dense_margin):
    core, omega = fine_system._core, SPEED * math.pi / 30
    floor = 6000.0  # twice the highest of the ten retained modes [rad/s]
    margin = benchmark(_core.stability_margin, core, omega, START, floor, True)
    assert pytest.approx(dense_margin, rel=1e-6) == margin.max_real


@pytest.mark.benchmark(group=MARGIN_GROUP)
def test_numpy_scipy_stability_margin(benchmark, fine_system, dense_margin):
    """The eigenvalues of the dense closed loop, its matrix built beforehand (the
    numpy side is timed for LAPACK's geev alone: a conservative ratio)."""
    A = NumpyClosedLoop(fine_system, SPEED).closed_loop(START)[0]
    max_real = benchmark.pedantic(
        lambda: float(np.linalg.eigvals(A).real.max()), rounds=3, iterations=1
    )
    assert max_real == dense_margin
