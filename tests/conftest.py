"""Shared fixtures: the built-in flywheel and uniform shafts built through the API."""

from __future__ import annotations

import sys
from pathlib import Path

import ambopt
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parent))

START_KP = (0.4, 0.4)
START_KD = (0.001, 0.001)
SHARED_REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"


@pytest.fixture(scope="session")
def flywheel() -> ambopt.RotorModel:
    return ambopt.load_model("flywheel")


@pytest.fixture(scope="session")
def flywheel_system(flywheel: ambopt.RotorModel) -> ambopt.RotorSystem:
    return flywheel.assemble()


def uniform_shaft(
    length: float = 1.0,
    outer_radius: float = 0.05,
    inner_radius: float = 0.0,
    elements: int = 20,
    rotary_inertia: bool = True,
    shear: bool = False,
    youngs_modulus: float = 2.1e11,
    density: float = 7850.0,
    shear_modulus: float | None = 8.1e10,
) -> ambopt.RotorModel:
    """A free uniform shaft (no disks, no bearings)."""
    section = ambopt.ShaftSection(
        length=length,
        outer_radius=outer_radius,
        inner_radius=inner_radius,
        elements=elements,
        youngs_modulus=youngs_modulus,
        density=density,
        shear_modulus=shear_modulus,
    )
    return ambopt.RotorModel(
        sections=[section], rotary_inertia=rotary_inertia, shear=shear
    )


def match_error(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative mismatch of two eigenvalue sets after optimal pairing."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    cost = np.abs(a[:, None] - b[None, :]) / np.maximum(np.abs(b[None, :]), 1.0)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].max())
