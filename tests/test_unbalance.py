"""Steady-state unbalance response (ambopt.unbalance) against an independent
real-coordinate model and a time integration.

Reference: the real two-plane FE model of ``reference_models`` with the PD bearings'
stiffness k_y + kappa kp and damping kappa kd on y and z, loaded by the real force
components m e Omega^2 (cos(Omega t + phi), sin(Omega t + phi)) on (y, z) of the
unbalance's node, and solved densely: (-W^2 M + j W (C + W G) + K) Q = F, q(t) =
Re(Q e^{j W t}).  The orbit of a node is the ellipse y = Re(Y e^{jWt}),
z = Re(Z e^{jWt}); its largest radius is sqrt((|Y|^2 + |Z|^2 + |Y^2 + Z^2|) / 2).

Tolerances.  The solve has the conditioning of the receptances in test_margins
(stiffness entries ~1e10 N/m against bearings ~1e5 N/m: a plain LU of the reference
is good to only ~1e-9 at low speed), so the reference refines its solve (two steps
of iterative refinement, residual in long double); it then agrees with ambopt to
<= 9e-12 relative to the largest orbit at a speed, and is compared to 1e-10.  The
peak speed of the orbit radius versus speed is a flat maximum, located to ~1e-8 by
both sides (measured 3e-8; ambopt's golden section stops at 1e-10 of the bracket on
a function smooth to ~1e-14): 1e-6 relative, and so the amplification factor N_c /
(N2 - N1); the half-power speeds are crossings of a steep curve, bisected by ambopt to
1e-9 relative: 5e-9 (measured <= 4.3e-10).
"""

from __future__ import annotations

import math

import ambopt
import numpy as np
import pytest
import reference_models as rm
from ambopt.unbalance import Unbalance, unbalance_response
from conftest import START_KD, START_KP, uniform_shaft
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar
from test_real_model import reference_input

RPM = math.pi / 30.0
RTOL = 1e-10
UNBALANCES = [
    Unbalance(14, 2e-5, 30.0),
    Unbalance(1, 5e-6, -100.0),
]  # flywheel, AMB disk
LIGHT_KD = (3e-4, 3e-4)  # lightly damped: amplification factors ~2.6 .. 4.7


def as_tuples(unbalances):
    return [(u.node, u.amount, math.radians(u.phase_deg)) for u in unbalances]


class RealRotor:
    """Closed-loop real-coordinate matrices of a model at fixed gains."""

    def __init__(self, model, kp, kd):
        self.model, self.kp, self.kd = model, kp, kd
        mats = rm.real_rotor_matrices(*reference_input(model, kp, kd))
        self.M, self.C, self.G, self.K = (mats[k] for k in ("M", "C", "G", "K"))

    def amplitudes(self, rpm, unbalances, refine=2):
        """All real DOF amplitudes Q (q = Re(Q e^{jWt}))."""
        W, u = rpm * RPM, as_tuples(unbalances)
        return rm.unbalance_steady_state(self.M, self.C, self.G, self.K, W, u, refine)

    def orbit(self, rpm, unbalances, nodes, refine=2):
        Q = self.amplitudes(rpm, unbalances, refine)
        nodes = np.asarray(nodes)
        return Q[4 * nodes], Q[4 * nodes + 1]

    def radius(self, rpm, unbalances, node, refine=2):
        Y, Z = self.orbit(rpm, unbalances, [node], refine)
        return float(rm.orbit_radius(Y, Z)[0])


@pytest.fixture(scope="module")
def real_start(flywheel):
    return RealRotor(flywheel, START_KP, START_KD)


@pytest.fixture(scope="module")
def real_light(flywheel):
    return RealRotor(flywheel, START_KP, LIGHT_KD)


# ---------------------------------------------------------------------------
# Steady state against the real model
# ---------------------------------------------------------------------------
SPEEDS = [-3000.0, 500.0, 1100.0, 3000.0, 12000.0, 30000.0]
NODES = [0, 4, 10, 14, 18, 21]


def test_orbits_equal_real_steady_state(real_start, flywheel_system):
    got = unbalance_response(
        flywheel_system, SPEEDS, UNBALANCES, START_KP, START_KD, nodes=NODES
    )
    assert got.U.shape == (len(SPEEDS), len(NODES)) and got.nodes == NODES
    np.testing.assert_array_equal(got.speeds_rpm, SPEEDS)
    for i, speed in enumerate(SPEEDS):
        Y, Z = real_start.orbit(speed, UNBALANCES, NODES)
        scale = np.abs(Y).max()
        # isotropic rotor: circular forward orbits z = -j y, so p = y + j z = Y e^{jWt}
        assert np.abs(Z + 1j * Y).max() < RTOL * scale
        assert np.abs(got.U[i] - Y).max() < RTOL * scale
        np.testing.assert_allclose(got.amplitude[i], rm.orbit_radius(Y, Z), rtol=RTOL)
        big = np.abs(Y) > 1e-3 * scale
        dphase = np.angle(
            np.exp(1j * np.radians(got.phase_deg[i] - np.degrees(np.angle(Y))))
        )
        assert np.abs(dphase[big]).max() < 1e-7


def test_bearing_force_and_current(real_start, flywheel, flywheel_system):
    """Defaults (bearing nodes, model gains); the force on the rotor is
    -(k_y + kappa kp) x - kappa kd x' on each axis, the current
    -k_s k_c (kp x + kd x'): amplitudes of their rotating (y, z) pairs."""
    speeds = [700.0, 4000.0, 25000.0]
    got = unbalance_response(flywheel_system, speeds, UNBALANCES)
    bearing_nodes = [b.node for b in flywheel.bearings]
    assert got.nodes == bearing_nodes
    nb = len(bearing_nodes)
    assert got.force.shape == got.current.shape == (len(speeds), nb)
    for i, speed in enumerate(speeds):
        W = speed * RPM
        Y, Z = real_start.orbit(speed, UNBALANCES, bearing_nodes)
        assert np.abs(got.U[i] - Y).max() < RTOL * np.abs(Y).max()
        for b, brg in enumerate(flywheel.bearings):
            kp, kd = START_KP[b], START_KD[b]
            stiffness = brg.position_stiffness + brg.kappa * kp  # the net spring
            fy = -(stiffness + 1j * W * brg.kappa * kd) * Y[b]
            fz = -(stiffness + 1j * W * brg.kappa * kd) * Z[b]
            gain = brg.sensor_gain * brg.amplifier_gain
            iy = -gain * (kp + 1j * W * kd) * Y[b]
            iz = -gain * (kp + 1j * W * kd) * Z[b]
            assert abs(abs(iy) - abs(iz)) < RTOL * abs(iy)  # per-axis current amplitude
            force = rm.orbit_radius(fy, fz)
            assert got.force[i, b] == pytest.approx(force, rel=RTOL)
            assert got.current[i, b] == pytest.approx(abs(iy), rel=RTOL)
            # kappa = k_i k_s k_c
            assert brg.kappa == pytest.approx(brg.current_stiffness * gain, rel=1e-14)


def test_linearity_and_zero_speed(flywheel_system):
    speeds = [0.0, 2500.0, 9000.0]
    both = unbalance_response(flywheel_system, speeds, UNBALANCES, nodes=NODES).U
    one = unbalance_response(flywheel_system, speeds, UNBALANCES[0], nodes=NODES).U
    two = unbalance_response(flywheel_system, speeds, [UNBALANCES[1]], nodes=NODES).U
    np.testing.assert_allclose(both, one + two, rtol=0, atol=1e-12 * np.abs(both).max())
    assert np.all(both[0] == 0)  # no rotation, no unbalance force
    u = UNBALANCES[0]
    turned = unbalance_response(
        flywheel_system,
        speeds,
        Unbalance(u.node, 3 * u.amount, u.phase_deg + 90.0),
        nodes=NODES,
    ).U
    np.testing.assert_allclose(
        turned, 3j * one, rtol=0, atol=1e-12 * np.abs(turned).max()
    )


def small_rotor():
    """A two-element shaft with a disk in the middle and AMBs at the ends: every
    closed-loop mode decays faster than exp(-78 t) (checked below)."""
    shaft = uniform_shaft(length=0.4, outer_radius=0.015, elements=2)
    bearings = [
        ambopt.MagneticBearing(
            node=n,
            current_stiffness=52.3,
            position_stiffness=-1.3e5,
            sensor_gain=5000.0,
            amplifier_gain=2.0,
        )
        for n in (0, 2)
    ]
    return ambopt.RotorModel(
        sections=shaft.sections,
        disks=[
            ambopt.Disk(node=1, mass=2.0, polar_inertia=0.004, diametral_inertia=0.002)
        ],
        bearings=bearings,
        gains={"kp": (0.4, 0.4), "kd": (0.002, 0.002)},
    )


def test_time_integration_reaches_the_steady_state():
    model = small_rotor()
    system = model.assemble()
    kp, kd = model.gains["kp"], model.gains["kd"]
    ref = RealRotor(model, kp, kd)
    speed = 6000.0
    W = speed * RPM
    unbalances = [Unbalance(1, 1e-4, 40.0), Unbalance(2, 3e-5, -120.0)]
    D = ref.C + W * ref.G
    n = ref.M.shape[0]
    s = rm.quadratic_eigenvalues(ref.M, D, ref.K)
    decay = -s.real.max()
    assert decay > 50.0
    Minv = np.linalg.inv(ref.M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ ref.K, -Minv @ D]])
    B = Minv @ rm.unbalance_forces(n, W, as_tuples(unbalances))

    def rhs(t, x):
        return A @ x + np.concatenate([np.zeros(n), (B * np.exp(1j * W * t)).real])

    period = 2 * math.pi / W
    t_end = math.ceil(21.0 / decay / period) * period  # transient < exp(-21) ~ 1e-9
    sol = solve_ivp(
        rhs,
        (0.0, t_end),
        np.zeros(2 * n),
        method="LSODA",
        rtol=1e-10,
        atol=1e-18,
        dense_output=True,
    )
    assert sol.success
    t = np.linspace(t_end - period, t_end, 200, endpoint=False)
    x = sol.sol(t)
    nodes = [0, 1, 2]
    got = unbalance_response(system, [speed], unbalances, nodes=nodes)
    for k, node in enumerate(nodes):
        p = x[4 * node] + 1j * x[4 * node + 1]  # y + j z in time
        U = got.U[0, k]
        # the whole orbit, not just its radius: p(t) = U e^{j W t}
        # transient left ~ exp(-21) ~ 8e-10 of the start-up, LSODA rtol 1e-10
        # (measured: <= 1e-9)
        assert np.abs(p - U * np.exp(1j * W * t)).max() < 1e-8 * abs(U)
        assert np.abs(p).max() == pytest.approx(got.amplitude[0, k], rel=1e-8)


# ---------------------------------------------------------------------------
# Peaks, half-power amplification factor, separation margin
# ---------------------------------------------------------------------------
def reference_peaks(real, unbalances, node, lo, hi, n=1500):
    """Every interior local maximum of the orbit radius over [lo, hi] rpm: a fine
    scan refined by bounded Brent, half-power speeds by brentq; (Nc, peak, N1, N2),
    N1/N2 None when outside [lo, hi]."""
    v = np.linspace(lo, hi, n)
    a = np.array([real.radius(x, unbalances, node, refine=0) for x in v])  # candidates
    out = []
    for i in np.nonzero((a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:]))[0] + 1:
        res = minimize_scalar(
            lambda x: -real.radius(x, unbalances, node),
            bounds=(v[i - 1], v[i + 1]),
            method="bounded",
            options={"xatol": 1e-10 * v[i]},
        )
        nc, peak = float(res.x), float(-res.fun)
        level = peak / math.sqrt(2.0)

        def excess(x, level=level):
            return real.radius(x, unbalances, node) - level

        left = np.nonzero((a < level) & (v < nc))[0]
        right = np.nonzero((a < level) & (v > nc))[0]
        n1 = None if left.size == 0 else brentq(excess, v[left[-1]], nc, xtol=1e-12)
        n2 = None if right.size == 0 else brentq(excess, nc, v[right[0]], xtol=1e-12)
        out.append((nc, peak, n1, n2))
    return out


def test_peaks_half_power_and_separation_margin(real_light, flywheel_system):
    speeds = np.linspace(300.0, 8000.0, 40)  # 197 rpm apart: coarse
    nodes = [4, 18]
    got = unbalance_response(
        flywheel_system, speeds, UNBALANCES, START_KP, LIGHT_KD, nodes=nodes
    )
    peaks = got.peaks((3000.0, 6000.0))
    for node in nodes:
        mine = reference_peaks(real_light, UNBALANCES, node, 300.0, 8000.0)
        theirs = [p for p in peaks if p["node"] == node]
        assert len(theirs) == len(mine) >= 1
        for p, (nc, peak, n1, n2) in zip(theirs, mine, strict=True):
            assert p["speed_rpm"] == pytest.approx(nc, rel=1e-6)
            assert p["amplitude"] == pytest.approx(peak, rel=RTOL)
            assert p["half_power_rpm"] == pytest.approx([n1, n2], rel=5e-9)
            af = nc / (n2 - n1)
            assert p["amplification_factor"] == pytest.approx(af, rel=1e-6)
            assert p["separation_margin_pct"] == pytest.approx(
                100 * (3000.0 - p["speed_rpm"]) / 3000.0, rel=1e-12
            )
    # node 4 (bearing 1): one clear resonance, AF ~ 2.6
    (p4,) = [p for p in peaks if p["node"] == 4]
    assert 2.0 < p4["amplification_factor"] < 3.5
    # separation margin below, inside and above the operating range
    nc = p4["speed_rpm"]
    for rng, expected in [
        ((2000.0, 5000.0), 100 * (2000.0 - nc) / 2000.0),
        ((1000.0, 2000.0), 0.0),
        ((nc, nc), 0.0),
        ((500.0, 1000.0), 100 * (nc - 1000.0) / 1000.0),
    ]:
        (q,) = [p for p in got.peaks(rng) if p["node"] == 4]
        assert q["separation_margin_pct"] == pytest.approx(
            expected, rel=1e-12, abs=1e-12
        )
    # no range: no margin
    assert all(p["separation_margin_pct"] is None for p in got.peaks())


def test_half_power_outside_the_speed_range_is_none(real_light, flywheel_system):
    # The peak at ~1363 rpm (bearing 1) is found, but its lower half-power speed
    # (~1065 rpm) is below the first speed.
    speeds = np.linspace(1200.0, 4000.0, 30)
    got = unbalance_response(
        flywheel_system, speeds, UNBALANCES, START_KP, LIGHT_KD, nodes=[4]
    )
    (p,) = got.peaks()
    ((nc, peak, _, _),) = reference_peaks(real_light, UNBALANCES, 4, 300.0, 4000.0, 600)
    assert p["speed_rpm"] == pytest.approx(nc, rel=1e-6)
    assert p["amplitude"] == pytest.approx(peak, rel=RTOL)
    assert p["half_power_rpm"] is None and p["amplification_factor"] is None
    # A monotone stretch has no peak.
    assert (
        unbalance_response(
            flywheel_system,
            [3000.0, 4000.0, 5000.0],
            UNBALANCES,
            START_KP,
            LIGHT_KD,
            nodes=[4],
        ).peaks()
        == []
    )


def test_to_dict(flywheel_system):
    speeds = [1000.0, 2000.0, 3000.0]
    got = unbalance_response(flywheel_system, speeds, UNBALANCES, nodes=[4, 14])
    d = got.to_dict((1500.0, 2500.0))
    assert d["unbalances"] == [
        {"node": 14, "amount": 2e-5, "phase_deg": 30.0},
        {"node": 1, "amount": 5e-6, "phase_deg": -100.0},
    ]
    assert len(d["rows"]) == 6 and len(d["bearings"]) == 6
    row = d["rows"][3]  # speed 2000, node 14
    assert row["speed_rpm"] == 2000.0 and row["node"] == 14
    assert row["amplitude"] == got.amplitude[1, 1]
    assert row["phase_deg"] == got.phase_deg[1, 1]
    b = d["bearings"][5]
    assert (b["speed_rpm"], b["bearing"]) == (3000.0, 2)
    assert (b["force"], b["current"]) == (got.force[2, 1], got.current[2, 1])
    assert d["peaks"] == got.peaks((1500.0, 2500.0))


# ---------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------
def one_line_value_error(call, *names):
    with pytest.raises(ValueError, match=names[0]) as info:
        call()
    message = str(info.value)
    assert message and "\n" not in message
    for name in names:
        assert name in message, message


@pytest.mark.parametrize(
    ("unbalances", "name"),
    [
        (Unbalance(22, 1e-5), "node"),
        (Unbalance(-1, 1e-5), "node"),
        (Unbalance(2.0, 1e-5), "node"),
        (Unbalance(True, 1e-5), "node"),
        (Unbalance(3, 0.0), "amount"),
        (Unbalance(3, -1e-5), "amount"),
        (Unbalance(3, math.nan), "amount"),
        (Unbalance(3, math.inf), "amount"),
        (Unbalance(3, 1e-5, math.nan), "phase"),
        ([], "unbalances"),
        ([Unbalance(3, 1e-5), (3, 1e-5)], "unbalances"),
        ("node 3", "unbalances"),
    ],
)
def test_bad_unbalances(flywheel_system, unbalances, name):
    one_line_value_error(
        lambda: unbalance_response(flywheel_system, [1000.0], unbalances), name
    )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"speeds_rpm": []}, "speeds_rpm"),
        ({"speeds_rpm": [1000.0, math.nan]}, "speeds_rpm"),
        ({"nodes": [22]}, "nodes"),
        ({"nodes": [-1]}, "nodes"),
        ({"nodes": [1.0]}, "nodes"),
        ({"nodes": [4, True]}, "nodes"),
        ({"kp": (0.4,)}, "kp"),
        ({"kd": (0.001, math.nan)}, "kd"),
        ({"threads": -2}, "threads"),
    ],
)
def test_bad_arguments(flywheel_system, kwargs, name):
    args = {"speeds_rpm": [1000.0], **kwargs}
    speeds = args.pop("speeds_rpm")
    one_line_value_error(
        lambda: unbalance_response(flywheel_system, speeds, UNBALANCES, **args), name
    )


@pytest.mark.parametrize(
    "rng", [(0.0, 100.0), (200.0, 100.0), (math.nan, 100.0), (-5.0, 5.0)]
)
def test_bad_operating_range(flywheel_system, rng):
    got = unbalance_response(flywheel_system, [1000.0, 1500.0, 2000.0], UNBALANCES)
    one_line_value_error(lambda: got.peaks(rng), "operating_range_rpm")


def test_descending_speeds_give_the_peaks_of_ascending_ones(flywheel_system):
    """The response is listed by ascending speed whatever the order given (peaks
    are found between neighbours; found by the independent tests)."""
    v = np.linspace(300.0, 8000.0, 40)
    ub = [Unbalance(14, 2e-5, 30.0), Unbalance(1, 5e-6, -100.0)]
    up = unbalance_response(flywheel_system, v, ub, (0.4, 0.4), (3e-4, 3e-4), nodes=[4])
    down = unbalance_response(
        flywheel_system, v[::-1], ub, (0.4, 0.4), (3e-4, 3e-4), nodes=[4]
    )
    np.testing.assert_array_equal(down.speeds_rpm, v)
    assert down.peaks() == up.peaks()
    assert all(p["amplification_factor"] is None or p["amplification_factor"] > 0
               for p in up.peaks())  # fmt: skip


def test_an_unstable_closed_loop_has_no_steady_state(flywheel_system):
    from ambopt.errors import UnstableSystemError

    with pytest.raises(UnstableSystemError, match="unstable"):
        unbalance_response(
            flywheel_system,
            [0.0, 1000.0],
            Unbalance(14, 1e-5),
            (0.1, 0.4),
            (1e-3, 1e-3),
        )
