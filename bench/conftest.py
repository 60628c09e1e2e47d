"""Benchmarks: ambopt's compiled core side by side with plain numpy/scipy.

Run with ``python -m pytest bench`` (they are not part of the test suite). BLAS is
pinned to one thread for the numpy/scipy side (threadpoolctl): multi-threaded
OpenBLAS on this 2-core machine made an 88x88 eig ~100x slower. Every benchmark also
asserts that both sides give the same answer.
"""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="session")
def single_threaded_blas():
    with threadpool_limits(limits=1):
        yield
