"""PD-gain optimization: the paper's steepest descent and the safe methods."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ambopt import UnstableSystemError
from ambopt.cli import main
from ambopt.objective import PerformanceIndex
from ambopt.optimize import optimize

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALPHA = np.array([0.7, 0.7, 5e-6, 5e-6])


@pytest.fixture(scope="module")
def paper_run(flywheel_system):
    return optimize(flywheel_system, 5000.0, method="paper")


@pytest.fixture(scope="module")
def minimum(flywheel_system):
    return optimize(flywheel_system, 5000.0, method="lbfgsb")


def test_paper_method_follows_its_update_and_stopping_rule(flywheel_system, paper_run):
    r = paper_run
    assert r.converged and r.iterations == len(r.history) - 1
    J = np.array([h["J"] for h in r.history])
    change = np.abs(np.diff(J)) / np.abs(J[:-1])
    # the test passes at the last iteration and at no earlier one
    assert change[-1] <= 1e-3 and np.all(change[:-1] > 1e-3)
    assert J[-1] == r.J and r.J_start == J[0]
    # every update is k(i+1) = k(i) - alpha grad J(k(i)), the gradient re-evaluated
    # here from a fresh solve at each iterate
    gains = np.array([h["kp"] + h["kd"] for h in r.history])
    for i in (0, 1, len(gains) // 2, len(gains) - 2):
        grad = PerformanceIndex(
            flywheel_system, 5000.0, kp=gains[i][:2], kd=gains[i][2:]
        ).jac(gains[i])
        np.testing.assert_allclose(gains[i + 1], gains[i] - ALPHA * grad, rtol=1e-9)


def test_paper_method_uses_continuation_not_full_solves(paper_run):
    # the start (Krylov) and the check that the continued modes are still the
    # lowest at the end; the full model's stability is certified by the energy
    # argument
    assert paper_run.full_solves == 2 and paper_run.settings["restarts"] == 0
    assert paper_run.stable_full and paper_run.max_real_full is None
    assert paper_run.evaluations == paper_run.iterations + 1


def test_paper_result_is_near_the_papers_and_short_of_the_minimum(paper_run, minimum):
    """Same direction as the paper (all gains up, bearing 2's more); eps_R stops
    ~2 % above the true minimum."""
    r = paper_run
    assert np.all(r.kp > 0.4) and np.all(r.kd > 0.001)
    assert r.kp[1] > r.kp[0] and r.kd[1] > r.kd[0]
    assert minimum.J < r.J < 1.05 * minimum.J


@pytest.mark.parametrize("method", ["armijo", "lbfgsb"])
def test_safe_methods_decrease_J_monotonically_to_one_minimum(
    flywheel_system, method, minimum
):
    r = (
        minimum
        if method == "lbfgsb"
        else optimize(flywheel_system, 5000.0, method=method)
    )
    assert r.converged
    J = np.array([h["J"] for h in r.history])
    assert np.all(np.diff(J) <= 0)
    assert r.max_real < 0 and r.stable_full
    # a stationary point: the gradient is tiny in relative terms
    assert np.abs(r.gradient * r.gains).max() <= 1e-4 * r.J
    assert pytest.approx(minimum.J, rel=1e-7) == r.J
    np.testing.assert_allclose(r.gains, minimum.gains, rtol=2e-3)


def test_armijo_never_steps_into_instability(flywheel_system):
    """Steps 50x the paper's: the paper's method leaves the stable region, the
    Armijo search backtracks and still converges."""
    big = dict(alpha_p=35.0, alpha_d=2.5e-4)
    paper = optimize(flywheel_system, 5000.0, method="paper", **big)
    assert not paper.converged and "left the stable region" in paper.reason
    assert np.isfinite(paper.J)  # the last stable iterate is returned
    safe = optimize(flywheel_system, 5000.0, method="armijo", **big)
    assert safe.converged
    J = np.array([h["J"] for h in safe.history])
    assert np.all(np.isfinite(J)) and np.all(np.diff(J) <= 0)


def test_full_margin_and_the_energy_certificate(flywheel_system):
    r = optimize(flywheel_system, 5000.0, method="paper", full_margin=True)
    assert r.stable_full and r.max_real_full is not None
    # all modes of the full model at the final gains, from a dense solve
    full = flywheel_system.eigenvalues(5000.0, r.kp, r.kd).eigenvalues
    assert r.max_real_full == pytest.approx(full.real.max(), rel=1e-6)
    assert r.max_real_full < 0
    # the certificate: K positive definite and kd >= 0
    assert flywheel_system.energy_stable([0.26, 0.26], [0.0, 0.0])
    assert not flywheel_system.energy_stable([0.24, 0.4], [0.001, 0.001])
    assert not flywheel_system.energy_stable([0.4, 0.4], [-1e-6, 0.001])


@pytest.mark.parametrize("speed", [0.0, 5000.0, 20000.0])
@pytest.mark.parametrize(
    "gains", [(0.26, 0.3, 0.0, 0.0005), (0.4, 0.4, 0.001, 0.001), (2.0, 0.5, 0.01, 0.0)]
)
def test_energy_certificate_holds_for_every_mode(flywheel_system, speed, gains):
    """Re lambda <= 0 for all 88 modes whenever the certificate says so, and the
    closed form Re lambda = -|l|^2 u^* C u / (|l|^2 u^* M u + u^* K u)."""
    kp, kd = gains[:2], gains[2:]
    assert flywheel_system.energy_stable(kp, kd)
    modes = flywheel_system.modes(speed, kp, kd)
    assert modes.eigenvalues.real.max() <= 1e-9 * np.abs(modes.eigenvalues).max()
    M, D, K = flywheel_system.matrices(speed, kp, kd)
    C = D.real  # Cc + Cb; the gyroscopic part is -j Omega G
    for lam, u in list(zip(modes.eigenvalues, modes.vectors.T))[:20]:
        uh = u.conj()
        a2 = abs(lam) ** 2
        sigma = -a2 * (uh @ C @ u).real / (a2 * (uh @ M @ u).real + (uh @ K @ u).real)
        assert lam.real == pytest.approx(sigma, rel=1e-6, abs=1e-9 * abs(lam))


def test_heavily_damped_gains_give_one_J_whatever_the_path(flywheel_system):
    """Regression (review): with kd >= 0.003 a rigid-body pair turns into two real
    modes; "the first 10 labels" then dropped them from a fresh solve but not from
    a continued one, so J depended on the path and a descent from kd = 0.004
    reported a false optimum. The retained set is now the 10 of smallest |lambda|."""
    g = np.array([0.4, 0.4, 0.003, 0.003])
    continued = PerformanceIndex(flywheel_system, 5000.0)(g)
    fresh = PerformanceIndex(flywheel_system, 5000.0, kp=g[:2], kd=g[2:])(g)
    assert continued == pytest.approx(fresh, rel=1e-10)
    modes = flywheel_system.modes(5000.0, [0.4, 0.4], [0.004, 0.004])
    assert "1R" in modes.labels  # the region really has overdamped modes
    r = optimize(flywheel_system, 5000.0, kd=[0.004, 0.004], method="armijo")
    again = PerformanceIndex(flywheel_system, 5000.0, kp=r.kp, kd=r.kd)(r.gains)
    assert pytest.approx(again, rel=1e-10) == r.J
    ref = optimize(flywheel_system, 5000.0, method="armijo")
    assert pytest.approx(ref.J, rel=1e-7) == r.J


def test_unstable_start_gains_are_a_clear_error(flywheel_system):
    with pytest.raises(UnstableSystemError, match=r"start gains are unstable.*Re lam"):
        optimize(flywheel_system, 5000.0, kp=[0.2, 0.4])
    assert issubclass(UnstableSystemError, ValueError)


def test_result_is_json_serializable_with_the_documented_keys(paper_run):
    data = json.loads(json.dumps(paper_run.to_dict()))
    for key in ("kp", "kd", "J", "iterations", "evaluations", "converged", "reason"):
        assert key in data
    assert len(data["kp"]) == 2 and len(data["kd"]) == 2
    assert data["history"][0] == {
        "iteration": 0,
        "J": paper_run.J_start,
        "kp": [0.4, 0.4],
        "kd": [0.001, 0.001],
    }
    assert f"iterations {paper_run.iterations}," in paper_run.table()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "newton"}, "method must be one of"),
        ({"alpha_p": 0.0}, "alpha_p must be finite and > 0"),
        ({"alpha_d": float("nan")}, "alpha_d must be finite"),
        ({"eps_r": -1.0}, "eps_r must be finite and > 0"),
        ({"max_iter": 0}, "max_iter must be an integer in"),
        ({"max_iter": 2.5}, "max_iter must be an integer"),
        ({"method": "lbfgsb", "bounds": [(0, 1)] * 3}, "bounds must be 4"),
        ({"method": "lbfgsb", "bounds": [(1, 0)] * 4}, "low < high"),
        ({"method": "lbfgsb", "bounds": [(0.5, 1)] * 4}, "within the bounds"),
        ({"kp": [0.4]}, "kp"),
    ],
)
def test_bad_optimizer_arguments(flywheel_system, kwargs, match):
    with pytest.raises(ValueError, match=match):
        optimize(flywheel_system, 5000.0, **kwargs)


def test_max_iter_stops_without_convergence(flywheel_system):
    r = optimize(flywheel_system, 5000.0, method="paper", max_iter=3)
    assert not r.converged and r.iterations == 3 and "max_iter" in r.reason


def test_cli_optimize_json_and_figures(capsys, tmp_path):
    code = main(
        ["optimize", "flywheel", "--speed", "5000", "--json", "--plot", str(tmp_path)]
    )
    out = capsys.readouterr().out
    assert code == 0
    data = json.loads(out)
    assert data["converged"] and len(data["history"]) == data["iterations"] + 1
    for name in ("fig5_performance_index", "fig6_p_gains", "fig7_d_gains"):
        png = (tmp_path / f"{name}.png").read_bytes()
        assert png.startswith(PNG_MAGIC) and len(png) > 10_000


def test_cli_optimize_with_a_weights_file_and_options(capsys, tmp_path):
    w = tmp_path / "w.toml"
    w.write_text("S1 = [2e3, 1e4]\nS2 = [10, 50]\nT = [1e-4, 1e-4]\n")
    code = main(
        [
            "optimize", "flywheel", "--speed", "3000", "--weights", str(w),
            "--method", "armijo", "--control", "printed", "--z0", "identity",
        ]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "armijo optimization at 3000 rpm" in out


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--kp", "0.2", "0.4"], "start gains are unstable"),
        (["--weights", "missing.toml"], "does not exist"),
        (["--modes", "0"], "n_modes"),
    ],
)
def test_cli_optimize_errors(capsys, args, match):
    code = main(["optimize", "flywheel", "--speed", "5000", *args])
    err = capsys.readouterr().err
    assert code == 2 and match in err and "Traceback" not in err


def test_lbfgsb_from_a_zero_start_gain(flywheel_system):
    """Regression (review): a zero start gain divided the scaling by zero."""
    r = optimize(flywheel_system, 5000.0, kd=[0.002, 0.0], method="lbfgsb")
    assert r.converged and r.J_start > r.J
    lo, hi = np.array(r.settings["bounds"]).T
    assert lo[3] == 0.0 and hi[3] > 0.0


def test_cli_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["optimize", "flywheel", "--speed", "abc"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "--speed" in err and "--help" in err


def test_absurd_gains_are_bad_input(capsys):
    code = main(["optimize", "flywheel", "--speed", "5000", "--kp", "1e300", "0.4"])
    err = capsys.readouterr().err
    assert code == 2 and "allowed range" in err


def test_trial_gains_beyond_the_solvers_range_are_an_unstable_point(flywheel_system):
    """A step of the paper's method to gains the solvers cannot resolve (|kappa kp|
    > 1e14) ends the run like a step into instability, instead of a ValueError about
    a value the user never gave (found by an independent review)."""
    r = optimize(flywheel_system, 5000.0, alpha_p=1e20)
    assert not r.converged and "left the stable region" in r.reason
    assert "allowed range" in r.reason
    r = optimize(flywheel_system, 5000.0, method="armijo", alpha_p=1e12, max_iter=3)
    assert r.J_start > r.J  # backtracked to a decrease
