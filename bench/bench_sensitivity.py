"""Bordered sensitivities and eigenpair continuation, side by side with dense numpy,
and their growth with the number of elements (21, 210, 2100 of the same shaft)."""

from __future__ import annotations

import ambopt
import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from ambopt import _core
from ambopt.modal import Modes
from ambopt.sensitivity import EigenSensitivities

SPEED, KP, KD = 5000.0, (0.4, 0.4), (0.001, 0.001)
OMEGA = SPEED * np.pi / 30


def refined_flywheel(factor: int) -> ambopt.RotorModel:
    """The flywheel with every element split into `factor` (nodes scale with it)."""
    return ambopt.load_model("flywheel").refined(factor)


def lowest_modes(system: ambopt.RotorSystem, n_modes: int = 10) -> Modes:
    """Setup only (not timed): the lowest modes from a sparse shift-invert solve of
    the first-order form (eq. 2-2), refined by ambopt's Newton step."""
    if system.n_dof <= 1000:
        return system.modes(SPEED, KP, KD).retained(n_modes=n_modes)
    M, D, K = (scipy.sparse.csc_matrix(A) for A in system.matrices(SPEED, KP, KD))
    Z = scipy.sparse.csc_matrix(M.shape)
    A0 = scipy.sparse.bmat([[Z, M], [M, D]], format="csc")
    B0 = scipy.sparse.bmat([[M, Z], [Z, -K]], format="csc")
    sigma = 1.0  # shift-invert: nu = 1 / (lambda - sigma) of (B0 - sigma A0)^-1 A0
    lu = scipy.sparse.linalg.splu((B0 - sigma * A0).tocsc())
    op = scipy.sparse.linalg.LinearOperator(
        A0.shape, matvec=lambda x: lu.solve(A0 @ x), dtype=complex
    )
    # a fixed start vector and a generous basis: ARPACK's random start left the
    # outermost Ritz pair of 16 too rough for 8 Newton steps in one CI run
    v0 = np.ones(A0.shape[0], complex)
    nu, W = scipy.sparse.linalg.eigs(op, k=n_modes + 6, ncv=48, v0=v0, tol=1e-12)
    lam = sigma + 1.0 / nu
    n = system.n_dof
    g = system.gains(KP, KD)
    values, vectors = [], []
    for rank, k in enumerate(np.argsort(np.abs(lam))):
        u = W[n:, k]
        u = u / np.sqrt(u @ ((2 * lam[k] * M + D) @ u))
        lk, uk, ok, _, _ = _core.refine_mode(system._core, OMEGA, g, lam[k], u, 8)
        if not ok:  # only the n_modes of smallest |lambda| are needed
            assert rank >= n_modes, f"the Ritz pair {lam[k]} did not refine"
            continue
        values.append(lk)
        vectors.append(uk)
    values, vectors = np.array(values), np.array(vectors).T
    whirl, number, order = (np.asarray(x) for x in _core.label_modes(values))
    order = order[:n_modes]
    return Modes(
        SPEED, g, values[order], vectors[:, order], whirl[order], number[order]
    )


def dense_sensitivities(system, modes):
    """The same bordered solves (eq. 2-23) with dense numpy: one (n+1)^2 solve with
    4 right-hand sides per mode."""
    M, D, K = system.matrices(SPEED, KP, KD)
    n = M.shape[0]
    out = np.empty((len(modes), 4), complex)
    for k, (lam, u) in enumerate(zip(modes.eigenvalues, modes.vectors.T)):
        b = (2 * lam * M + D) @ u
        B = np.empty((n + 1, n + 1), complex)
        B[:n, :n] = lam * lam * M + lam * D + K
        B[:n, n] = b
        B[n, :n] = b
        B[n, n] = u @ M @ u
        rhs = np.zeros((n + 1, 4), complex)
        for m, (which, dof, kappa) in enumerate(system.gain_derivatives()):
            factor = 1.0 if which == "K" else lam
            rhs[dof, m] = -factor * kappa * u[dof]
            if which == "D":
                rhs[n, m] = -0.5 * kappa * u[dof] ** 2
        out[k] = np.linalg.solve(B, rhs)[n]
    return out


SIZES = {21: 1, 210: 10, 2100: 100}
_cache: dict[int, tuple] = {}


def setup(elements: int):
    if elements not in _cache:
        system = refined_flywheel(SIZES[elements]).assemble()
        _cache[elements] = (system, lowest_modes(system))
    return _cache[elements]


@pytest.mark.parametrize("elements", [21, 210, 2100])
@pytest.mark.benchmark(group="sensitivities, 10 modes x 4 gains")
def test_ambopt_bordered_band_sensitivities(benchmark, elements):
    system, modes = setup(elements)
    sens = benchmark(EigenSensitivities.compute, system, modes)
    if elements <= 210:
        # at 210 elements both agree with finite differences to ~5e-6 (conditioning)
        ref = dense_sensitivities(system, modes)
        assert np.abs(sens.dlambda - ref).max() < 1e-5 * np.abs(ref).max()


@pytest.mark.parametrize("elements", [21, 210])
@pytest.mark.benchmark(group="sensitivities, 10 modes x 4 gains")
def test_numpy_dense_bordered_sensitivities(benchmark, elements):
    system, modes = setup(elements)
    ref = benchmark(dense_sensitivities, system, modes)
    sens = EigenSensitivities.compute(system, modes)
    assert np.abs(sens.dlambda - ref).max() < 1e-5 * np.abs(ref).max()


NEAR = (5100.0, (0.41, 0.40), (0.00105, 0.001))


@pytest.mark.parametrize("elements", [21, 210, 2100])
@pytest.mark.benchmark(group="10 eigenpairs at a nearby point")
def test_ambopt_continuation(benchmark, elements):
    system, modes = setup(elements)
    cont = benchmark(system.continue_modes, modes, *NEAR)
    if elements <= 210:
        full = system.modes(*NEAR).retained(n_modes=10)
        assert (
            np.abs(cont.eigenvalues - full.eigenvalues).max()
            < 1e-9 * np.abs(full.eigenvalues).max()
        )


@pytest.mark.parametrize("elements", [21, 210])
@pytest.mark.benchmark(group="10 eigenpairs at a nearby point")
def test_ambopt_full_solve(benchmark, elements):
    system, _ = setup(elements)
    benchmark.pedantic(system.modes, args=NEAR, rounds=3 if elements > 21 else 20)


@pytest.mark.parametrize("elements", [21, 210])
@pytest.mark.benchmark(group="10 eigenpairs at a nearby point")
def test_scipy_full_eig(benchmark, elements):
    system, _ = setup(elements)
    M, D, K = system.matrices(*NEAR)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])
    benchmark.pedantic(scipy.linalg.eig, args=(A,), rounds=3 if elements > 21 else 20)
