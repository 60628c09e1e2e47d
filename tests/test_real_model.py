"""The complex-coordinate model against independent real-coordinate FE models."""

from __future__ import annotations

import ambopt
import numpy as np
import pytest
import reference_models as rm
from conftest import START_KD, START_KP, match_error


def reference_input(model: ambopt.RotorModel, kp, kd):
    """The model's data in the plain form of reference_models (nothing assembled)."""
    elements = [
        {
            "length": s.length / s.elements,
            "ro": s.outer_radius,
            "ri": s.inner_radius,
            "E": s.youngs_modulus,
            "rho": s.density,
        }
        for s in model.sections
        for _ in range(s.elements)
    ]
    disks = [
        {"node": d.node, "m": d.mass, "Ip": d.polar_inertia, "Id": d.diametral_inertia}
        for d in model.disks
    ]
    for r in model.rings:
        m, ip, idiam = r.inertia()
        disks.append({"node": r.node, "m": m, "Ip": ip, "Id": idiam})
    bearings = [
        {"node": b.node, "k": b.position_stiffness + b.kappa * p, "c": b.kappa * d}
        for b, p, d in zip(model.bearings, kp, kd)
    ]
    return elements, disks, bearings, model.n_nodes


@pytest.mark.parametrize(
    ("kp", "kd"), [(START_KP, START_KD), ((0.6, 0.3), (2e-3, 5e-4))]
)
def test_at_rest_complex_model_equals_planar_model(flywheel, flywheel_system, kp, kd):
    ref = rm.planar_matrices(*reference_input(flywheel, kp, kd))
    s, X = rm.quadratic_eigenpairs(ref["M"], ref["C"], ref["K"])
    # Both sides refined (independently) by Newton with extended-precision residuals;
    # unrefined double-precision solvers agree only to ~1e-8 on the rigid modes.
    # What is left (~1e-11) is the rounding of k_b into K entries of ~1e10 that the
    # reference model does in double precision.
    expected = rm.refine_eigenvalues(ref["M"], ref["C"], ref["K"], s, X)
    got = flywheel_system.modes(0.0, kp, kd).eigenvalues
    assert match_error(got, expected) < 1e-10


@pytest.mark.parametrize("speed_rpm", [3000.0, 20000.0, 60000.0])
def test_spinning_complex_model_equals_real_four_dof_model(
    flywheel, flywheel_system, speed_rpm
):
    ref = rm.real_rotor_matrices(*reference_input(flywheel, START_KP, START_KD))
    assert np.allclose(ref["G"], -ref["G"].T)
    omega = speed_rpm * np.pi / 30
    C = ref["C"] + omega * ref["G"]
    s, X = rm.quadratic_eigenpairs(ref["M"], C, ref["K"])
    s = rm.refine_eigenvalues(ref["M"], C, ref["K"], s, X)
    modes = flywheel_system.modes(speed_rpm, START_KP, START_KD)
    lam = modes.eigenvalues
    # The real model's spectrum is the complex model's plus its conjugate.
    assert match_error(s, np.concatenate([lam, lam.conj()])) < 1e-10
    # Whirl sense: an oscillating real mode at s (Im s > 0) that whirls forward
    # (y -> z, with the spin) must be a complex mode at lambda = s labelled F; a
    # backward one is lambda = conj(s) labelled B.
    checked = 0
    for k in np.argsort(np.abs(s)):
        if s[k].imag <= 0 or checked == 12:
            continue
        direction = rm.whirl_direction(s[k], X[:, k], length_scale=0.1)
        if abs(direction) < 0.5:
            continue
        target = s[k] if direction > 0 else s[k].conj()
        j = int(np.argmin(np.abs(lam - target)))
        assert abs(lam[j] - target) < 1e-8 * abs(target)
        assert modes.labels[j].endswith("F" if direction > 0 else "B")
        checked += 1
    assert checked == 12


def test_forward_rises_and_backward_falls_with_speed(flywheel_system):
    slow = flywheel_system.eigenvalues(0.0)
    fast = flywheel_system.eigenvalues(20000.0)
    for n in (3, 4, 5):  # the flexible pairs
        f0 = slow.frequency_hz[slow.index(f"{n}F")]
        assert fast.frequency_hz[fast.index(f"{n}F")] > f0 * 1.005
        assert fast.frequency_hz[fast.index(f"{n}B")] < f0 * 0.995


def test_reverse_rotation_conjugates_the_spectrum(flywheel_system):
    plus = flywheel_system.eigenvalues(8000.0).eigenvalues
    minus = flywheel_system.eigenvalues(-8000.0).eigenvalues
    assert match_error(minus, plus.conj()) < 1e-10
