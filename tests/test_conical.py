"""Conical (tapered) shaft elements (issue 16).

Checked against what is known exactly, independently of the element's quadrature:
the uniform closed forms in the limit of no taper; the mass, its second moment and
the polar inertia from integrals of the section (rigid motions are reproduced
exactly by the cubic shape functions, so v^T M v is exact for them); the static tip
deflection of a tapered cantilever, P int (L - x)^2 / (E I(x)) dx by quadrature; and
a staircase of short uniform elements, which converges to the taper at second order.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ambopt import ModelError, RotorModel, _core
from scipy.integrate import quad

E, RHO = 2.1e11, 7850.0
L = 0.6
RO, RI, RO_END, RI_END = 0.03, 0.01, 0.015, 0.005


def radii(x):
    t = x / L
    return RO + t * (RO_END - RO), RI + t * (RI_END - RI)


def area(x):
    ro, ri = radii(x)
    return math.pi * (ro**2 - ri**2)


def inertia(x):
    ro, ri = radii(x)
    return math.pi * (ro**4 - ri**4) / 4


def tapered(n, *, bearings=True, stair=False):
    base = {"length": L, "youngs_modulus": E, "density": RHO}
    if stair:  # n short uniform sections at the midpoint radii
        sections = []
        for i in range(n):
            ro, ri = radii((i + 0.5) * L / n)
            sections.append({**base, "length": L / n, "outer_radius": ro,
                             "inner_radius": ri, "elements": 1})  # fmt: skip
    else:
        sections = [{**base, "outer_radius": RO, "inner_radius": RI,
                     "outer_radius_end": RO_END, "inner_radius_end": RI_END,
                     "elements": n}]  # fmt: skip
    data = {"name": "taper", "sections": sections}
    if bearings:
        amb = {"current_stiffness": 50.0, "position_stiffness": -1e5,
               "sensor_gain": 5000.0, "amplifier_gain": 2.0}  # fmt: skip
        data["bearings"] = [{"node": n // 6, **amb}, {"node": 5 * (n // 6), **amb}]
        data["gains"] = {"kp": [0.6, 0.6], "kd": [0.001, 0.001]}
    return RotorModel.from_dict(data)


def test_no_taper_gives_the_uniform_closed_forms():
    el = [0.05, RO, RI, E, RHO, 0.0]
    uniform = _core.Rotor(np.array([el]), np.zeros((0, 4)), np.zeros((0, 3)))
    barely = _core.Rotor(
        np.array([[*el, RO * (1 + 1e-12), RI]]), np.zeros((0, 4)), np.zeros((0, 3))
    )
    for name in ("M", "Kc", "G"):
        a = np.asarray(getattr(uniform, name)())
        b = np.asarray(getattr(barely, name)())
        assert np.abs(a - b).max() < 1e-10 * np.abs(a).max(), name


@pytest.mark.parametrize("n", [1, 3])
def test_mass_moments_and_polar_inertia_are_the_sections_integrals(n):
    system = tapered(n, bearings=False).assemble()
    x = system.model.node_positions
    M = system.matrices(0.0)[0].real
    G = np.asarray(system._core.G())
    shift = np.zeros(system.n_dof)
    shift[0::2] = 1.0  # p = 1, slope 0: a rigid translation
    tilt = np.zeros(system.n_dof)
    tilt[0::2], tilt[1::2] = x, 1.0  # p = x, slope 1: a rigid rotation about x = 0
    mass = quad(lambda s: RHO * area(s), 0, L)[0]
    second = quad(lambda s: RHO * area(s) * s * s, 0, L)[0]
    rotary = quad(lambda s: RHO * inertia(s), 0, L)[0]
    assert shift @ M @ shift == pytest.approx(mass, rel=1e-13)
    assert tilt @ M @ tilt == pytest.approx(second + rotary, rel=1e-13)
    assert tilt @ G @ tilt == pytest.approx(2 * rotary, rel=1e-13)  # polar = 2 I
    assert shift @ G @ shift == pytest.approx(0.0, abs=1e-18)


def test_tapered_cantilever_tip_deflection():
    """Clamped at x = 0, a unit force at the free end: delta = int (L - x)^2 / EI."""
    exact = quad(lambda s: (L - s) ** 2 / (E * inertia(s)), 0, L, epsabs=0)[0]
    errors = []
    for n in (8, 16, 32):
        K = tapered(n, bearings=False).assemble().matrices(0.0)[2].real
        free = np.arange(2, K.shape[0])  # node 0 clamped: p and slope
        f = np.zeros(free.size)
        f[-2] = 1.0  # the end node's displacement DOF
        tip = np.linalg.solve(K[np.ix_(free, free)], f)[-2]
        errors.append(abs(tip - exact) / exact)
    assert errors[-1] < 1e-6  # seen: 1.9e-7
    # fourth order (cubic elements on a varying EI): 16x per halving (seen 15.3, 15.8)
    assert 12 < errors[0] / errors[1] < 20 and 12 < errors[1] / errors[2] < 20


def test_a_staircase_of_uniform_elements_converges_to_the_taper():
    """Short uniform elements at the midpoint radii approach the conical mesh of
    the same nodes at second order (4x per halving), and their Richardson
    extrapolation meets it; the conical mesh itself converges much faster."""
    f = {n: tapered(n).assemble().modes(3000.0, n_modes=10).frequency_hz
         for n in (24, 48, 96)}  # fmt: skip
    s = {n: tapered(n, stair=True).assemble().modes(3000.0, n_modes=10).frequency_hz
         for n in (24, 48, 96)}  # fmt: skip
    gap = {n: np.max(np.abs(s[n] - f[n]) / f[n]) for n in (24, 48, 96)}
    assert 3.5 < gap[24] / gap[48] < 4.5 and 3.5 < gap[48] / gap[96] < 4.5
    extrapolated = (4 * s[96] - s[48]) / 3
    assert np.max(np.abs(extrapolated - f[96]) / f[96]) < 2e-6  # seen: 7.4e-7
    assert np.max(np.abs(f[48] - f[96]) / f[96]) < 1e-5  # seen: 1.8e-6


def test_model_file_round_trip_and_checks(tmp_path):
    model = tapered(6)
    path = tmp_path / "taper.toml"
    model.save(path)
    again = RotorModel.load(path)
    assert again == model and again.sections[0].tapered
    np.testing.assert_array_equal(
        again.assemble().matrices(0.0)[2], model.assemble().matrices(0.0)[2]
    )
    data = model.to_dict()
    data["sections"][0]["inner_radius_end"] = 0.02
    with pytest.raises(ModelError, match=r"inner radius at the end \(0.02 m\)"):
        RotorModel.from_dict(data)
    data["sections"][0]["inner_radius_end"] = RI_END
    data["sections"][0]["outer_radius_end"] = -1.0
    with pytest.raises(ModelError, match="outer_radius_end"):
        RotorModel.from_dict(data)
    data["sections"][0]["outer_radius_end"] = RO_END
    data["sections"][0]["shear_modulus"] = 8e10
    data["shear"] = True
    with pytest.raises(ModelError, match="conical: the Timoshenko shear correction"):
        RotorModel.from_dict(data)
