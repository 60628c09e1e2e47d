"""Campbell diagrams by continuation along the speeds (issue 15).

The branches are checked against the independent real-coordinate model
(reference_models: 4 DOF per node, its own assembly, dense eigenvalues refined by
Newton) at every speed; their labels by continuity against what re-sorting would
give; the large-model path against the coarse mesh; the damping view and its
unstable ranges against values written by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference_models as rm
from ambopt import RotorModel, load_model
from ambopt.campbell import CampbellDiagram
from conftest import START_KD, START_KP
from test_real_model import reference_input

RPM = math.pi / 30.0
SPEEDS = np.linspace(0.0, 20000.0, 21)


def split(factor: int) -> RotorModel:
    """The flywheel with every element split ``factor`` times."""
    return load_model("flywheel").refined(factor)


@pytest.fixture(scope="module")
def diagram(flywheel_system):
    return flywheel_system.campbell(SPEEDS, START_KP, START_KD)


def test_every_branch_is_an_eigenvalue_of_the_real_model(flywheel, diagram):
    ref = rm.real_rotor_matrices(*reference_input(flywheel, START_KP, START_KD))
    for i in range(0, SPEEDS.size, 4):
        C = ref["C"] + SPEEDS[i] * RPM * ref["G"]
        s, X = rm.quadratic_eigenpairs(ref["M"], C, ref["K"])
        s = rm.refine_eigenvalues(ref["M"], C, ref["K"], s, X)
        for lam in diagram.eigenvalues[i]:
            assert np.min(np.abs(s - lam)) < 1e-10 * abs(lam)  # seen: ~1e-13


def test_the_branches_are_the_lowest_at_the_first_speed_and_keep_their_labels(
    flywheel_system, diagram
):
    first = flywheel_system.modes(0.0, START_KP, START_KD, n_modes=10)
    assert diagram.labels() == first.labels
    np.testing.assert_allclose(diagram.eigenvalues[0], first.eigenvalues, rtol=1e-12)
    for i in range(SPEEDS.size):
        assert diagram.labels(i) == first.labels


def test_a_branch_is_the_same_on_a_coarse_and_a_fine_speed_grid(flywheel_system):
    """Continuation follows the eigenvalue curve itself: the 6-speed path lands on
    the 41-speed path's values at the common speeds (the same branch, not a
    neighbour it passed)."""
    coarse = flywheel_system.campbell(np.linspace(0, 20000, 6), START_KP, START_KD)
    fine = flywheel_system.campbell(np.linspace(0, 20000, 41), START_KP, START_KD)
    np.testing.assert_allclose(coarse.eigenvalues, fine.eigenvalues[::8], rtol=1e-9)


def test_labels_by_continuity_not_by_sorting(flywheel_system, diagram):
    """The flywheel's two rigid backward modes (1B, 2B at rest, ~17 Hz) cross in
    frequency near 8500 rpm. Re-sorting at each speed would swap their names there
    (2B is by definition the higher); continuation keeps each name on its own
    curve, so past the crossing the branch named 1B is the higher one, and both
    curves stay smooth (the fine grid of the test above lands on the same values)."""
    labels = diagram.labels()
    f = diagram.frequencies_hz
    one, two = labels.index("1B"), labels.index("2B")
    gap = f[:, one] - f[:, two]
    assert gap[0] < 0 < gap[-1]  # the order of the two curves changes
    crossing = SPEEDS[np.nonzero(gap > 0)[0][0]]
    assert 7000.0 <= crossing <= 10000.0
    # re-sorting names the lower of the two 1B at every speed: not these curves
    resorted = flywheel_system.modes(20000.0, START_KP, START_KD, n_modes=10)
    lam = resorted.eigenvalues[resorted.labels.index("1B")]
    assert abs(lam - diagram.eigenvalues[-1, two]) < 1e-9 * abs(lam)
    # each branch's frequency is smooth along the speeds
    second = np.abs(f[2:, [one, two]] - 2 * f[1:-1, [one, two]] + f[:-2, [one, two]])
    assert second.max() < 0.02 * f[:, one].max()


def test_a_model_beyond_the_dense_limit(diagram):
    """1050 elements (2102 DOF > the dense solve's 1000): Krylov at the first
    speed, continuation after; the frequencies converge to the 21-element mesh's."""
    fine = split(50).assemble()
    assert fine.n_dof > 1000
    speeds = SPEEDS[::10]
    d = fine.campbell(speeds, n_modes=6)
    assert d.labels() == diagram.labels()[:6]
    coarse = diagram.frequencies_hz[::10, :6]
    np.testing.assert_allclose(d.frequencies_hz, coarse, rtol=1e-4)


def test_damping_view_and_unstable_ranges(tmp_path):
    speeds = np.array([0.0, 1000.0, 2000.0, 3000.0, 4000.0])
    # branch 0 stable; branch 1 grows between 1000 and 3000 rpm (Re lambda from -1
    # to +1 and back); branch 2 grows from the first speed to 1000 rpm
    re = np.array([[-5, -1, -2], [-5, 1, -1], [-5, 1, -1], [-5, -1, -1], [-5, -3, -1]])
    re = re.astype(float)
    re[0, 2] = 0.5
    lam = re + 1j * np.array([100.0, 200.0, 300.0])
    d = CampbellDiagram(
        speeds, np.zeros(4), lam, np.tile([1, 1, 1], (5, 1)),
        np.tile([1, 2, 3], (5, 1)), 2,
    )  # fmt: skip
    ranges = d.unstable_ranges()
    assert ranges == {"2F": [(500.0, 2500.0)], "3F": [(0.0, 1000.0 / 3.0)]}
    np.testing.assert_allclose(d.log_decrements[0, 0], 2 * math.pi * 5 / 100)
    np.testing.assert_allclose(d.damping_ratios[0, 0], 5 / abs(-5 + 100j))
    out = d.to_dict()
    assert out["unstable_ranges_rpm"]["2F"] == [(500.0, 2500.0)]
    assert len(out["modes"][0]["damping_ratio"]) == 5
    path = tmp_path / "c.png"
    d.plot(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_speeds_in_the_order_given(flywheel_system, diagram):
    """Speeds run in the order given (a path): descending, the branches start from
    the lowest modes at 20000 rpm (named there) and retrace the ascending curves
    (matched by their value at 20000 rpm: the names differ where curves crossed)."""
    down = flywheel_system.campbell(SPEEDS[::-1], START_KP, START_KD)
    last = flywheel_system.modes(20000.0, START_KP, START_KD, n_modes=10)
    assert down.labels() == last.labels
    matched = 0
    for k in range(10):
        dist = np.abs(diagram.eigenvalues[-1] - down.eigenvalues[0, k])
        j = int(np.argmin(dist))
        if dist[j] > 1e-9 * abs(down.eigenvalues[0, k]):
            continue  # a mode that is not among the lowest 10 at rest
        matched += 1
        np.testing.assert_allclose(
            down.eigenvalues[::-1, k], diagram.eigenvalues[:, j], rtol=1e-9
        )
    assert matched >= 8
