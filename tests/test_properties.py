"""Property-based tests over random but valid rotors (hypothesis).

Random shafts (1-3 sections of 2-6 elements), up to two disks, two bearings at
any two distinct nodes (adjacent, or at an end), net bearing stiffness
k_y + kappa kp from 1e3 N/m to 20 |k_y|, kd from 1e-6 to 5e-2 s (up to 26 kN s/m:
heavily overdamped modes), any speed in +-20000 rpm. For every one: no crash;
eigenpairs with a tiny residual and the normalization of eq. 2-13; B/F labels
matching the sign of Im lambda; no growing mode (the energy argument); the Krylov
path equal to the dense one; the sensitivities of eq. 2-23.

The references are independent of the library and exact to a stated accuracy:
- eigenvalues and eigenvectors to extended precision by Newton from the SVD's null
  vector of P(lambda) = lambda^2 M + lambda D + K, residuals in long double
  (``reference_models.exact_pair``); each computed eigenvalue must be within eps
  times its condition number (Tisseur 2000, ``reference_models.condition``);
- dlambda/dk by the analytic formula for complex symmetric M, D, K (the left
  eigenvector is u itself): dlambda/dk = -u^T (lambda dD/dk + dK/dk) u /
  u^T (2 lambda M + D) u, dK/dkp_b = dD/dkd_b = kappa_b e_b e_b^T (eq. 2-22),
  to eps cond / |lambda| relative, over the relative gap for nearly double
  eigenvalues;
- du through both rows of the bordered system (eq. 2-23) as backward errors, and
  by Richardson-extrapolated central differences of full solves where the
  eigenvalue is separated and the differences can resolve du.

The default run (12 examples, derandomized) is for CI; set
AMBOPT_HYPOTHESIS_EXAMPLES for a long one (1000 and 3000 pass, ~1 and ~3 min).

Found by long runs and fixed (regression tests in test_modal.py): a slow
overdamped eigenvalue taken for a rigid-body zero; the two slow overdamped modes
of a stiff symmetric shaft on identical soft bearings (translation and tilt, both
at ~ -k/c) returned as the same eigenvector twice; the energy certificate's band
Cholesky failing for a stiff shaft on soft bearings close together (tilt
stiffness k d^2 ~ 1e-12 of the shaft's; K is now scaled to a unit diagonal
first), after which modes() took the slow tilt pair for a free rotor's zero.
"""

from __future__ import annotations

import math
import os

import ambopt
import numpy as np
from ambopt import _core
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_models import condition, exact_pair, scaled_min_eigenvalue

EXAMPLES = int(os.environ.get("AMBOPT_HYPOTHESIS_EXAMPLES", "12"))
SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=True,  # the CI run is reproducible
)
RPM = math.pi / 30


@st.composite
def rotors(draw):
    sections = []
    for _ in range(draw(st.integers(1, 3))):
        outer = draw(st.floats(0.008, 0.05))
        sections.append(
            {
                "length": draw(st.floats(0.05, 0.6)),
                "outer_radius": outer,
                "inner_radius": draw(st.floats(0.0, 0.6)) * outer,
                "elements": draw(st.integers(2, 6)),
                "youngs_modulus": draw(st.floats(0.7e11, 3e11)),
                "density": draw(st.floats(2500.0, 9000.0)),
            }
        )
    n_nodes = sum(s["elements"] for s in sections) + 1
    # two bearings at any two distinct nodes, either one first
    b1 = draw(st.integers(0, n_nodes - 2))
    b2 = draw(st.integers(b1 + 1, n_nodes - 1))
    if draw(st.booleans()):
        b1, b2 = b2, b1
    disks = [
        {
            "node": draw(st.integers(0, n_nodes - 1)),
            "mass": draw(st.floats(0.1, 10.0)),
            "polar_inertia": p,
            "diametral_inertia": p * draw(st.floats(0.5, 1.0)),
        }
        for p in draw(st.lists(st.floats(1e-4, 3e-2), max_size=2))
    ]
    ky = draw(st.floats(-5e5, -2e4))
    bearings = [
        {
            "node": node,
            "current_stiffness": 52.3,
            "position_stiffness": ky,
            "sensor_gain": 5000.0,
            "amplifier_gain": 2.0,
        }
        for node in (b1, b2)
    ]
    model = ambopt.RotorModel.from_dict(
        {"name": "random", "sections": sections, "disks": disks, "bearings": bearings}
    )
    kappa = 52.3 * 5000.0 * 2.0
    # net stiffness k_y + kappa kp between 1e3 N/m and 20 |k_y|
    kp = [(-ky + draw(st.floats(1e3, 20 * -ky))) / kappa for _ in range(2)]
    kd = [10 ** draw(st.floats(-6.0, math.log10(5e-2))) for _ in range(2)]
    speed = draw(st.floats(-20000.0, 20000.0))
    return model, speed, kp, kd


@SETTINGS
@given(rotors())
def test_modes_of_random_rotors(case):
    model, speed, kp, kd = case
    system = model.assemble()
    # K > 0 and C >= 0 hold, but the certificate may be withheld when K is too
    # close to singular in double precision to tell (a stiff shaft on 1e3 N/m
    # bearings: scaled lambda_min ~1e-13); it must never be given wrongly, which
    # the eigenvalues check below (and test_modal.py against eigvalsh) covers
    certified = system.energy_stable(kp, kd)
    modes = system.modes(speed, kp, kd)
    lam, U = modes.eigenvalues, modes.vectors
    assert np.all(np.isfinite(lam)) and np.all(np.isfinite(U))
    # no growing mode: K > 0 and C >= 0 (the energy argument)
    assert lam.real.max() <= 1e-9 * np.abs(lam).max()
    if certified:  # never given wrongly: K > 0 by LAPACK too (scaled, eigvalsh)
        assert scaled_min_eigenvalue(system.matrices(speed, kp, kd)[2]) > 0
    M, D, _ = system.matrices(speed, kp, kd)
    g = system.gains(kp, kd)
    for k in range(0, len(lam), 7):
        u = U[:, k]
        res = _core.refine_mode(system._core, speed * RPM, g, lam[k], u)[4]
        assert res < 1e-10
        norm = u @ (2 * lam[k] * (M @ u) + D @ u)
        assert abs(norm - 1) < 1e-8
    # labels: B has Im < 0, F has Im > 0, R non-oscillating
    for lab, value in zip(modes.labels, lam):
        if lab.endswith("B"):
            assert value.imag < 0
        elif lab.endswith("F"):
            assert value.imag > 0
        else:
            assert abs(value.imag) <= 0.02 * abs(value.real) + 1e-12


@SETTINGS
@given(rotors())
def test_sensitivities_and_krylov_path_of_random_rotors(case):
    model, speed, kp, kd = case
    system = model.assemble()
    n_modes = 6
    every = system.modes(speed, kp, kd)
    moduli = np.sort(np.abs(every.eigenvalues))
    if moduli[n_modes] > (1 + 1e-4) * moduli[n_modes - 1]:  # a clear set
        few = system.modes(speed, kp, kd, n_modes=n_modes)
        # compared as sets: the Krylov path labels (and orders) the retained modes
        # among themselves, the dense one within all modes; a heavily damped mode
        # of lower frequency but larger |lambda| (not retained) shifts the dense
        # numbering (a long run found 2B/3F swapped so). Values agree, each to
        # eps times its condition number (slow modes of stiff shafts on soft
        # bearings: 3e-9 relative seen, well within it).
        dense = every.retained(n_modes=n_modes).eigenvalues
        M, D, K = system.matrices(speed, kp, kd)
        for lam, u in zip(few.eigenvalues, few.vectors.T):
            nearest = dense[np.argmin(np.abs(dense - lam))]
            assert abs(nearest - lam) <= 1e-12 * abs(lam) + 1e1 * 2.2e-16 * (
                condition(M, D, K, lam, u)
            )
    g = system.gains(kp, kd)
    sens = system.sensitivities(speed, kp, kd, n_modes=4)
    check_sensitivities(system, speed, g, sens, every.eigenvalues)


def central_difference(system, speed, g, m, h, lam, base):
    """(u(g + h e_m) - u(g - h e_m)) / 2h for the mode nearest lambda, by full
    solves (the sign rule of a full solve may flip: aligned with base)."""
    nb = system.n_bearings
    out = []
    for sign in (1, -1):
        x = g.copy()
        x[m] += sign * h
        modes = system.modes(speed, x[:nb], x[nb:])
        w = modes.vectors[:, int(np.argmin(np.abs(modes.eigenvalues - lam)))]
        out.append(w if np.abs(w - base).max() < np.abs(w + base).max() else -w)
    return (out[0] - out[1]) / (2 * h)


def check_sensitivities(system, speed, g, sens, spectrum):
    nb = system.n_bearings
    M, D, K = system.matrices(speed, g[:nb], g[nb:])
    derivatives = system.gain_derivatives()
    kappas = []
    for k, lam in enumerate(sens.modes.eigenvalues):
        P = lam**2 * M + lam * D + K
        dP = 2 * lam * M + D  # P'(lambda)
        _, sigma, vh = np.linalg.svd(P)
        assert sigma[-1] <= 1e-11 * sigma[0]  # lambda is an eigenvalue
        # how much the null vector moves under a perturbation of P
        kappas.append(sigma[0] / sigma[-2])
        exact, u = exact_pair(M, D, K, lam, vh[-1].conj())
        norm = complex(u @ ((2 * exact * M + D) @ u))  # 1 (refined so)
        # a backward-stable solve has |error| <~ eps cond (0.04 eps cond the
        # worst of 600 random rotors)
        cond = condition(M, D, K, lam, u.astype(complex))
        assert abs(complex(exact) - lam) <= 2.2e-16 * cond
        ref = np.array(
            [
                -(1.0 if which == "K" else exact) * kappa * u[dof] ** 2 / norm
                for which, dof, kappa in derivatives
            ]
        ).astype(complex)
        # dlambda to ~ eps cond / |lambda| relative (the worst of 600: 1.3 x that),
        # times 1 / gap for a nearly double eigenvalue, whose eigenvector (and so
        # dlambda, through u at the bearings) moves as 1 / gap (2.7e-8 seen at a
        # relative gap of 4.6e-5)
        others = spectrum[np.abs(spectrum - lam) > 0]
        gap = np.abs(others - lam).min() / abs(lam)
        tol = (1e-12 + 1e2 * 2.2e-16 * cond / abs(lam) / min(gap, 1.0)) * np.abs(
            ref
        ).max()
        assert np.abs(sens.dlambda[k] - ref).max() <= tol
        # du from both rows of the bordered system (eq. 2-23)
        v = sens.modes.vectors[:, k]
        for m, (which, dof, kappa) in enumerate(derivatives):
            du, dlam = sens.dvectors[:, k, m], sens.dlambda[k, m]
            e = np.zeros(len(v))
            e[dof] = kappa
            dPm_v = (1.0 if which == "K" else lam) * e * v  # (lambda dD + dK) v
            r = P @ du + dlam * (dP @ v) + dPm_v
            scale = (
                np.linalg.norm(P, 2) * np.linalg.norm(du)
                + abs(dlam) * np.linalg.norm(dP, 2) * np.linalg.norm(v)
                + kappa * abs(lam if which == "D" else 1.0) * np.linalg.norm(v)
            )
            # backward errors: the bordered solve accepts 1e-11 of its scaled
            # system (cpp/src/bordered.cpp); ~1e-17 and ~1e-14 seen
            assert np.linalg.norm(r) <= 1e-10 * scale
            # d/dk of u^T (2 lambda M + D) u = 1
            dD_v = e * v if which == "D" else 0 * v
            n1 = 2 * (v @ dP @ du) + v @ (2 * dlam * (M @ v) + dD_v)
            n_scale = 2 * np.abs(v) @ np.abs(dP) @ np.abs(du) + np.abs(v) @ (
                2 * abs(dlam) * np.abs(M) @ np.abs(v) + np.abs(dD_v)
            )
            assert abs(n1) <= 1e-8 * n_scale  # 1.3e-10 seen on a long run
    # central differences of du where lambda is well separated, with Richardson
    # extrapolation from the relative steps 1e-5 and 5e-6: the difference of the
    # two estimates bounds the truncation error of the extrapolated one (it is
    # O(h^4), theirs O(h^2)); the round-off is ~ eps kappa_u |u| / h
    for k, lam in enumerate(sens.modes.eigenvalues):
        others = spectrum[np.abs(spectrum - lam) > 1e-9 * abs(lam)]
        gap = np.abs(others - lam).min() / abs(lam)
        if gap < 1e-1:
            continue
        base = sens.modes.vectors[:, k]
        du_all = sens.dvectors[:, k, :]
        for m in range(len(g)):
            h = 1e-5 * g[m]
            round_off = 1e2 * 2.2e-16 * kappas[k] * np.abs(base).max() / h
            du = du_all[:, m]
            if round_off > 1e-2 * np.abs(du).max():
                continue  # differences cannot resolve du here (the rows above do)
            coarse, fine = (
                central_difference(system, speed, g, m, step, lam, base)
                for step in (h, h / 2)
            )
            extrapolated = (4 * fine - coarse) / 3
            truncation = np.abs(fine - coarse).max()
            assert (
                np.abs(du - extrapolated).max()
                <= 1e-6 * np.abs(du).max() + truncation + 2 * round_off
            )
