"""Assembly + full complex eigen-solve, and a 101-speed Campbell diagram."""

from __future__ import annotations

import ambopt
import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linear_sum_assignment

SPEED = 5000.0
KP, KD = (0.4, 0.4), (0.001, 0.001)


def first_order_matrix(system, speed):
    M, D, K = system.matrices(speed, KP, KD)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    return np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])


def scipy_modes(system, speed):
    """The same step in plain scipy: first-order matrix, LAPACK eig with vectors."""
    return scipy.linalg.eig(first_order_matrix(system, speed))


def same_spectrum(a, b, tol=1e-8):
    cost = np.abs(a[:, None] - b[None, :]) / np.abs(b[None, :])
    r, c = linear_sum_assignment(cost)
    return cost[r, c].max() < tol


@pytest.fixture(scope="module")
def model():
    return ambopt.load_model("flywheel")


@pytest.mark.benchmark(group="full eigen-solve (flywheel, 88 modes)")
def test_ambopt_assembly_and_modes(benchmark, model):
    modes = benchmark(lambda: model.assemble().modes(SPEED, KP, KD))
    ref, _ = scipy_modes(model.assemble(), SPEED)
    assert same_spectrum(modes.eigenvalues, ref)


@pytest.mark.benchmark(group="full eigen-solve (flywheel, 88 modes)")
def test_scipy_eig_first_order(benchmark, model):
    system = model.assemble()
    values, _ = benchmark(scipy_modes, system, SPEED)
    assert same_spectrum(values, system.modes(SPEED, KP, KD).eigenvalues)


SPEEDS = np.linspace(0.0, 20000.0, 101)


@pytest.mark.benchmark(group="Campbell diagram (101 speeds)")
def test_ambopt_campbell(benchmark, model):
    system = model.assemble()
    diagram = benchmark(system.campbell, SPEEDS, KP, KD, 10)
    assert diagram.eigenvalues.shape == (101, 10)


@pytest.mark.benchmark(group="Campbell diagram (101 speeds)")
def test_scipy_campbell(benchmark, model):
    system = model.assemble()

    def sweep():
        return [scipy.linalg.eigvals(first_order_matrix(system, s)) for s in SPEEDS]

    values = benchmark(sweep)
    assert same_spectrum(values[-1], system.eigenvalues(SPEEDS[-1]).eigenvalues)


def split(factor):
    """The flywheel with every element split ``factor`` times."""
    return ambopt.load_model("flywheel").refined(factor)


# Linear in model size (issue 15): the same 101-speed diagram on the mesh x10; the
# per-speed cost should grow ~10x (band solves), where the dense loop grows ~1000x.
@pytest.mark.benchmark(group="Campbell diagram (101 speeds), mesh x1 and x10")
@pytest.mark.parametrize("factor", [1, 10])
def test_ambopt_campbell_mesh(benchmark, factor):
    system = split(factor).assemble()
    diagram = benchmark(system.campbell, SPEEDS, KP, KD, 10)
    assert diagram.eigenvalues.shape == (101, 10)


@pytest.mark.benchmark(group="Campbell diagram (2 speeds), mesh x10 (844 modes)")
def test_ambopt_campbell_x10_two_speeds(benchmark):
    system = split(10).assemble()
    diagram = benchmark(system.campbell, SPEEDS[::100], KP, KD, 10)
    assert diagram.eigenvalues.shape == (2, 10)


@pytest.mark.benchmark(group="Campbell diagram (2 speeds), mesh x10 (844 modes)")
def test_scipy_campbell_x10_two_speeds(benchmark):
    system = split(10).assemble()

    def sweep():
        return [
            scipy.linalg.eigvals(first_order_matrix(system, s)) for s in SPEEDS[::100]
        ]

    values = benchmark.pedantic(sweep, rounds=1, iterations=1)
    lowest = np.sort(np.abs(values[-1]))[:10]
    ours = system.campbell(SPEEDS[::100], KP, KD, 10).eigenvalues[-1]
    np.testing.assert_allclose(np.sort(np.abs(ours)), lowest, rtol=1e-6)


# The lowest modes of the flywheel split 1000 times (21000 elements, 42002 DOF),
# side by side with the same step in plain scipy: shift-invert ARPACK at 0 on the
# first-order form, one sparse LU in double. On this mesh a solve in double is off
# in the rigid modes' directions (Kc's entries ~EI / l^3 reach 1e19 against
# bearings of 1e5 N/m): scipy's values come out wrong (recorded, not asserted);
# ambopt's agree with the mesh split 8 times solved densely.
LOWEST = "lowest 10 modes, mesh x1000 (21000 elements, 42002 DOF)"


def band_matrix(band: np.ndarray):
    """The symmetric sparse matrix of a lower band storage b[i - j, j] = A(i, j)."""
    import scipy.sparse as sp

    n = band.shape[1]
    rows, cols, vals = [], [], []
    for d in range(band.shape[0]):
        j = np.arange(n - d)
        rows += [j + d] + ([j] if d else [])
        cols += [j] + ([j + d] if d else [])
        vals += [band[d, : n - d]] * (2 if d else 1)
    rc = (np.concatenate(rows), np.concatenate(cols))
    return sp.csc_matrix((np.concatenate(vals), rc), shape=(n, n))


def scipy_lowest_modes(system, speed, n_modes):
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    core, g, n = system._core, system.gains(KP, KD), system.n_dof
    M, C, G, K = (band_matrix(np.asarray(core.band(k))) for k in ("M", "Cc", "G", "Kc"))
    dofs = system.bearing_dofs
    kb = sp.csc_matrix((np.asarray(core.bearing_stiffness(g)), (dofs, dofs)), (n, n))
    cb = sp.csc_matrix((np.asarray(core.bearing_damping(g)), (dofs, dofs)), (n, n))
    D = C + cb - 1j * speed * np.pi / 30.0 * G
    eye = sp.identity(n, format="csc")
    A = sp.bmat([[None, eye], [-(K + kb), -D]], format="csc").astype(complex)
    B = sp.bmat([[eye, None], [None, M]], format="csc").astype(complex)
    lu = spla.splu(A)
    op = spla.LinearOperator(A.shape, matvec=lambda x: lu.solve(B @ x), dtype=complex)
    mu = spla.eigs(op, k=n_modes, which="LM", return_eigenvectors=False, tol=1e-12)
    return np.sort_complex(1.0 / mu)


@pytest.fixture(scope="module")
def mesh_x1000():
    reference = split(8).assemble().eigenvalues(SPEED, KP, KD).eigenvalues
    return split(1000).assemble(), reference


def worst_error(values, reference):
    return max(np.min(np.abs(reference - x)) / abs(x) for x in values)


@pytest.mark.benchmark(group=LOWEST)
def test_ambopt_lowest_modes_21000_elements(benchmark, mesh_x1000):
    system, reference = mesh_x1000
    modes = benchmark.pedantic(
        system.modes, (SPEED, KP, KD), {"n_modes": 10}, rounds=3, iterations=1
    )
    error = worst_error(modes.eigenvalues, reference)
    benchmark.extra_info["error_vs_x8_dense"] = float(error)
    assert error < 3e-8


@pytest.mark.benchmark(group=LOWEST)
def test_scipy_lowest_modes_21000_elements(benchmark, mesh_x1000):
    system, reference = mesh_x1000
    values = benchmark.pedantic(
        scipy_lowest_modes, (system, SPEED, 10), rounds=3, iterations=1
    )
    benchmark.extra_info["error_vs_x8_dense"] = float(worst_error(values, reference))
    assert len(values) == 10
