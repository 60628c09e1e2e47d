"""FE shaft against exact beam theory (independent reference in reference_models)."""

from __future__ import annotations

import ambopt
import numpy as np
import pytest
import reference_models as rm
from ambopt import _core
from conftest import uniform_shaft

E, RHO, G = 2.1e11, 7850.0, 8.1e10
L, RO, RI = 1.0, 0.05, 0.01


def flexible_frequencies(system: ambopt.RotorSystem, n: int) -> np.ndarray:
    """Lowest n nonzero |Im lambda| [rad/s] of a free rotor at rest."""
    lam = system.eigenvalues(0.0).eigenvalues
    w = np.sort(np.abs(lam[lam.imag > 1e-6 * np.abs(lam).max()].imag))
    return w[:n]


@pytest.mark.parametrize(
    ("rotary", "exact"), [(False, rm.eb_free_free), (True, rm.rayleigh_free_free)]
)
def test_free_free_converges_to_exact_beam(rotary: bool, exact) -> None:
    ref = exact(E, RHO, RO, RI, L, 3)
    errors = []
    for n_el in (10, 20, 40, 80):
        system = uniform_shaft(L, RO, RI, n_el, rotary_inertia=rotary).assemble()
        errors.append(np.abs(flexible_frequencies(system, 3) / ref - 1).max())
    # Hermite cubic elements converge as h^4 in frequency: each halving of the
    # element size must cut the error by well over 8x until round-off.
    assert all(e2 < e1 / 8 for e1, e2 in zip(errors[:-1], errors[1:]))
    assert errors[-1] < 5e-7


def test_rotary_inertia_lowers_free_free_frequencies() -> None:
    eb = flexible_frequencies(uniform_shaft(rotary_inertia=False).assemble(), 3)
    ray = flexible_frequencies(uniform_shaft(rotary_inertia=True).assemble(), 3)
    assert np.all(ray < eb)


def pinned_whirl(system: ambopt.RotorSystem, spin: float, n: int):
    """Backward and forward whirl [rad/s] with both end displacements pinned."""
    M, D, K = system.matrices(spin * 30 / np.pi)
    keep = np.setdiff1d(np.arange(system.n_dof), [0, system.n_dof - 2])
    sub = np.ix_(keep, keep)
    lam, _ = _core.solve_quadratic(M[sub], D[sub], K[sub], False)
    fw = np.sort(lam.imag[lam.imag > 0])[:n]
    bw = np.sort(-lam.imag[lam.imag < 0])[:n]
    return bw, fw


@pytest.mark.parametrize("spin_factor", [0.0, 0.5, 3.0])
def test_spinning_pinned_shaft_whirl_matches_exact_rayleigh(spin_factor) -> None:
    system = uniform_shaft(L, RO, RI, 80).assemble()
    w1 = rm.rayleigh_pinned_whirl(E, RHO, RO, RI, L, 0.0, 1)[0][0]
    spin = spin_factor * w1
    bw_ref, fw_ref = rm.rayleigh_pinned_whirl(E, RHO, RO, RI, L, spin, 3)
    bw, fw = pinned_whirl(system, spin, 3)
    np.testing.assert_allclose(fw, fw_ref, rtol=5e-7)
    np.testing.assert_allclose(bw, bw_ref, rtol=5e-7)
    if spin_factor > 0:
        assert np.all(fw > bw)


def test_timoshenko_correction_converges_to_exact_pinned_beam() -> None:
    ro, ri = 0.1, 0.04  # a thick tube: shear matters
    nu = E / (2 * G) - 1
    ks = _core.hollow_shear_coefficient(ro, ri, nu)
    ref = rm.timoshenko_pinned(E, G, RHO, ro, ri, L, ks, 3)
    errors = []
    for n_el in (20, 40, 80):
        system = uniform_shaft(L, ro, ri, n_el, shear=True, shear_modulus=G).assemble()
        errors.append(np.abs(pinned_whirl(system, 0.0, 3)[1] / ref - 1).max())
    # The rate is h^2, not h^4 as for the Rayleigh element: the element matrices are
    # the exact consistent ones of its Phi-dependent shape functions (next test), and
    # Phi ~ 1 / l_e^2 grows as the mesh is refined; the limit is the exact beam.
    assert all(e2 < e1 / 3.5 for e1, e2 in zip(errors[:-1], errors[1:]))
    assert errors[-1] < 5e-4
    rayleigh = rm.rayleigh_pinned_whirl(E, RHO, ro, ri, L, 0.0, 3)[1]
    assert np.all(ref < rayleigh * (1 - 1e-2))  # shear visibly softens this tube


def test_timoshenko_element_reduces_to_rayleigh_for_slender_elements() -> None:
    # Phi = 12 E I / (k_s G A L^2) ~ 3e-8 for this long thin element
    ray = _core.beam_matrices(10.0, 0.001, 0.0, E, RHO, G, True, False)
    tim = _core.beam_matrices(10.0, 0.001, 0.0, E, RHO, G, True, True)
    for a, b in zip(ray, tim):
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-9 * np.abs(a).max())


def test_element_matrices_match_closed_form() -> None:
    le = 0.2
    mass, gyro, stiff = _core.beam_matrices(le, RO, 0.0, E, RHO, G, False, False)
    area, inertia = rm.section_properties(RO, 0.0)
    k_ref = (
        E
        * inertia
        / le**3
        * np.array(
            [
                [12, 6 * le, -12, 6 * le],
                [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                [-12, -6 * le, 12, -6 * le],
                [6 * le, 2 * le**2, -6 * le, 4 * le**2],
            ]
        )
    )
    np.testing.assert_allclose(stiff, k_ref, rtol=1e-13)
    assert np.isclose(
        mass[0, 0] + mass[0, 2] + mass[2, 0] + mass[2, 2], RHO * area * le
    )  # translational mass sums to the element's
    assert not gyro.any()


def test_timoshenko_mass_is_consistent_with_its_shape_functions():
    # Interdependent interpolation (Friedman & Kosmatka 1993), xi = x / L: deflection
    # N (cubic) and section rotation Nr (quadratic), both depending on Phi. The
    # consistent masses are rho A L int N^T N and rho I L int Nr^T Nr.
    from numpy.polynomial import polynomial as poly

    le, ro, ri = 0.05, 0.1, 0.04
    area, inertia = rm.section_properties(ro, ri)
    ks = _core.hollow_shear_coefficient(ro, ri, E / (2 * G) - 1)
    phi = 12 * E * inertia / (ks * G * area * le**2)
    c = 1 / (1 + phi)
    N = [
        c * np.array([1 + phi, -phi, -3, 2]),
        c * le * np.array([0, 1 + phi / 2, -(2 + phi / 2), 1]),
        c * np.array([0, phi, 3, -2]),
        c * le * np.array([0, -phi / 2, -(1 - phi / 2), 1]),
    ]
    Nr = [
        6 * c / le * np.array([0, -1, 1]),
        c * np.array([1 + phi, -(4 + phi), 3]),
        -6 * c / le * np.array([0, -1, 1]),
        c * np.array([0, -(2 - phi), 3]),
    ]

    def gram(funcs, scale):
        out = np.empty((4, 4))
        for i, a in enumerate(funcs):
            for j, b in enumerate(funcs):
                q = poly.polyint(poly.polymul(a, b))
                out[i, j] = scale * (poly.polyval(1, q) - poly.polyval(0, q))
        return out

    translational = gram(N, RHO * area * le)
    rotary = gram(Nr, RHO * inertia * le)
    mass, gyro, _ = _core.beam_matrices(le, ro, ri, E, RHO, G, True, True)
    np.testing.assert_allclose(
        mass, translational + rotary, rtol=1e-12, atol=1e-14 * np.abs(mass).max()
    )
    np.testing.assert_allclose(
        gyro, 2 * rotary, rtol=1e-12, atol=1e-14 * np.abs(gyro).max()
    )
    assert phi > 10  # a thick element: the Phi terms matter
