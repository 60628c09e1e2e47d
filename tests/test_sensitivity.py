"""Eigenpair sensitivities (eq. 2-23) against finite differences of exact solves, and
Newton continuation against full solves."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import START_KD, START_KP, match_error

NAMES = ["kp1", "kp2", "kd1", "kd2"]


def central_difference(system, speed, gains, m, n_modes=10, rel=1e-5):
    h = rel * abs(gains[m])
    out = []
    for sign in (1, -1):
        g = np.array(gains, float)
        g[m] += sign * h
        out.append(system.modes(speed, g[:2], g[2:]).retained(n_modes=n_modes))
    plus, minus = out
    return (
        (plus.eigenvalues - minus.eigenvalues) / (2 * h),
        (plus.vectors - minus.vectors) / (2 * h),
    )


@pytest.mark.parametrize("speed", [0.0, 5000.0, 20000.0])
def test_eigenvalue_and_vector_sensitivities_match_finite_differences(
    flywheel_system, speed
):
    gains = np.array([*START_KP, *START_KD])
    sens = flywheel_system.sensitivities(speed, START_KP, START_KD, n_modes=10)
    for m in range(4):
        dlam_fd, du_fd = central_difference(flywheel_system, speed, gains, m)
        dlam = sens.dlambda[:, m]
        assert np.abs(dlam - dlam_fd).max() <= 1e-6 * np.abs(dlam).max()
        du = sens.dvectors[:, :, m]
        assert np.abs(du - du_fd).max() <= 1e-5 * np.abs(du).max()


def test_speed_sensitivity_matches_finite_differences(flywheel_system):
    sens = flywheel_system.sensitivities(5000.0, n_modes=10)
    h = 1.0  # rpm
    plus = flywheel_system.modes(5000.0 + h).retained(n_modes=10)
    minus = flywheel_system.modes(5000.0 - h).retained(n_modes=10)
    fd = (plus.eigenvalues - minus.eigenvalues) / (2 * h)
    assert np.abs(sens.dlambda_dspeed - fd).max() <= 1e-6 * np.abs(fd).max()


def test_eigenvalue_sensitivity_matches_corrected_eq_2_15(flywheel_system):
    # (2-15) corrected: lambda_,m = -u^T (lambda^2 M_,m + lambda D_,m + K_,m) u with
    # K_,kp_i = D_,kd_i = kappa e_i e_i^T (eq. 2-22): -kappa u_b^2, -lambda kappa u_b^2
    sens = flywheel_system.sensitivities(5000.0, n_modes=10)
    lam, U = sens.modes.eigenvalues, sens.modes.vectors
    for m, (which, dof, kappa) in enumerate(flywheel_system.gain_derivatives()):
        factor = 1.0 if which == "K" else lam
        np.testing.assert_allclose(
            sens.dlambda[:, m], -factor * kappa * U[dof] ** 2, rtol=1e-9
        )


def test_first_order_prediction_is_exact_to_first_order(flywheel_system):
    sens = flywheel_system.sensitivities(5000.0, n_modes=10)
    for step in (1e-2, 1e-3):
        kp = (0.4 * (1 + step), 0.4)
        exact = flywheel_system.modes(5000.0, kp, START_KD).retained(n_modes=10)
        err = np.abs(sens.predict(kp, START_KD) - exact.eigenvalues).max()
        if step == 1e-2:
            coarse = err
    assert err < coarse / 50  # second-order remainder: 10x smaller step, ~100x


@pytest.mark.parametrize(
    ("start", "end", "max_fallbacks"),
    [
        ((5000.0, START_KP, START_KD), (6000.0, START_KP, START_KD), 0),
        # one call from rest to full speed, past the near-crossing of 1F and 2B
        ((0.0, START_KP, START_KD), (20000.0, START_KP, START_KD), 2),
        ((5000.0, START_KP, START_KD), (5000.0, (0.55, 0.62), (0.0018, 0.0019)), 0),
        # a huge step in everything: the guard sends some modes to the full solve
        (
            (3000.0, (0.3, 0.5), (0.002, 0.0008)),
            (15000.0, (0.6, 0.35), (0.0009, 0.003)),
            10,
        ),
        # through the strong interaction of the two backward rigid modes near kp1=0.365
        ((5000.0, START_KP, START_KD), (5000.0, (0.30, 0.4), START_KD), 2),
    ],
)
def test_continuation_equals_full_solve(flywheel_system, start, end, max_fallbacks):
    modes = flywheel_system.modes(*start).retained(n_modes=10)
    cont, info = flywheel_system.continue_modes(modes, *end, info=True)
    full = flywheel_system.modes(*end)
    # every continued eigenpair is an eigenpair of the full solve, to ~1e-10
    for lam, u in zip(cont.eigenvalues, cont.vectors.T):
        j = int(np.argmin(np.abs(full.eigenvalues - lam)))
        assert abs(full.eigenvalues[j] - lam) <= 1e-10 * abs(lam)
        np.testing.assert_allclose(u, full.vectors[:, j], atol=1e-8 * np.abs(u).max())
    # and they are 10 distinct ones
    assert (
        len(
            {int(np.argmin(np.abs(full.eigenvalues - lam))) for lam in cont.eigenvalues}
        )
        == 10
    )
    assert info["fallbacks"] <= max_fallbacks


def test_continuation_across_a_speed_range_tracks_the_lowest_modes(flywheel_system):
    modes = flywheel_system.modes(0.0).retained(n_modes=10)
    for speed in np.linspace(0.0, 20000.0, 11)[1:]:
        modes = flywheel_system.continue_modes(modes, speed)
        full = flywheel_system.modes(speed).retained(n_modes=10)
        assert match_error(modes.eigenvalues, full.eigenvalues) < 1e-10
        assert modes.labels == full.labels


def test_gain_scan_first_order_error_is_reported(flywheel_system):
    scan = flywheel_system.gain_scan(
        "1B", "kp1", np.linspace(0.36, 0.44, 9), speed_rpm=5000.0
    )
    err = scan.relative_error
    assert err[4] < 1e-12  # the nominal point
    assert err[3] < 0.005 and err[5] < 0.005  # +-2.5 %: first order is good
    assert err.max() > 0.01  # but not "negligibly small" over +-10 %
    data = scan.to_dict()
    assert data["max_relative_error"] == pytest.approx(err.max())


@pytest.mark.parametrize("label", ["1B", "1F", "2F", "1C"])
def test_gain_scan_of_a_controlled_model_follows_the_labelled_mode(flywheel, label):
    """Bug fixed: gain_scan kept the k + 1 smallest |lambda| and took the k-th, so
    with integrator modes (1C, small |lambda|, labelled last) it scanned another
    mode. At the nominal gain the scan must give the labelled mode's eigenvalue of
    a fresh solve, and a value away from it must stay near that branch."""
    from dataclasses import replace

    model = replace(
        flywheel, gains={"kp": (0.4, 0.4), "kd": (0.001, 0.001), "ki": (20.0, 20.0)}
    )
    system = model.assemble()
    modes = system.modes(5000.0)
    lam = modes.eigenvalues[modes.index(label)]
    scan = system.gain_scan(label, "kp1", [0.39, 0.4, 0.41], 5000.0)
    assert scan.exact[1] == pytest.approx(lam, rel=1e-10)
    moved = system.modes(5000.0, kp=[0.41, 0.4])
    assert scan.exact[2] == pytest.approx(
        moved.eigenvalues[moved.index(label)], rel=1e-9
    )
