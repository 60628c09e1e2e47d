"""API 617 Level-I stability screening (:mod:`ambopt.level1`) against independent
dense references.

The references never use ambopt's continuation, labels or eigen-solvers: they take
the dense matrices (``RotorSystem.matrices`` for the complex-coordinate model,
``reference_models.real_rotor_matrices`` for a rotor in real coordinates,
``reference_controllers`` for a controlled loop), add the applied cross-coupling
themselves, solve the full spectrum with scipy (companion linearization), follow a
branch from Q = 0 by nearest matching in full spectra with their own step control,
refine by Newton with a long-double residual, and find Q0 by bracketing + brentq.

Conventions: complex coordinates p = y + j z; the cross-coupling k_yz = w_n Q gives
f_y = -k_yz z, f_z = +k_yz y, i.e. -j w_n Q on K[2n, 2n] (complex) or K[y, z] += Q,
K[z, y] -= Q (real). Log decrement -2 pi Re / |Im|. Forward: Im lambda > 0.
"""

from __future__ import annotations

import dataclasses
import json
import math

import ambopt
import numpy as np
import pytest
import reference_controllers as rc
import reference_models as rm
import scipy.linalg
from ambopt.cli import main
from ambopt.controllers import Controller
from scipy.optimize import brentq

RPM = 2 * math.pi / 60
SIX = ["1B", "1F", "2B", "2F", "3B", "3F"]


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Dense 88 x 88 eigen-solves are ~20x slower with several BLAS threads on a
    loaded machine."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        yield
        return
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def fly() -> ambopt.RotorSystem:
    return ambopt.load_model("flywheel").assemble()


def log_dec(lam):
    lam = np.asarray(lam)
    return -2 * np.pi * lam.real / np.abs(lam.imag)


# --- independent dense references ---------------------------------------------------


def _inverse_iteration(P: np.ndarray) -> np.ndarray:
    n = len(P)
    A = P + 1e-14 * np.linalg.norm(P) * np.eye(n)
    x = np.linalg.solve(A, np.ones(n, complex))
    return np.linalg.solve(A, x / np.linalg.norm(x))


class ComplexPencil:
    """lambda^2 M + lambda D + K0 - j Q sum_n w_n e_2n e_2n^T (complex coordinates)."""

    def __init__(self, mats, nodes, weights=None):
        M, D, K = (np.asarray(a, complex) for a in mats)
        self.M, self.D, self.K0 = M, D, K
        self.dK = np.zeros_like(K)
        for n, w in zip(nodes, np.ones(len(nodes)) if weights is None else weights):
            self.dK[2 * n, 2 * n] = -1j * w
        self.Minv = np.linalg.inv(M)

    def K(self, q):
        return self.K0 + q * self.dK

    def spectrum(self, q):
        n = len(self.M)
        A = np.block(
            [
                [np.zeros((n, n)), np.eye(n)],
                [-self.Minv @ self.K(q), -self.Minv @ self.D],
            ]
        )
        return scipy.linalg.eigvals(A)

    def refine(self, q, lam0):
        K = self.K(q)
        x = _inverse_iteration(lam0 * lam0 * self.M + lam0 * self.D + K)
        return complex(
            rm.refine_eigenvalues(self.M, self.D, K, np.array([lam0]), x[:, None], 8)[0]
        )


class RealPencil:
    """The real 4-DOF-per-node rotor, K[y, z] += w Q, K[z, y] -= w Q at each node.
    Its spectrum is the complex model's and its conjugate's; ``spectrum`` keeps the
    eigenvalues whose eigenvectors have z = -j y (and theta_y = j theta_z), i.e.
    the complex-coordinate model's."""

    def __init__(self, M, D, K, nodes, weights=None):
        self.M, self.D, self.K0 = M, D, K
        self.dK = np.zeros_like(K)
        for n, w in zip(nodes, np.ones(len(nodes)) if weights is None else weights):
            self.dK[4 * n, 4 * n + 1] += w
            self.dK[4 * n + 1, 4 * n] -= w
        self.Minv = np.linalg.inv(M)

    def K(self, q):
        return self.K0 + q * self.dK

    def spectrum(self, q):
        n = len(self.M)
        A = np.block(
            [
                [np.zeros((n, n)), np.eye(n)],
                [-self.Minv @ self.K(q), -self.Minv @ self.D],
            ]
        )
        lam, V = scipy.linalg.eig(A)
        y, z, ty, tz = (V[k:n:4] for k in range(4))
        mine = (
            np.linalg.norm(y - 1j * z, axis=0) ** 2
            + np.linalg.norm(tz + 1j * ty, axis=0) ** 2
        )
        other = (
            np.linalg.norm(y + 1j * z, axis=0) ** 2
            + np.linalg.norm(tz - 1j * ty, axis=0) ** 2
        )
        ratio = np.minimum(mine, other) / np.maximum(mine, other)
        assert ratio.max() < 1e-8, "real spectrum does not split by whirl"
        assert (mine < other).sum() == n
        return lam[mine < other]

    def refine(self, q, lam0):
        K = self.K(q)
        x = _inverse_iteration(lam0 * lam0 * self.M + lam0 * self.D + K)
        return complex(
            rm.refine_eigenvalues(self.M, self.D, K, np.array([lam0]), x[:, None], 8)[0]
        )


class ControlledPencil:
    """The complex closed loop of ``reference_controllers`` (rotor + controller
    states) with the cross-coupling added to the real rotor stiffness."""

    def __init__(self, model, omega, gains, nodes):
        self.model, self.omega, self.gains, self.nodes = model, omega, gains, nodes

    def mats(self, q):
        m = {k: np.array(v) for k, v in self.model.matrices.items()}
        for n in self.nodes:
            m["K"][4 * n, 4 * n + 1] += q
            m["K"][4 * n + 1, 4 * n] -= q
        return m

    def spectrum(self, q):
        return rc.complex_model_eigenvalues(
            self.mats(q), self.model.bearings, self.omega, self.gains
        )

    def refine(self, q, lam0):
        mats = self.mats(q)
        cl = rc.closed_loop_state_space(
            mats, self.model.bearings, self.omega, self.gains
        )
        Treal = rc.characteristic_function(
            mats, self.model.bearings, self.omega, self.gains
        )
        pairs = cl.pairs()[: cl.n_dof // 2]
        ar, br, sr = (np.array(v) for v in zip(*pairs))
        ar, br = ar.astype(int), br.astype(int)

        def T(s, dtype=complex):
            t = Treal(s, dtype)
            return t[np.ix_(ar, ar)] + 1j * sr[:, None] * t[np.ix_(br, ar)]

        # Newton (long-double residual) stagnates at ~1e-15 relative; 8 steps
        lam, ok = rc._newton_rational(T, lam0, _inverse_iteration(T(lam0)), 8)
        assert ok or lam != lam0  # not abandoned (it returns the start then)
        return complex(lam)


def my_labels(lam, n_modes=6, oscillating=0.02):
    """The n_modes smallest |lambda|, labelled by my rule: forward Im > 0, backward
    Im < 0 (|Im| > oscillating |Re|), each set numbered by |Im| over the whole
    spectrum."""
    lam = np.asarray(lam)
    keep = set(np.argsort(np.abs(lam))[:n_modes])
    osc = np.abs(lam.imag) > oscillating * np.abs(lam.real)
    out = {}
    for sign, tag in ((1, "F"), (-1, "B")):
        idx = np.nonzero(osc & (np.sign(lam.imag) == sign))[0]
        for k, i in enumerate(idx[np.argsort(np.abs(lam[idx].imag))]):
            if i in keep:
                out[f"{k + 1}{tag}"] = complex(lam[i])
    return out


def track(pencil, q_from, start, targets, ratio=0.25, move=0.3):
    """Continue the eigenvalues ``start`` (at ``q_from``) to each Q of ``targets``
    (monotone away from q_from) by nearest matching in full spectra. A step is
    accepted when every (linearly extrapolated) prediction's nearest eigenvalue is
    4x nearer than its second nearest, the matches are distinct, and every branch
    moves less than 0.3 of its distance to the nearest other eigenvalue at the
    step's start; otherwise the step is halved. Returns Newton-refined values,
    shape (len(targets), len(start))."""
    cur_q, cur, prev = float(q_from), np.array(start, complex), None
    spec = pencil.spectrum(cur_q)
    out, h = [], None
    for qt in targets:
        while cur_q != qt:
            want = qt - cur_q if h is None else math.copysign(h, qt - cur_q)
            step = want if abs(want) < abs(qt - cur_q) else qt - cur_q
            gap = np.sort(np.abs(spec[None, :] - cur[:, None]), axis=1)[:, 1]
            halved = False
            while True:
                qn = cur_q + step
                pred = (
                    cur
                    if prev is None
                    else cur + (cur - prev[1]) * (step / (cur_q - prev[0]))
                )
                lam = pencil.spectrum(qn)
                d = np.abs(lam[None, :] - pred[:, None])
                o = np.argsort(d, axis=1)
                r = np.arange(len(cur))
                i0 = o[:, 0]
                if (
                    np.all(d[r, i0] <= ratio * d[r, o[:, 1]])
                    and len(set(i0)) == len(i0)
                    and np.all(np.abs(lam[i0] - cur) <= move * gap)
                ):
                    break
                step /= 2
                halved = True
                assert abs(step) > 1e-9 * max(abs(qt), 1.0), "reference tracking failed"
            # the next step: at most twice this one, aimed at 0.7 of the allowed move
            # (a step cut short to land on a target keeps the step length)
            moved = np.abs(lam[i0] - cur)
            ok = moved > 0
            grow = np.min(0.7 * move * gap[ok] / moved[ok]) if ok.any() else 2.0
            if halved or abs(step) >= abs(want):
                h = abs(step) * min(2.0, max(grow, 0.25))
            prev = (cur_q, cur)
            cur_q, cur, spec = qn, lam[i0], lam
        out.append([pencil.refine(qt, v) for v in cur])
    return np.array(out)


def track_grid(pencil, start, qs):
    """``track`` from Q = 0 to every Q of qs (any sign, any order), rows in the
    order of sorted qs."""
    qs = np.sort(np.asarray(qs, float))
    neg, pos = qs[qs < 0][::-1], qs[qs >= 0]
    rows = []
    if len(neg):
        rows.append(track(pencil, 0.0, start, list(neg))[::-1])
    if len(pos):
        rows.append(track(pencil, 0.0, start, list(pos)))
    return np.concatenate(rows)


def dense_q0(pencil, start, grid):
    """First Q of ``grid`` (ascending, from 0) bracketing a sign change of Re lambda
    of the branch ``start``, refined by brentq on Newton-refined dense
    eigenvalues; None if Re lambda keeps its sign on the grid. Also returns the
    branch on the grid."""
    vals = track(pencil, 0.0, [start], list(grid))[:, 0]
    s = np.sign(vals.real)
    cells = np.nonzero(s[1:] != s[:-1])[0]
    if not len(cells):
        return None, vals
    i = cells[0]
    qa, qb, la, lb = grid[i], grid[i + 1], vals[i], vals[i + 1]

    def value(q):
        guess = la + (lb - la) * (q - qa) / (qb - qa)
        spec = pencil.spectrum(q)
        d = np.sort(np.abs(spec - guess))
        assert d[0] < 0.25 * d[1], "ambiguous branch inside the bracket"
        return pencil.refine(q, spec[np.argmin(np.abs(spec - guess))])

    q0 = brentq(lambda q: value(q).real, qa, qb, xtol=1e-12 * qb, rtol=1e-14)
    # the root is on the same branch: continue it from the bracket's start
    at = track(pencil, qa, [la], [q0])[0, 0]
    assert abs(at.real) < 1e-9 * abs(at)
    return q0, vals


def rel(a, b):
    return abs(a - b) / abs(b)


# --- 1. Q0 of the flywheel against the dense complex-coordinate reference ------------

Q0_CASES = [
    # speed [rpm], nodes, weights, kp, kd, grid end [N/m]
    pytest.param(5000.0, [14], None, None, None, 2e5, id="5000rpm-node14"),
    pytest.param(
        20000.0,
        [8],
        None,
        (0.35, 0.45),
        (0.0008, 0.0012),
        2e5,
        id="20000rpm-node8-gains",
    ),
    pytest.param(
        5000.0, [8, 14], [1.0, 0.5], None, None, 2e5, id="5000rpm-nodes8,14-weights"
    ),
    pytest.param(
        12000.0,
        [3, 19],
        [0.7, 1.3],
        (0.45, 0.4),
        (0.0012, 0.001),
        1.5e5,
        id="12000rpm-nodes3,19-weights-gains",
    ),
    pytest.param(0.0, [21], None, None, None, 1e5, id="0rpm-node21"),
]


@pytest.mark.parametrize(("speed", "nodes", "weights", "kp", "kd", "qmax"), Q0_CASES)
def test_q0_matches_dense_reference(fly, speed, nodes, weights, kp, kd, qmax):
    grid = np.linspace(0.0, qmax, 9)
    r = fly.level1(speed, nodes, grid, kp, kd, weights=weights)
    pencil = ComplexPencil(fly.matrices(speed, kp, kd), nodes, weights)
    mine = my_labels(pencil.spectrum(0.0))
    start = pencil.refine(0.0, mine["1F"])
    # my 1F is ambopt's 1F at Q = 0 (and so are the other retained labels)
    assert r.labels == SIX
    for k, lab in enumerate(r.labels):
        assert rel(r.eigenvalues[0, k], pencil.refine(0.0, mine[lab])) < 1e-10, lab
    q0, vals = dense_q0(pencil, start, grid)
    assert q0 is not None and 0 < q0 < qmax
    assert r.q0 is not None
    assert rel(r.q0, q0) < 1e-10
    # and the screened log decrement on the grid
    np.testing.assert_allclose(r.log_decrement, log_dec(vals), rtol=1e-9, atol=1e-12)


# --- 2. a rotor in real coordinates (reference_models) -------------------------------

SHAFT = dict(length=0.8, ro=0.025, elements=8, E=2.1e11, rho=7850.0)
DISK = dict(node=5, m=12.0, Ip=0.16, Id=0.085)
SUPPORTS = [dict(node=1, k=2.0e6, c=300.0), dict(node=7, k=3.0e6, c=200.0)]


@pytest.fixture(scope="module")
def simple_rotor() -> ambopt.RotorSystem:
    s = SHAFT
    return ambopt.RotorModel(
        sections=[
            ambopt.ShaftSection(
                length=s["length"],
                outer_radius=s["ro"],
                elements=s["elements"],
                youngs_modulus=s["E"],
                density=s["rho"],
            )
        ],
        disks=[ambopt.Disk(DISK["node"], DISK["m"], DISK["Ip"], DISK["Id"])],
        passive_bearings=[
            ambopt.PassiveBearing(b["node"], b["k"], b["c"]) for b in SUPPORTS
        ],
    ).assemble()


def real_pencil(speed_rpm, nodes, weights=None):
    s = SHAFT
    els = [
        dict(
            length=s["length"] / s["elements"],
            ro=s["ro"],
            ri=0.0,
            E=s["E"],
            rho=s["rho"],
        )
        for _ in range(s["elements"])
    ]
    R = rm.real_rotor_matrices(els, [DISK], SUPPORTS, s["elements"] + 1)
    return RealPencil(R["M"], R["C"] + speed_rpm * RPM * R["G"], R["K"], nodes, weights)


@pytest.mark.parametrize(("speed", "nodes"), [(6000.0, [5]), (9000.0, [3])])
def test_real_coordinate_rotor(simple_rotor, speed, nodes):
    grid = np.linspace(0.0, 2e5, 11)
    r = simple_rotor.level1(speed, nodes, grid)
    pencil = real_pencil(speed, nodes)
    mine = my_labels(pencil.spectrum(0.0))
    assert r.labels == SIX
    start = [pencil.refine(0.0, mine[lab]) for lab in r.labels]
    for k in range(6):
        assert rel(r.eigenvalues[0, k], start[k]) < 1e-10, r.labels[k]
    ref = track_grid(pencil, start, grid)
    np.testing.assert_allclose(r.log_decrements, log_dec(ref), rtol=1e-9, atol=1e-12)
    q0, _ = dense_q0(pencil, start[1], grid)
    assert q0 is not None and r.q0 is not None
    assert rel(r.q0, q0) < 1e-10


# --- 3. every retained branch on the grid, and identity through a close approach ---


def test_log_decrements_of_every_branch(fly):
    """Six branches at 12000 rpm, Q at two nodes with weights, negative and positive
    Q, other gains: each column against the dense branch continued from my label."""
    speed, nodes, w, kp, kd = 12000.0, [8, 14], [1.0, 0.5], (0.45, 0.4), (0.0012, 0.001)
    grid = np.array([2e5, -1e5, 0.0, 5e4, -4e4, 1.5e5, 1e5, 2e4])  # any order
    r = fly.level1(speed, nodes, grid, kp, kd, weights=w)
    np.testing.assert_array_equal(r.q, np.sort(grid))
    assert r.eigenvalues.shape == (len(grid), 6) and r.labels == SIX
    pencil = ComplexPencil(fly.matrices(speed, kp, kd), nodes, w)
    mine = my_labels(pencil.spectrum(0.0))
    ref = track_grid(pencil, [pencil.refine(0.0, mine[lab]) for lab in r.labels], grid)
    np.testing.assert_allclose(r.eigenvalues, ref, rtol=1e-10)
    np.testing.assert_allclose(r.log_decrements, log_dec(ref), rtol=1e-9, atol=1e-11)
    d = r.to_dict()
    assert set(d["modes"]) == set(SIX)
    for k, lab in enumerate(r.labels):
        np.testing.assert_allclose(d["modes"][lab], log_dec(ref[:, k]), rtol=1e-9)


def test_weights_scale_q(fly):
    """k_yz = w Q: weight 2.5 at Q is weight 1 at 2.5 Q (no reference needed), so
    Q0 scales by 1 / 2.5; and a second node with a tiny weight barely matters."""
    q = np.linspace(0.0, 1e5, 5)
    a = fly.level1(5000.0, [14], q, weights=[2.5])
    b = fly.level1(5000.0, [14], 2.5 * q)
    np.testing.assert_allclose(a.eigenvalues, b.eigenvalues, rtol=1e-11)
    assert a.q0 is not None and b.q0 is not None
    assert rel(a.q0, b.q0 / 2.5) < 1e-10
    c = fly.level1(5000.0, [14, 3], q, weights=[1.0, 1e-9])
    assert 0 < rel(c.q0, b.q0) < 1e-6
    assert c.weights.tolist() == [1.0, 1e-9] and c.nodes == (14, 3)


# At 5000 rpm with Q shared by nodes 1 and 2 (weights a, 1 - a) the 1F and 2F
# branches come within ~2 rad/s of each other (|lambda| ~ 130 rad/s) near Q = 38.5
# kN/m: an exceptional point lies between a = 0.25 and a = 0.2625. On one side the
# branch that is 1F at Q = 0 goes unstable, on the other the 2F one, so a swap of
# the two labels anywhere shows as an O(1) error. mode="1B" keeps the Q0 search
# away from the close approach (see test_q0_through_close_approach).
CLOSE = [
    pytest.param([0.25, 0.75], "1F", id="1F-goes-unstable"),
    pytest.param([0.2625, 0.7375], "2F", id="2F-goes-unstable"),
]


@pytest.mark.parametrize(("weights", "unstable"), CLOSE)
def test_branches_keep_identity_through_close_approach(fly, weights, unstable):
    grid = np.r_[0.0, np.linspace(3.7e4, 4.0e4, 7), 6e4, 1e5]
    pencil = ComplexPencil(fly.matrices(5000.0), [1, 2], weights)
    mine = my_labels(pencil.spectrum(0.0))
    pair = ["1F", "2F"]
    ref = track_grid(pencil, [pencil.refine(0.0, mine[lab]) for lab in pair], grid)
    assert np.abs(ref[:, 0] - ref[:, 1]).min() < 3.0  # the close approach is there
    stable = {"1F": "2F", "2F": "1F"}[unstable]
    assert log_dec(ref[-1, pair.index(unstable)]) < -1.0
    assert log_dec(ref[-1, pair.index(stable)]) > 2.0
    r = fly.level1(5000.0, [1, 2], grid, weights=weights, mode="1B")
    cols = [r.labels.index(lab) for lab in pair]
    np.testing.assert_allclose(r.eigenvalues[:, cols], ref, rtol=1e-10)
    assert r.log_decrements[-1, r.labels.index(unstable)] < -1.0
    assert r.log_decrements[-1, r.labels.index(stable)] > 2.0


def test_q0_through_close_approach(fly):
    w = [0.25, 0.75]
    # ambopt first: while the bug stands the test ends here (the reference costs ~1 s)
    r = fly.level1(5000.0, [1, 2], [0.0, 1e5], weights=w)
    pencil = ComplexPencil(fly.matrices(5000.0), [1, 2], w)
    mine = my_labels(pencil.spectrum(0.0))
    q0, _ = dense_q0(pencil, pencil.refine(0.0, mine["1F"]), np.linspace(0, 1e5, 6))
    assert q0 is not None  # 6.2824e4 N/m
    assert r.q0 is not None and rel(r.q0, q0) < 1e-10


# --- 4. first-order behaviour -------------------------------------------------------


def test_first_order_slope_and_direction(fly):
    """d lambda / d Q at Q = 0 of every branch: central difference of the result
    (Q = +-h) against the same difference of dense solves and against the
    first-order formula -y^H (dK/dQ) x / y^H P'(lambda) x of my own left and right
    null vectors; a positive Q lowers every forward log decrement and raises every
    backward one."""
    h = 100.0
    speed, nodes = 5000.0, [14]
    r = fly.level1(speed, nodes, [h, -h, 0.0])
    pencil = ComplexPencil(fly.matrices(speed), nodes)
    mine = my_labels(pencil.spectrum(0.0))
    lam0 = np.array([pencil.refine(0.0, mine[lab]) for lab in r.labels])
    plus = np.array([pencil.refine(h, v) for v in lam0])
    minus = np.array([pencil.refine(-h, v) for v in lam0])
    fd = (plus - minus) / (2 * h)
    slope = (r.eigenvalues[2] - r.eigenvalues[0]) / (2 * h)
    np.testing.assert_allclose(slope, fd, rtol=1e-7)
    analytic = []
    for lam in lam0:
        P = lam * lam * pencil.M + lam * pencil.D + pencil.K0
        x = _inverse_iteration(P)
        y = _inverse_iteration(P.conj().T)
        dP = 2 * lam * pencil.M + pencil.D
        analytic.append(-(y.conj() @ pencil.dK @ x) / (y.conj() @ dP @ x))
    analytic = np.array(analytic)
    np.testing.assert_allclose(slope, analytic, rtol=1e-4)
    forward = np.array([lab.endswith("F") for lab in r.labels])
    # the reference: Re lambda rises for forward, falls for backward modes
    assert np.all(analytic.real[forward] > 0) and np.all(analytic.real[~forward] < 0)
    ld = r.log_decrements  # rows -h, 0, h
    assert np.all(ld[2, forward] < ld[1, forward])
    assert np.all(ld[1, forward] < ld[0, forward])
    assert np.all(ld[2, ~forward] > ld[1, ~forward])
    assert np.all(ld[1, ~forward] > ld[0, ~forward])


# --- 5. Q0 not reached; Q0 at a node with little modal motion ------------------------

LOG_GRID = np.r_[0.0, np.geomspace(1e3, 1e9, 13)]


def test_q0_none_for_a_backward_mode(fly):
    """A positive Q stabilizes backward whirl: the dense 1B branch stays stable up
    to 1e9 N/m and Q0 is None."""
    mode = "1B"
    pencil = ComplexPencil(fly.matrices(5000.0), [14])
    mine = my_labels(pencil.spectrum(0.0))
    q0, vals = dense_q0(pencil, pencil.refine(0.0, mine[mode]), LOG_GRID)
    assert q0 is None and vals.real.max() < 0
    k = int(np.argmin(np.abs(LOG_GRID - 1e5)))
    r = fly.level1(5000.0, [14], LOG_GRID[[0, k]], mode=mode)
    assert r.mode == mode and r.q0 is None
    np.testing.assert_allclose(r.log_decrement, log_dec(vals[[0, k]]), rtol=1e-9)
    assert "not reached" in r.table()
    assert r.to_dict()["q0"] is None


# 3F at 5000 rpm has |u| = 0.12 (node 16) and 0.16 (node 3) of its largest
# amplitude (node 21, where Q0 = 2.7e5 N/m): Q0 ~ 2e7 N/m. At node 3 Re lambda(Q)
# touches zero twice (it peaks at +0.3 rad/s between roots at 1.80e7 and 2.26e7
# N/m): Q0 is the first.
@pytest.mark.parametrize("node", [16, 3])
def test_q0_where_the_mode_barely_moves(fly, node):
    speed = 5000.0
    m = fly.modes(speed, n_modes=6)
    u = np.abs(m.vectors[0::2, m.index("3F")])
    assert u[node] < 0.2 * u.max()
    pencil = ComplexPencil(fly.matrices(speed), [node])
    mine = my_labels(pencil.spectrum(0.0))
    # 2e6 N/m apart from 1.2e7: a point between node 3's two roots
    grid = np.r_[0.0, np.geomspace(1e3, 1e7, 9), np.linspace(1.2e7, 2.6e7, 8)]
    q0, _ = dense_q0(pencil, pencil.refine(0.0, mine["3F"]), grid)
    assert q0 is not None and q0 > 1e7
    r = fly.level1(speed, [node], [0.0], mode="3F")
    assert r.q0 is not None and rel(r.q0, q0) < 1e-9


@pytest.mark.parametrize(("mode", "node"), [("1F", 0), ("3F", 4)])
def test_q0_none_when_the_mode_is_never_destabilized(fly, mode, node):
    # ambopt first: while the bug stands the test ends here (the reference costs ~1 s)
    r = fly.level1(5000.0, [node], [0.0, 1e5], mode=mode)
    pencil = ComplexPencil(fly.matrices(5000.0), [node])
    mine = my_labels(pencil.spectrum(0.0))
    q0, vals = dense_q0(pencil, pencil.refine(0.0, mine[mode]), LOG_GRID)
    # stable up to 1e9 N/m (max Re lambda about -38 rad/s for 1F at node 0, -39
    # for 3F at node 4), rising first, then falling
    assert q0 is None and vals.real.max() < -30.0
    assert np.argmax(vals.real) not in (0, len(vals) - 1)
    assert r.q0 is None
    assert LOG_GRID[5] == pytest.approx(1e5)
    np.testing.assert_allclose(r.log_decrement, log_dec(vals[[0, 5]]), rtol=1e-9)


# --- 6. errors ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"nodes": [22]}, ["nodes", "22"]),
        ({"nodes": [-1]}, ["nodes", "-1"]),
        ({"nodes": [3, 14, 3]}, ["nodes", "distinct", "[3, 14, 3]"]),
        ({"nodes": []}, ["nodes"]),
        ({"nodes": [2.5]}, ["nodes", "2.5"]),
        ({"weights": [1.0, 2.0]}, ["weights", "1 entries"]),
        ({"weights": [-0.5]}, ["weights", "-0.5"]),
        ({"weights": [0.0]}, ["weights", "0.0"]),
        ({"weights": [math.nan]}, ["weights", "nan"]),
        ({"q": [0.0, math.nan]}, ["q", "nan"]),
        ({"q": [math.inf, 0.0]}, ["q", "inf"]),
        ({"q": [-2e14]}, ["q", "1e+14", "-200000000000000.0"]),
        ({"q": []}, ["q"]),
        ({"mode": "7F"}, ["mode", "'7F'", "1B, 1F, 2B, 2F, 3B, 3F"]),
        ({"mode": "1X"}, ["mode", "'1X'"]),
        ({"mode": "3F", "n_modes": 4}, ["mode", "'3F'", "n_modes"]),
        ({"n_modes": 0}, ["n_modes", "0"]),
    ],
)
def test_errors_name_the_parameter_and_value(fly, kwargs, words):
    args = {"speed_rpm": 5000.0, "nodes": [14], "q": [0.0, 1e5], **kwargs}
    with pytest.raises(ValueError, match=words[0]) as info:
        fly.level1(**args)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_non_numeric_q_is_named(fly):
    with pytest.raises(ValueError, match=r"^q "):
        fly.level1(5000.0, [14], ["abc"])


def cli(capsys, *args):
    code = main(["level1", "flywheel", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--q", "0:1e5"], ["--q", "START:STOP:COUNT", "'0:1e5'"]),
        (["--q", "a:b:c"], ["--q", "'a:b:c'"]),
        (["--q", "0:1e5:2.5"], ["--q", "'0:1e5:2.5'"]),
        (["--q", "0:1e5:0"], ["--q", "COUNT", "0"]),
        (["--q", "0:inf:3"], ["--q", "'0:inf:3'"]),
        (["--q", "0:0:3"], ["--q", "'0:0:3'"]),
        (["--q", "0:nan:3"], ["--q", "'0:nan:3'"]),
        (["--q", "0:1e15:3"], ["q", "1e+14", "1000000000000000.0"]),
        (["--q", "0:1e5:3", "--node", "30"], ["nodes", "30"]),
        (
            ["--q", "0:1e5:3", "--node", "4", "--node", "4"],
            ["nodes", "distinct", "[14, 4, 4]"],
        ),
        (["--q", "0:1e5:3", "--modes", "0"], ["--modes", "0"]),
        (["--q", "0:1e5:3", "--kp", "0.4"], ["kp", "2 entries"]),
    ],
)
def test_cli_errors(capsys, args, words):
    code, out, err = cli(capsys, "--speed", "5000", "--node", "14", *args)
    assert code == 2
    assert out == ""
    assert err.startswith("ambopt: error: ") and err.count("\n") == 1
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def test_cli_negative_q_start(capsys, fly):
    code, out, _ = cli(
        capsys, "--speed", "5000", "--node", "14", "--q", "-1e5:1e5:3", "--json"
    )
    assert code == 0
    data = json.loads(out)
    r = fly.level1(5000.0, [14], [-1e5, 0.0, 1e5])
    assert [row["q"] for row in data["rows"]] == [-1e5, 0.0, 1e5]
    np.testing.assert_allclose(
        [row["log_dec"] for row in data["rows"]], r.log_decrement, rtol=1e-12
    )


# --- 7. the command line ------------------------------------------------------------


def test_cli_json_matches_the_api(capsys, fly):
    code, out, err = cli(
        capsys, "--speed", "12000", "--node", "8", "--node", "14", "--q", "0:3e5:7",
        "--kp", "0.45", "0.4", "--kd", "0.0012", "0.001", "--modes", "8", "--json",
    )  # fmt: skip
    assert code == 0, err
    data = json.loads(out)
    r = fly.level1(
        12000.0,
        [8, 14],
        np.linspace(0, 3e5, 7),
        (0.45, 0.4),
        (0.0012, 0.001),
        n_modes=8,
    )
    rows = data["rows"]
    assert len(rows) == 7
    assert all(set(row) == {"q", "log_dec", "label"} for row in rows)
    assert all(row["label"] == "1F" for row in rows)
    np.testing.assert_allclose(
        [row["q"] for row in rows], np.linspace(0, 3e5, 7), rtol=1e-15
    )
    np.testing.assert_allclose(
        [row["log_dec"] for row in rows], r.log_decrement, rtol=1e-12
    )
    assert r.q0 is not None and data["q0"] == pytest.approx(r.q0, rel=1e-12)
    assert data["nodes"] == [8, 14]
    assert set(data["modes"]) == set(r.labels) and len(r.labels) == 8
    # the screened rows change sign around q0
    ld = np.array([row["log_dec"] for row in rows])
    qs = np.array([row["q"] for row in rows])
    assert np.all(ld[qs < data["q0"]] > 0) and np.all(ld[qs > data["q0"]] < 0)


def test_cli_table_and_plot(capsys, fly, tmp_path):
    png = tmp_path / "level1.png"
    code, out, err = cli(
        capsys, "--speed", "5000", "--node", "14", "--q", "0:2e5:5", "--plot", str(png)
    )
    assert code == 0, err
    r = fly.level1(5000.0, [14], np.linspace(0, 2e5, 5))
    assert f"{r.q0:.6g}" in out and "1F" in out and "3F" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- 8. a controlled model (dynamic AMB controllers) ---------------------------------

CONTROLLER = {"amplifier_hz": 2000.0, "derivative_filter_hz": 1500.0}


@pytest.mark.parametrize("ki", [None, [5.0, 5.0]], ids=["PD", "PID"])
def test_controlled_model_q0(fly, ki):
    """Also with integrators, whose modes (1C, 2C) are among the retained six."""
    model = ambopt.load_model("flywheel")
    ctl = Controller(**CONTROLLER)
    model = dataclasses.replace(
        model, bearings=[dataclasses.replace(b, controller=ctl) for b in model.bearings]
    )
    system = model.assemble()
    assert system.controlled
    speed, nodes = 5000.0, [14]
    grid = np.linspace(0.0, 1.5e5, 6)
    r = system.level1(speed, nodes, grid, ki=ki)
    if ki is not None:
        assert "1C" in r.labels
    ref_model = rc.load_reference_model("flywheel").with_controllers([CONTROLLER] * 2)
    gains = [0.4, 0.4, 0.001, 0.001, *(ki or [0.0, 0.0])]
    pencil = ControlledPencil(ref_model, speed * RPM, gains, nodes)
    # integrator modes (about -40 +- 3j rad/s) are no rotor modes: 1F is the lowest
    # forward mode with damping ratio < 0.9 (|Im| > 0.5 |Re|; 1F has ~0.4)
    mine = my_labels(pencil.spectrum(0.0), n_modes=12, oscillating=0.5)
    start = pencil.refine(0.0, mine["1F"])
    k = r.labels.index("1F")
    assert rel(r.eigenvalues[0, k], start) < 1e-10
    q0, vals = dense_q0(pencil, start, grid)
    assert q0 is not None and r.q0 is not None
    np.testing.assert_allclose(r.log_decrement, log_dec(vals), rtol=1e-9)
    assert rel(r.q0, q0) < 1e-9
    # the controller changes Q0 (the test would not see a controller ignored)
    assert rel(r.q0, fly.level1(speed, nodes, [0.0]).q0) > 1e-3


# --- fixes from the review ----------------------------------------------------------


def test_q_max_weights_and_mode_reach_the_api_and_the_cli(capsys, fly):
    """q_max was documented but not passed by RotorSystem.level1 (TypeError), and
    the CLI had no --mode, --weights, --q-max."""
    full = fly.level1(5000.0, [14], [0.0])
    assert full.q0 is not None
    short = fly.level1(5000.0, [14], [0.0], q_max=0.5 * full.q0)
    assert short.q0 is None and short.q_max == 0.5 * full.q0
    code, out, err = cli(capsys, "--speed", "5000", "--node", "14", "--q", "0:1e5:2",
                         "--q-max", str(0.5 * full.q0), "--json")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["q0"] is None
    weighted = fly.level1(5000.0, [14], [0.0], weights=[2.0], mode="2F")
    code, out, err = cli(capsys, "--speed", "5000", "--node", "14", "--q", "0:1e5:2",
                         "--weights", "2", "--mode", "2F", "--json")  # fmt: skip
    assert code == 0, err
    data = json.loads(out)
    assert data["rows"][0]["label"] == "2F" and data["weights"] == [2.0]
    assert data["q0"] == weighted.q0


def test_nodes_true_is_refused(fly):
    with pytest.raises(ValueError, match="nodes must be integers, got True"):
        fly.level1(5000.0, True, [0.0])


def test_non_oscillating_branches_have_an_infinite_log_decrement(fly):
    """A real (R) mode's Im lambda is round-off: its log decrement is +-inf, not
    2.9e15, and the table keeps its columns."""
    r = fly.level1(0.0, [10], [0.0, 1e5], kd=[0.005, 0.005], n_modes=8)
    lam = r.eigenvalues
    still = np.abs(lam.imag) <= 0.02 * np.abs(lam.real)
    assert still.any()
    assert np.all(np.isinf(r.log_decrements[still]))
    assert np.all(np.isfinite(r.log_decrements[~still]))
    widths = {len(line) for line in r.table().splitlines()[2:-1]}
    assert len(widths) == 1


def test_a_branch_the_continuation_loses_costs_only_its_column(fly, monkeypatch):
    """Regression (review): one branch the continuation cannot follow aborted the
    whole grid. With the corrector made to reject every step of 3B beyond Q = 4e4
    N/m, the other branches are those of the untouched run, 3B is NaN from there
    on with a warning naming it, and Q0 (of 1F) is unchanged."""
    from ambopt import level1 as l1

    qs = np.linspace(0.0, 1e5, 6)
    ref = fly.level1(5000.0, [10], qs)
    bad = ref.labels.index("3B")
    lam0 = fly.modes(5000.0, n_modes=6).eigenvalues
    lam_bad = lam0[bad]
    near = 0.3 * np.min(np.abs(np.delete(lam0, bad) - lam_bad))  # 3B alone here
    original = l1._Path._correct

    def failing(self, s, q, keep):
        hit = np.abs(s.values[keep] - lam_bad) < near
        if q > 4e4 and hit.any():
            return None
        return original(self, s, q, keep)

    monkeypatch.setattr(l1._Path, "_correct", failing)
    with pytest.warns(UserWarning, match="could not follow 3B past Q = "):
        got = fly.level1(5000.0, [10], qs)
    lam_ref, lam_got = ref.log_decrements, got.log_decrements
    others = [k for k in range(len(ref.labels)) if k != bad]
    assert np.allclose(lam_got[:, others], lam_ref[:, others], rtol=1e-9, atol=1e-12)
    assert np.all(np.isnan(lam_got[qs > 4e4, bad]))
    assert np.allclose(lam_got[qs <= 4e4, bad], lam_ref[qs <= 4e4, bad], rtol=1e-9)
    assert got.q0 == pytest.approx(ref.q0, rel=1e-12)
    assert json.loads(json.dumps(got.to_dict()))  # NaN -> null, valid JSON
