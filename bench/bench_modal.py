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
