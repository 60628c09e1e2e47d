"""A nearly free rotor (issue 16): bearings whose net static stiffness k_y + kappa kp
(nearly) cancels, so that the rotor has eigenvalues near zero.

No solve on the assembled matrices resolves them (the rounded shaft stiffness has no
exact rigid-body null space: eps ||Kc|| ~ 1e-6 N/m on a rigid motion), and before
this a dense solve returned them as noise of either sign (+4.9e-5 1/s on ROSS's
AMB example: a stable rotor reported unstable). The references here:

- an analytic rigid-body model written from the geometry (mass, first and second
  moments of the shaft and disk, the bearings' net k and c at their positions):
  the slow modes of a stiff shaft on nearly cancelled bearings are its modes to
  O(k_net / k_shaft) ~ 1e-10;
- linearity: a slow mode's eigenvalue is proportional to the net stiffness;
- exact cancellation (k_y + kappa kp == 0.0 in floating point): exact zeros.
"""

from __future__ import annotations

import math
from pathlib import Path

import ambopt
import numpy as np
import pytest
from ambopt.controllers import Controller
from ambopt.interop import from_ross

RPM = math.pi / 30.0
E, RHO, L, R = 2.1e11, 7850.0, 1.0, 0.03
DISK = {"node": 5, "mass": 20.0, "polar_inertia": 0.4, "diametral_inertia": 0.2}
N_EL = 10
NODES = (1, 9)
# kappa = 50 * 1000 * 2 = 1e5 and k_y = -5e4: kp = 0.5 cancels k_y exactly
AMB = {
    "current_stiffness": 50.0,
    "position_stiffness": -5e4,
    "sensor_gain": 1000.0,
    "amplifier_gain": 2.0,
}
KAPPA = 1e5
KD = (1e-3, 2e-3)  # c = 100, 200 N s/m
DATA = Path(__file__).parent / "data" / "ross"


def model(controller: bool = False) -> ambopt.RotorModel:
    extra = {}
    if controller:  # a derivative filter makes it a controlled rotor (C(lambda))
        extra["controller"] = Controller(derivative_filter_hz=2000.0)
    return ambopt.RotorModel(
        sections=[
            ambopt.ShaftSection(
                length=L, outer_radius=R, elements=N_EL, youngs_modulus=E, density=RHO
            )
        ],
        disks=[ambopt.Disk(**DISK)],
        bearings=[ambopt.MagneticBearing(node=n, **AMB, **extra) for n in NODES],
        gains={"kp": [0.5, 0.5], "kd": list(KD)},
    )


def rigid_slow_modes(k_net, c, speed_rpm):
    """The two slow eigenvalues of the rigid rotor, coordinates (p(0), phi):
    p(x) = p(0) + x phi. Written from the geometry, not from ambopt's matrices."""
    area, inertia = math.pi * R**2, math.pi * R**4 / 4
    ms = RHO * area * L
    xd = DISK["node"] * L / N_EL
    md = DISK["mass"]
    m = ms + md
    s1 = ms * L / 2 + md * xd
    j = ms * L**2 / 3 + RHO * inertia * L + md * xd**2 + DISK["diametral_inertia"]
    ip = RHO * 2 * inertia * L + DISK["polar_inertia"]
    Mr = np.array([[m, s1], [s1, j]])
    Gr = np.array([[0.0, 0.0], [0.0, ip]])
    Kr = np.zeros((2, 2))
    Cr = np.zeros((2, 2))
    for node, k, cb in zip(NODES, k_net, c):
        v = np.array([1.0, node * L / N_EL])
        Kr += k * np.outer(v, v)
        Cr += cb * np.outer(v, v)
    D = Cr - 1j * speed_rpm * RPM * Gr
    A = np.block(
        [[np.zeros((2, 2)), np.eye(2)],
         [-np.linalg.solve(Mr, Kr), -np.linalg.solve(Mr, D)]]
    )  # fmt: skip
    lam = np.linalg.eigvals(A)
    return lam[np.argsort(np.abs(lam))][:2]


def smallest(values, count=2):
    values = np.asarray(values)
    return values[np.argsort(np.abs(values))][:count]


@pytest.mark.parametrize("controller", [False, True])
@pytest.mark.parametrize("speed", [0.0, 5000.0])
def test_genuine_slow_modes_match_the_rigid_rotor(controller, speed) -> None:
    """kp = 0.5 (1 + delta): net k = 5e4 delta, here 5e-4 and 1.5e-3 N/m (1e-8
    relative to k_y, far below the shaft's round-off on a rigid motion): the slow
    modes ~ -k/c ~ -5e-6 1/s, to 1e-7 of the rigid rotor's, both stable."""
    delta = (1e-8, 3e-8)
    kp = tuple(0.5 * (1 + d) for d in delta)
    system = model(controller).assemble()
    k_net = [AMB["position_stiffness"] + KAPPA * k for k in kp]
    ref = rigid_slow_modes(k_net, [KAPPA * d for d in KD], speed)
    modes = system.modes(speed, kp, KD)
    got = smallest(modes.eigenvalues)
    for r in ref:
        assert np.min(np.abs(got - r)) < 1e-7 * abs(r)
    assert np.all(got.real < 0) and modes.is_stable
    # eigenvalues() agrees; so do the lowest modes alone (shift-invert Arnoldi for
    # the PD rotor, the dense closed loop for the controlled one)
    values = smallest(system.eigenvalues(speed, kp, KD).eigenvalues)
    lowest = smallest(system.modes(speed, kp, KD, n_modes=4).eigenvalues)
    for r in ref:
        assert np.min(np.abs(values - r)) < 1e-7 * abs(r)
        assert np.min(np.abs(lowest - r)) < 1e-7 * abs(r)


def test_slow_mode_vectors_are_rigid_and_normalized() -> None:
    """u ~ a rigid motion (p linear in x to ~k_net / k_shaft) with
    u^T (2 lambda M + D) u = 1 (eq. 2-13) on the dense matrices."""
    kp = (0.5 * (1 + 1e-8), 0.5 * (1 + 3e-8))
    system = model().assemble()
    modes = system.modes(0.0, kp, KD)
    M, D, _ = system.matrices(0.0, kp, KD)
    x = np.linspace(0.0, L, N_EL + 1)
    for k in np.argsort(np.abs(modes.eigenvalues))[:2]:
        lam, u = modes.eigenvalues[k], modes.vectors[:, k]
        assert abs(u @ ((2 * lam * M + D) @ u) - 1) < 1e-10
        p, phi = u[0::2], u[1::2]
        fit = np.polyfit(x, p, 1)
        assert np.abs(np.polyval(fit, x) - p).max() < 1e-8 * np.abs(p).max()
        assert np.abs(phi - fit[0]).max() < 1e-8 * np.abs(p).max()


def test_slow_modes_scale_with_the_net_stiffness() -> None:
    """lambda_slow is proportional to k_net, up to the lambda^2 M term (relative
    |lambda| m / c ~ 5e-7 at the largest k_net here)."""
    system = model().assemble()
    lam = []
    for delta in (1e-9, 2e-9, 1e-8):
        kp = (0.5 * (1 + delta), 0.5 * (1 + 3 * delta))
        lam.append(np.sort(smallest(system.modes(0.0, kp, KD).eigenvalues).real))
    assert np.allclose(lam[1] / lam[0], 2.0, rtol=1e-6)
    assert np.allclose(lam[2] / lam[0], 10.0, rtol=2e-6)


@pytest.mark.parametrize("controller", [False, True])
def test_exact_cancellation_gives_exact_zeros(controller) -> None:
    """k_y + kappa kp == 0.0: the rotor is free in translation and tilt (held by
    damping only): two eigenvalues exactly 0, every other one stable; the modes
    are normalizable (the bearings damp them) and the rotor not asymptotically
    stable."""
    assert AMB["position_stiffness"] + KAPPA * 0.5 == 0.0
    system = model(controller).assemble()
    for speed in (0.0, 5000.0):
        values = np.asarray(system.eigenvalues(speed).eigenvalues)
        assert np.count_nonzero(values == 0.0) == 2
        assert np.all(values[values != 0.0].real < 0)
        modes = system.modes(speed)
        assert np.count_nonzero(modes.eigenvalues == 0.0) == 2
        assert not modes.is_stable


def test_ross_amb_example_is_not_unstable() -> None:
    """ROSS's AMB example cancels k_y to the last bit (net 9.1e-13 N/m: one ulp of
    4645 N/m, i.e. zero to working precision): exact zeros, no eigenvalue with a
    positive real part (a dense solve gave +4.9e-5 1/s). Resolved (kp 1e-9 larger:
    net 4.6e-6 N/m) its slow modes are genuine, stable and scale with the net
    stiffness."""
    rotor, _ = from_ross(DATA / "rotor_amb_example.toml")
    system = rotor.assemble()
    kp, kd = rotor.gains["kp"], rotor.gains["kd"]
    for speed in (0.0, 3000.0):
        values = np.asarray(system.eigenvalues(speed).eigenvalues)
        assert np.count_nonzero(values == 0.0) == 2
        assert np.all(values[values != 0.0].real < 0)
        slow = []
        for delta in (1e-9, 2e-9):
            modes = system.modes(speed, [k * (1 + delta) for k in kp], kd, n_modes=8)
            assert modes.is_stable
            slow.append(np.sort(smallest(modes.eigenvalues).real))
        assert np.all(slow[0] < 0)
        assert np.allclose(slow[1] / slow[0], 2.0, rtol=1e-5)


def test_campbell_continues_slow_modes_and_exact_zeros() -> None:
    """The Campbell diagram's continuation (Newton on T cannot resolve slow modes)
    takes them from the reduction: the rigid rotor's at every speed; and on ROSS's
    example two exact zeros kept apart as two modes (this raised "mode 1C at 0 rpm
    could not be refined")."""
    kp = (0.5 * (1 + 1e-8), 0.5 * (1 + 3e-8))
    speeds = [0.0, 1000.0, 2000.0, 4000.0]
    system = model().assemble()
    diagram = system.campbell(speeds, kp, KD, n_modes=4)
    k_net = [AMB["position_stiffness"] + KAPPA * k for k in kp]
    for row, speed in zip(diagram.eigenvalues, speeds):
        ref = rigid_slow_modes(k_net, [KAPPA * d for d in KD], speed)
        for r in ref:
            assert np.min(np.abs(row - r)) < 1e-7 * abs(r)
    rotor, _ = from_ross(DATA / "rotor_amb_example.toml")
    diagram = rotor.assemble().campbell([0.0, 1000.0, 2000.0], n_modes=6)
    for row in diagram.eigenvalues:
        assert np.count_nonzero(row == 0.0) == 2
        assert np.all(row[row != 0.0].real < 0)


@pytest.mark.parametrize("controller", [False, True])
def test_exact_zeros_continue_along_the_speed(controller) -> None:
    """Regression: the continuation predicted an exact zero from its bordered speed
    sensitivity, round-off of a multiple root of the singular T(0) = K (about
    1e-11j), and its guard then refused the corrected exact zero; the Campbell
    diagram recovered by fresh solves in one build and failed with a collision in
    another. Exact zeros continue as themselves, at every speed."""
    from ambopt import _core

    system = model(controller).assemble()
    g = system.gains()
    start = _core.rotor_modes(system._core, 0.0, g, True, 4)
    values = np.asarray(start.values)
    assert np.count_nonzero(values == 0.0) == 2
    tracked = _core.correct_modes(
        system._core, 0.0, g, values, np.asarray(start.vectors), True
    )
    for speed in (1000.0, 3000.0):
        tracked = _core.track_modes(system._core, tracked, speed * RPM, g)
        assert np.asarray(tracked.ok).all()
        got = np.asarray(tracked.values)
        assert np.count_nonzero(got == 0.0) == 2
        fresh = np.asarray(system.eigenvalues(speed).eigenvalues)
        for lam in got[got != 0.0]:
            assert np.min(np.abs(fresh - lam)) < 1e-9 * abs(lam)


@pytest.mark.parametrize("rel", [1e-10, 1e-8, -1e-7])
def test_exact_zeros_continued_to_new_gains_are_right_or_refused(rel) -> None:
    """From an exact cancellation to kp (1 + rel): the zeros become genuine slow
    modes (-k_net / c). A continued mode is either refused (the caller solves
    afresh) or one of the fresh solve's slow modes, each taken once (from an
    independent review: both zeros were put on one Newton value and marked ok)."""
    from ambopt import _core

    system = model().assemble()
    g = system.gains()
    start = _core.rotor_modes(system._core, 0.0, g, True, 4)
    tracked = _core.correct_modes(
        system._core, 0.0, g, np.asarray(start.values), np.asarray(start.vectors), True
    )
    assert np.count_nonzero(np.asarray(tracked.values) == 0.0) == 2
    g1 = g.copy()
    g1[:2] *= 1 + rel
    out = _core.track_modes(system._core, tracked, 0.0, g1)
    fresh = smallest(system.eigenvalues(0.0, g1[:2], g1[2:]).eigenvalues, 4)
    taken = []
    for lam, ok in zip(np.asarray(out.values), np.asarray(out.ok)):
        if not ok:
            continue
        j = int(np.argmin(np.abs(fresh - lam)))
        assert abs(fresh[j] - lam) <= 1e-6 * abs(fresh[j])
        taken.append(j)
    assert len(taken) == len(set(taken))


def test_beyond_the_dense_limit() -> None:
    """The mesh split 60 times (1202 DOF, no dense solve): K is singular to working
    precision, so shift-invert Arnoldi runs about a small positive shift and the
    rigid block's roots (the slow pair and the damped pair) come from the
    reduction: the slow modes as on the 10-element mesh (the rigid rotor is the
    same), exact zeros for the exact cancellation, and a Campbell diagram that
    continues them (the rigid rotor's at 4000 rpm)."""
    kp = (0.5 * (1 + 1e-8), 0.5 * (1 + 3e-8))
    k_net = [AMB["position_stiffness"] + KAPPA * k for k in kp]
    c = [KAPPA * d for d in KD]
    system = model().refined(60).assemble()
    assert system.n_dof > ambopt._core.MAX_DENSE_DOF
    coarse = model().assemble()
    modes = system.modes(0.0, kp, KD, n_modes=4)
    for r in rigid_slow_modes(k_net, c, 0.0):
        assert np.min(np.abs(modes.eigenvalues - r)) < 1e-7 * abs(r)
    damped = smallest(coarse.modes(0.0, kp, KD).eigenvalues, 4)[2:]  # -c/m pair
    for r in damped:
        assert np.min(np.abs(modes.eigenvalues - r)) < 1e-5 * abs(r)
    assert modes.is_stable
    free = system.modes(0.0, n_modes=4).eigenvalues
    assert np.count_nonzero(free == 0.0) == 2 and np.all(free[free != 0].real < 0)
    diagram = system.campbell([0.0, 2000.0, 4000.0], kp, KD, n_modes=4)
    for r in rigid_slow_modes(k_net, c, 4000.0):
        assert np.min(np.abs(diagram.eigenvalues[-1] - r)) < 1e-7 * abs(r)


def test_the_fallback_keeps_a_double_zero_on_two_eigenpairs():
    """take_nearest: two continued modes at an exact double zero hold both zeros
    of the fresh solve, so a failed mode takes the free eigenpair (before, both
    were put on the first zero and the failed mode took the second)."""
    from types import SimpleNamespace

    from ambopt.modal import take_nearest

    full = SimpleNamespace(
        eigenvalues=np.array([0.0, 0.0, -1.0 + 50.0j]), vectors=np.eye(3, dtype=complex)
    )
    values = np.array([0.0, 0.0, -1.1 + 49.0j])
    vectors = np.zeros((3, 3), complex)
    take_nearest(full, values, vectors, np.array([True, True, False]), values.copy())
    assert values[2] == -1.0 + 50.0j and vectors[2, 2] == 1.0
    # a failed mode predicted at 0 still takes the free eigenpair, not a held zero
    values = np.array([0.0, 0.0, 1e-9 + 0.0j])
    take_nearest(full, values, vectors, np.array([True, True, False]), values.copy())
    assert values[2] == -1.0 + 50.0j
