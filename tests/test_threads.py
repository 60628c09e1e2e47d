"""Concurrency and memory: the core releases the GIL and holds no global state."""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import ambopt
import numpy as np
import pytest
from ambopt import _core
from ambopt.weights import Weights

SPEEDS = np.linspace(0.0, 20000.0, 16)


def test_threads_on_a_shared_model_match_serial_calls(flywheel_system):
    serial = [flywheel_system.modes(s) for s in SPEEDS]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(flywheel_system.modes, SPEEDS))
    for a, b in zip(serial, threaded):
        np.testing.assert_array_equal(a.eigenvalues, b.eigenvalues)
        np.testing.assert_array_equal(a.vectors, b.vectors)


def test_threads_on_separate_models_match_serial_calls(flywheel):
    systems = [flywheel.assemble() for _ in SPEEDS]

    def work(args):
        system, speed = args
        sens = system.sensitivities(speed, n_modes=10)
        return sens.dlambda

    serial = [work(a) for a in zip(systems, SPEEDS)]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(work, zip(systems, SPEEDS)))
    for a, b in zip(serial, threaded):
        np.testing.assert_array_equal(a, b)


def resident_mib() -> float:
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * 4096 / 2**20


def tiny_system() -> ambopt.RotorSystem:
    """One steel shaft element on two AMBs (4 DOF, 8 modes): cheap calls."""
    bearing = {"current_stiffness": 52.3, "position_stiffness": -1e5,
               "sensor_gain": 5000.0, "amplifier_gain": 2.0}  # fmt: skip
    return ambopt.RotorModel.from_dict(
        {
            "name": "tiny",
            "sections": [
                {
                    "length": 0.3,
                    "outer_radius": 0.02,
                    "elements": 1,
                    "youngs_modulus": 2.1e11,
                    "density": 7850.0,
                }
            ],
            "bearings": [{"node": 0, **bearing}, {"node": 1, **bearing}],
        }
    ).assemble()


def core_calls(system: ambopt.RotorSystem) -> list:
    """One call of each main entry point of the core, and three that raise from
    C++ (exception paths are where leaks hide)."""
    core = system._core
    g = np.array([0.4, 0.4, 1e-3, 1e-3])
    w = 5000.0 * math.pi / 30
    modes = _core.rotor_modes(core, w, g, True, -1)
    tracked = _core.correct_modes(core, w, g, modes.values, modes.vectors, True)
    values, vectors = modes.values, modes.vectors
    weights = Weights.paper()
    S1, S2, T = weights.S1, weights.S2, weights.T

    def raises(f, *args):
        def call():
            try:
                f(*args)
            except (ValueError, RuntimeError):
                return
            raise AssertionError(f"{f.__name__} did not raise")

        return call

    return [
        lambda: ambopt.RotorSystem(system.model),  # assembly
        lambda: (core.M(), core.D(w, g), core.K(g)),
        lambda: _core.rotor_modes(core, w, g, True, -1),
        lambda: _core.eigenpair_sensitivities(core, w, g, values, vectors, True),
        lambda: _core.continue_modes(core, w, g, values, vectors, 1.01 * w, g),
        lambda: _core.track_modes(core, tracked, w, 1.001 * g),
        lambda: _core.performance_index(core, tracked, S1, S2, T, True, True, True),
        lambda: _core.evaluate_batch(
            core,
            [tracked],
            np.array([w]),
            1.001 * g[None, :],
            [S1],
            [S2],
            [T],
            True,
            True,
            1,
        ),
        raises(_core.rotor_modes, core, w, np.ones(3)),  # ValueError
        raises(_core.lyapunov_diagonal, np.array([0.5 + 1j]), np.eye(1) + 0j),
        raises(_core.solve_quadratic, -np.eye(2), np.eye(2) + 0j, np.eye(2) + 0j),
    ]


@pytest.mark.skipif(
    "libasan" in os.environ.get("LD_PRELOAD", ""),
    reason="AddressSanitizer keeps freed memory in quarantine",
)
def test_repeated_calls_do_not_grow_memory():
    """10^5 calls cycling through the core's entry points (~5 s): the resident set
    must not grow by more than 16 MiB. A leak in every call of more than ~170
    bytes fails it; a leak in one of the 11 entry points only above ~1.8 kB per
    call (a loose bound, as the issue asks: RSS is noisy)."""
    calls = core_calls(tiny_system())
    for _ in range(300):  # warm up allocators and caches
        for call in calls:
            call()
    before = resident_mib()
    for i in range(100_000):
        calls[i % len(calls)]()
    assert resident_mib() - before < 16.0


def test_concurrent_lbfgsb_optimizations_restore_the_blas_threads(flywheel_system):
    """Regression (independent review): each L-BFGS-B run limits BLAS to one thread
    (process-wide); runs on several Python threads that entered and left
    interleaved left BLAS at one thread for good. The limit is now counted."""
    from ambopt.optimize import optimize
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):
        before = [lib["num_threads"] for lib in threadpool_info()]
        with ThreadPoolExecutor(max_workers=4) as pool:
            results = list(
                pool.map(
                    lambda s: optimize(flywheel_system, s, method="lbfgsb"),
                    [0.0, 5000.0, 10000.0, 15000.0, 20000.0, 2500.0],
                )
            )
        assert all(r.converged for r in results)
        assert [lib["num_threads"] for lib in threadpool_info()] == before
