"""ambopt.interop.from_ross against ROSS's own eigenvalues.

The reference data in tests/data/ross/ were made once by make_ross_data.py there
with ROSS 2.3.0 (ROSS is not needed here): each rotor as ``Rotor.save`` wrote it
(.toml) and ROSS's lateral eigenvalues at a few speeds [rad/s] (.json), each as
``run_modal`` gave it and refined by Newton's method on ROSS's own matrices (which
removes the error of run_modal's eigen-solver, up to 1e-4 relative on ROSS's AMB
example), with its whirl (+1 forward, -1 backward) from ROSS's eigenvector.

ROSS's x, y are ambopt's y, z: a forward ROSS mode (lambda, Im > 0) is ambopt's
lambda, a backward one ambopt's conj(lambda) (Im < 0). At zero speed forward and
backward coincide (the vector then mixes them) and either is matched.
"""

from __future__ import annotations

import copy
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ambopt.errors import ModelError
from ambopt.interop import from_ross, write_ross_model
from ambopt.model import PassiveBearing, Pedestal, RotorModel

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DATA = Path(__file__).parent / "data" / "ross"
RAD_S = 30.0 / math.pi  # rpm per rad/s

# Passive rotors: ambopt vs ROSS's refined eigenvalues (same matrices: round-off).
EXACT = 1e-9


def table(name: str) -> dict[str, Any]:
    return tomllib.loads((DATA / f"{name}.toml").read_text(encoding="utf-8"))


def reference(name: str) -> dict[str, Any]:
    return json.loads((DATA / f"{name}.json").read_text(encoding="utf-8"))


def frozen(model: RotorModel, coefficients: dict[str, Any]) -> RotorModel:
    """The model with its magnetic bearings replaced by the constant coefficients
    ROSS used at one speed (its run_modal evaluates them at the rotor speed)."""
    extra = []
    for b in model.bearings:
        k, c = coefficients[b.name]["k"], coefficients[b.name]["c"]
        extra.append(PassiveBearing(b.node, k[0], c[0], k[1], c[1], b.name, b.pedestal))
    return replace(
        model,
        bearings=(),
        gains=None,
        passive_bearings=(*model.passive_bearings, *extra),
    )


def errors(
    model: RotorModel,
    name: str,
    refined: bool = True,
    freeze: bool = False,
    converse: bool = True,
) -> list[np.ndarray]:
    """Per speed: |ambopt - ROSS| / |ROSS| of every ROSS lateral eigenvalue, matched
    to the nearest ambopt eigenvalue of its whirl. With ``converse`` (a passive
    model) also checks that every ambopt eigenvalue in ROSS's range is ROSS's."""
    ref = reference(name)
    out = []
    for i, (speed, modes) in enumerate(zip(ref["speeds_rad_s"], ref["modes"])):
        m = frozen(model, ref["bearing_coefficients"][i]) if freeze else model
        ev = m.assemble().eigenvalues(speed * RAD_S).eigenvalues
        both = np.concatenate([ev, ev.conj()])
        tag = "_refined" if refined else ""
        lam = np.array([complex(d["re" + tag], d["im" + tag]) for d in modes])
        errs = []
        for d, x in zip(modes, lam):
            if d["purity"] > 0.5 and d["whirl"] != 0:
                errs.append(np.min(np.abs(ev - (x if d["whirl"] > 0 else x.conj()))))
            else:
                errs.append(np.min(np.abs(both - x)))
        out.append(np.array(errs) / np.abs(lam))
        if converse and not freeze and not model.bearings:
            upper = np.abs(lam).max() * 0.999
            mine = np.where(ev.imag < 0, ev.conj(), ev)
            mine = mine[(np.abs(mine) < upper) & (np.abs(mine) > 0.1)]
            miss = [v for v in mine if np.min(np.abs(lam - v)) > 1e-6 * abs(v)]
            assert not miss, (
                f"{name} at {speed} rad/s: ambopt modes not in ROSS: {miss}"
            )
    return out


def worst(errs: list[np.ndarray]) -> float:
    return float(max(e.max() for e in errs))


def normwise(errs: list[np.ndarray], name: str) -> float:
    """The worst |ambopt - ROSS| relative to the largest |lambda| at its speed (the
    accuracy double precision gives a slow mode next to fast ones: ~1e-8 relative
    for the 5..13 rad/s rigid-body modes of ROSS's AMB example, as ROSS's own
    Newton steps there)."""
    out = 0.0
    for e, modes in zip(errs, reference(name)["modes"]):
        lam = np.abs([complex(d["re_refined"], d["im_refined"]) for d in modes])
        out = max(out, float(np.max(e * lam) / lam.max()))
    return out


# --- eigenvalues: passive rotors ---------------------------------------------------


@pytest.mark.parametrize(
    "name",
    [
        "rotor_example_iso",  # Timoshenko, disks
        "damped_iso",  # alpha, beta, Timoshenko, ROSS's rotor_example_with_damping
        "cross_coupled",  # hollow Timoshenko, cross-coupled bearings and a seal
        "point_masses",  # Euler-Bernoulli, masses at shaft nodes
        "conical",  # conical hollow Rayleigh elements, two materials, alpha, beta
        "compressor_frozen",  # ROSS's compressor: 91 elements, 36 layered spans
        "pedestals",  # bearings on support masses (n_link), one cross-coupled
    ],
)
def test_eigenvalues_match_ross(name: str) -> None:
    model, warnings = from_ross(DATA / f"{name}.toml")
    assert worst(errors(model, name)) < EXACT
    # run_modal's own values, within its eigen-solver's accuracy
    assert worst(errors(model, name, refined=False)) < 1e-7
    assert (warnings != []) == (name == "compressor_frozen")


def test_cross_coupling_sign_and_whirl() -> None:
    """kxy = -kyx maps to ambopt's k_yz = kxy: forward and backward whirl (and their
    different real parts) agree only with this sign."""
    model, _ = from_ross(DATA / "cross_coupled.toml")
    cross = {
        p.name: (p.cross_stiffness, p.cross_damping) for p in model.passive_bearings
    }
    assert cross == {"Bearing 0": (4e6, 150.0), "Seal": (2.5e6, 60.0),
                     "Bearing 1": (4e6, 150.0)}  # fmt: skip
    assert worst(errors(model, "cross_coupled")) < EXACT
    flipped = replace(
        model,
        passive_bearings=[
            replace(
                p, cross_stiffness=-p.cross_stiffness, cross_damping=-p.cross_damping
            )
            for p in model.passive_bearings
        ],
    )
    assert worst(errors(flipped, "cross_coupled", converse=False)) > 1e-3
    # the data hold both whirls, with clearly different decay rates
    modes = reference("cross_coupled")["modes"][2]
    forward = [d["re_refined"] for d in modes if d["whirl"] == 1]
    backward = [d["re_refined"] for d in modes if d["whirl"] == -1]
    assert forward and backward
    assert max(forward) > max(backward)  # destabilizing cross-coupling: forward


# --- symmetrize, anisotropy, frequency dependence -------------------------------------


def test_anisotropic_bearing_refused_and_symmetrized() -> None:
    with pytest.raises(ModelError, match=r"'Bearing 0'.*kxx = 1e\+06 != kyy = 800000"):
        from_ross(DATA / "rotor_example.toml")
    model, warnings = from_ross(DATA / "rotor_example.toml", symmetrize=True)
    assert len(warnings) == 2
    for w, tag in zip(warnings, ("Bearing 0", "Bearing 1")):
        assert f"'{tag}'" in w and "stiffness changed by 11 %" in w and "\n" not in w
    # the symmetrized bearings are the isotropic mean: ROSS's rotor_example_iso
    assert [p.stiffness for p in model.passive_bearings] == [9e5, 9e5]
    iso, _ = from_ross(DATA / "rotor_example_iso.toml")
    assert replace(model, name="") == replace(iso, name="")
    assert worst(errors(model, "rotor_example_iso")) < EXACT
    # against ROSS's anisotropic rotor_example: 4e-2 (its split pairs' mean)
    assert worst(errors(model, "rotor_example", converse=False)) < 5e-2


def test_not_skew_symmetric_and_cross_mass() -> None:
    data = table("rotor_example_iso")
    brg = data["BearingElement_Bearing 1"]
    brg["kxy"], brg["kyx"] = [2e5], [1e5]
    with pytest.raises(ModelError, match=r"'Bearing 1'.*not skew-symmetric"):
        from_ross(data)
    model, warnings = from_ross(data, symmetrize=True)
    assert model.passive_bearings[1].cross_stiffness == pytest.approx(5e4)
    assert len(warnings) == 1 and "'Bearing 1'" in warnings[0]
    brg["kxy"], brg["kyx"] = [0], [0]
    brg["mxy"], brg["myx"] = [0.5], [-0.5]
    with pytest.raises(ModelError, match=r"'Bearing 1'.*cross-coupled mass"):
        from_ross(data)


def test_frequency_dependent_refused() -> None:
    data = table("rotor_example_iso")
    brg = data["BearingElement_Bearing 0"]
    for key in brg:
        if key[0] in "kcm" and key[1:] in ("xx", "xy", "yx", "yy", "zz"):
            brg[key] = brg[key] * 3
    brg["frequency"] = [0.0, 100.0, 200.0]
    base, _ = from_ross(DATA / "rotor_example_iso.toml")
    assert from_ross(data)[0] == replace(base, name="ross rotor")  # equal values: fine
    brg["kxx"] = brg["kyy"] = [9e5, 1e6, 1.1e6]
    for symmetrize in (False, True):
        with pytest.raises(ModelError, match=r"'Bearing 0'.*kxx depends on frequency"):
            from_ross(data, symmetrize=symmetrize)
    # ROSS's compressor: tilting-pad bearings and seals (without its layered shear)
    comp = table("compressor_example")
    for key, el in comp.items():
        if key.startswith("ShaftElement"):
            el["shear_effects"] = False
    with pytest.raises(ModelError, match=r"'Bearing 0'.*depends on frequency"):
        from_ross(comp, symmetrize=True)


# --- shaft elements: flags, shear, layers, cones ---------------------------------


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("rotary_inertia", False, r"'Shaft Element 3'.*rotary_inertia = False but"),
        ("shear_effects", False, r"'Shaft Element 3'.*shear_effects = False but"),
        ("gyroscopic", False, r"'Shaft Element 3'.*gyroscopic = False with rotary"),
        ("axial_force", 1e3, r"'Shaft Element 3'.*axial_force = 1000.0 N"),
        ("torque", 50.0, r"'Shaft Element 3'.*torque = 50.0 N m"),
    ],
)
def test_element_flags_must_agree(key: str, value: Any, message: str) -> None:
    data = table("rotor_example_iso")
    data["ShaftElement_Shaft Element 3"][key] = value
    with pytest.raises(ModelError, match=message):
        from_ross(data)


def test_shear_coefficient_hutchinson() -> None:
    """ambopt uses Cowper's coefficient, as ROSS's default: exact there. ROSS's
    "hutchinson" is imported with Cowper's and a warning; its effect measured."""
    model, warnings = from_ross(DATA / "rotor_example_hutchinson.toml")
    assert (
        len(warnings) == 1 and "Hutchinson" in warnings[0] and "24.5 %" in warnings[0]
    )
    iso, _ = from_ross(DATA / "rotor_example_iso.toml")
    assert replace(model, name="") == replace(iso, name="")
    # against ROSS with its Hutchinson coefficient: 1e-4 (first modes) to 6e-3
    effect = worst(errors(model, "rotor_example_hutchinson", converse=False))
    assert 1e-3 < effect < 1e-2


def test_layered_and_conical_elements() -> None:
    with pytest.raises(
        ModelError, match=r"'ShaftElement 8'.*layered with 'ShaftElement 9'"
    ):
        from_ross(DATA / "compressor_example.toml")
    model, warnings = from_ross(DATA / "compressor_frozen.toml")
    assert model.n_elements == 55 and "36 layered node spans" in warnings[0]
    data = table("conical")
    model, _ = from_ross(data)
    assert sum(s.tapered for s in model.sections) == 6 and not model.shear
    for key, el in data.items():
        if key.startswith("ShaftElement"):
            el["shear_effects"] = True
    with pytest.raises(
        ModelError, match=r"'Shaft Element 0'.*conical element with shear"
    ):
        from_ross(data)


# --- point masses ---------------------------------------------------------------------


def test_point_masses() -> None:
    model, _ = from_ross(DATA / "point_masses.toml")
    assert [(p.node, p.mass) for p in model.point_masses] == [
        (0, 1.5),
        (2, 3.0),
        (6, 5.0),
    ]
    assert [p.node for p in model.passive_bearings] == [0, 8]  # mass-only: no support
    assert not model.rotary_inertia and not model.shear
    # ROSS PointMass tables on these shaft nodes give the same model
    data = table("point_masses")
    del data["BearingElement_Mass 2"], data["BearingElement_Sleeve"]
    data["PointMass_Mass 2"] = {"n": 2, "m": 3.0, "tag": "Mass 2"}
    data["PointMass_Sleeve"] = {"n": 6, "mx": 5.0, "my": 5.0, "tag": "Sleeve"}
    again, _ = from_ross(data)
    assert sorted(p.mass for p in again.point_masses) == [1.5, 3.0, 5.0]
    assert worst(errors(again, "point_masses")) < EXACT
    data["PointMass_Sleeve"]["my"] = 6.0
    with pytest.raises(ModelError, match=r"'Sleeve'.*mx = 5.0 != my = 6.0"):
        from_ross(data)
    model, warnings = from_ross(data, symmetrize=True)
    assert model.point_masses[-1].mass == 5.5 and "'Sleeve'" in warnings[0]
    data["PointMass_Sleeve"]["n"] = 12  # a support mass off the shaft
    with pytest.raises(ModelError, match=r"'Sleeve'.*node 12 is off the shaft"):
        from_ross(data, symmetrize=True)


# --- magnetic bearings ----------------------------------------------------------------


def equivalent(model: RotorModel, w: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(stiffness, damping) of each magnetic bearing at frequencies w [rad/s]:
    k_y + kappa Re C(j w) and kappa Im C(j w) / w."""
    g = model.gains
    assert g is not None
    out = []
    for i, b in enumerate(model.bearings):
        ki = g["ki"][i] if "ki" in g else 0.0
        assert b.controller is not None
        C = b.controller.transfer_function(1j * w, g["kp"][i], g["kd"][i], ki)
        out.append((b.position_stiffness + b.kappa * C.real, b.kappa * C.imag / w))
    return out


@pytest.mark.parametrize("name", ["amb", "amb_pid", "rotor_amb_example"])
def test_magnetic_bearing_mapping(name: str) -> None:
    """ambopt's bearing and controller give exactly ROSS's equivalent coefficients
    (saved with the rotor at ROSS's frequencies)."""
    model, warnings = from_ross(DATA / f"{name}.toml")
    assert warnings == [] and len(model.bearings) == 2 and model.controlled
    saved = [el for key, el in table(name).items() if "g0" in el]
    for (k, c), el in zip(equivalent(model, np.array(saved[0]["frequency"])), saved):
        np.testing.assert_allclose(k, el["kxx"], rtol=1e-10, atol=1e-9 * max(k))
        np.testing.assert_allclose(c, el["cyy"], rtol=1e-10)
    for b, el in zip(model.bearings, saved):
        assert b.controller is not None
        assert b.controller.derivative_filter_hz == pytest.approx(
            el["n_f"] / (2 * math.pi)
        )
        assert (b.sensor_gain, b.amplifier_gain) == (el["k_sense"], el["k_amp"])
    assert model.gains is not None
    assert list(model.gains["kp"]) == [el["kp_pid"] for el in saved]
    assert list(model.gains["kd"]) == [el["kd_pid"] for el in saved]
    assert ("ki" in model.gains) == (name == "amb_pid")


def test_magnetic_bearing_eigenvalues() -> None:
    """With the coefficients ROSS evaluated at the speed, ROSS's eigenvalues exactly;
    with ambopt's closed loop (C(lambda), not C(j speed)) they differ by that."""
    for name in ("amb", "amb_pid", "rotor_amb_example", "amb_pedestal"):
        model, _ = from_ross(DATA / f"{name}.toml")
        frozen_errors = errors(model, name, freeze=True)
        assert normwise(frozen_errors, name) < EXACT
        assert worst(frozen_errors) < (EXACT if name != "rotor_amb_example" else 1e-7)
    # ambopt's closed loop vs ROSS: the derivative filter at 1e7 rad/s moves the
    # bearing stiffness by kappa kd w^2 / n_f, 3e-4 relative at 1200 rad/s
    model, _ = from_ross(DATA / "amb.toml")
    assert [p.name for p in model.passive_bearings] == ["Bearing 0"]
    e = errors(model, "amb", refined=False, converse=False)
    assert worst(e[:2]) < 2e-5 and worst(e) < 2e-4
    # ROSS's AMB example (n_f = 1e4 rad/s, zero static stiffness): ambopt's flexible
    # modes within 3e-4 of ROSS's; its rigid-body modes differ (ROSS evaluates the
    # controller at the speed, giving them the stiffness kappa kd speed^2 / n_f)
    model, _ = from_ross(DATA / "rotor_amb_example.toml")
    ref = reference("rotor_amb_example")
    for modes, e in zip(
        ref["modes"], errors(model, "rotor_amb_example", converse=False)
    ):
        flexible = np.array([abs(complex(d["re"], d["im"])) > 100 for d in modes])
        assert e[flexible].max() < 3e-4


def test_support_masses_become_pedestals() -> None:
    """ROSS's support node (a point mass and a bearing to ground, linked by a
    bearing's n_link) is the pedestal of the bearing that links it; with the
    magnetic bearing's closed loop ambopt differs from ROSS as without one (ROSS
    evaluates C at the speed)."""
    model, warnings = from_ross(DATA / "pedestals.toml")
    assert not warnings and not model.point_masses
    assert [(p.node, p.pedestal) for p in model.passive_bearings] == [
        (0, Pedestal(12.0, 5e7, 3e3)),
        (10, Pedestal(9.0, 4e7, 1e2)),
    ]
    assert model.passive_bearings[1].cross_stiffness == 2e6
    model, _ = from_ross(DATA / "amb_pedestal.toml")
    assert [b.pedestal for b in model.bearings] == [Pedestal(8.0, 6e7, 1e3), None]
    e = errors(model, "amb_pedestal", refined=False, converse=False)
    assert worst(e[:2]) < 2e-5 and worst(e) < 2e-4


def test_an_anisotropic_support_under_a_pedestal_is_symmetrized_with_a_warning():
    data = table("pedestals")
    data["BearingElement_Support 0"]["kyy"] = [6e7]
    with pytest.raises(ModelError, match=r"'Support 0'.*kxx = 5e\+07 != kyy = 6e\+07"):
        from_ross(data)
    model, warnings = from_ross(data, symmetrize=True)
    assert model.passive_bearings[0].pedestal == Pedestal(12.0, 5.5e7, 3e3)
    assert len(warnings) == 1 and "'Support 0'" in warnings[0]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("two links", r"'Bearing 1'.*n_link = 11: the support node is linked by 2"),
        ("cross-coupled", r"'Support 0'.*cross-coupled support under a pedestal"),
        ("no mass", r"'Bearing 0'.*n_link = 11: its support node has mass 0"),
        ("unlinked", r"'Pedestal 1'.*node 12 is off the shaft.*no bearing links it"),
        ("shaft link", r"'Bearing 0'.*n_link = 5: a bearing between two shaft nodes"),
        ("chain", r"'Support 1'.*from support node 12: a chain of support nodes"),
    ],
)
def test_support_nodes_ambopt_cannot_model_are_refused(change, message) -> None:
    data = table("pedestals")
    if change == "two links":
        data["BearingElement_Bearing 1"]["n_link"] = 11
    elif change == "cross-coupled":
        data["BearingElement_Support 0"]["kxy"] = [1e6]
        data["BearingElement_Support 0"]["kyx"] = [-1e6]
    elif change == "no mass":
        del data["PointMass_Pedestal 0"]
    elif change == "unlinked":
        del data["BearingElement_Bearing 1"]["n_link"]
        del data["BearingElement_Support 1"]
    elif change == "chain":  # support node 12 linked on to a node 13
        data["BearingElement_Support 1"]["n_link"] = 13
        data["PointMass_Pedestal 2"] = {"n": 13, "m": 1.0, "tag": "Pedestal 2"}
        data["BearingElement_Support 2"] = {
            **data["BearingElement_Support 0"],
            "n": 13,
            "tag": "Support 2",
        }
    else:
        data["BearingElement_Bearing 0"]["n_link"] = 5
        del data["BearingElement_Support 0"], data["PointMass_Pedestal 0"]
    with pytest.raises(ModelError, match=message):
        from_ross(data)


def test_magnetic_bearing_refusals() -> None:
    data = table("amb")
    data["BearingElement_AMB A"]["kp_pid"] = 2.0  # no longer its saved coefficients
    with pytest.raises(ModelError, match=r"'AMB A'.*controller_transfer_function"):
        from_ross(data)
    data = table("amb")
    data["BearingElement_AMB B"]["i0"] = [2.0, 2.5]
    with pytest.raises(ModelError, match=r"'AMB B'.*i0 = \[2.0, 2.5\] differs"):
        from_ross(data)
    data = table("amb")
    data["BearingElement_AMB B"]["n"] = 2  # both magnetic bearings at node 2
    with pytest.raises(ModelError, match=r"'AMB B'.*distinct nodes"):
        from_ross(data)


# --- other refusals, sources, round trip ---------------------------------------------


def test_refused_rotors_and_elements() -> None:
    with pytest.raises(ModelError, match=r"'ShaftElement 10'.*co-axial"):
        from_ross(DATA / "coaxrotor_example.toml")
    data = table("rotor_example_iso")
    data["BearingElement_Bearing 1"]["n_link"] = 7
    with pytest.raises(ModelError, match=r"'Bearing 1'.*n_link = 7"):
        from_ross(data)
    data = table("rotor_example_iso")
    data["GearElement_Gear 0"] = {"n": 2, "tag": "Gear 0"}
    with pytest.raises(ModelError, match=r"'Gear 0'.*unknown element type"):
        from_ross(data)
    data = table("rotor_example_iso")
    brg = data["BearingElement_Bearing 1"]
    brg["cxx"] = brg["cyy"] = [-5]
    with pytest.raises(
        ModelError, match=r"^ROSS element 'Bearing 1'.*damping must be >= 0"
    ):
        from_ross(data)
    with pytest.raises(ModelError, match=r"must end in \.toml or \.json"):
        from_ross(DATA / "make_ross_data.py")
    with pytest.raises(ModelError, match="does not exist"):
        from_ross(DATA / "missing.toml")
    with pytest.raises(ModelError, match=r"ross\.Rotor"):
        from_ross(42)


def test_json_source(tmp_path: Path) -> None:
    """ROSS's .json files have the same tables (and a "_note")."""
    path = tmp_path / "rotor.json"
    path.write_text(json.dumps({"_note": "by ROSS", **table("cross_coupled")}))
    model, _ = from_ross(path)
    assert replace(model, name="") == replace(
        from_ross(DATA / "cross_coupled.toml")[0], name=""
    )


@pytest.mark.parametrize(
    "name", ["cross_coupled", "amb_pid", "compressor_frozen", "conical", "amb_pedestal"]
)
@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip(tmp_path: Path, name: str, suffix: str) -> None:
    model, warnings = from_ross(DATA / f"{name}.toml")
    out = tmp_path / f"{name}{suffix}"
    assert write_ross_model(DATA / f"{name}.toml", out) == warnings
    assert RotorModel.load(out) == model


def test_source_is_not_modified() -> None:
    data = table("rotor_example")
    before = copy.deepcopy(data)
    from_ross(data, symmetrize=True)
    assert data == before


def test_cli_import_ross(tmp_path, capsys):
    """`ambopt import-ross` writes the model from_ross builds; an anisotropic
    bearing is a one-line error naming it unless --symmetrize, which warns."""
    from ambopt.cli import main

    out = tmp_path / "cross.toml"
    assert (
        main(["import-ross", str(DATA / "cross_coupled.toml"), "--out", str(out)]) == 0
    )
    assert RotorModel.load(out) == from_ross(DATA / "cross_coupled.toml")[0]
    assert "wrote" in capsys.readouterr().out
    out = tmp_path / "pedestals.toml"
    assert main(["import-ross", str(DATA / "pedestals.toml"), "--out", str(out)]) == 0
    assert RotorModel.load(out) == from_ross(DATA / "pedestals.toml")[0]
    assert "2 passive bearings, 0 point masses, 2 pedestals" in capsys.readouterr().out
    src = str(DATA / "rotor_example.toml")
    assert main(["import-ross", src, "--out", str(tmp_path / "a.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Bearing 0" in err and "anisotropic" in err
    assert (
        main(["import-ross", src, "--out", str(tmp_path / "a.toml"), "--symmetrize"])
        == 0
    )
    err = capsys.readouterr().err
    assert err.count("ambopt: warning:") == 2 and "11 %" in err


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("g0", 0.0, r"'AMB A'.*g0 = 0.0 must be > 0"),
        ("nw", -3.0, r"'AMB A'.*nw = -3.0 must be > 0"),
        ("k_sense", 0.0, r"'AMB A'.*k_sense = 0.0 must be > 0"),
        ("n", True, r"'AMB A'.*n must be a node number >= 0, got True"),
        ("n", "1", r"'AMB A'.*n must be a node number >= 0, got '1'"),
    ],
)
def test_odd_magnetic_bearing_values_are_named(key, value, message) -> None:
    """From the review: g0 = 0 crashed (ZeroDivisionError), other non-positive
    geometry was blamed on a custom controller, and True or "1" passed as node 1."""
    data = table("amb")
    data["BearingElement_AMB A"][key] = value
    with pytest.raises(ModelError, match=message):
        from_ross(data)


def test_odd_files_and_frequencies(tmp_path) -> None:
    path = tmp_path / "list.json"
    path.write_text("[1, 2]")
    with pytest.raises(ModelError, match=r"must hold a table of elements, got a list"):
        from_ross(path)
    data = table("amb")
    amb = data["BearingElement_AMB A"]
    amb["frequency"] = [0.0, *list(amb["frequency"])[1:]]
    with pytest.raises(ModelError, match=r"'AMB A'.*frequencies .* must be > 0"):
        from_ross(data)
    data = table("amb")
    del data["BearingElement_AMB A"]["frequency"]
    with pytest.raises(ModelError, match=r"'AMB A'.*has \d+ values but frequency"):
        from_ross(data)
