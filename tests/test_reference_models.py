"""Self-tests of the independent reference models in ``reference_models.py``."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parent))

import reference_models as rm

STEEL = {"E": 2.1e11, "rho": 7850.0}
G_STEEL = 8.1e10


def _uniform_elements(
    L: float, ro: float, ri: float, n_el: int, E: float, rho: float
) -> list[dict[str, float]]:
    h = L / n_el
    return [{"length": h, "ro": ro, "ri": ri, "E": E, "rho": rho}] * n_el


def _match_error(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative mismatch after an optimal one-to-one pairing."""
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    scale = np.maximum(np.abs(a[r]), 1.0)
    return float(np.max(cost[r, c] / scale))


def _whirl_modes(
    mats: dict[str, np.ndarray],
    spin: float,
    keep: np.ndarray,
    solver: str = "herm",
    n_pairs: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undamped whirl frequencies (>0) and their direction on DOF subset ``keep``.

    ``solver="herm"`` uses the Hermitian formulation (``K`` positive definite),
    ``solver="qz"`` the general first-order form.  Returns ascending frequencies,
    direction indicators and eigenvectors expanded to the full DOF vector
    (removed DOFs set to zero).  ``n_pairs`` limits the Hermitian solver to the
    lowest roots.
    """
    ix = np.ix_(keep, keep)
    M, G, K = mats["M"][ix], mats["G"][ix], mats["K"][ix]
    if solver == "herm":
        w, X = rm.gyroscopic_eigenpairs(M, G, K, spin, n_pairs)
        s = 1j * w
    else:
        s, X = rm.quadratic_eigenpairs(M, spin * G, K)
    sel = np.imag(s) > 0
    s, X = s[sel], X[:, sel]
    order = np.argsort(np.imag(s))
    s, X = s[order], X[:, order]
    full = np.zeros((mats["M"].shape[0], X.shape[1]), dtype=complex)
    full[keep, :] = X
    d = np.array([rm.whirl_direction(si, full[:, i]) for i, si in enumerate(s)])
    return np.imag(s), d, full


# ---------------------------------------------------------------------------
# Analytic beam solutions
# ---------------------------------------------------------------------------
def test_eb_free_free_tabulated_roots() -> None:
    ro, ri, L = 0.03, 0.01, 1.3
    A, Ib = rm.section_properties(ro, ri)
    w = rm.eb_free_free(STEEL["E"], STEEL["rho"], ro, ri, L, 5)
    bl = L * np.sqrt(w * np.sqrt(STEEL["rho"] * A / (STEEL["E"] * Ib)))
    np.testing.assert_allclose(bl[:3], [4.7300, 7.8532, 10.9956], atol=1e-4, rtol=0)
    # roots satisfy cos(x) cosh(x) = 1 (scaled: cos(x) - sech(x) = 0)
    np.testing.assert_allclose(np.cos(bl) - 1.0 / np.cosh(bl), 0.0, atol=1e-12)
    # higher roots approach (m + 1/2) pi
    assert abs(bl[4] - 5.5 * np.pi) < 1e-6


def test_rayleigh_free_free_below_eb_and_slender_limit() -> None:
    L = 1.0
    prev = np.inf
    for ro in (0.2, 0.05, 0.01, 0.001):
        wr = rm.rayleigh_free_free(STEEL["E"], STEEL["rho"], ro, 0.3 * ro, L, 4)
        we = rm.eb_free_free(STEEL["E"], STEEL["rho"], ro, 0.3 * ro, L, 4)
        assert np.all(wr < we)
        assert np.all(np.diff(wr) > 0)
        gap = float(np.max(1.0 - wr / we))
        assert gap < prev
        prev = gap
    assert prev < 1e-4
    # the rotary-inertia correction grows with mode number
    wr = rm.rayleigh_free_free(STEEL["E"], STEEL["rho"], 0.05, 0.0, L, 4)
    we = rm.eb_free_free(STEEL["E"], STEEL["rho"], 0.05, 0.0, L, 4)
    assert np.all(np.diff(wr / we) < 0)


def test_rayleigh_pinned_whirl_at_rest_and_split() -> None:
    E, rho = STEEL["E"], STEEL["rho"]
    ro, ri, L, n = 0.05, 0.02, 0.6, 4
    A, Ib = rm.section_properties(ro, ri)
    k = np.arange(1, n + 1) * np.pi / L
    w_rest = np.sqrt(E * Ib * k**4 / (rho * A + rho * Ib * k**2))
    wb, wf = rm.rayleigh_pinned_whirl(E, rho, ro, ri, L, 0.0, n)
    np.testing.assert_allclose(wb, w_rest, rtol=1e-13)
    np.testing.assert_allclose(wf, w_rest, rtol=1e-13)
    prev_b, prev_f = wb, wf
    for spin in (500.0, 2000.0, 10000.0):
        wb, wf = rm.rayleigh_pinned_whirl(E, rho, ro, ri, L, spin, n)
        assert np.all(wf > prev_f)
        assert np.all(wb < prev_b)
        assert np.all(wb > 0)
        # Vieta: omega_f * omega_b = E I k^4 / (rho A + rho I k^2)
        np.testing.assert_allclose(wf * wb, w_rest**2, rtol=1e-12)
        # both satisfy the characteristic equation with omega = +wf, -wb
        mass = rho * A + rho * Ib * k**2
        for om in (wf, -wb):
            res = mass * om**2 - 2 * rho * Ib * k**2 * spin * om - E * Ib * k**4
            np.testing.assert_allclose(res / (E * Ib * k**4), 0.0, atol=1e-12)
        prev_b, prev_f = wb, wf


def test_timoshenko_pinned_below_rayleigh_and_limit() -> None:
    E, rho = STEEL["E"], STEEL["rho"]
    ro, ri, L, n, kap = 0.05, 0.02, 0.6, 4, 0.7
    wr = rm.rayleigh_pinned_whirl(E, rho, ro, ri, L, 0.0, n)[0]
    wt = rm.timoshenko_pinned(E, G_STEEL, rho, ro, ri, L, kap, n)
    assert np.all(wt < wr)
    # shear matters more for higher modes
    assert np.all(np.diff(wt / wr) < 0)
    # the root satisfies the 2x2 Timoshenko determinant
    A, Ib = rm.section_properties(ro, ri)
    k = np.arange(1, n + 1) * np.pi / L
    kga = kap * G_STEEL * A
    det = (kga * k**2 - rho * A * wt**2) * (E * Ib * k**2 + kga - rho * Ib * wt**2) - (
        kga * k
    ) ** 2
    np.testing.assert_allclose(det / (kga * E * Ib * k**4), 0.0, atol=1e-9)
    # G -> inf tends to Rayleigh, monotonically
    prev = np.inf
    errs = []
    for g in (1e11, 1e13, 1e15, 1e17, 1e19):
        err = float(
            np.max(np.abs(rm.timoshenko_pinned(E, g, rho, ro, ri, L, kap, n) / wr - 1))
        )
        assert err < prev
        prev = err
        errs.append(err)
    assert prev < 1e-8
    # the shear correction is O(1/G)
    np.testing.assert_allclose(np.array(errs[2:-1]) / errs[3:], 100.0, rtol=1e-2)
    # a smaller shear coefficient (softer in shear) lowers the frequencies
    assert np.all(rm.timoshenko_pinned(E, G_STEEL, rho, ro, ri, L, 0.5, n) < wt)


# ---------------------------------------------------------------------------
# Finite-element building blocks
# ---------------------------------------------------------------------------
def test_element_matrices_match_closed_form() -> None:
    E, rho, ro, ri, h = STEEL["E"], STEEL["rho"], 0.04, 0.01, 0.25
    A, Ib = rm.section_properties(ro, ri)
    els = [{"length": h, "ro": ro, "ri": ri, "E": E, "rho": rho}]
    p = rm.planar_matrices(els, [], [], 2)
    Kc = (E * Ib / h**3) * np.array(
        [
            [12, 6 * h, -12, 6 * h],
            [6 * h, 4 * h * h, -6 * h, 2 * h * h],
            [-12, -6 * h, 12, -6 * h],
            [6 * h, 2 * h * h, -6 * h, 4 * h * h],
        ]
    )
    Mt = (rho * A * h / 420) * np.array(
        [
            [156, 22 * h, 54, -13 * h],
            [22 * h, 4 * h * h, 13 * h, -3 * h * h],
            [54, 13 * h, 156, -22 * h],
            [-13 * h, -3 * h * h, -22 * h, 4 * h * h],
        ]
    )
    Mr = (rho * Ib / (30 * h)) * np.array(
        [
            [36, 3 * h, -36, 3 * h],
            [3 * h, 4 * h * h, -3 * h, -h * h],
            [-36, -3 * h, 36, -3 * h],
            [3 * h, -h * h, -3 * h, 4 * h * h],
        ]
    )
    np.testing.assert_allclose(p["K"], Kc, rtol=1e-12, atol=1e-12 * Kc.max())
    np.testing.assert_allclose(p["M"], Mt + Mr, rtol=1e-12, atol=1e-12 * Mt.max())
    # the 4-DOF model's y-plane [y, theta_z] equals the planar model; the z-plane
    # [z, theta_y] equals it with the rotation sign flipped (theta_y = -dz/dx)
    r = rm.real_rotor_matrices(els, [], [], 2)
    iy = [0, 3, 4, 7]
    iz = [1, 2, 5, 6]
    t = np.diag([1.0, -1.0, 1.0, -1.0])
    for key in ("K", "M"):
        np.testing.assert_allclose(r[key][np.ix_(iy, iy)], p[key], rtol=1e-13)
        np.testing.assert_allclose(r[key][np.ix_(iz, iz)], t @ p[key] @ t, rtol=1e-13)
        assert np.all(r[key][np.ix_(iy, iz)] == 0.0)
    # gyroscopic = shaft slice limit of the disk block [[0, Ip], [-Ip, 0]]
    Gc = 2.0 * Mr  # same integral as the rotary inertia, with 2 rho I
    np.testing.assert_allclose(r["G"][np.ix_(iz, iy)], -t @ Gc, rtol=1e-12)
    np.testing.assert_allclose(r["G"][np.ix_(iy, iz)], Gc @ t, rtol=1e-12)


def test_matrix_symmetries() -> None:
    els = _uniform_elements(1.0, 0.04, 0.01, 6, **STEEL)
    disks = [{"node": 3, "m": 12.0, "Ip": 0.4, "Id": 0.22}]
    bearings = [{"node": 0, "k": 1e7, "c": 300.0}, {"node": 6, "k": 2e7, "c": 100.0}]
    r = rm.real_rotor_matrices(els, disks, bearings, 7)
    G = r["G"]
    assert np.linalg.norm(G) > 0
    np.testing.assert_allclose(G, -G.T, atol=1e-15 * np.abs(G).max())
    for key in ("M", "C", "K"):
        np.testing.assert_allclose(r[key], r[key].T, rtol=1e-14)
    assert np.all(np.linalg.eigvalsh(r["M"]) > 0)
    assert np.min(np.linalg.eigvalsh(r["K"])) > -1e-6 * np.abs(r["K"]).max()
    # disk gyroscopic block on [theta_y, theta_z] of node 3
    i = 12
    shaft = rm.real_rotor_matrices(els, [], [], 7)["G"]
    np.testing.assert_allclose(
        G[i + 2 : i + 4, i + 2 : i + 4] - shaft[i + 2 : i + 4, i + 2 : i + 4],
        [[0.0, 0.4], [-0.4, 0.0]],
        atol=1e-14,
    )
    e = rm.real_rotor_matrices(els, disks, bearings, 7, beam="euler")
    # euler: no shaft rotary inertia / gyroscopics, only the disk's
    np.testing.assert_allclose(e["G"], G - shaft, atol=1e-15)
    assert np.trace(e["M"]) < np.trace(r["M"])


def test_quadratic_eigenvalues_scalar_and_complex() -> None:
    s = rm.quadratic_eigenvalues(
        np.array([[2.0]]), np.array([[3.0]]), np.array([[50.0]])
    )
    assert _match_error(s, np.roots([2.0, 3.0, 50.0])) < 1e-13
    rng = np.random.default_rng(1)
    n = 4
    M = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    C = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    K = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    s, X = rm.quadratic_eigenpairs(M, C, K)
    assert s.shape == (2 * n,)
    for i in range(2 * n):
        res = (s[i] ** 2 * M + s[i] * C + K) @ X[:, i]
        assert np.linalg.norm(res) < 1e-10 * np.linalg.norm(X[:, i]) * (
            1 + abs(s[i]) ** 2
        )


# ---------------------------------------------------------------------------
# FE convergence to the analytic references
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(("ro", "ri", "L"), [(0.02, 0.0, 1.0), (0.1, 0.06, 0.8)])
def test_fe_free_free_converges_to_rayleigh(ro: float, ri: float, L: float) -> None:
    n_el = 80
    els = _uniform_elements(L, ro, ri, n_el, **STEEL)
    for beam, ref in (
        ("rayleigh", rm.rayleigh_free_free(STEEL["E"], STEEL["rho"], ro, ri, L, 3)),
        ("euler", rm.eb_free_free(STEEL["E"], STEEL["rho"], ro, ri, L, 3)),
    ):
        r = rm.real_rotor_matrices(els, [], [], n_el + 1, beam=beam)
        d = 1.0 / np.sqrt(np.diag(r["M"]))  # DOF balancing, same eigenvalues
        lam = scipy.linalg.eigh(
            d[:, None] * r["K"] * d,
            d[:, None] * r["M"] * d,
            eigvals_only=True,
            subset_by_index=[0, 9],
        )
        # four rigid-body modes (two translations, two tilts)
        assert np.all(np.abs(lam[:4]) < 1e-4 * lam[4])
        w = np.sqrt(lam[4:10])
        # each elastic mode appears twice (y and z planes)
        np.testing.assert_allclose(w[0::2], w[1::2], rtol=1e-7)
        np.testing.assert_allclose(w[0::2], ref, rtol=1e-6)


def test_fe_pinned_whirl_converges_to_rayleigh() -> None:
    E, rho = STEEL["E"], STEEL["rho"]
    ro, ri, L, n_el = 0.05, 0.02, 0.5, 60
    els = _uniform_elements(L, ro, ri, n_el, E, rho)
    mats = rm.real_rotor_matrices(els, [], [], n_el + 1)
    ndof = 4 * (n_el + 1)
    removed = [0, 1, ndof - 4, ndof - 3]  # translations at both ends
    keep = np.setdiff1d(np.arange(ndof), removed)
    w1 = rm.rayleigh_pinned_whirl(E, rho, ro, ri, L, 0.0, 1)[0][0]
    for spin in (0.0, 3.0 * w1):
        wb_ref, wf_ref = rm.rayleigh_pinned_whirl(E, rho, ro, ri, L, spin, 3)
        w, d, _ = _whirl_modes(mats, spin, keep, n_pairs=12)
        if spin == 0.0:
            # degenerate pairs: any combination is valid, compare as a multiset
            np.testing.assert_allclose(w[:6], np.repeat(wf_ref, 2), rtol=1e-6)
            continue
        # isotropic rotor: modes are circular, purely forward or backward
        np.testing.assert_allclose(np.abs(d), 1.0, atol=1e-8)
        np.testing.assert_allclose(w[d > 0][:3], wf_ref, rtol=1e-6)
        np.testing.assert_allclose(w[d < 0][:3], wb_ref, rtol=1e-6)
        assert np.all(wf_ref > rm.rayleigh_pinned_whirl(E, rho, ro, ri, L, 0, 3)[1])


def test_gyroscopic_solvers_agree() -> None:
    """Hermitian (skew) formulation vs general QZ on a coarse spinning rotor."""
    els = _uniform_elements(0.8, 0.04, 0.0, 8, **STEEL)
    disks = [{"node": 5, "m": 20.0, "Ip": 0.5, "Id": 0.27}]
    bearings = [{"node": 1, "k": 3e7, "c": 0.0}, {"node": 8, "k": 3e7, "c": 0.0}]
    mats = rm.real_rotor_matrices(els, disks, bearings, 9)
    keep = np.arange(36)
    for spin in (0.0, 800.0, 5000.0):
        wh, dh, _ = _whirl_modes(mats, spin, keep, "herm")
        wq, dq, _ = _whirl_modes(mats, spin, keep, "qz")
        np.testing.assert_allclose(wh, wq, rtol=1e-9)
        ws = _whirl_modes(mats, spin, keep, "herm", n_pairs=5)[0]
        np.testing.assert_allclose(ws, wh[:5], rtol=1e-11)
        if spin > 0:
            np.testing.assert_allclose(dh, dq, atol=1e-6)
            np.testing.assert_allclose(np.abs(dh), 1.0, atol=1e-6)


# ---------------------------------------------------------------------------
# Whirl-direction convention
# ---------------------------------------------------------------------------
def test_whirl_convention_overhung_disk() -> None:
    """Massless cantilever (clamped at node 0) with a disk at its free end.

    Independent check in complex coordinates ``r = y + j z`` and
    ``phi = theta_z - j theta_y`` (``= dr/dx``): with ``r, phi ~ exp(j w t)``
    the disk's effective diametral inertia is ``Id - Ip Omega / w``, so
    ``(k11 - m w^2) (k22 - Id w^2 + Ip Omega w) - k12^2 = 0`` with the
    cantilever stiffness ``k11 = 12 EI/L^3, k12 = -6 EI/L^2, k22 = 4 EI/L``.
    Positive roots are forward (``y -> z``), negative roots backward.
    """
    E, L, ro = STEEL["E"], 0.4, 0.015
    m, Ip, Id = 8.0, 0.12, 0.065
    els = [{"length": L, "ro": ro, "ri": 0.0, "E": E, "rho": 1e-9}]
    disks = [{"node": 1, "m": m, "Ip": Ip, "Id": Id}]
    mats = rm.real_rotor_matrices(els, disks, [], 2, beam="euler")
    keep = np.arange(4, 8)
    _, Ib = rm.section_properties(ro, 0.0)
    k11, k12, k22 = 12 * E * Ib / L**3, -6 * E * Ib / L**2, 4 * E * Ib / L
    prev_f = prev_b = None
    for spin in (0.0, 300.0, 1500.0, 6000.0):
        poly = np.polymul([-m, 0.0, k11], [-Id, Ip * spin, k22]) - np.array(
            [0, 0, 0, 0, k12**2]
        )
        roots = np.roots(poly).real
        fwd = np.sort(roots[roots > 0])
        bwd = np.sort(-roots[roots < 0])
        w, d, X = _whirl_modes(mats, spin, keep)
        assert w.size == 4
        if spin == 0.0:
            np.testing.assert_allclose(np.sort(w), np.sort(np.r_[fwd, bwd]), rtol=1e-6)
            continue
        np.testing.assert_allclose(np.abs(d), 1.0, atol=1e-8)
        np.testing.assert_allclose(np.sort(w[d > 0]), fwd, rtol=1e-6)
        np.testing.assert_allclose(np.sort(w[d < 0]), bwd, rtol=1e-6)
        # the highest branch is the forward (y -> z) conical mode: for s = +j w
        # its eigenvector has z = -j y and theta_y = +j theta_z at the disk
        top = int(np.argmax(w))
        assert d[top] > 0
        y, z, ty, tz = X[4:8, top]
        np.testing.assert_allclose(z / y, -1j, atol=1e-8)
        np.testing.assert_allclose(ty / tz, 1j, atol=1e-8)
        # forward branches rise with spin, backward branches fall
        if prev_f is not None:
            assert np.all(fwd > prev_f)
            assert np.all(bwd < prev_b)
        prev_f, prev_b = fwd, bwd
    # physical orbit: Re(x exp(j w t)) at the disk moves from +y towards +z
    t = np.array([0.0, 1e-3]) / w[top]
    orbit = np.real(np.outer(np.exp(1j * w[top] * t), X[4:6, top] / X[4, top]))
    assert orbit[0, 0] > 0
    assert abs(orbit[0, 1]) < 1e-8
    assert orbit[1, 1] > 0


def test_forward_whirl_rises_with_spin_disk_rotor() -> None:
    """Overhung disk on a bearing-supported shaft (with shaft mass, Rayleigh)."""
    els = _uniform_elements(0.6, 0.02, 0.0, 6, **STEEL)
    disks = [{"node": 6, "m": 10.0, "Ip": 0.2, "Id": 0.11}]
    bearings = [{"node": 0, "k": 5e7, "c": 0.0}, {"node": 4, "k": 5e7, "c": 0.0}]
    mats = rm.real_rotor_matrices(els, disks, bearings, 7)
    keep = np.arange(28)
    w0 = _whirl_modes(mats, 0.0, keep)[0]
    for spin in (1000.0, 3000.0):
        w, d, _ = _whirl_modes(mats, spin, keep)
        np.testing.assert_allclose(np.abs(d), 1.0, atol=1e-6)
        wf, wb = w[d > 0][:3], w[d < 0][:3]
        assert np.all(wf > w0[0:6:2])
        assert np.all(wb < w0[0:6:2])


# ---------------------------------------------------------------------------
# Planar model vs two-plane model
# ---------------------------------------------------------------------------
def test_planar_reproduces_real_model_at_rest() -> None:
    els = _uniform_elements(1.0, 0.03, 0.01, 10, **STEEL)
    els[3] = {**els[3], "ro": 0.045}
    disks = [
        {"node": 4, "m": 15.0, "Ip": 0.3, "Id": 0.16},
        {"node": 10, "m": 5.0, "Ip": 0.05, "Id": 0.03},
    ]
    bearings = [{"node": 1, "k": 2e7, "c": 800.0}, {"node": 8, "k": 3e7, "c": 1500.0}]
    for beam in ("rayleigh", "euler"):
        r = rm.real_rotor_matrices(els, disks, bearings, 11, beam=beam)
        p = rm.planar_matrices(els, disks, bearings, 11, beam=beam)
        sr = rm.quadratic_eigenvalues(r["M"], r["C"], r["K"])
        sp = rm.quadratic_eigenvalues(p["M"], p["C"], p["K"])
        assert np.all(np.isfinite(sr))
        assert np.all(np.real(sp) < 0)  # damped and supported: stable
        assert _match_error(sr, np.repeat(sp, 2)) < 1e-8
        # not trivially satisfied: spin breaks the double roots
        ss = rm.quadratic_eigenvalues(r["M"], r["C"] + 2000.0 * r["G"], r["K"])
        assert _match_error(ss, np.repeat(sp, 2)) > 1e-4
