"""Gain schedules: a 20-speed schedule against one numpy/scipy optimization per
speed; throughput on 1 and 2 C++ threads; a 101-speed x 10-weight-set sweep.

The sweeps here run without the ISO 14839-3 columns (``margins=False``): the
numpy/scipy side optimizes only, so both do the same work; bench_margins.py times
the sensitivity peaks."""

from __future__ import annotations

import multiprocessing
import resource
import time
from concurrent.futures import ProcessPoolExecutor

import ambopt
import numpy as np
import pytest
from ambopt.sweep import sweep
from ambopt.weights import Weights
from bench_optimize import NumpyPaperMethod

SPEEDS = np.linspace(0.0, 20000.0, 20)


@pytest.fixture(scope="module")
def system():
    return ambopt.load_model("flywheel").assemble()


@pytest.fixture(scope="module")
def reference(system):
    return sweep(system, SPEEDS, threads=1, margins=False)


@pytest.mark.benchmark(group="20-speed gain schedule (paper's method, paper weights)")
def test_ambopt_schedule(benchmark, system, reference):
    schedule = benchmark(sweep, system, SPEEDS, margins=False)
    assert schedule.rows == reference.rows


@pytest.mark.benchmark(group="20-speed gain schedule (paper's method, paper weights)")
def test_numpy_scipy_schedule(benchmark, system, reference):
    def per_speed():
        return [NumpyPaperMethod(system, s).optimize() for s in SPEEDS]

    results = benchmark.pedantic(per_speed, rounds=1, iterations=1)
    for row, (gains, J, iterations) in zip(reference.rows, results):
        assert iterations == row["iterations"]
        # LAPACK's rigid-mode eigenvalues are good to ~1e-9 only
        assert pytest.approx(row["J"], rel=1e-8) == J
        np.testing.assert_allclose(
            gains, [row["kp1"], row["kp2"], row["kd1"], row["kd2"]], rtol=1e-6
        )


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.benchmark(
    group="throughput: 202 optimizations (101 speeds x 2 weight sets)"
)
def test_ambopt_threads(benchmark, system, threads):
    speeds = np.linspace(0.0, 20000.0, 101)
    schedule = benchmark.pedantic(
        sweep, (system, speeds, THROUGHPUT), {"threads": threads, "margins": False},
        rounds=3, iterations=1,
    )  # fmt: skip
    assert all(r["converged"] for r in schedule.rows)


def _half(task):
    """A worker process: one weight set's 101-speed sweep on one C++ thread."""
    t = task
    return len(sweep(_SYSTEM, np.linspace(0.0, 20000.0, 101), [THROUGHPUT[t]],
                     threads=1, margins=False).rows)  # fmt: skip


THROUGHPUT = [Weights.paper(), Weights.paper().scaled(t=3.0)]
_SYSTEM = None


def _load():
    global _SYSTEM
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    _SYSTEM = ambopt.load_model("flywheel").assemble()
    _half(0)  # warm up


@pytest.mark.benchmark(
    group="throughput: 202 optimizations (101 speeds x 2 weight sets)"
)
def test_ceiling_two_independent_processes(benchmark):
    """The same 202 optimizations as two independent processes, one weight set
    each: what this machine's two cores give with nothing shared, the ceiling of
    the 2-thread run."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(2, mp_context=ctx, initializer=_load) as pool:
        list(pool.map(_half, [0, 1]))  # both workers started and warm
        rows = benchmark.pedantic(
            lambda: sum(pool.map(_half, [0, 1])), rounds=3, iterations=1
        )
    assert rows == 202


def test_large_sweep_wall_time_and_memory(system):
    """101 speeds x 10 weight sets (T scaled 0.1 .. 10): wall time and peak RSS."""
    sets = [Weights.paper().scaled(t=f) for f in np.geomspace(0.1, 10.0, 10)]
    t0 = time.perf_counter()
    schedule = sweep(system, np.linspace(0.0, 20000.0, 101), sets, margins=False)
    wall = time.perf_counter() - t0
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\n101 x 10 sweep: {wall:.2f} s, peak RSS {peak_mib:.0f} MiB")
    assert len(schedule.rows) == 1010
    assert sum(r["converged"] for r in schedule.rows) >= 1000
