"""ISO 14839-3 sensitivity functions and their peaks (ambopt.margins) against an
independent real-coordinate model.

The reference is the real two-plane FE model of ``reference_models`` (DOFs
[y, z, theta_y, theta_z] per node), fed with the flywheel's data by
``reference_input``; nothing of ambopt is used to build it.  The plant G is the real
transfer matrix from forces on the control axes [y_1 .. y_nb, z_1 .. z_nb] to their
displacements for the rotor with the position stiffness k_y only, solved densely
(numpy LU) at every frequency; C = diag(kappa_b (kp_b + kd_b s)) on both axes of a
bearing; S = (I + G C)^-1.

Tolerances.  The real model's stiffness has entries ~1e10 N/m while the bearings
hold the rigid-body modes with ~1e5 N/m, so below ~100 Hz the receptance is a
difference of large numbers.  A plain dense LU of the reference is then good to only
~1e-9 relative (it differs from ambopt, and from its own refined solution, by up to
1e-9), so the reference refines its solves (two steps of iterative refinement with
the residual in long double, ``rm.real_receptance(refine=2)``) and so solves its own
double-precision matrices to ~1e-14.  What remains is how the two independent
assemblies round the model: measured <= 1.5e-11 relative per unit of max(1, |T|)
(a relative error e of G gives dS / S = -e T), 6e-11 plain relative near the lightly
damped peaks; above ~200 Hz ~1e-13.  S, T and G_o are compared to 1e-10 relative
times max(1, |T|) (the tests pass at 3e-11; for scale, a random one-ulp perturbation
of every matrix entry moves S by up to 1.1e-9, so much coarser roundings in a
future assembly could need a looser bound).  The peak value is a maximum,
first-order insensitive to the frequency, so it has the same floor: 1e-10 relative
(measured: <= 7e-12).  The peak frequency is set by the shape of |S| near
the maximum, and the smooth model-to-model offset above moves it only by ~(its
slope) / (curvature) ~ 1e-9; what limits it is the jitter of |S| from one frequency
to the next, delta ~ 1e-13 on both sides (ambopt's band LU: 5e-14; the reference's
refinement uses LU solves with two steps of iterative refinement in long double,
6e-14 - a plain LU jitters by 1.2e-10 here): with
kappa = -d^2 ln|S| / d(ln f)^2 at the peak, df/f ~ sqrt(2 delta / kappa), so the
frequencies are compared to max(1e-6, 4 sqrt(2 delta / kappa)).  And the
reference's |S| at ambopt's frequency must be within 1e-11 of the reference's peak
(at df/f = 1e-6 a peak with kappa ~ 3 drops by ~2e-12).
"""

from __future__ import annotations

import math

import ambopt
import numpy as np
import pytest
import reference_models as rm
import scipy.signal
from ambopt import _core
from ambopt.margins import axis_responses, check_limits, sensitivity_margins, zone
from conftest import START_KD, START_KP
from test_real_model import reference_input

RPM = math.pi / 30.0
LIGHT_KP, LIGHT_KD = (0.5, 0.35), (3e-4, 2e-4)  # lightly damped: peaks of ~9 and ~17
RTOL_S = 1e-10
RTOL_PEAK = 1e-10
NOISE = 1e-13  # jitter of |S| from one frequency to the next, both sides


class RealLoops:
    """The control loops of a model, in real coordinates, from reference_models."""

    def __init__(self, model: ambopt.RotorModel):
        self.model = model
        self.nb = len(model.bearings)
        zero = (0.0,) * self.nb
        plant = rm.real_rotor_matrices(*reference_input(model, zero, zero))
        self.M, self.C, self.G, self.K = (plant[k] for k in ("M", "C", "G", "K"))
        assert not self.C.any()  # k_y only: no damping in the plant
        self.nodes = [b.node for b in model.bearings]
        self.kappa = np.array([b.kappa for b in model.bearings])
        self.axes = rm.axis_dofs(self.nodes)  # [y_1 .. y_nb, z_1 .. z_nb]

    def plant(self, rpm, s, refine=2):
        """G(s): real receptance of the control axes, k_y only."""
        D = self.C + rpm * RPM * self.G
        return rm.real_receptance(self.M, D, self.K, self.axes, s, refine=refine)

    def closed_loop_matrices(self, kp, kd, skip=()):
        """M, C, G, K with the PD bearings' stiffness kappa kp and damping kappa kd
        on every control axis except the axis indices in ``skip``."""
        K, C = self.K.copy(), self.C.copy()
        for i, dof in enumerate(self.axes):
            if i in skip:
                continue
            b = i % self.nb
            K[dof, dof] += self.kappa[b] * kp[b]
            C[dof, dof] += self.kappa[b] * kd[b]
        return self.M, C, self.G, K

    def closed_receptance(self, rpm, s, kp, kd, skip=(), refine=2):
        M, C, G, K = self.closed_loop_matrices(kp, kd, skip)
        D = C + rpm * RPM * G
        return rm.real_receptance(M, D, K, self.axes, s, refine=refine)

    def controller(self, s, kp, kd):
        return rm.pd_axis_gains(self.kappa, kp, kd, s)

    def sensitivity(self, rpm, f_hz, kp, kd, side="output", refine=2):
        """Full S matrices (n_f, 2 nb, 2 nb) at f_hz."""
        s = 2j * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float))
        G = self.plant(rpm, s, refine)
        return rm.loop_sensitivity(G, self.controller(s, kp, kd), side)

    def s_diag(self, rpm, f_hz, kp, kd, refine=2):
        S = self.sensitivity(rpm, f_hz, kp, kd, refine=refine)
        return np.diagonal(S, axis1=1, axis2=2)

    def peaks(self, rpm, kp, kd, band=(1.0, 1e4), n=2000):
        """(peak, frequency [Hz], curvature) of every axis [y_1 .. y_nb, z_1 .. z_nb]:
        a log scan of n points, the largest local maxima refined by bounded Brent
        on smooth (iteratively refined) solves; curvature = -d^2 ln|S| / d(ln f)^2
        at the peak (inf for a maximum at a band edge)."""
        x = np.geomspace(*band, n)
        grid = np.abs(self.s_diag(rpm, x, kp, kd, refine=0))  # candidates only
        out = []
        for i in range(2 * self.nb):

            def size(f, i=i):
                return np.abs(self.s_diag(rpm, f, kp, kd)[:, i])

            peak, f0 = rm.scan_maximum(size, x, grid[:, i])
            if f0 in (x[0], x[-1]):
                peak, curvature = float(size(np.array([f0]))[0]), math.inf
            else:
                h = 1e-3
                lo, hi = np.log(size(np.array([f0 * (1 - h), f0 * (1 + h)])))
                curvature = -(lo + hi - 2 * np.log(peak)) / np.log1p(h) ** 2
            out.append((peak, f0, curvature))
        return out


@pytest.fixture(scope="module")
def loops(flywheel) -> RealLoops:
    return RealLoops(flywheel)


def frequency_grid():
    return np.concatenate([[0.0], np.geomspace(1.0, 1e4, 60), [17.6, 18.4, 407.0]])


# ---------------------------------------------------------------------------
# 1. S, T, G_o on a frequency grid
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("speed", "kp", "kd"),
    [
        (0.0, START_KP, START_KD),
        (5000.0, START_KP, START_KD),
        (20000.0, START_KP, START_KD),
        (-20000.0, START_KP, START_KD),
        (20000.0, LIGHT_KP, LIGHT_KD),
    ],
)
def test_axis_sensitivity_equals_real_model(loops, flywheel_system, speed, kp, kd):
    f = frequency_grid()
    ref = loops.s_diag(speed, f, kp, kd)  # (n_f, 2 nb): y axes then z axes
    got = axis_responses(flywheel_system, speed, kp, kd, frequency_hz=f)
    nb = loops.nb
    assert got.S.shape == (f.size, nb)
    np.testing.assert_array_equal(got.frequency_hz, f)
    for axis in (slice(0, nb), slice(nb, 2 * nb)):  # y, then z
        S = ref[:, axis]
        # dS = -S (dG G^-1) (I - S): the relative error of S is |T| times that of G
        tol = RTOL_S * np.abs(S) * np.maximum(1.0, np.abs(1 - S))
        np.testing.assert_array_less(np.abs(got.S - S), tol)
        np.testing.assert_array_less(np.abs(got.T - (1 - S)), tol)
        np.testing.assert_array_less(np.abs(got.Go - (1 / S - 1)), tol / np.abs(S) ** 2)


def test_default_frequency_grid_and_dict(loops, flywheel_system):
    got = axis_responses(flywheel_system, 3000.0)  # model's gains (START)
    np.testing.assert_allclose(
        got.frequency_hz, np.geomspace(1.0, 1e4, 1000), rtol=1e-15
    )
    ref = loops.s_diag(3000.0, got.frequency_hz[::50], START_KP, START_KD)[
        :, : loops.nb
    ]
    assert np.abs(got.S[::50] - ref).max() < RTOL_S * np.abs(ref).min()
    d = got.to_dict()
    assert d["speed_rpm"] == 3000.0 and len(d["frequency_hz"]) == 1000
    assert len(d["S"]) == loops.nb and len(d["S"][0]) == 1000
    assert complex(*d["S"][1][7]) == got.S[7, 1]


@pytest.mark.parametrize("speed", [0.0, 20000.0])
def test_second_route_and_symmetries_of_the_real_loops(loops, flywheel_system, speed):
    """S = I - G_cl C from the closed-loop dynamic stiffness equals (I + G C)^-1; the
    y and z axes of a bearing have the same S; input side = output side on the
    diagonal; the real plant has the [[A, -B], [B, A]] structure."""
    kp, kd = START_KP, START_KD
    f = np.geomspace(1.0, 1e4, 40)
    s = 2j * np.pi * f
    nb = loops.nb
    out_side = loops.sensitivity(speed, f, kp, kd, "output")
    in_side = loops.sensitivity(speed, f, kp, kd, "input")
    c = loops.controller(s, kp, kd)
    route2 = (
        np.eye(2 * nb)[None] - loops.closed_receptance(speed, s, kp, kd) * c[:, None, :]
    )
    scale = np.abs(out_side).max(axis=(1, 2))[:, None, None]
    assert (np.abs(route2 - out_side) / scale).max() < RTOL_S
    d_out = np.diagonal(out_side, axis1=1, axis2=2)
    d_in = np.diagonal(in_side, axis1=1, axis2=2)
    d_2 = np.diagonal(route2, axis1=1, axis2=2)
    assert (np.abs(d_in - d_out) / np.abs(d_out)).max() < RTOL_S
    assert (
        np.abs(d_out[:, :nb] - d_out[:, nb:]) / np.abs(d_out[:, :nb])
    ).max() < RTOL_S
    got = axis_responses(flywheel_system, speed, kp, kd, frequency_hz=f).S
    for d in (d_2[:, :nb], d_2[:, nb:], d_in[:, nb:]):
        assert (np.abs(got - d) / np.abs(d)).max() < RTOL_S
    # Real plant structure: Y = A F_y, Z = B F_y, Y = -B F_z, Z = A F_z.
    Gp = loops.plant(speed, s)
    A, B = Gp[:, :nb, :nb], Gp[:, nb:, :nb]
    gscale = np.abs(Gp).max()
    assert np.abs(Gp[:, nb:, nb:] - A).max() < 1e-9 * gscale
    assert np.abs(Gp[:, :nb, nb:] + B).max() < 1e-9 * gscale
    if speed == 0.0:
        assert np.abs(B).max() < 1e-12 * gscale  # no y-z coupling at rest
    else:
        assert np.abs(B).max() > 1e-3 * gscale  # gyroscopic coupling


@pytest.mark.parametrize("s", [2j * np.pi * 18.0, -40.0 + 900.0j, 35.0 - 2.0e4j])
def test_bearing_receptance_is_the_real_models_A_plus_jB(loops, flywheel_system, s):
    """_core.bearing_receptance H(s) (complex coordinates) = A + j B of the real
    receptance: a real force on y gives p = y + j z = (A + j B) F_y."""
    kp, kd, speed = START_KP, START_KD, 12000.0
    nb = loops.nb
    g = np.array([*kp, *kd])
    for closed in (False, True):
        H = np.asarray(
            _core.bearing_receptance(flywheel_system._core, speed * RPM, g, s, closed)
        )
        if closed:
            Gr = loops.closed_receptance(speed, s, kp, kd)
        else:
            Gr = loops.plant(speed, s)
        ref = Gr[:nb, :nb] + 1j * Gr[nb:, :nb]
        assert np.abs(H - ref).max() < RTOL_S * np.abs(ref).max()


@pytest.mark.parametrize("axis", [0, 3])  # y of bearing 1, z of bearing 2
def test_open_loop_with_the_other_loops_closed(loops, flywheel_system, axis):
    """G_o of an axis = c_i(s) x (receptance of axis i with every other loop closed),
    from the real model with the controller on all axes but i; ambopt's 1/S - 1."""
    kp, kd, speed = START_KP, START_KD, 20000.0
    f = np.geomspace(1.0, 1e4, 40)
    s = 2j * np.pi * f
    H = loops.closed_receptance(speed, s, kp, kd, skip=(axis,))[:, axis, axis]
    Go = loops.controller(s, kp, kd)[:, axis] * H
    got = axis_responses(flywheel_system, speed, kp, kd, frequency_hz=f)
    b = axis % loops.nb
    np.testing.assert_array_less(np.abs(got.Go[:, b] - Go), RTOL_S * np.abs(1 + Go))
    np.testing.assert_array_less(
        np.abs(got.S[:, b] - 1 / (1 + Go)), RTOL_S * np.abs(1 / (1 + Go))
    )


# ---------------------------------------------------------------------------
# 2. Peaks, zones, limits
# ---------------------------------------------------------------------------
def assert_peaks_match(got_axes, ref, loops, rpm, kp, kd):
    """got_axes: Margins.axes (bearing 1 y, 1 z, 2 y, 2 z, ...); ref: RealLoops.peaks
    (y_1 .. y_nb, z_1 .. z_nb)."""
    nb = loops.nb
    assert [(a.bearing, a.axis) for a in got_axes] == [
        (b + 1, ax) for b in range(nb) for ax in ("y", "z")
    ]
    for a in got_axes:
        i = (a.bearing - 1) + (nb if a.axis == "z" else 0)
        peak, f0, curvature = ref[i]
        assert abs(a.peak - peak) <= RTOL_PEAK * peak, (a, peak)
        tol_f = max(1e-6, 4 * math.sqrt(2 * NOISE / curvature))
        assert abs(a.frequency_hz - f0) <= tol_f * f0, (a, f0, tol_f)
        # the reference's |S| at ambopt's frequency is the reference's peak
        at = abs(loops.s_diag(rpm, [a.frequency_hz], kp, kd)[0, i])
        assert at >= peak * (1 - 1e-11), (a, at, peak)


@pytest.mark.parametrize(
    ("speed", "kp", "kd"),
    [
        (0.0, START_KP, START_KD),
        (7000.0, START_KP, START_KD),
        (20000.0, START_KP, START_KD),
        (13000.0, LIGHT_KP, LIGHT_KD),
    ],
)
def test_peaks_equal_dense_scan_of_real_model(loops, flywheel_system, speed, kp, kd):
    ref = loops.peaks(speed, kp, kd)
    (margins,) = sensitivity_margins(flywheel_system, [speed], kp, kd)
    assert margins.speed_rpm == speed
    np.testing.assert_array_equal(margins.gains, [*kp, *kd])
    assert_peaks_match(margins.axes, ref, loops, speed, kp, kd)
    for a in margins.axes:
        assert a.zone == (
            "A" if a.peak <= 3 else "B" if a.peak <= 4 else "C" if a.peak <= 5 else "D"
        )
        assert a.peak_db == pytest.approx(20 * math.log10(a.peak), rel=1e-14)


def test_band_edge_and_narrow_resonance_peaks(loops, flywheel_system):
    # Band starting at 25 Hz, above the main hump (~18 Hz): |S| decreases from the
    # band's lower edge, so the peak is at the edge, with the value there.
    (m,) = sensitivity_margins(flywheel_system, [0.0], band_hz=(25.0, 1e4))
    edge = np.abs(loops.s_diag(0.0, [25.0], START_KP, START_KD))[0]
    for a in m.axes:
        i = (a.bearing - 1) + (loops.nb if a.axis == "z" else 0)
        assert a.frequency_hz == pytest.approx(25.0, rel=1e-12)
        assert a.peak == pytest.approx(edge[i], rel=RTOL_PEAK)
    # From 150 Hz on, lightly damped: bearing 2's peak is a flexible-mode resonance
    # (~390 Hz, half-power width ~1%); the reference scan uses 3000 points (0.12 %).
    band = (150.0, 1e4)
    ref = loops.peaks(0.0, LIGHT_KP, LIGHT_KD, band=band, n=3000)
    (m,) = sensitivity_margins(flywheel_system, 0.0, LIGHT_KP, LIGHT_KD, band_hz=band)
    assert_peaks_match(m.axes, ref, loops, 0.0, LIGHT_KP, LIGHT_KD)
    assert 300.0 < m.axes[2].frequency_hz < 500.0 and m.axes[2].peak > 1.1


def test_many_speeds_threads_order_and_repeats(flywheel_system):
    speeds = [20000.0, 0.0, 5000.0, 0.0, -5000.0]
    one = sensitivity_margins(flywheel_system, speeds, threads=1)
    two = sensitivity_margins(flywheel_system, np.array(speeds), threads=2)
    assert [m.speed_rpm for m in one] == speeds
    for a, b in zip(one, two, strict=True):
        assert [x.peak for x in a.axes] == [x.peak for x in b.axes]
        assert [x.frequency_hz for x in a.axes] == [x.frequency_hz for x in b.axes]
    assert [x.peak for x in one[1].axes] == [x.peak for x in one[3].axes]
    # Reversing the spin mirrors the rotor (z -> -z): each axis keeps its |S|.
    for a, b in zip(one[2].axes, one[4].axes, strict=True):
        assert a.peak == pytest.approx(b.peak, rel=1e-9)
        assert a.frequency_hz == pytest.approx(b.frequency_hz, rel=1e-5)
    (scalar,) = sensitivity_margins(flywheel_system, 5000.0)
    assert [x.peak for x in scalar.axes] == [x.peak for x in one[2].axes]


def own_zone(peak, limits):
    a, b, c = limits
    return "A" if peak <= a else "B" if peak <= b else "C" if peak <= c else "D"


def test_zones_limits_worst_dict_and_table(flywheel_system):
    (m,) = sensitivity_margins(flywheel_system, [0.0])
    peaks = [a.peak for a in m.axes]
    assert m.worst.peak == max(peaks)
    assert m.worst.bearing == 2 and m.zone == own_zone(max(peaks), (3, 4, 5)) == "B"
    # Limits that put the same peaks in every zone.
    p1, p2 = m.axes[0].peak, m.axes[2].peak  # ~2.905 and ~3.112
    for limits, zones in [
        ((1.5, 2.0, 2.5), ("D", "D")),
        ((2.0, 2.95, 3.5), ("B", "C")),
        ((2.5, 3.0, 3.05), ("B", "D")),
        ((3.2, 4.0, 5.0), ("A", "A")),
        ((p1, p2, 4.0), ("A", "B")),  # a boundary belongs to the better zone
    ]:
        (mm,) = sensitivity_margins(flywheel_system, [0.0], limits=limits)
        assert mm.limits == tuple(float(x) for x in limits)
        assert (mm.axes[0].zone, mm.axes[2].zone) == zones
        assert (mm.axes[1].zone, mm.axes[3].zone) == zones
        assert mm.zone == own_zone(max(peaks), limits)
        assert [a.peak for a in mm.axes] == peaks
    d = m.to_dict()
    assert (
        d["speed_rpm"] == 0.0
        and d["kp"] == list(START_KP)
        and d["kd"] == list(START_KD)
    )
    assert d["limits"] == {"A/B": 3.0, "B/C": 4.0, "C/D": 5.0}
    assert [x["peak"] for x in d["axes"]] == peaks
    assert d["axes"][2] == {
        "bearing": 2,
        "axis": "y",
        "peak": p2,
        "peak_db": pytest.approx(20 * math.log10(p2), rel=1e-15),
        "frequency_hz": m.axes[2].frequency_hz,
        "zone": "B",
    }
    table = m.table().splitlines()
    assert len(table) == 2 + len(m.axes)
    assert table[4].split() == [
        "2",
        "y",
        f"{p2:.4f}",
        f"{20 * math.log10(p2):.2f}",
        f"{m.axes[2].frequency_hz:.2f}",
        "B",
    ]


def test_zone_function_boundaries():
    assert zone(1.0) == "A" and zone(3.0) == "A" and zone(math.nextafter(3.0, 9)) == "B"
    assert zone(4.0) == "B" and zone(4.0000001) == "C" and zone(5.0) == "C"
    assert zone(5.0000001) == "D" and zone(1e6) == "D"
    assert zone(2.0, (1.5, 2.0, 2.5)) == "B" and zone(2.6, (1.5, 2.0, 2.5)) == "D"
    assert check_limits([3, 4, 5]) == (3.0, 4.0, 5.0)
    assert check_limits(np.array([1.1, 1.2, 1.3])) == (1.1, 1.2, 1.3)


def one_line_value_error(call, *names):
    with pytest.raises(ValueError, match=names[0]) as info:
        call()
    message = str(info.value)
    assert "\n" not in message and message
    for name in names:
        assert name in message, message
    return message


@pytest.mark.parametrize(
    "limits",
    [
        (4, 3, 5),
        (3, 3, 5),
        (3, 4, 4),
        (1.0, 2, 3),
        (0.5, 2, 3),
        (3, 4),
        (3, 4, 5, 6),
        (3, 4, math.inf),
        (3, math.nan, 5),
        "3.5",
        None,
        (3, "x", 5),
    ],
)
def test_bad_limits(flywheel_system, limits):
    one_line_value_error(lambda: check_limits(limits), "limits")
    one_line_value_error(
        lambda: sensitivity_margins(flywheel_system, [0.0], limits=limits), "limits"
    )
    one_line_value_error(
        lambda: axis_responses(flywheel_system, 0.0, frequency_hz=[1.0], limits=limits),
        "limits",
    )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"speeds_rpm": []}, "speeds_rpm"),
        ({"speeds_rpm": [0.0, math.nan]}, "speeds_rpm"),
        ({"speeds_rpm": [math.inf]}, "speeds_rpm"),
        ({"speeds_rpm": "fast"}, "speeds_rpm"),
        ({"band_hz": (100.0, 10.0)}, "band_hz"),
        ({"band_hz": (10.0, 10.0)}, "band_hz"),
        ({"band_hz": (0.0, 10.0)}, "band_hz"),
        ({"band_hz": (-1.0, 10.0)}, "band_hz"),
        ({"band_hz": (1.0, math.inf)}, "band_hz"),
        ({"band_hz": (1.0,)}, "band_hz"),
        ({"band_hz": 5.0}, "band_hz"),
        ({"kp": (0.4,)}, "kp"),
        ({"kp": (0.4, 0.4, 0.4)}, "kp"),
        ({"kp": (0.4, math.nan)}, "kp"),
        ({"kd": (0.001, math.inf)}, "kd"),
        ({"kd": "big"}, "kd"),
        ({"kd": [[0.001, 0.001]]}, "kd"),
        ({"threads": -1}, "threads"),
        ({"threads": 1.5}, "threads"),
    ],
)
def test_bad_input_to_sensitivity_margins(flywheel_system, kwargs, name):
    args = {"speeds_rpm": [0.0], **kwargs}
    speeds = args.pop("speeds_rpm")
    one_line_value_error(
        lambda: sensitivity_margins(flywheel_system, speeds, **args), name
    )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"speed_rpm": math.nan}, "speed_rpm"),
        ({"frequency_hz": []}, "frequency_hz"),
        ({"frequency_hz": [1.0, -2.0]}, "frequency_hz"),
        ({"frequency_hz": [1.0, math.nan]}, "frequency_hz"),
        ({"kp": (0.4,)}, "kp"),
        ({"kd": (math.nan, 0.001)}, "kd"),
    ],
)
def test_bad_input_to_axis_responses(flywheel_system, kwargs, name):
    args = {"speed_rpm": 0.0, "frequency_hz": [1.0, 10.0], **kwargs}
    speed = args.pop("speed_rpm")
    one_line_value_error(lambda: axis_responses(flywheel_system, speed, **args), name)


# ---------------------------------------------------------------------------
# Gradient of the peak (core) against finite differences of the reference peak
# ---------------------------------------------------------------------------
def test_peak_gradient_matches_finite_differences_of_reference(loops, flywheel_system):
    speed = 2000.0
    g = np.array([*START_KP, *START_KD])
    out = _core.sensitivity_peaks(
        flywheel_system._core,
        np.array([speed * RPM]),
        g[None, :],
        2 * math.pi * 1.0,
        2 * math.pi * 1e4,
        gradient=True,
    )
    grad = np.asarray(out.gradient[0])  # (nb, n_gains)
    f0 = np.asarray(out.frequency)[0] / (2 * math.pi)

    def ref_peak(gains, b):
        def size(f):
            return np.abs(loops.s_diag(speed, f, gains[:2], gains[2:])[:, b])

        return rm.scan_maximum(size, np.geomspace(0.8 * f0[b], 1.25 * f0[b], 41))[0]

    for b in range(loops.nb):
        for m in range(4):
            h = 1e-4 * g[m]
            e = np.zeros(4)
            e[m] = h
            fd = (ref_peak(g + e, b) - ref_peak(g - e, b)) / (2 * h)
            # On g_m d peak / d g_m (0.04 .. 2.8): the FD's rounding error is
            # ~ 1e-13 peak / 2e-4 ~ 2e-9; ambopt's derivative is taken at its peak
            # frequency, good to df/f <= 1e-6, which moves it by
            # g_m d2|S| / (dg_m dln f) df/f <~ 1e-5 (measured: <= 1.3e-6).
            err = abs(g[m] * (grad[b, m] - fd))
            assert err < 1e-5, (b, m, grad[b, m], fd)


# ---------------------------------------------------------------------------
# 3. Time domain: a swept-sine disturbance through the real closed loop
# ---------------------------------------------------------------------------
def test_chirp_estimate_of_sensitivity_peak(loops, flywheel_system):
    """A disturbance v added to the y sensor signal of bearing 1 (controller input
    e = x + v, force -c(s) e) through the real closed loop, simulated by
    scipy.signal.lsim (exact for piecewise-linear input); S = FFT(e) / FFT(v) with
    both signals starting and ending at rest (the record is long enough for the
    response to decay below 1e-8 of its peak, asserted, so the ratio has no
    leakage)."""
    speed, kp, kd = 20000.0, START_KP, START_KD
    M, C, G, K = loops.closed_loop_matrices(kp, kd)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block(
        [[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ (C + speed * RPM * G)]]
    )
    dof = loops.axes[0]
    B = np.concatenate([np.zeros(n), -Minv[:, dof]])[:, None]
    Cm = np.zeros((1, 2 * n))
    Cm[0, dof] = 1.0
    fs, t_chirp, t_record, f0, f1 = 4000.0, 8.0, 12.0, 2.0, 60.0
    t = np.arange(0.0, t_record, 1 / fs)
    on = t < t_chirp
    ph = 2 * np.pi * (f0 * t + (f1 - f0) / (2 * t_chirp) * t**2)
    dph = 2 * np.pi * (f0 + (f1 - f0) / t_chirp * t)
    w = np.where(on, np.sin(np.pi * t / t_chirp) ** 2, 0.0)  # Hann taper
    dw = np.where(on, np.pi / t_chirp * np.sin(2 * np.pi * t / t_chirp), 0.0)
    v = w * np.sin(ph)
    dv = dw * np.sin(ph) + w * dph * np.cos(ph)
    u = loops.kappa[0] * (kp[0] * v + kd[0] * dv)
    _, x, _ = scipy.signal.lsim(
        scipy.signal.StateSpace(A, B, Cm, np.zeros((1, 1))), u, t
    )
    e = x + v
    assert np.abs(e[-50:]).max() < 1e-8 * np.abs(e).max()  # at rest again
    freq = np.fft.rfftfreq(t.size, 1 / fs)
    band = (freq > 8.0) & (freq < 40.0)
    S_est = np.fft.rfft(e)[band] / np.fft.rfft(v)[band]
    got = axis_responses(flywheel_system, speed, kp, kd, frequency_hz=freq[band]).S[
        :, 0
    ]
    # linear interpolation of u between samples: error ~ (w dt)^2 / 12 <= 4e-4 at 40 Hz
    assert np.abs(S_est - got).max() < 1e-3 * np.abs(got).max()
    (m,) = sensitivity_margins(flywheel_system, [speed], kp, kd)
    k = int(np.argmax(np.abs(S_est)))
    df = 1 / t_record
    assert abs(freq[band][k] - m.axes[0].frequency_hz) <= df
    assert abs(np.abs(S_est[k]) - m.axes[0].peak) < 1e-3 * m.axes[0].peak
    assert np.abs(S_est).max() < m.axes[0].peak * (1 + 1e-3)


def test_an_unstable_closed_loop_has_no_margins(flywheel_system):
    """kp1 = 0.1 leaves bearing 1 with a negative stiffness: Re lambda = +85 1/s.
    Sensitivity functions do not exist then (found by the independent tests)."""
    from ambopt.errors import UnstableSystemError

    kp, kd = (0.1, 0.4), (0.001, 0.001)
    assert flywheel_system.eigenvalues(0.0, kp, kd).eigenvalues.real.max() > 0
    with pytest.raises(UnstableSystemError, match="unstable"):
        sensitivity_margins(flywheel_system, [0.0], kp, kd)
    with pytest.raises(UnstableSystemError, match="unstable"):
        axis_responses(flywheel_system, 0.0, kp, kd)


@pytest.mark.parametrize("bad", ["345", b"345"])
def test_limits_given_as_text_are_refused(bad):
    with pytest.raises(ValueError, match="limits must be three numbers"):
        check_limits(bad)


@pytest.mark.parametrize(("factor", "offsets"), [(1, (0, 2)), (2, (1, 1))])
def test_the_peak_of_a_conjugate_pair_is_the_maximum_not_its_flank(factor, offsets):
    """At 0 rpm every mode's backward and forward whirl are a conjugate pair: one
    |Im lambda| but for round-off, so the scan grid had each of their half-power
    points twice, ~1e-12 apart, and a peak refined from such a point had a bracket
    of ~0 width on one side. Found by an independent review: with the controllers
    as built and bearing 2's sensor two nodes inboard the peak was reported on the
    flank of the true one (2.4466 at 1003.888 Hz against 2.6436 at 1004.470 Hz),
    with the sensors beside on the mesh split twice 6.306 against 6.349; which
    mesh failed flipped with round-off. Now the reported peak is the maximum of
    |S| over a dense scan of the band and a fine one about the peak (|S| itself is
    checked against the real model above)."""
    import dataclasses

    from test_controllers import BUILT, ETA, KD, KI, KP, with_controllers

    fly = ambopt.load_model("flywheel")
    ctl = [
        dataclasses.replace(BUILT, sensor_node=b.node + d)
        for b, d in zip(fly.bearings, offsets)
    ]
    system = with_controllers(fly, ctl, structural_damping=ETA).refined(factor)
    system = system.assemble()
    (margins,) = sensitivity_margins(system, [0.0], KP, KD, ki=KI)
    for a in margins.axes:
        about = np.linspace(0.97, 1.03, 3001) * a.frequency_hz
        f = np.concatenate([np.geomspace(1.0, 1e4, 4000), about])
        S = np.abs(axis_responses(system, 0.0, KP, KD, ki=KI, frequency_hz=f).S)
        assert a.peak >= S[:, a.bearing - 1].max() * (1 - 1e-9)
        at = axis_responses(system, 0.0, KP, KD, ki=KI, frequency_hz=[a.frequency_hz])
        assert abs(at.S[0, a.bearing - 1]) == pytest.approx(a.peak, rel=1e-9)
