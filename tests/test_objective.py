"""The performance index J (eq. 3-1 to 3-5) and its gradient (eq. 3-7 to 3-9).

J is checked against quantities computed here without the core's formulas: the
time integral of the weighted impulse responses of the reduced modal model, the
paper's Q_f1 + Q_f2 + Q_f3 with a dense Lyapunov solve, and, with every mode
retained, the dense first-order state-space model of the FE equations. The gradient
is checked against central differences of J from exact re-solves.
"""

from __future__ import annotations

import copy as copy_module
import math
import pickle

import numpy as np
import pytest
import scipy.linalg as sla
from ambopt import UnstableSystemError
from ambopt.objective import PerformanceIndex
from ambopt.weights import Weights

RPM = math.pi / 30
START = np.array([0.4, 0.4, 0.001, 0.001])
CONVENTIONS = [
    ("kappa", "impulse"),
    ("kappa", "identity"),
    ("printed", "impulse"),
    ("printed", "identity"),
]


def exact_J(system, speed, g, control="kappa", z0="impulse", n_modes=10, weights=None):
    """J from a fresh full eigen-solve at g (no continuation)."""
    return PerformanceIndex(
        system, speed, weights, n_modes, control, z0, kp=g[:2], kd=g[2:]
    ).evaluate(g)


def kappas(system):
    return np.array([b.kappa for b in system.model.bearings])


@pytest.mark.parametrize("speed", [0.0, 5000.0, 15000.0])
@pytest.mark.parametrize(("control", "z0"), CONVENTIONS)
def test_gradient_matches_central_differences(flywheel_system, speed, control, z0):
    g = np.array([0.45, 0.5, 0.0012, 0.0016])
    ev = exact_J(flywheel_system, speed, g, control, z0)

    def central(m, h):
        e = np.zeros(4)
        e[m] = h * g[m]
        return (
            exact_J(flywheel_system, speed, g + e, control, z0).J
            - exact_J(flywheel_system, speed, g - e, control, z0).J
        ) / (2 * e[m])

    # Richardson extrapolation of central differences: O(h^4). J is strongly
    # curved (plain central differences with h = 1e-4 k are off by ~1e-6).
    fd = np.array([(4 * central(m, 1e-4) - central(m, 2e-4)) / 3 for m in range(4)])
    # Compared as logarithmic sensitivities k dJ/dk: some are 1e-6 of the others
    # (kp with the printed control), and J itself is exact to ~1e-13 only, which
    # bounds what a difference quotient can resolve.
    # Compared as logarithmic sensitivities k dJ/dk, each to 1e-6 relative or to
    # 1e-7 of the largest: with the printed control the kp entries are ~1e-6 of
    # the kd ones and carry an absolute error of ~1e-10 of the gradient's norm
    # (the conditioning of the bordered solves).
    scale = np.abs(ev.gradient * g).max()
    np.testing.assert_allclose(ev.gradient * g, fd * g, rtol=1e-6, atol=1e-7 * scale)


def impulse_integral(modes, system, weights, control, z0, bearings_kappa):
    """int_0^inf (p^* S1 p + p'^* S2 p' + u^* T u) dt for zeta(0) = B_R e_b summed
    over b (z0 impulse) or zeta(0) = e_k summed over k (z0 identity), by Simpson's
    rule on the modal solution zeta_k(t) = exp(lambda_k t) zeta_k(0)."""
    lam = modes.eigenvalues
    C = modes.vectors[system.bearing_dofs, :]  # nb x r
    c = bearings_kappa if control == "kappa" else np.ones(len(bearings_kappa))
    nb = len(c)
    kp, kd = modes.gains[:nb], modes.gains[nb:]
    t_end = 36.0 / np.min(-lam.real)  # exp(-36) ~ 2e-16
    dt = 0.05 / np.abs(lam).max()
    t = np.linspace(0.0, t_end, int(t_end / dt) | 1)
    starts = C.T if z0 == "impulse" else np.eye(len(lam))
    total = 0.0
    for z0_col in starts.T:
        zeta = np.exp(np.outer(lam, t)) * z0_col[:, None]  # r x time
        p = C @ zeta
        v = C @ (lam[:, None] * zeta)
        u = (c * kp)[:, None] * p + (c * kd)[:, None] * v
        f = (
            np.einsum("it,ij,jt->t", p.conj(), weights.S1, p)
            + np.einsum("it,ij,jt->t", v.conj(), weights.S2, v)
            + np.einsum("it,ij,jt->t", u.conj(), weights.T, u)
        ).real
        from scipy.integrate import simpson

        total += simpson(f, x=t)
    return total


@pytest.mark.parametrize(("control", "z0"), CONVENTIONS)
def test_J_equals_time_integral_of_weighted_impulse_responses(
    flywheel_system, control, z0
):
    weights = Weights.paper()
    ev = exact_J(flywheel_system, 5000.0, START, control, z0)
    ref = impulse_integral(
        ev.modes, flywheel_system, weights, control, z0, kappas(flywheel_system)
    )
    assert pytest.approx(ref, rel=1e-6) == ev.J


def test_J_equals_the_papers_Qf_with_its_typos_corrected(flywheel_system):
    """Q_f1 + Q_f2 + Q_f3 (eq. 3-3, with K_p for K_R and T K_p ending the second
    term of Q_f3) and a dense Lyapunov solve of eq. 3-5."""
    weights = Weights([2e3, 1e4], [10.0, 50.0], [[0.2e-4, 0.3e-5], [0.3e-5, 1e-4]])
    g = np.array([0.42, 0.47, 0.0011, 0.0017])
    ev = exact_J(flywheel_system, 5000.0, g, weights=weights)
    lam = ev.modes.eigenvalues
    A = np.diag(lam)
    C = ev.modes.vectors[flywheel_system.bearing_dofs, :]
    kap = kappas(flywheel_system)
    Kp, Kd = np.diag(kap * g[:2]), np.diag(kap * g[2:])
    S1, S2, T = weights.S1, weights.S2, weights.T
    H = lambda X: X.conj().T  # noqa: E731
    Q1 = H(C) @ (S1 + Kp.T @ T @ Kp) @ C
    Q2 = H(A) @ H(C) @ (S2 + Kd.T @ T @ Kd) @ C @ A
    Q3 = H(C) @ Kp.T @ T @ Kd @ C @ A + H(A) @ H(C) @ Kd.T @ T @ Kp @ C
    P = sla.solve_continuous_lyapunov(H(A), -(Q1 + Q2 + Q3))
    Z0 = C.T @ C.conj()
    assert pytest.approx(np.trace(P @ Z0).real, rel=1e-10) == ev.J


def test_J_with_every_mode_equals_the_dense_first_order_model(flywheel_system):
    """All 88 modes retained: the modal J must equal the cost of the FE model itself,
    x' = A x with x = [p; p'], A = [[0, I], [-M^-1 K, -M^-1 D]] and an impulse at
    each bearing (p'(0+) = M^-1 e_b), evaluated through numpy's eigendecomposition
    of A (a dense Lyapunov solve is useless here: ||A|| ~ 1e10 and the high modes
    are barely damped). No quadratic-eigenvector normalization is involved."""
    speed = 5000.0
    weights = Weights.paper()
    n = flywheel_system.n_dof
    ev = exact_J(flywheel_system, speed, START, n_modes=2 * n)
    M, D, K = flywheel_system.matrices(speed, START[:2], START[2:])
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])
    dofs = flywheel_system.bearing_dofs
    nb = len(dofs)
    E = np.zeros((n, nb))
    E[dofs, range(nb)] = 1.0
    X0 = np.vstack([np.zeros((n, nb)), Minv @ E])  # initial states, one per bearing
    Cp = np.hstack([E.T, np.zeros((nb, n))])  # p_b
    Cv = np.hstack([np.zeros((nb, n)), E.T])  # p_b'
    kap = kappas(flywheel_system)
    U = np.diag(kap * START[:2]) @ Cp + np.diag(kap * START[2:]) @ Cv
    Q = Cp.T @ weights.S1 @ Cp + Cv.T @ weights.S2 @ Cv + U.T @ weights.T @ U
    lam, V = np.linalg.eig(A)
    Z = np.linalg.solve(V, X0)  # modal initial conditions
    Qm = V.conj().T @ Q @ V
    Pm = -Qm / (lam.conj()[:, None] + lam[None, :])
    ref = np.trace(Z.conj().T @ Pm @ Z).real
    assert pytest.approx(ref, rel=1e-7) == ev.J


def test_continued_modes_give_the_exact_J_far_from_the_start(flywheel_system):
    f = PerformanceIndex(flywheel_system, 5000.0)
    path = np.linspace(START, [0.55, 0.62, 0.0018, 0.0019], 8)
    for g in path[1:]:
        ev = f.evaluate(g)
    assert f.n_full_solves == 1  # only the start
    exact = exact_J(flywheel_system, 5000.0, path[-1])
    assert pytest.approx(exact.J, rel=1e-11) == ev.J
    scale = np.abs(exact.gradient).max()
    np.testing.assert_allclose(
        ev.gradient, exact.gradient, rtol=1e-7, atol=1e-9 * scale
    )


def test_continuation_through_a_mode_interaction_falls_back_correctly(
    flywheel_system,
):
    """One jump across the 1B/2B interaction near kp1 = 0.365: whatever the
    continuation does, J must equal a fresh solve."""
    f = PerformanceIndex(flywheel_system, 5000.0)
    g = np.array([0.3, 0.4, 0.001, 0.001])
    ev = f.evaluate(g)
    assert pytest.approx(exact_J(flywheel_system, 5000.0, g).J, rel=1e-10) == ev.J


def test_unstable_gains_give_infinite_J_with_a_reason(flywheel_system):
    f = PerformanceIndex(flywheel_system, 5000.0)
    ev = f.evaluate([0.2, 0.4, 0.001, 0.001])  # kappa kp1 < -k_y: negative stiffness
    assert math.inf == ev.J and not ev.stable and ev.gradient is None
    assert "unstable" in ev.reason and "Re lambda" in ev.reason
    assert ev.max_real > 0
    with pytest.raises(UnstableSystemError, match="unstable"):
        f.jac([0.2, 0.4, 0.001, 0.001])
    # a stable point afterwards is still evaluated correctly
    assert f.fun(START) == pytest.approx(exact_J(flywheel_system, 5000.0, START).J)


def test_objective_works_with_scipy_minimize_directly(flywheel_system):
    from scipy.optimize import minimize

    f = PerformanceIndex(flywheel_system, 5000.0)
    res = minimize(
        f.fun_and_jac,
        START,
        jac=True,
        method="L-BFGS-B",
        bounds=[(0.3, 1.0), (0.3, 1.0), (2e-4, 5e-3), (2e-4, 5e-3)],
        options={"maxiter": 5},
    )
    assert res.fun < f.fun(START)
    res2 = minimize(f, START, jac=f.jac, method="BFGS", options={"maxiter": 1})
    assert res2.fun <= f.fun(START)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"S1": [1.0, -1.0], "S2": [1, 1], "T": [1, 1]}, "S1 must be positive semi"),
        ({"S1": [1, 1], "S2": [[1, 2], [2, 1]], "T": [1, 1]}, "S2 must be positive"),
        ({"S1": [1, 1], "S2": [1, 1], "T": [1, 0]}, "T must be positive definite"),
        ({"S1": [1, 1], "S2": [1, 1, 1], "T": [1, 1]}, "S2 must be 2 x 2"),
        ({"S1": [[1, 0]], "S2": [1], "T": [1]}, "S1 must be square"),
        ({"S1": [1, float("nan")], "S2": [1, 1], "T": [1, 1]}, "S1 must be finite"),
        ({"S1": [[1, 2], [0, 1]], "S2": [1, 1], "T": [1, 1]}, "S1 must be symmetric"),
        ({"S1": ["a", 1], "S2": [1, 1], "T": [1, 1]}, "S1 must be a list"),
    ],
)
def test_bad_weights(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Weights(**kwargs)


def test_weights_are_frozen_and_the_paper_default_is_shared():
    """Weights.paper() is one checked instance (the default of every descent): its
    matrices cannot be changed in place, nor a user's through a Weights."""
    w = Weights.paper()
    assert Weights.paper() is w
    np.testing.assert_array_equal(w.S1, np.diag([2e3, 1e4]))
    np.testing.assert_array_equal(w.T, np.diag([0.2e-4, 1e-4]))
    with pytest.raises(ValueError, match="read-only"):
        w.S1[0, 0] = 1.0
    with pytest.raises(ValueError, match="WRITEABLE"):  # (nor made writeable)
        w.S1.setflags(write=True)
    mine = np.diag([1.0, 2.0])
    v = Weights(mine, mine, mine)
    mine[0, 0] = 5.0  # (a copy was taken)
    assert v.S1[0, 0] == 1.0 and not v.T.flags.writeable
    assert Weights.paper().scaled(t=2.0).T[1, 1] == 2e-4
    for copy in (pickle.loads(pickle.dumps(w)), copy_module.deepcopy(v)):
        assert not copy.S1.flags.writeable and not copy.T.flags.writeable
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(w)).S2, w.S2)


def test_weights_files(tmp_path):
    p = tmp_path / "w.toml"
    p.write_text("S1 = [2e3, 1e4]\nS2 = [10, 50]\nT = [[2e-5, 0], [0, 1e-4]]\n")
    w = Weights.load(p)
    np.testing.assert_array_equal(w.T, Weights.paper().T)
    again = Weights.from_dict(w.to_dict())
    for name in ("S1", "S2", "T"):
        np.testing.assert_array_equal(getattr(again, name), getattr(w, name))
    (tmp_path / "bad.json").write_text('{"S1": [1, 1], "S2": [1, 1]}')
    with pytest.raises(ValueError, match="missing"):
        Weights.load(tmp_path / "bad.json")
    (tmp_path / "bad2.json").write_text(
        '{"S1": [1, 1], "S2": [1, 1], "T": [1, 1], "X": 1}'
    )
    with pytest.raises(ValueError, match="unknown"):
        Weights.load(tmp_path / "bad2.json")
    with pytest.raises(ValueError, match="does not exist"):
        Weights.load(tmp_path / "none.toml")
    with pytest.raises(ValueError, match=r"\.toml or \.json"):
        Weights.load(tmp_path / "w.txt")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"control": "both"}, "control must be one of"),
        ({"z0": "ones"}, "z0 must be one of"),
        ({"n_modes": 0}, "n_modes"),
        ({"n_modes": 1000}, "n_modes"),
        ({"weights": Weights([1.0], [1.0], [1.0])}, "model has 2 bearings"),
        ({"speed_rpm": float("nan")}, "speed_rpm must be finite"),
    ],
)
def test_bad_objective_arguments(flywheel_system, kwargs, match):
    args = {"speed_rpm": 5000.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        PerformanceIndex(flywheel_system, **args)


@pytest.mark.parametrize(
    "gains", [[0.4, 0.4, 0.001], [0.4, 0.4, 0.001, float("inf")], "abc", [[1, 2]]]
)
def test_bad_gain_vectors(flywheel_system, gains):
    f = PerformanceIndex(flywheel_system, 5000.0)
    with pytest.raises(ValueError, match=r"gains must be (a flat list of )?4"):
        f.evaluate(gains)


def test_evaluations_continue_from_the_nearest_stable_point(flywheel_system):
    """Regression: a line search that tried a far point first, then backtracked to
    the start, continued its modes from the far point and landed on other branches
    (J 20x too large near the start)."""
    f = PerformanceIndex(flywheel_system, 5000.0)
    far = np.array([1.5, 1.5, 0.004, 0.004])
    assert f.evaluate(far).stable
    near = START * (1 + 1e-6)
    assert f.fun(near) == pytest.approx(exact_J(flywheel_system, 5000.0, near).J)


def test_anchors_keep_the_start_and_the_most_recent_stable_points(flywheel_system):
    """Past MAX_ANCHORS stable points the oldest but the start is replaced: the
    kept set is the start and the newest MAX_ANCHORS - 1, each stored with its own
    gains (the search table and the modes stay paired), and the nearest one is
    chosen."""
    from ambopt.objective import MAX_ANCHORS

    f = PerformanceIndex(flywheel_system, 5000.0)
    points = [START * (1 + 0.002 * k) for k in range(1, MAX_ANCHORS + 7)]
    for g in points:
        assert f.evaluate(g).stable
    anchors = f._anchors
    assert len(anchors) == MAX_ANCHORS
    assert np.array_equal(np.asarray(anchors[0].gains), START)
    kept = {tuple(np.asarray(a.gains)) for a in anchors[1:]}
    assert kept == {tuple(g) for g in points[-(MAX_ANCHORS - 1) :]}
    for a, row in zip(anchors, f._anchor_gains):
        np.testing.assert_allclose(row * f._scale, np.asarray(a.gains), rtol=1e-15)
    for g in (START, points[-1], points[-MAX_ANCHORS + 1]):
        assert np.array_equal(np.asarray(f._anchor_for(g / f._scale).gains), g)


def test_a_full_model_instability_is_caught_even_if_retained_modes_look_stable(
    flywheel_system,
):
    """Negative bearing stiffness splits a rigid-body pair into real eigenvalues;
    continuation can follow the stable one. The energy certificate fails there and
    the full eigenvalues decide: J is inf."""
    f = PerformanceIndex(flywheel_system, 5000.0)
    ev = f.evaluate([-38.5, 10.2, 1.93, 1.36])
    assert not ev.stable and "full model is unstable" in ev.reason
    assert "k_y + kappa kp" in ev.reason


def test_start_modes_must_belong_to_the_speed_and_gains(flywheel_system):
    """start_modes (e.g. continued from a neighbouring speed) skip the start's
    eigen-solve; modes of another speed, other gains or another count are refused,
    and matching ones give the same J as the objective's own start."""
    own = PerformanceIndex(flywheel_system, 5000.0)
    start = own._start
    again = PerformanceIndex(flywheel_system, 5000.0, start_modes=start)
    x = [0.45, 0.5, 0.0012, 0.0016]
    assert again.fun(x) == pytest.approx(own.fun(x), rel=1e-12)
    for kwargs in ({"speed_rpm": 6000.0}, {"kp": [0.5, 0.4]}, {"n_modes": 8}):
        args = {"speed_rpm": 5000.0, **kwargs}
        with pytest.raises(ValueError, match="start_modes must hold"):
            PerformanceIndex(flywheel_system, start_modes=start, **args)
