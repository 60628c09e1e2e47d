"""Concurrency and memory: the core releases the GIL and holds no global state."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import ambopt
import numpy as np
import pytest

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


@pytest.mark.skipif(
    "libasan" in os.environ.get("LD_PRELOAD", ""),
    reason="AddressSanitizer keeps freed memory in quarantine",
)
def test_repeated_calls_do_not_grow_memory(flywheel_system):
    modes = flywheel_system.modes(5000.0).retained(n_modes=10)
    for _ in range(200):  # warm up allocators and caches
        flywheel_system.sensitivities(5000.0, n_modes=2)
    before = resident_mib()
    for _ in range(800):
        flywheel_system.continue_modes(modes, 5000.0)
        flywheel_system.matrices(5000.0)
    for _ in range(100):
        flywheel_system.modes(5000.0)
    assert resident_mib() - before < 30.0
    assert isinstance(modes, ambopt.Modes)
