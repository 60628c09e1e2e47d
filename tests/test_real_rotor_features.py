"""Model features of real machines (issue 16): proportional damping per section and
point masses, against the independent real-coordinate reference.

The reference (reference_models: 4 DOF per node, its own element matrices and
assembly) knows neither feature: the damping is built here from its shaft
matrices, C = sum over sections of alpha M_s + beta K_s, each section's matrices
taken as the difference of two reference assemblies (M is linear in each element's
density, K in its modulus); a point mass is a reference disk without inertia.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import reference_models as rm
from ambopt import ModelError, PointMass, RotorModel, load_model
from conftest import match_error
from test_real_model import reference_input

SPEED = 5000.0
ALPHA = (3.0, 0.5)  # [1/s], per section
BETA = (2e-6, 5e-5)  # [s]


@pytest.fixture(scope="module")
def model():
    """The flywheel in two shaft sections (nodes 0..10 and 10..21) with their own
    proportional damping, and two point masses."""
    base = load_model("flywheel")
    (s,) = base.sections
    step = s.length / s.elements
    first = dataclasses.replace(
        s, length=10 * step, elements=10, mass_damping=ALPHA[0],
        stiffness_damping=BETA[0],
    )  # fmt: skip
    second = dataclasses.replace(
        s, length=(s.elements - 10) * step, elements=s.elements - 10,
        mass_damping=ALPHA[1], stiffness_damping=BETA[1],
    )  # fmt: skip
    return dataclasses.replace(
        base, sections=(first, second),
        point_masses=(PointMass(node=7, mass=0.8), PointMass(node=18, mass=1.3)),
    )  # fmt: skip


def section_matrices(elements, n_nodes, section):
    """(M, K) of the elements of one section (indices), from the reference."""
    full = rm.real_rotor_matrices(elements, [], [], n_nodes)
    massless = [dict(e, rho=0.0) if i in section else e for i, e in enumerate(elements)]
    soft = [dict(e, E=0.0) if i in section else e for i, e in enumerate(elements)]
    M0 = rm.real_rotor_matrices(massless, [], [], n_nodes)["M"]
    K0 = rm.real_rotor_matrices(soft, [], [], n_nodes)["K"]
    return full["M"] - M0, full["K"] - K0


def test_eigenvalues_against_the_reference(model):
    system = model.assemble()
    g = system.gains()
    nb = system.n_bearings
    elements, disks, bearings, n_nodes = reference_input(model, g[:nb], g[nb:])
    disks = disks + [
        {"node": p.node, "m": p.mass, "Ip": 0.0, "Id": 0.0} for p in model.point_masses
    ]
    ref = rm.real_rotor_matrices(elements, disks, bearings, n_nodes)
    C = ref["C"].copy()
    for k, section in enumerate((range(10), range(10, len(elements)))):
        Ms, Ks = section_matrices(elements, n_nodes, set(section))
        C += ALPHA[k] * Ms + BETA[k] * Ks
    C = C + SPEED * math.pi / 30 * ref["G"]
    s, X = rm.quadratic_eigenpairs(ref["M"], C, ref["K"])
    s = rm.refine_eigenvalues(ref["M"], C, ref["K"], s, X)
    lam = system.modes(SPEED).eigenvalues
    err = match_error(s, np.concatenate([lam, lam.conj()]))
    assert err < 1e-10, err
    # the damping matters: without it the eigenvalues differ far beyond that
    plain = dataclasses.replace(
        model,
        sections=tuple(
            dataclasses.replace(x, mass_damping=0.0, stiffness_damping=0.0)
            for x in model.sections
        ),
    ).assemble()
    other = plain.modes(SPEED).eigenvalues
    assert match_error(other, lam) > 1e-4


def test_stiffness_proportional_damping_equals_structural_damping():
    base = load_model("flywheel")
    eta = 3e-6
    by_model = dataclasses.replace(base, structural_damping=eta).assemble()
    by_section = dataclasses.replace(
        base,
        sections=tuple(
            dataclasses.replace(s, stiffness_damping=eta) for s in base.sections
        ),
    ).assemble()
    a = by_model.modes(SPEED).eigenvalues
    b = by_section.modes(SPEED).eigenvalues
    np.testing.assert_allclose(b, a, rtol=1e-12)


def test_the_energy_certificate_covers_proportional_damping(model):
    system = model.assemble()
    assert system.energy_stable()
    assert system.modes(SPEED).eigenvalues.real.max() < 0


def test_files_and_checks(model, tmp_path):
    path = tmp_path / "m.toml"
    model.save(path)
    again = RotorModel.load(path)
    assert again == model
    data = model.to_dict()
    assert data["point_masses"][1] == {"node": 18, "mass": 1.3}
    bad = [
        (("point_masses", 0, "mass"), 0.0, "point_masses[0].mass must be"),
        (("point_masses", 0, "node"), 99, "point_masses[0].node"),
        (("sections", 1, "mass_damping"), -1.0, "sections[1].mass_damping"),
        (("sections", 0, "stiffness_damping"), math.inf, "stiffness_damping"),
    ]
    for (key, i, field), value, message in bad:
        d = model.to_dict()
        d[key][i][field] = value
        with pytest.raises(ModelError, match=message.replace("[", r"\[")):
            RotorModel.from_dict(d)
