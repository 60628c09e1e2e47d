"""Free controller corners in the optimizer, the sweep, the sensitivities and the CLI.

The numbers themselves (dJ/df_c, the eigenvalues at other corners, the peaks'
gradients) are checked against the independent reference in test_free_corners.py;
here: that the corners travel through every layer as the gain vector's tail, that
the descent moves only the freed ones, and that a tuned result is the tuned model.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from ambopt import load_model
from ambopt.cli import main
from ambopt.controllers import Controller, Lowpass, Notch
from ambopt.optimize import optimize
from ambopt.sweep import sweep

KI = [1.0, 1.0]
CTL = Controller(
    derivative_filter_hz=1500, amplifier_hz=2000, lowpass=[Lowpass(8000, order=2)],
    notch=[Notch(3000, width_hz=300, depth=20)], delay_s=2e-5,
    free=["amplifier_hz", "notch1_hz"],
)  # fmt: skip


def controlled(controller):
    m = load_model("flywheel")
    return dataclasses.replace(
        m,
        structural_damping=2e-7,
        gains={**m.gains, "ki": tuple(KI)},
        bearings=[dataclasses.replace(b, controller=controller) for b in m.bearings],
    )


@pytest.fixture(scope="module")
def model():
    return controlled(CTL)


@pytest.fixture(scope="module")
def system(model):
    return model.assemble()


def test_gain_vector_ends_in_the_free_corners(system):
    names = ["amplifier_hz1", "notch1_hz1", "amplifier_hz2", "notch1_hz2"]
    assert system.gain_names[6:] == names
    assert system.corner_names == names
    g = system.gains()
    assert g[6:].tolist() == [2000.0, 3000.0, 2000.0, 3000.0]
    g2 = system.gains(corners={"notch1_hz2": 2500.0})
    assert g2[9] == 2500.0 and np.array_equal(g2[:9], g[:9])
    split = system.split(g2)
    assert split["corners"]["notch1_hz2"] == 2500.0
    assert np.array_equal(system.gains(**split), g2)


def test_paper_steps_refuse_a_free_corner(system):
    with pytest.raises(ValueError, match="cannot free the corner amplifier_hz1"):
        optimize(system, 5000, params="kp,kd,amplifier_hz", method="paper")


def test_unknown_param_names_the_allowed_ones(system):
    allowed = "allowed: kp, kd, ki, amplifier_hz, notch1_hz"
    with pytest.raises(ValueError, match=allowed):
        optimize(system, 5000, params="kp,lowpass1_hz")


@pytest.fixture(scope="module")
def tuned(system):
    return optimize(
        system, 5000, params="kd,amplifier_hz1", max_iter=15,
        bounds=[(0.1, 1.0)] * 2 + [(1e-4, 1e-2)] * 2 + [(0.1, 10.0)] * 2
        + [(1000.0, 4000.0), (1000.0, 6000.0), (1000.0, 4000.0), (1000.0, 6000.0)],
    )  # fmt: skip


def test_lbfgsb_is_the_default_and_moves_only_the_freed(system, tuned):
    assert tuned.method == "lbfgsb"
    g0 = system.gains()
    moved = ~np.isclose(tuned.gains, g0, rtol=0, atol=0)
    names = np.array(system.gain_names)
    assert set(names[moved]) <= {"kd1", "kd2", "amplifier_hz1"}
    assert "amplifier_hz1" in names[moved]  # J wants less lag: the corner rises
    assert tuned.corners["amplifier_hz1"] > 2000.0
    assert tuned.J_start > tuned.J
    assert set(tuned.corners) == set(system.corner_names)
    d = tuned.to_dict()
    assert d["corners"] == tuned.corners
    assert d["history"][0]["corners"]["amplifier_hz1"] == 2000.0
    assert "amplifier_hz1:" in tuned.table()


def test_the_tuned_model_gives_the_tuned_J(model, tuned):
    from ambopt.objective import PerformanceIndex

    tuned_model = model.with_corners(tuned.corners)
    ctl = tuned_model.bearings[0].controller
    assert ctl.amplifier_hz == tuned.corners["amplifier_hz1"]
    assert tuned_model.bearings[1].controller.amplifier_hz == 2000.0
    s2 = tuned_model.assemble()
    kp, kd, ki = tuned.kp, tuned.kd, tuned.ki
    J = PerformanceIndex(s2, 5000, kp=kp, kd=kd, ki=ki).evaluate(s2.gains(kp, kd, ki))
    assert abs(J.J - tuned.J) <= 1e-10 * tuned.J


def test_a_moved_notch_keeps_its_relative_width(model):
    m2 = model.with_corners({"notch1_hz1": 3600.0})
    n = m2.bearings[0].controller.notch[0]
    assert (n.hz, n.width_hz, n.depth) == (3600.0, 360.0, 20.0)
    with pytest.raises(ValueError, match="'lowpass1_hz1' is not a free corner"):
        model.with_corners({"lowpass1_hz1": 3600.0})


def test_sensitivities_name_the_corner_columns(system):
    sens = system.sensitivities(5000, ki=KI, n_modes=4)
    assert sens.gain_names == system.gain_names
    assert sens.dlambda.shape == (4, system.n_gains)
    row = sens.to_dict()["sensitivities"][0]["dlambda"]
    assert list(row) == system.gain_names
    # predict keeps the corners the modes' own
    lam = sens.predict(system.gains()[:2], system.gains()[2:4], ki=KI)
    assert np.allclose(lam, sens.modes.eigenvalues, rtol=0, atol=0)


def test_sweep_rows_carry_the_corners(system):
    sched = sweep(
        system, [4000.0, 5000.0], params="kp,kd,amplifier_hz", max_iter=3,
        method="lbfgsb",
    )  # fmt: skip
    assert sched.columns[2:12] == tuple(system.gain_names)
    for row in sched.rows:
        assert row["amplifier_hz1"] > 0 and row["notch1_hz1"] == 3000.0


def test_cost_cli_with_a_corner(capsys, tmp_path, model):
    path = tmp_path / "m.toml"
    model.save(path)
    code = main(["cost", str(path), "--speed", "5000", "--corner",
                 "amplifier_hz1=1800", "--json"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert code in (0, None)
    assert out["corners"]["amplifier_hz1"] == 1800.0
    assert set(out["gradient"]) == set(model.assemble().gain_names)
    code = main(["cost", str(path), "--speed", "5000", "--corner", "amplifier_hz1"])
    err = capsys.readouterr().err
    assert code == 2 and "--corner must be NAME=HZ" in err and err[-1] == "\n"
    assert err.count("\n") == 1


def test_continuation_keeps_the_corners_of_its_modes(system):
    """(Found by review: continue_modes rebuilt the gains from kp, kd, ki and so
    moved the corners back to the model's.)"""
    at = {"amplifier_hz1": 1300.0}
    modes = system.modes(5000.0, n_modes=6, corners=at)
    assert modes.gains[6] == 1300.0
    moved = system.continue_modes(modes, 5100.0)
    assert moved.gains[6] == 1300.0
    fresh = system.modes(5100.0, n_modes=6, corners=at)
    for lam in moved.eigenvalues:
        assert np.min(np.abs(fresh.eigenvalues - lam)) < 1e-9 * abs(lam)


def test_corner_inputs_beyond_what_the_solvers_resolve(system):
    with pytest.raises(ValueError, match="gain_scan over a free corner"):
        system.gain_scan("1B", "amplifier_hz1", [1500.0, 2500.0], 5000.0)
    with pytest.raises(ValueError, match=r"amplifier_hz1 = 1e\+300 Hz is outside"):
        system.gains(corners={"amplifier_hz1": 1e300})
    bounds = [(0.1, 1.0)] * 2 + [(1e-4, 1e-2)] * 2 + [(0.1, 10.0)] * 2
    bounds += [(-1e6, 1e6)] + [(1000.0, 6000.0)] * 3
    with pytest.raises(ValueError, match=r"low bound of amplifier_hz1 must be > 0"):
        optimize(system, 5000, params="kd,amplifier_hz1", bounds=bounds, max_iter=2)
    with pytest.raises(ValueError, match="4 free corners"):
        system._core.n_modes(np.ones(6))
