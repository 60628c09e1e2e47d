"""Optimization under an ISO 14839-3 sensitivity limit (method "constrained") and
the sensitivity columns of sweeps; the peaks' gradient against finite differences
of the peaks themselves."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ambopt.cli import main
from ambopt.margins import peaks
from ambopt.optimize import optimize
from ambopt.sweep import columns, sweep


def test_the_peak_gradient_equals_finite_differences_of_the_peak(flywheel_system):
    """d peak / dk at the peak frequency (d|S|/dw = 0 there) against fourth-order
    central differences of the refined peaks, which move in frequency."""
    g = np.array([0.45, 0.5, 0.0015, 0.002])
    speeds = np.array([5000.0, 15000.0])
    exact = np.stack(peaks(flywheel_system, speeds, g, gradient=True).gradient)
    for m in range(4):
        h = 1e-3 * g[m]
        e = np.zeros(4)
        e[m] = h

        def p(x):
            return np.asarray(peaks(flywheel_system, speeds, x).peak)

        fd = (8 * (p(g + e) - p(g - e)) - (p(g + 2 * e) - p(g - 2 * e))) / (12 * h)
        np.testing.assert_allclose(fd, exact[:, :, m], rtol=0, atol=5e-6 * np.abs(
            exact[:, :, m]).max())  # fmt: skip


def test_a_tight_limit_is_kept_and_reported_active(flywheel_system):
    free = optimize(flywheel_system, 5000.0, method="lbfgsb")
    free_peak = max(
        a.peak
        for a in flywheel_system.sensitivity_margins(5000.0, free.kp, free.kd)[0].axes
    )
    limit = 1.1
    assert free_peak > limit  # the limit binds
    r = optimize(flywheel_system, 5000.0, max_sensitivity=limit)
    assert r.method == "constrained" and r.converged and r.stable_full
    assert r.max_sensitivity == pytest.approx(limit, rel=1e-6)
    assert r.active and all(
        a["peak"] == pytest.approx(limit, rel=1e-4) for a in r.active
    )
    check = flywheel_system.sensitivity_margins(5000.0, r.kp, r.kd)[0]
    assert max(a.peak for a in check.axes) <= limit * (1 + 1e-6)
    assert r.J >= free.J * (1 - 1e-9)  # a constraint costs J
    assert r.to_dict()["active"] == r.active


def test_limits_over_several_speeds(flywheel_system):
    speeds = [0.0, 10000.0, 20000.0]
    r = optimize(
        flywheel_system, 5000.0, max_sensitivity=1.2, sensitivity_speeds_rpm=speeds
    )
    assert r.converged
    worst = max(
        a.peak
        for m in flywheel_system.sensitivity_margins(speeds, r.kp, r.kd)
        for a in m.axes
    )
    assert worst <= 1.2 * (1 + 1e-6) and r.max_sensitivity == pytest.approx(worst)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "paper", "max_sensitivity": 3.0}, "cannot honour max_sensitivity"),
        ({"method": "constrained"}, "needs max_sensitivity"),
        ({"max_sensitivity": 0.5}, r"max_sensitivity must be > 1"),
        (
            {"max_sensitivity": 3.0, "sensitivity_speeds_rpm": []},
            "sensitivity_speeds_rpm",
        ),
        ({"max_sensitivity": 3.0, "band_hz": (10.0, 1.0)}, "band_hz"),
    ],
)
def test_bad_limits(flywheel_system, kwargs, match):
    with pytest.raises(ValueError, match=match):
        optimize(flywheel_system, 5000.0, **kwargs)


def test_sweep_rows_carry_the_peak_and_zone(flywheel_system):
    schedule = sweep(flywheel_system, [0.0, 20000.0], threads=1)
    for row in schedule.rows:
        assert list(row) == list(columns(2))
        m = flywheel_system.sensitivity_margins(
            row["speed_rpm"], [row["kp1"], row["kp2"]], [row["kd1"], row["kd2"]]
        )[0]
        assert row["max_sensitivity"] == pytest.approx(m.worst.peak, rel=1e-12)
        assert row["zone"] == m.zone
    limited = sweep(flywheel_system, [0.0, 20000.0], max_sensitivity=1.1, threads=1)
    assert all(r["max_sensitivity"] <= 1.1 * (1 + 1e-6) for r in limited.rows)
    bare = sweep(flywheel_system, [0.0], margins=False).rows[0]
    assert bare["max_sensitivity"] is None and bare["zone"] is None


def test_cli_margin_unbalance_and_a_limited_optimization(capsys, tmp_path):
    assert main(["margin", "flywheel", "--speed", "5000", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"speed_rpm", "kp", "kd", "limits", "axes"}
    assert out["limits"] == {"A/B": 3.0, "B/C": 4.0, "C/D": 5.0}
    assert [(a["bearing"], a["axis"]) for a in out["axes"]] == [
        (1, "y"), (1, "z"), (2, "y"), (2, "z")
    ]  # fmt: skip
    png = tmp_path / "bode.png"
    assert main(["margin", "flywheel", "--speeds", "0:20000:3", "--json",
                 "--plot", str(png)]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert len(out["speeds"]) == 3 and png.stat().st_size > 20_000
    assert main(["margin", "flywheel", "--speeds", "5000:5000:1", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["speeds"]) == 1
    assert main(["margin", "flywheel", "--speed", "0", "--limits", "3,5,4"]) == 2
    assert "limits must be increasing" in capsys.readouterr().err
    assert main(["unbalance", "flywheel", "--node", "14", "--amount", "1e-5",
                 "--speeds", "100:30000:60", "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert {"rows", "bearings", "peaks"} <= set(out)
    assert len(out["rows"]) == 60 * 2 and len(out["bearings"]) == 60 * 2
    assert main(["unbalance", "flywheel", "--node", "99", "--amount", "1e-5",
                 "--speeds", "0:100:2"]) == 2  # fmt: skip
    assert "node must be in [0, 21]" in capsys.readouterr().err
    assert main(["optimize", "flywheel", "--speed", "5000", "--max-sensitivity",
                 "1.1", "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "constrained"
    assert out["max_sensitivity"] == pytest.approx(1.1, rel=1e-6) and out["active"]
    assert main(["optimize", "flywheel", "--speed", "5000", "--method", "paper",
                 "--max-sensitivity", "3"]) == 2  # fmt: skip
    assert "cannot honour" in capsys.readouterr().err
