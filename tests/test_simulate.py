"""Time responses of the full FE model (Figs. 8-9) by modal superposition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ambopt import UnstableSystemError, simulate
from ambopt.simulate import TimeResponse
from scipy.integrate import solve_ivp

KP, KD = (0.4, 0.4), (0.001, 0.001)
SPEED = 5000.0


def integrate(system, p0, v0, force, t):
    """solve_ivp (DOP853, tight tolerances) on the real first-order form of
    M p'' + D p' + K p = F with p = y + jz split into real and imaginary parts. The
    FE model's highest modes (~1e6 rad/s) keep the explicit steps short: a window
    of a few milliseconds."""
    M, D, K = system.matrices(SPEED, KP, KD)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])
    b = np.concatenate([np.zeros(n), Minv @ force])
    Ar = np.block([[A.real, -A.imag], [A.imag, A.real]])
    br = np.concatenate([b.real, b.imag])
    x0 = np.concatenate([p0, v0])
    x0r = np.concatenate([x0.real, x0.imag])
    sol = solve_ivp(
        lambda _, x: Ar @ x + br,
        (t[0], t[-1]),
        x0r,
        method="DOP853",
        t_eval=t,
        rtol=1e-10,
        atol=1e-15,
    )
    assert sol.success
    x = sol.y[: 2 * n] + 1j * sol.y[2 * n :]
    return x[system.bearing_dofs]  # displacement rows of the bearings


@pytest.mark.parametrize("scenario", ["levitation", "impulse", "step"])
def test_modal_superposition_equals_solve_ivp(flywheel_system, scenario):
    n = flywheel_system.n_dof
    duration, samples = 0.006, 61
    if scenario == "levitation":
        r = simulate.levitation(
            flywheel_system, SPEED, KP, KD, 0.2e-3, duration, samples
        )
        p0 = np.zeros(n, complex)
        p0[0::2] = 0.2e-3
        v0, f = np.zeros(n), np.zeros(n)
    elif scenario == "impulse":
        r = simulate.impulse(flywheel_system, SPEED, KP, KD, 2, 0.1, duration, samples)
        M = flywheel_system.matrices(SPEED)[0]
        e = np.zeros(n)
        e[flywheel_system.bearing_dofs[1]] = 0.1
        p0, v0, f = np.zeros(n), np.linalg.solve(M, e), np.zeros(n)
    else:
        r = simulate.step(flywheel_system, SPEED, KP, KD, 1, 10.0, duration, samples)
        f = np.zeros(n)
        f[flywheel_system.bearing_dofs[0]] = 10.0
        p0, v0 = np.zeros(n), np.zeros(n)
    ref = integrate(flywheel_system, p0.astype(complex), v0.astype(complex), f, r.t)
    scale = np.abs(ref).max()
    assert np.abs(r.displacement - ref).max() <= 1e-6 * scale
    # the gyroscopic coupling moves z too at speed
    assert np.abs(r.displacement.imag).max() > 1e-4 * scale


def test_initial_and_final_values(flywheel_system):
    """t = 0 reproduces the initial conditions exactly (the modal initial
    conditions of the first-order form); late, the response settles at the
    centre (levitation) or at the static deflection K^-1 F (step)."""
    lev = simulate.levitation(flywheel_system, SPEED, KP, KD, 0.2e-3, 2.0, 2001)
    np.testing.assert_allclose(lev.displacement[:, 0], 0.2e-3, rtol=1e-9)
    assert np.abs(lev.velocity[:, 0]).max() < 1e-9
    # (the barely damped high modes still ring at ~1e-8 of the offset)
    assert np.abs(lev.displacement[:, -1]).max() < 1e-7 * 0.2e-3
    st = simulate.step(flywheel_system, SPEED, KP, KD, 1, 10.0, 2.0, 2001)
    assert np.abs(st.displacement[:, 0]).max() < 1e-15
    K = flywheel_system.matrices(SPEED, KP, KD)[2]
    f = np.zeros(flywheel_system.n_dof)
    f[flywheel_system.bearing_dofs[0]] = 10.0
    static = np.linalg.solve(K, f)[flywheel_system.bearing_dofs]
    np.testing.assert_allclose(
        st.displacement[:, -1], static, atol=1e-7 * np.abs(static).max()
    )
    # statics of a beam on two supports: a force at one support loads only it,
    # F = (k_y + kappa kp) y_1, and the other support does not move
    k1 = flywheel_system.model.bearings[0].position_stiffness + (
        flywheel_system.model.bearings[0].kappa * KP[0]
    )
    assert static[0].real == pytest.approx(10.0 / k1, rel=1e-9)
    assert abs(static[1]) < 1e-9 * abs(static[0])
    # current and force: i = k_c k_s (kp p + kd p'), f = k_i i + k_y p
    b = flywheel_system.model.bearings[0]
    i0 = b.sensor_gain * b.amplifier_gain * KP[0] * 0.2e-3
    assert lev.current[0, 0].real == pytest.approx(i0, rel=1e-9)
    assert lev.force[0, 0].real == pytest.approx(
        b.current_stiffness * i0 + b.position_stiffness * 0.2e-3, rel=1e-9
    )


def test_reduced_model_response_converges_to_the_full_one(flywheel_system):
    full = simulate.impulse(flywheel_system, SPEED, KP, KD, 1, 0.1, 0.2, 4001)
    errors = []
    for n_modes in (4, 10, 20, 40, 88):
        r = simulate.impulse(
            flywheel_system, SPEED, KP, KD, 1, 0.1, 0.2, 4001, n_modes=n_modes
        )
        errors.append(np.abs(r.displacement - full.displacement).max())
    errors = np.array(errors) / np.abs(full.displacement).max()
    assert np.all(np.diff(errors) < 0)  # every mode pair added helps
    assert errors[1] < 0.05 and errors[-1] < 1e-12


def synthetic(y, t, scenario, final=0.0, reference=1.0):
    p = np.asarray(y, complex)[None, :]
    return TimeResponse(
        scenario, 0.0, np.array([1.0, 1.0]), None, t, p, p, p, p,
        np.array([reference]), np.array([final + 0j]),
    )  # fmt: skip


def test_metrics_of_a_known_damped_oscillation():
    """y = exp(-s t) cos(w t): the first minimum is at w t = pi - atan(s / w), of
    depth exp(-s t) w / sqrt(w^2 + s^2); 2 % settling where |y| last exceeds 0.02."""
    s, w = 20.0, 2 * math.pi * 10
    t = np.linspace(0.0, 1.0, 200001)
    y = np.exp(-s * t) * np.cos(w * t)
    m = synthetic(y, t, "levitation").metrics()[0]
    t_min = (math.pi - math.atan(s / w)) / w
    depth = math.exp(-s * t_min) * w / math.hypot(w, s)
    assert m["overshoot_percent"] == pytest.approx(100 * depth, rel=1e-6)
    last = t[np.nonzero(np.abs(y) > 0.02)[0][-1] + 1]
    assert m["settling_time_s"] == pytest.approx(last)
    envelope = -math.log(0.02) / s  # exp(-s t) = 0.02
    assert envelope - math.pi / w <= last <= envelope
    step = synthetic(1 - y, t, "step", final=1.0).metrics()[0]
    assert step["overshoot_percent"] == pytest.approx(m["overshoot_percent"], rel=1e-6)
    not_settled = synthetic(y[:1000], t[:1000], "levitation").metrics()[0]
    assert math.isnan(not_settled["settling_time_s"])


def test_optimized_gains_respond_faster_than_the_start(flywheel_system):
    """The paper's conclusion (Figs. 8-9): faster and less fluctuating."""
    opt_kp, opt_kd = (0.4787, 0.4956), (0.00189, 0.002314)
    for b in (0, 1):
        start = simulate.levitation(flywheel_system, SPEED, KP, KD).metrics()[b]
        opt = simulate.levitation(flywheel_system, SPEED, opt_kp, opt_kd).metrics()[b]
        assert opt["settling_time_s"] < start["settling_time_s"]
        assert opt["overshoot_percent"] < start["overshoot_percent"]


@pytest.mark.parametrize(
    ("scenario", "kwargs", "match"),
    [
        ("levitation", {"duration": 0.0}, "duration"),
        ("levitation", {"duration": math.inf}, "duration"),
        ("levitation", {"samples": 1}, "samples"),
        ("levitation", {"offset": 0.0}, "offset"),
        ("levitation", {"offset": math.nan}, "offset"),
        ("impulse", {"bearing": 3}, r"bearing must be in \[1, 2\]"),
        ("impulse", {"bearing": 1.5}, "bearing must be an integer"),
        ("impulse", {"impulse": math.inf}, "impulse"),
        ("step", {"force": 0.0}, "force"),
        ("levitation", {"n_modes": 0}, "n_modes"),
        ("levitation", {"kp": (0.2, 0.4)}, "unstable"),
    ],
)
def test_bad_input(flywheel_system, scenario, kwargs, match):
    args = {"kp": KP, "kd": KD, **kwargs}
    with pytest.raises(ValueError, match=match):
        getattr(simulate, scenario)(flywheel_system, SPEED, **args)
    assert issubclass(UnstableSystemError, ValueError)


def test_responses_of_a_model_without_nominal_gains():
    """Regression (review): impulse() built M with the model's nominal gains."""
    import ambopt

    data = ambopt.load_model("flywheel").to_dict()
    data.pop("gains")
    system = ambopt.RotorModel.from_dict(data).assemble()
    for call in (simulate.levitation, simulate.impulse, simulate.step):
        r = call(system, SPEED, KP, KD, duration=0.05, samples=501)
        assert np.all(np.isfinite(r.displacement))


def test_step_overshoot_at_the_unloaded_bearing_is_not_a_rounding_residue(
    flywheel_system,
):
    """Regression (review): the other bearing's static deflection is ~1e-15 (a
    rounding residue of zero); its overshoot is undefined, not a percentage."""
    m = simulate.step(flywheel_system, SPEED, KP, KD, 1, 10.0).metrics()
    assert math.isfinite(m[0]["overshoot_percent"])
    assert math.isnan(m[1]["overshoot_percent"])


def test_an_unstable_mode_outside_a_reduced_response_is_still_an_error(
    flywheel_system,
):
    """Regression (review): with n_modes the stability check saw only the
    retained modes."""
    with pytest.raises(UnstableSystemError):
        simulate.levitation(flywheel_system, 0.0, KP, (0.003, -2e-5), n_modes=10)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": [0.0, math.nan]}, "t must be finite"),
        ({"t": [0.0, -1.0]}, "increasing"),
        ({"t": [[0.0, 1.0]]}, "1-D"),
        ({"t": 1.0}, "1-D"),
        ({"reference": 0.0}, "reference must be > 0"),
        ({"scenario": "wobble"}, "scenario must be one of"),
    ],
)
def test_response_checks_its_arguments(flywheel_system, kwargs, match):
    n = flywheel_system.n_dof
    args = {"t": np.linspace(0, 0.01, 11), **kwargs}
    with pytest.raises(ValueError, match=match):
        simulate.response(
            flywheel_system, SPEED, KP, KD, np.zeros(n), np.zeros(n), **args
        )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"duration": None}, "duration must be a real number"),
        ({"duration": "0.1"}, "duration must be a real number"),
        ({"offset": True}, "offset must be a real number"),
        ({"offset": 1e-320}, "offset must be nonzero"),
        ({"samples": 10**7}, r"samples must be in \[2, 200000\]"),
        ({"samples": 2.0}, "samples must be an integer"),
    ],
)
def test_scalars_are_checked(flywheel_system, kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate.levitation(flywheel_system, SPEED, KP, KD, **kwargs)


def test_plot_checks_the_bearing(flywheel_system):
    from ambopt.plot import plot_responses

    r = simulate.levitation(flywheel_system, SPEED, KP, KD, duration=0.01, samples=11)
    for bad in (0, 3, True, 1.0):
        with pytest.raises(ValueError, match="bearing"):
            plot_responses([("start", [r])], bad)
