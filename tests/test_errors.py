"""Bad input: a ValueError naming the field and the allowed range, never a crash."""

from __future__ import annotations

import copy
import json
import math
import re

import ambopt
import numpy as np
import pytest
from ambopt import _core


def flywheel_data():
    return ambopt.load_model("flywheel").to_dict()


def set_path(data, path, value):
    obj = data
    for key in path[:-1]:
        obj = obj[key]
    if value is DELETE:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value
    return data


DELETE = object()

# (path into the model data, bad value, text the message must contain)
BAD_FIELDS = [
    (("sections", 0, "length"), 0.0, "sections[0].length must be > 0"),
    (("sections", 0, "length"), -0.6, "sections[0].length must be > 0"),
    (("sections", 0, "length"), math.nan, "sections[0].length must be finite"),
    (("sections", 0, "length"), math.inf, "sections[0].length must be finite"),
    (("sections", 0, "outer_radius"), 0.0, "sections[0].outer_radius must be > 0"),
    (("sections", 0, "inner_radius"), 0.02, "inner_radius must be < outer_radius"),
    (("sections", 0, "inner_radius"), -0.001, "sections[0].inner_radius must be >= 0"),
    (("sections", 0, "elements"), 0, "sections[0].elements must be in [1, 100000]"),
    (("sections", 0, "elements"), 2.5, "sections[0].elements must be an integer"),
    (("sections", 0, "youngs_modulus"), -1.0, "youngs_modulus must be > 0"),
    (("sections", 0, "density"), "steel", "sections[0].density must be a number"),
    (("sections", 0, "shear_modulus"), 0.0, "shear_modulus must be > 0"),
    (("disks", 0, "node"), 22, "disks[0].node must be in [0, 21]"),
    (("disks", 0, "node"), -1, "disks[0].node must be in [0, 21]"),
    (("disks", 1, "mass"), 0.0, "disks[1].mass must be > 0"),
    (("disks", 1, "polar_inertia"), -1e-3, "disks[1].polar_inertia must be >= 0"),
    (("rings", 0, "inner_radius"), 0.03, "rings[0].inner_radius must be < outer"),
    (("rings", 0, "length"), 0.0, "rings[0].length must be > 0"),
    (("bearings", 0, "node"), 99, "bearings[0].node must be in [0, 21]"),
    (("bearings", 1, "node"), 4, "bearings need distinct nodes"),
    (("bearings", 0, "current_stiffness"), 0.0, "current_stiffness must be > 0"),
    (("bearings", 0, "position_stiffness"), 1e5, "position_stiffness must be <= 0"),
    (("bearings", 0, "sensor_gain"), math.nan, "sensor_gain must be finite"),
    (("bearings", 0, "amplifier_gain"), -2.0, "amplifier_gain must be > 0"),
    (("structural_damping",), -1.0, "structural_damping must be >= 0"),
    (("rotary_inertia",), "yes", "rotary_inertia must be true or false"),
    (("gains", "kp"), [0.4], "gains.kp must list 2 numbers"),
    (("sections", 0, "length"), DELETE, "sections[0]: missing key(s) length"),
    (("bearings", 0, "sensor_gain"), DELETE, "missing key(s) sensor_gain"),
    (("sections",), DELETE, "model: missing key(s) sections"),
    (("sections",), [], "at least one shaft section"),
    (("disks", 0, "colour"), "red", "disks[0]: unknown key(s) colour"),
    (("speed",), 5000, "model: unknown key(s) speed"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD_FIELDS)
def test_bad_model_field(path, value, message):
    data = set_path(copy.deepcopy(flywheel_data()), path, value)
    with pytest.raises(ambopt.ModelError, match=None) as info:
        ambopt.RotorModel.from_dict(data)
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


def test_shear_without_shear_modulus():
    data = flywheel_data()
    del data["sections"][0]["shear_modulus"]
    data["shear"] = True
    with pytest.raises(ValueError, match=r"sections\[0\].shear_modulus is needed"):
        ambopt.RotorModel.from_dict(data)


def test_unphysical_shear_modulus_is_rejected_by_the_core():
    data = flywheel_data()
    data["shear"] = True
    data["sections"][0]["shear_modulus"] = 5e10  # Poisson ratio E/(2G) - 1 > 0.5
    with pytest.raises(ValueError, match=r"Poisson's ratio .* outside"):
        ambopt.RotorModel.from_dict(data).assemble()


def test_files(tmp_path):
    with pytest.raises(ValueError, match="unknown built-in model 'flywheal'"):
        ambopt.load_model("flywheal")
    with pytest.raises(ValueError, match="does not exist"):
        ambopt.load_model(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("sections = [")
    with pytest.raises(ValueError, match="cannot parse model file"):
        ambopt.load_model(bad)
    with pytest.raises(ValueError, match=r"must end in \.toml or \.json"):
        ambopt.load_model("rotor.yaml" if False else tmp_path / "rotor.yaml")
    (tmp_path / "list.json").write_text(json.dumps([1, 2]))
    with pytest.raises(ValueError, match="must be a table"):
        ambopt.load_model(tmp_path / "list.json")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kp": [0.4]}, "kp must have 2 entries"),
        ({"kd": [0.001, 0.001, 0.001]}, "kd must have 2 entries"),
        ({"kp": [0.4, math.nan]}, "kp must be finite"),
        ({"speed_rpm": math.inf}, "speed_rpm must be finite"),
        ({"speed_rpm": "fast"}, "speed_rpm must be a real number"),
        ({"speed_rpm": 1e300}, r"speed_rpm must be within \+-1e\+09 rpm, got 1e\+300"),
        ({"speed_rpm": -2e9}, r"speed_rpm must be within \+-1e\+09 rpm, got -2e\+09"),
    ],
)
def test_bad_speed_and_gains(flywheel_system, kwargs, message):
    with pytest.raises(ValueError, match=message):
        flywheel_system.modes(**kwargs)


def test_bad_campbell_arguments(flywheel_system):
    with pytest.raises(ValueError, match=r"n_modes must be an integer in \[1, 88\]"):
        flywheel_system.campbell([0, 1000], n_modes=0)
    with pytest.raises(ValueError, match="speeds_rpm must be a non-empty"):
        flywheel_system.campbell([])
    with pytest.raises(ValueError, match="speeds_rpm must be a non-empty"):
        flywheel_system.campbell([0.0, math.nan])


def test_absurd_speeds_end_before_any_solve(capsys, flywheel_system):
    from ambopt.cli import main

    assert main(["modes", "flywheel", "--speed", "1e300"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ambopt: error: speed_rpm must be within") and "1e+300" in err
    with pytest.raises(ValueError, match=r"speeds_rpm must be within .* got 5e\+20"):
        flywheel_system.campbell([0.0, 5e20])
    assert flywheel_system.modes(1e9, n_modes=2).is_stable  # the bound itself


def test_negative_speed_is_valid(flywheel_system):
    assert flywheel_system.modes(-3000.0).is_stable


@pytest.mark.parametrize(
    "shapes",
    [
        ((3, 3), (3, 3), (2, 3)),
        ((2, 3), (2, 2), (2, 2)),
        ((3, 3), (4, 4), (3, 3)),
        ((0, 0), (0, 0), (0, 0)),
    ],
)
def test_wrong_shapes_at_the_core_boundary(shapes):
    M, D, K = (np.eye(*s) if s[0] else np.zeros(s) for s in shapes)
    with pytest.raises(ValueError, match=r"must have shape|must not be empty"):
        _core.solve_quadratic(M, D.astype(complex), K.astype(complex))


def test_core_rejects_bad_values_without_crashing():
    with pytest.raises(ValueError, match="must be finite"):
        _core.solve_quadratic(np.eye(2), np.full((2, 2), np.nan + 0j), np.eye(2) + 0j)
    with pytest.raises(ValueError, match="symmetric"):
        _core.solve_quadratic(
            np.array([[1.0, 2.0], [0.0, 1.0]]), np.eye(2) + 0j, np.eye(2) + 0j
        )
    with pytest.raises(ambopt.NumericalError, match="positive definite"):
        _core.solve_quadratic(-np.eye(2), np.eye(2) + 0j, np.eye(2) + 0j)
    with pytest.raises(ValueError, match=r"elements must have 6, 8 or 10 columns"):
        _core.Rotor(np.ones((1, 5)), np.zeros((0, 4)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="node must be an integer"):
        _core.Rotor(
            np.array([[0.1, 0.02, 0, 2e11, 7800, 8e10]]),
            np.array([[0.5, 1.0, 0.0, 0.0]]),
            np.zeros((0, 3)),
        )
    r = _core.Rotor(
        np.array([[0.1, 0.02, 0, 2e11, 7800, 8e10]]),
        np.zeros((0, 4)),
        np.array([[1, -1e5, 5e5]]),
    )
    with pytest.raises(ValueError, match="gains must have 2 entries"):
        _core.rotor_modes(r, 0.0, np.ones(3))


def test_free_rotor_modes_cannot_be_normalized_but_eigenvalues_work():
    from conftest import uniform_shaft

    system = uniform_shaft(elements=6).assemble()
    with pytest.raises(ambopt.NumericalError, match="cannot be normalized"):
        system.modes(0.0)
    lam = system.eigenvalues(0.0).eigenvalues
    assert np.isfinite(lam).all()


# --- regressions from the independent review of the foundation -------------------


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("sections", 0, "length"), 10**400, "sections[0].length must be finite"),
        (("name",), 5, "name must be a string"),
        (("sections", 0, "elements"), 10**20, "sections[0].elements must be in"),
    ],
)
def test_more_bad_fields(path, value, message):
    data = set_path(copy.deepcopy(flywheel_data()), path, value)
    with pytest.raises(ambopt.ModelError) as info:
        ambopt.RotorModel.from_dict(data)
    assert message in str(info.value)


@pytest.mark.parametrize(
    ("inner", "message"),
    [
        ("0.01", "disks[0].inner_radius must be a number"),
        (None, "disks[0].inner_radius must be a number"),
        (0.2, "disks[0].inner_radius must be < outer_radius"),
    ],
)
def test_disk_geometry_is_checked_and_named(inner, message):
    data = flywheel_data()
    data["disks"][0] = {
        "node": 1,
        "outer_radius": 0.05,
        "inner_radius": inner,
        "length": 0.01,
        "density": 7800.0,
    }
    with pytest.raises(ambopt.ModelError, match=re.escape(message)):
        ambopt.RotorModel.from_dict(data)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kp": [[0.4], [0.4]]},
        {"kp": [0.4 + 1j, 0.4]},
        {"kd": "0.001"},
        {"speed_rpm": np.complex128(5000)},
    ],
)
def test_gains_and_speed_must_be_flat_real(flywheel_system, kwargs):
    with pytest.raises(ValueError, match=r"real number|flat list|list of real"):
        flywheel_system.modes(**kwargs)


def test_extreme_finite_values_name_the_cause():
    data = flywheel_data()
    data["structural_damping"] = 1e300
    with pytest.raises(ValueError, match="structural_damping"):
        ambopt.RotorModel.from_dict(data).assemble()


def test_dense_eigen_solve_has_a_size_limit():
    from conftest import uniform_shaft

    system = uniform_shaft(elements=600).assemble()  # assembly itself is fine
    assert system.n_dof == 1202
    with pytest.raises(ValueError, match="limited to 1000 DOF"):
        system.eigenvalues(0.0)


def test_to_dict_rejects_a_negative_count(flywheel_system):
    with pytest.raises(ValueError, match="n_modes must be an integer >= 1"):
        flywheel_system.modes(0.0).to_dict(-3)


@pytest.mark.parametrize(
    ("check", "args", "names"),
    [
        ("check_speed", (math.nan,), ["speed_rpm", "nan", "finite"]),
        ("check_speed", ("fast",), ["speed_rpm", "'fast'", "real number"]),
        ("check_speeds", ([],), ["speeds_rpm", "non-empty"]),
        ("check_positive", ("alpha_p", -1.0), ["alpha_p", "-1.0", "> 0"]),
        ("check_count", ("max_iter", 0, 10), ["max_iter", "0", "[1, 10]"]),
        ("check_count", ("n_modes", True), ["n_modes", "True", ">= 1"]),
        ("check_threads", (-1,), ["threads", "-1", "[0, 1024]"]),
        (
            "check_choice",
            ("method", "newton", ("paper",)),
            ["method", "newton", "paper"],
        ),
        ("check_bearing", (3, 2), ["bearing", "3", "[1, 2]"]),
        ("check_gain_vector", ([0.4, 0.4, 1e-3], 2), ["gains", "4", "0.001"]),
    ],
)
def test_every_check_names_the_parameter_the_value_and_the_range(check, args, names):
    from ambopt import checks

    with pytest.raises(ValueError, match=re.escape(names[0])) as info:
        getattr(checks, check)(*args)
    message = str(info.value)
    assert "\n" not in message
    for name in names:
        assert name in message
