"""Model description: the built-in flywheel, files, assembly."""

from __future__ import annotations

import json
import math

import ambopt
import numpy as np
import pytest
from conftest import SHARED_REFERENCE, uniform_shaft


def test_flywheel_matches_the_shared_reference(flywheel):
    path = SHARED_REFERENCE / "flywheel_rotor.json"
    if not path.is_file():
        pytest.skip("shared/reference is not beside this checkout")
    ref = json.loads(path.read_text())
    shaft = ref["shaft"]
    assert flywheel.n_elements == shaft["n_elements"]
    assert flywheel.n_nodes == 22
    assert math.isclose(flywheel.length, shaft["length_m"])
    (section,) = flywheel.sections
    assert section.outer_radius == shaft["radius_m"]
    assert section.density == shaft["density_kg_m3"]
    assert section.youngs_modulus == shaft["youngs_modulus_Pa"]
    assert flywheel.structural_damping == shaft["structural_damping"]
    assert flywheel.rotary_inertia and not flywheel.shear
    for disk, want in zip(flywheel.disks, ref["disks"]):
        assert (disk.node, disk.mass, disk.polar_inertia, disk.diametral_inertia) == (
            want["node"],
            want["mass_kg"],
            want["polar_kgm2"],
            want["diametral_kgm2"],
        )
    amb = ref["amb"]
    assert [b.node for b in flywheel.bearings] == [b["node"] for b in ref["bearings"]]
    for b in flywheel.bearings:
        assert b.current_stiffness == amb["current_stiffness_N_per_A"]
        assert b.position_stiffness == amb["position_stiffness_N_per_m"]
        assert b.sensor_gain == amb["sensor_V_per_m"]
        assert b.amplifier_gain == amb["amplifier_A_per_V"]
        assert math.isclose(b.kappa, 523000.0)
    journal = ref["journals"]
    for ring in flywheel.rings:
        assert ring.node in (4, 18)
        assert (ring.outer_radius, ring.length) == (
            journal["outer_radius_m"],
            journal["length_m"],
        )
        assert ring.inner_radius == shaft["radius_m"]
    assert flywheel.gains == {
        "kp": tuple(ref["start_gains"]["kp"]),
        "kd": tuple(ref["start_gains"]["kd"]),
    }


def test_ring_inertia_formula():
    ring = ambopt.Ring(
        node=0, outer_radius=0.025, inner_radius=0.02, length=0.048, density=7800.0
    )
    m, ip, idiam = ring.inertia()
    r2 = 0.025**2 + 0.02**2
    m_ref = 7800.0 * math.pi * (0.025**2 - 0.02**2) * 0.048
    assert math.isclose(m, m_ref, rel_tol=1e-14)
    assert math.isclose(ip, m_ref * r2 / 2, rel_tol=1e-14)
    assert math.isclose(idiam, m_ref * (3 * r2 + 0.048**2) / 12, rel_tol=1e-14)


def test_assembled_mass_gives_total_mass_and_inertia(flywheel, flywheel_system):
    M = flywheel_system.matrices(0.0)[0]
    n = flywheel_system.n_dof
    x = flywheel.node_positions
    translate = np.zeros(n)
    translate[0::2] = 1.0  # p = 1 everywhere, slope 0
    section = flywheel.sections[0]
    shaft = section.density * math.pi * section.outer_radius**2 * section.length
    rings = sum(r.inertia()[0] for r in flywheel.rings)
    disks = sum(d.mass for d in flywheel.disks)
    assert math.isclose(translate @ M @ translate, shaft + rings + disks, rel_tol=1e-12)
    # rigid tilt about node 0: p = x, slope = 1; its "mass" is the moment of inertia
    tilt = np.zeros(n)
    tilt[0::2] = x
    tilt[1::2] = 1.0
    area = math.pi * section.outer_radius**2
    i_area = math.pi * section.outer_radius**4 / 4
    shaft_j = section.density * (area * section.length**3 / 3 + i_area * section.length)
    bodies = [(d.node, d.mass, d.diametral_inertia) for d in flywheel.disks]
    bodies += [(r.node, *r.inertia()[::2]) for r in flywheel.rings]
    bodies_j = sum(m * x[node] ** 2 + idiam for node, m, idiam in bodies)
    assert math.isclose(tilt @ M @ tilt, shaft_j + bodies_j, rel_tol=1e-12)


def test_structural_matrices_are_symmetric_banded(flywheel_system):
    G = flywheel_system.gyroscopic()
    M, _, K = flywheel_system.matrices(0.0)
    for A in (M, G, K.real):
        np.testing.assert_array_equal(A, A.T)
        i, j = np.nonzero(A)
        assert np.abs(i - j).max() == flywheel_system.bandwidth == 3
    band = flywheel_system.band("M")
    for d in range(4):
        np.testing.assert_array_equal(band[d, : M.shape[0] - d], np.diag(M, -d))


def test_speed_and_gains_enter_as_exact_linear_updates(flywheel_system):
    base = np.array([0.4, 0.4, 0.001, 0.001])
    _, D0, K0 = flywheel_system.matrices(3000.0, base[:2], base[2:])
    G = flywheel_system.gyroscopic()
    _, D1, _ = flywheel_system.matrices(6000.0, base[:2], base[2:])
    np.testing.assert_allclose(
        D1 - D0, -1j * (6000.0 - 3000.0) * np.pi / 30 * G, atol=1e-15
    )
    for m, (which, dof, value) in enumerate(flywheel_system.gain_derivatives()):
        g = base.copy()
        g[m] += 0.25
        _, D2, K2 = flywheel_system.matrices(3000.0, g[:2], g[2:])
        diff = (K2 - K0) if which == "K" else (D2 - D0)
        other = (D2 - D0) if which == "K" else (K2 - K0)
        expected = np.zeros_like(diff)
        expected[dof, dof] = 0.25 * value  # eq. 2-22
        np.testing.assert_allclose(diff, expected, rtol=1e-12, atol=1e-9)
        assert not other.any()
    assert [d for _, d, _ in flywheel_system.gain_derivatives()] == [8, 36, 8, 36]


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_model_file_round_trip(tmp_path, flywheel, suffix):
    path = tmp_path / f"rotor{suffix}"
    flywheel.save(path)
    again = ambopt.load_model(path)
    assert again == flywheel
    a = flywheel.assemble().modes(5000.0)
    b = again.assemble().modes(5000.0)
    np.testing.assert_array_equal(a.eigenvalues, b.eigenvalues)


def test_disk_from_geometry_in_a_file(tmp_path):
    path = tmp_path / "geo.json"
    data = uniform_shaft(elements=4).to_dict()
    data["disks"] = [
        {"node": 2, "outer_radius": 0.15, "length": 0.03, "density": 7800.0}
    ]
    path.write_text(json.dumps(data))
    (disk,) = ambopt.load_model(path).disks
    m = 7800.0 * math.pi * 0.15**2 * 0.03
    assert math.isclose(disk.mass, m)
    assert math.isclose(disk.polar_inertia, m * 0.15**2 / 2)
    assert math.isclose(disk.diametral_inertia, m * (3 * 0.15**2 + 0.03**2) / 12)


def test_builtin_models_listed():
    assert "flywheel" in ambopt.builtin_models()


def test_the_readme_model_file_outline_is_a_model(tmp_path):
    """The README's model-file outline parses, builds and solves as it stands (one
    magnetic bearing on a pedestal and a passive bearing hold the rotor)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text("utf-8")
    block = re.search(r"## Model files.*?```toml\n(.*?)```", text, re.S)
    assert block is not None
    path = tmp_path / "outline.toml"
    path.write_text(block.group(1), encoding="utf-8")
    model = ambopt.RotorModel.load(path)
    assert model.bearings[0].pedestal == ambopt.Pedestal(25.0, 4e7, 3e3)
    modes = model.assemble().modes(0.0, [0.4], [0.001], n_modes=4)
    assert modes.is_stable and len(modes.eigenvalues) == 4
