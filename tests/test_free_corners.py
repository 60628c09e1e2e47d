"""Controller corner frequencies as free parameters (``Controller(free=...)``),
checked against the independent dense real-coordinate reference of
tests/reference_controllers.py.

The reference knows nothing about free corners: for a corner at ``f`` it is simply
given the controller table (model-file layout) with that corner, a notch's
``width_hz`` scaled by ``f / hz_nominal`` (the feature's "relative width kept"), a
low-pass's damping left as it is.  Then

1. dJ/d(corner) of every kind (derivative filter, amplifier, 2nd-order low-pass,
   notch with depth), with every mode retained, against Richardson-extrapolated
   central differences of the reference's dense Lyapunov J;
2. J and the eigenvalues at a gain vector whose corner entries differ from the
   model's are the reference's at those corners, and ``model.with_corners`` at its
   nominal gains;
3. ``controller_gain_term`` of a corner against central differences of the
   reference's ``controller_tf`` in the corner;
4. the ISO sensitivity peak's gradient over the corners against central
   differences of the package's peaks, and against the reference |S|'s corner
   derivative at the peak frequency; the peak at non-nominal corners against the
   reference |S| maximised;
5. a sensor beside the actuator with free amplifier corners;
6. validation of ``free`` and ``corners`` and the model-file round trip;
7. a model without ``free`` is unchanged, and freeing corners does not change the
   kp/kd/ki part of the gradient.

The flywheel at 5000 rpm with structural damping 2e-7 s and the controller of the
README's "Controllers as built" example, ki = 1 on both bearings.
"""

from __future__ import annotations

import dataclasses
import math

import ambopt
import numpy as np
import pytest
import reference_controllers as rc
import reference_models as rm
from ambopt import _core
from ambopt.controllers import Controller, Lowpass, Notch
from ambopt.errors import ModelError
from ambopt.margins import peaks
from ambopt.model import RotorModel
from ambopt.objective import PerformanceIndex
from ambopt.weights import Weights
from conftest import match_error

RPM = math.pi / 30.0
SPEED = 5000.0  # rpm
ETA = 2e-7  # structural damping [s] (README: "the lags need some")
KI = (1.0, 1.0)
KINDS = ("derivative_filter_hz", "amplifier_hz", "lowpass1_hz", "notch1_hz")
# README's "Controllers as built" controller, in the model-file layout the
# reference reads (written out here, not taken from the package)
TABLE = {
    "derivative_filter_hz": 1500.0,
    "amplifier_hz": 2000.0,
    "delay_s": 2e-5,
    "pade_order": 3,
    "lowpass": [{"hz": 8000.0, "order": 2}],
    "notch": [{"hz": 3000.0, "width_hz": 300.0, "depth": 20.0}],
}
BUILT = Controller(
    derivative_filter_hz=1500,
    amplifier_hz=2000,
    lowpass=[Lowpass(8000, order=2)],
    notch=[Notch(3000, width_hz=300, depth=20)],
    delay_s=2e-5,
)
# gains [kp1 kp2 kd1 kd2 ki1 ki2] (the flywheel's kp, kd and KI)
G6 = np.array([0.4, 0.4, 0.001, 0.001, *KI])
# every corner away from its nominal value (10 .. 35 %), both bearings
AWAY = {
    "derivative_filter_hz1": 1800.0,
    "amplifier_hz1": 1700.0,
    "lowpass1_hz1": 7000.0,
    "notch1_hz1": 3300.0,
    "derivative_filter_hz2": 1300.0,
    "amplifier_hz2": 2300.0,
    "lowpass1_hz2": 9000.0,
    "notch1_hz2": 2700.0,
}
S_POINTS = (
    2j * math.pi * 300.0,
    -500.0 + 2j * math.pi * 2500.0,  # near the notches
    -3000.0 + 2j * math.pi * 8000.0,  # near the low-passes
    -800.0 + 2j * math.pi * 1500.0,
    -150.0 + 40j,  # the PID's region
)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        yield


# ---------------------------------------------------------------------------
# set-up
# ---------------------------------------------------------------------------
def flywheel_with(controllers, **changes):
    m = ambopt.load_model("flywheel")
    if isinstance(controllers, Controller) or controllers is None:
        controllers = [controllers] * len(m.bearings)
    bearings = [
        dataclasses.replace(b, controller=c) for b, c in zip(m.bearings, controllers)
    ]
    return dataclasses.replace(m, bearings=bearings, **changes)


def table_at(corners=None, base=TABLE):
    """The reference's controller table with corners (kind -> Hz) set; a notch
    keeps its relative width (width_hz scales with hz)."""
    t = {**base}
    t["lowpass"] = [dict(f) for f in base.get("lowpass", [])]
    t["notch"] = [dict(f) for f in base.get("notch", [])]
    for kind, hz in (corners or {}).items():
        if kind in ("derivative_filter_hz", "amplifier_hz"):
            t[kind] = float(hz)
        elif kind.startswith("lowpass"):
            t["lowpass"][int(kind[len("lowpass") : -3]) - 1]["hz"] = float(hz)
        elif kind.startswith("notch"):
            f = t["notch"][int(kind[len("notch") : -3]) - 1]
            f["width_hz"] = f["width_hz"] * float(hz) / f["hz"]
            f["hz"] = float(hz)
        else:  # pragma: no cover
            raise KeyError(kind)
    return t


def per_bearing(corners, nb=2):
    """{"amplifier_hz2": f, ..} -> [{kind: Hz} for each bearing]."""
    out = [{} for _ in range(nb)]
    for name, hz in corners.items():
        kind = name.rstrip("0123456789")
        out[int(name[len(kind) :]) - 1][kind] = hz
    return out


def reference_at(ref, corners=None, bases=(TABLE, TABLE)):
    return ref.with_controllers(
        [table_at(c, base) for c, base in zip(per_bearing(corners or {}), bases)]
    )


def ref_cost(model, refine=2):
    w = Weights.paper()
    return rc.closed_loop_cost(
        model.matrices, model.bearings, SPEED * RPM, G6, w.S1, w.S2, w.T,
        refine=refine,
    )  # fmt: skip


def richardson(F, x, h):
    """Central difference of F at x extrapolated from steps h and 2h (O(h^4))."""

    def d(step):
        return (F(x + step) - F(x - step)) / (2.0 * step)

    return (4.0 * d(h) - d(2.0 * h)) / 3.0


def every_mode_index(system):
    """J with every closed-loop mode retained (as test_closed_loop compares it with
    the reference), started at the model's gains and corners."""
    n = int(system._core.n_modes(system.gains(ki=KI)))
    return PerformanceIndex(system, SPEED, Weights.paper(), n_modes=n, ki=KI)


@pytest.fixture(scope="module")
def free_model():
    return flywheel_with(dataclasses.replace(BUILT, free=KINDS), structural_damping=ETA)


@pytest.fixture(scope="module")
def free_system(free_model):
    return free_model.assemble()


@pytest.fixture(scope="module")
def fixed_system():
    return flywheel_with(BUILT, structural_damping=ETA).assemble()


@pytest.fixture(scope="module")
def reference():
    return rc.load_reference_model("flywheel", structural_damping=ETA)


@pytest.fixture(scope="module")
def nominal(free_system):
    """J and its gradient at the nominal gains and corners, every mode retained."""
    g = free_system.gains(ki=KI)
    return g, every_mode_index(free_system).evaluate(g)


# ---------------------------------------------------------------------------
# 0. the gain vector's layout
# ---------------------------------------------------------------------------
def test_gain_vector_layout_and_defaults(free_model, free_system):
    corners = [f"{k}{b}" for b in (1, 2) for k in KINDS]
    assert free_system.corner_names == corners
    assert free_system.gain_names == [
        "kp1", "kp2", "kd1", "kd2", "ki1", "ki2", *corners,
    ]  # fmt: skip
    assert free_system.n_gains == 14
    nominal = [1500.0, 2000.0, 8000.0, 3000.0] * 2
    assert free_model.free_corners() == list(zip(corners, nominal))
    g = free_system.gains(ki=KI)
    np.testing.assert_array_equal(g, [*G6, *nominal])
    g2 = free_system.gains(ki=KI, corners={"amplifier_hz2": 1700.0})
    np.testing.assert_array_equal(g2[:6], G6)
    assert g2[free_system.gain_names.index("amplifier_hz2")] == 1700.0
    assert (g2 != g).sum() == 1
    parts = free_system.split(free_system.gains(ki=KI, corners=AWAY))
    np.testing.assert_array_equal(parts["kp"], G6[:2])
    np.testing.assert_array_equal(parts["kd"], G6[2:4])
    np.testing.assert_array_equal(parts["ki"], G6[4:])
    assert parts["corners"] == AWAY
    np.testing.assert_array_equal(
        free_system.gains(**parts), free_system.gains(ki=KI, corners=AWAY)
    )
    # the order is the controller's (derivative filter, amplifier, low-passes,
    # notches), not that of the free list
    two = flywheel_with(
        dataclasses.replace(
            BUILT,
            lowpass=[Lowpass(8000, order=2), Lowpass(9000, order=1)],
            notch=[Notch(3000, 300, 20), Notch(4000, 200)],
            free=("notch2_hz", "lowpass2_hz", "amplifier_hz", "notch1_hz"),
        ),
        structural_damping=ETA,
    )
    assert [n for n, _ in two.free_corners()] == [
        "amplifier_hz1", "lowpass2_hz1", "notch1_hz1", "notch2_hz1",
        "amplifier_hz2", "lowpass2_hz2", "notch1_hz2", "notch2_hz2",
    ]  # fmt: skip


def test_with_corners_scales_the_notch_width_and_keeps_damping_and_depth():
    c = dataclasses.replace(
        BUILT, lowpass=[Lowpass(8000, order=2, damping=0.3)], free=KINDS
    )
    d = c.with_corners({"notch1_hz": 3600.0, "lowpass1_hz": 6000.0})
    assert d.notch[0] == Notch(3600.0, width_hz=360.0, depth=20)
    assert d.lowpass[0] == Lowpass(6000.0, order=2, damping=0.3)
    assert d.amplifier_hz == 2000 and d.derivative_filter_hz == 1500
    assert d.free == c.free and d.delay_s == c.delay_s
    e = c.with_corners({"derivative_filter_hz": 1800.0, "amplifier_hz": 2100.0})
    assert (e.derivative_filter_hz, e.amplifier_hz) == (1800.0, 2100.0)
    assert e.notch == c.notch and e.lowpass == c.lowpass


# ---------------------------------------------------------------------------
# 1. dJ/d(corner) against the reference's J
# ---------------------------------------------------------------------------
def test_every_mode_j_is_the_reference_j(nominal, reference):
    _, ev = nominal
    J = ref_cost(reference_at(reference))
    assert ev.stable
    assert pytest.approx(J, rel=1e-9) == ev.J  # seen: 7.4e-11


@pytest.mark.parametrize("kind", KINDS)
def test_j_gradient_over_a_corner_against_reference_differences(
    nominal, free_system, reference, kind
):
    """Bearing 1's corners one by one: central differences of the reference's dense
    Lyapunov J at the corner +- h and +- 2h (h = 2e-4 relative), Richardson
    extrapolated (the notch's plain central difference has a 1e-5 truncation
    error at this h; extrapolated, everything agrees to ~1e-9). The reference's J
    needs its default two refinement steps here: with one, its FD noise is ~3e-8."""
    g, ev = nominal
    name = f"{kind}1"
    m = free_system.gain_names.index(name)
    hz = g[m]

    def J(f):
        return ref_cost(reference_at(reference, {name: f}))

    fd = richardson(J, hz, 2e-4 * hz)
    assert pytest.approx(fd, rel=1e-8) == ev.gradient[m]  # seen: <= 1.8e-9


def test_j_directional_derivative_over_all_eight_corners(
    nominal, free_system, reference
):
    """All corners of both bearings together (each moved by t sign_m f_m): dJ/dt =
    sum_m sign_m f_m dJ/df_m against the reference (covers bearing 2's entries)."""
    g, ev = nominal
    names = free_system.corner_names
    idx = [free_system.gain_names.index(n) for n in names]
    sign = np.array([1, -1, 1, 1, -1, 1, -1, 1], dtype=float)
    hz = g[idx]
    # every term is a sizeable part of the sum (the smallest, notch 2's, is 42 %)
    terms = sign * hz * ev.gradient[idx]
    assert np.abs(terms).min() > 0.2 * abs(terms.sum())

    def J(t):
        return ref_cost(reference_at(reference, dict(zip(names, hz * (1 + t * sign)))))

    fd = richardson(J, 0.0, 2e-4)
    assert terms.sum() == pytest.approx(fd, rel=1e-8)  # seen: 3.9e-9


# ---------------------------------------------------------------------------
# 2. J and the eigenvalues at non-nominal corners
# ---------------------------------------------------------------------------
def test_j_and_eigenvalues_at_non_nominal_corners(free_model, free_system, reference):
    g = free_system.gains(ki=KI, corners=AWAY)
    omega = SPEED * RPM
    ref = reference_at(reference, AWAY)
    # the reference at those corners
    lam = np.array(_core.rotor_modes(free_system._core, omega, g, False, -1).values)
    lam_ref = rc.complex_model_eigenvalues(
        ref.matrices, ref.bearings, omega, G6, refine=6
    )
    assert lam.size == lam_ref.size == free_system.max_modes
    assert lam.real.max() < 0
    assert match_error(lam, lam_ref) < 1e-10  # seen: 1.3e-11
    # (the corners do act: the nominal spectrum is far from it)
    lam0 = np.array(
        _core.rotor_modes(
            free_system._core, omega, free_system.gains(ki=KI), False, -1
        ).values
    )
    assert match_error(lam0, lam_ref) > 1e-3
    ev = every_mode_index(free_system).evaluate(g)  # continued from nominal corners
    assert pytest.approx(ref_cost(ref), rel=1e-9) == ev.J  # seen: 7.2e-11
    # the model built at those corners, at its nominal gains
    moved = free_model.with_corners(AWAY)
    assert dict(moved.free_corners()) == AWAY
    assert pytest.approx(330.0) == moved.bearings[0].controller.notch[0].width_hz
    assert pytest.approx(270.0) == moved.bearings[1].controller.notch[0].width_hz
    other = moved.assemble()
    g_other = other.gains(ki=KI)
    np.testing.assert_array_equal(g_other, g)
    lam_other = np.array(
        _core.rotor_modes(other._core, omega, g_other, False, -1).values
    )
    assert match_error(lam, lam_other) < 1e-12  # seen: 1.2e-14
    ev_other = every_mode_index(other).evaluate(g_other)
    assert pytest.approx(ev_other.J, rel=1e-12) == ev.J  # seen: 3e-14
    # (the gradients: one continued from the nominal corners, one solved afresh)
    np.testing.assert_allclose(ev.gradient, ev_other.gradient, rtol=1e-9)  # 7.6e-11


# ---------------------------------------------------------------------------
# 3. controller_gain_term of a corner
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("s", S_POINTS, ids=[f"s{i}" for i in range(len(S_POINTS))])
def test_controller_gain_term_of_the_corners_against_the_reference(
    free_system, reference, s
):
    """d(kappa_b C_b)/d(corner) at non-nominal corners against the reference's
    C(s) differentiated in the corner (Richardson, h = 3e-4 relative), its
    s-derivative against a difference of that in s; kappa_b C_b itself at those
    corners against the reference's."""
    g = free_system.gains(ki=KI, corners=AWAY)
    kappa = [b["kappa"] for b in reference.bearings]
    kp, kd, ki = G6[:2], G6[2:4], G6[4:]
    tables = per_bearing(AWAY)
    for b in range(2):
        value = free_system._core.controller_transfer(b, g, s)[0]
        want = kappa[b] * rc.controller_tf(table_at(tables[b]), kp[b], kd[b], ki[b], s)
        assert abs(value - want) <= 1e-13 * abs(want)  # seen: 4e-15
    for m in range(6, free_system.n_gains):
        name = free_system.gain_names[m]
        kind = name.rstrip("0123456789")
        b = int(name[len(kind) :]) - 1
        hz = g[m]

        def dC(x, b=b, kind=kind, hz=hz):
            def C(f):
                t = table_at({**tables[b], kind: f})
                return kappa[b] * rc.controller_tf(t, kp[b], kd[b], ki[b], x)

            return richardson(C, hz, 3e-4 * hz)

        value, d1 = free_system._core.controller_gain_term(m, g, s)
        want = dC(s)
        assert abs(value - want) <= 5e-9 * abs(want), name  # seen: <= 1.0e-9
        want_d1 = richardson(dC, s, 1e-3 * abs(s))
        assert abs(d1 - want_d1) <= 1e-5 * abs(want_d1), name  # seen: <= 1.4e-6
        # and the s-derivative is that of the package's own value (tighter)
        own = richardson(
            lambda x, m=m: free_system._core.controller_gain_term(m, g, x)[0],
            s, 1e-5 * abs(s),
        )  # fmt: skip
        assert abs(d1 - own) <= 1e-8 * abs(own), name


# ---------------------------------------------------------------------------
# 4. the sensitivity peak's gradient over the corners
# ---------------------------------------------------------------------------
def test_peak_gradient_over_the_corners_against_differences(free_system):
    """Nominal gains (both peaks near 18 Hz): central differences of the package's
    peaks at corner +- h (h = 1e-4 relative). As in test_margins, the error is
    measured on f d peak / d f (the peak frequency is located to 1e-8 relative,
    which bounds how well any peak derivative can agree)."""
    speeds = np.array([SPEED])
    g = free_system.gains(ki=KI)
    out = peaks(free_system, speeds, g, gradient=True)
    grad = np.asarray(out.gradient[0])
    assert grad.shape == (2, free_system.n_gains)
    for m in range(6, free_system.n_gains):
        h = 1e-4 * g[m]
        up, down = g.copy(), g.copy()
        up[m] += h
        down[m] -= h
        fd = peaks(free_system, speeds, up).peak[0]
        fd = (fd - peaks(free_system, speeds, down).peak[0]) / (2 * h)
        err = np.abs(g[m] * (grad[:, m] - fd))
        # g_m d peak / d g_m: 4e-5 .. 0.16; seen err <= 1.4e-9 (1.04e-8 once in the
        # sanitizer build, whose rounding differs)
        assert err.max() < 3e-8, (free_system.gain_names[m], grad[:, m], fd)


def test_peak_and_its_corner_gradient_at_non_nominal_corners(free_system, reference):
    """At AWAY, bearing 1's peak is a sharp resonance at 1750 Hz, where the filters
    matter. The peak against the reference |S| maximised; the gradient against the
    reference |S|'s derivative over each corner at the package's peak frequency
    (what the envelope theorem gives). (Differences of the package's own peaks
    there agree only to 2.4e-4 relative for the corners: the 1e-8 relative
    location of so sharp a peak, half-width ~0.5 Hz, moves the derivative.)"""
    speeds = np.array([SPEED])
    g = free_system.gains(ki=KI, corners=AWAY)
    out = peaks(free_system, speeds, g, gradient=True)
    grad = np.asarray(out.gradient[0])
    f_peak = np.asarray(out.frequency)[0] / (2 * math.pi)
    ref = reference_at(reference, AWAY)
    tables = per_bearing(AWAY)
    assert pytest.approx(1750.6, abs=0.1) == f_peak[0]
    for b in range(2):

        def size(f, model=ref, b=b):
            S = rc.axis_sensitivity(
                model.matrices, model.bearings, SPEED * RPM, G6, b, f
            )
            return np.abs(S)

        grid = np.geomspace(0.8 * f_peak[b], 1.25 * f_peak[b], 41)
        value, _ = rm.scan_maximum(size, grid)
        assert out.peak[0, b] >= value * (1 - 1e-12)
        assert out.peak[0, b] == pytest.approx(value, rel=1e-9)  # seen: 6e-12
        for m in range(6, free_system.n_gains):
            name = free_system.gain_names[m]
            kind = name.rstrip("0123456789")
            q = int(name[len(kind) :]) - 1

            def at_peak(f, kind=kind, q=q, b=b):
                moved = [dict(t) for t in tables]
                moved[q][kind] = f
                model = reference.with_controllers([table_at(t) for t in moved])
                return size(np.array([f_peak[b]]), model, b)[0]

            fd = richardson(at_peak, g[m], 1e-4 * g[m])
            # f d peak / d f: 1e-4 .. 3.8 (bearing 1), 1e-4 .. 0.09 (bearing 2);
            # seen: relative <= 8e-9, f (grad - fd) <= 3.9e-10
            assert grad[b, m] == pytest.approx(fd, rel=1e-7), (b, name)
            assert abs(g[m] * (grad[b, m] - fd)) < 3e-9, (b, name)


# ---------------------------------------------------------------------------
# 5. sensors beside the actuators
# ---------------------------------------------------------------------------
BESIDE_NODES = (5, 17)  # the bearings are at nodes 4 and 18: one node inboard


@pytest.fixture(scope="module")
def beside():
    ctls = [
        dataclasses.replace(BUILT, sensor_node=n, free=("amplifier_hz",))
        for n in BESIDE_NODES
    ]
    system = flywheel_with(ctls, structural_damping=ETA).assemble()
    bases = tuple({**TABLE, "sensor_node": n} for n in BESIDE_NODES)
    return system, bases


def test_sensor_beside_the_actuator_free_amplifier_gradient(beside, reference):
    """T(lambda) is not symmetric (left eigenvectors in the gradient): dJ/d(amplifier
    corner) of each bearing against plain central differences of the reference's J
    (h = 5e-5 relative; the amplifier's truncation error is ~1e-9 there)."""
    system, bases = beside
    assert [b.node for b in system.model.bearings] == [4, 18]
    assert not system._core.symmetric
    assert system.gain_names[6:] == ["amplifier_hz1", "amplifier_hz2"]
    g = system.gains(ki=KI)
    ev = every_mode_index(system).evaluate(g)
    J = ref_cost(reference_at(reference, bases=bases))
    assert pytest.approx(J, rel=1e-9) == ev.J  # seen: 9.7e-11
    for b in range(2):
        name = f"amplifier_hz{b + 1}"
        m = system.gain_names.index(name)
        h = 5e-5 * g[m]
        up, down = (
            ref_cost(reference_at(reference, {name: g[m] + sign * h}, bases))
            for sign in (1, -1)
        )
        fd = (up - down) / (2 * h)
        assert pytest.approx(fd, rel=3e-8) == ev.gradient[m]  # seen: 2.7e-9, 9.3e-9


# ---------------------------------------------------------------------------
# 6. validation and model files
# ---------------------------------------------------------------------------
def one_line(excinfo, *words):
    text = str(excinfo.value)
    assert "\n" not in text
    for word in words:
        assert word in text, (word, text)


@pytest.mark.parametrize(
    ("controller", "words"),
    [
        (
            dataclasses.replace(BUILT, free=("bogus",)),
            ["free[0]", "'bogus'", "amplifier_hz"],
        ),
        (
            Controller(amplifier_hz=2000, free=("derivative_filter_hz",)),
            ["free[0]", "derivative_filter_hz", "amplifier_hz"],
        ),
        (
            dataclasses.replace(BUILT, free=("notch1_hz", "amplifier_hz", "notch1_hz")),
            ["free[2]", "notch1_hz", "twice"],
        ),
        (
            dataclasses.replace(BUILT, free=("lowpass2_hz",)),
            ["lowpass2_hz", "lowpass1_hz"],
        ),
        (Controller(free=("amplifier_hz",)), ["amplifier_hz", "none"]),
    ],
    ids=[
        "bogus",
        "no derivative filter",
        "duplicate",
        "no second lowpass",
        "no corner",
    ],
)
def test_bad_free_lists_are_one_line_model_errors(controller, words):
    with pytest.raises(ModelError) as excinfo:
        flywheel_with(controller).assemble()
    one_line(excinfo, "bearings[0].controller", *words)


def test_a_free_string_instead_of_a_list_is_a_model_error():
    with pytest.raises(ModelError) as excinfo:
        Controller(amplifier_hz=2000, free="amplifier_hz")
    one_line(excinfo, "free", "amplifier_hz")


@pytest.mark.parametrize(
    ("corners", "words"),
    [
        ({"amplifier_hz1": -5}, ["amplifier_hz1", "-5", "> 0"]),
        ({"amplifier_hz1": 0.0}, ["amplifier_hz1", "> 0"]),
        ({"notch1_hz2": math.nan}, ["notch1_hz2", "nan"]),
        ({"lowpass1_hz1": math.inf}, ["lowpass1_hz1", "inf"]),
        ({"amplifier_hz3": 100.0}, ["amplifier_hz3", "amplifier_hz1", "notch1_hz2"]),
        ({"amplifier_hz": 100.0}, ["'amplifier_hz'", "amplifier_hz1"]),
    ],
    ids=["negative", "zero", "nan", "inf", "unknown bearing", "no bearing"],
)
def test_bad_corners_are_one_line_value_errors(free_system, corners, words):
    with pytest.raises(ValueError, match="corners") as excinfo:
        free_system.gains(ki=KI, corners=corners)
    one_line(excinfo, "corners", *words)


def test_bad_corner_in_a_gain_vector_is_refused(free_system):
    g = free_system.gains(ki=KI)
    m = free_system.gain_names.index("lowpass1_hz2")
    g[m] = -5.0
    with pytest.raises(ValueError, match="free corner") as excinfo:
        every_mode_index(free_system).evaluate(g)
    one_line(excinfo, f"gains[{m}]", "bearing 2", "> 0", "-5")


def test_unknown_corner_of_with_corners(free_model):
    with pytest.raises(ValueError, match="notch2_hz1") as excinfo:
        free_model.with_corners({"notch2_hz1": 100.0})
    one_line(excinfo, "notch2_hz1")
    with pytest.raises(ValueError, match="notch2_hz") as excinfo:
        BUILT.with_corners({"notch2_hz": 100.0})
    one_line(excinfo, "notch2_hz", "notch1_hz")


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_model_files_round_trip_the_free_list(
    free_model, free_system, tmp_path, suffix
):
    path = tmp_path / f"free{suffix}"
    free_model.save(path)
    if suffix == ".toml":
        assert 'free = ["derivative_filter_hz", "amplifier_hz"' in path.read_text()
    back = RotorModel.load(path)
    assert back == free_model
    system = back.assemble()
    assert system.gain_names == free_system.gain_names
    np.testing.assert_array_equal(system.gains(ki=KI), free_system.gains(ki=KI))


def test_hand_written_toml_with_a_free_list(tmp_path):
    plain = ambopt.load_model("flywheel")
    path = tmp_path / "plain.toml"
    plain.save(path)
    head, first, second = path.read_text().split("[[bearings]]")
    first = first.rstrip("\n") + (
        "\n\n[bearings.controller]\namplifier_hz = 2000.0\n"
        'derivative_filter_hz = 1500\nfree = ["notch1_hz", "amplifier_hz"]\n\n'
        "[[bearings.controller.notch]]\nhz = 3000.0\nwidth_hz = 300.0\n"
        "depth = 20.0\n\n"
    )
    path.write_text(head + "[[bearings]]" + first + "[[bearings]]" + second)
    model = RotorModel.load(path)
    assert model.bearings[0].controller.free == ("notch1_hz", "amplifier_hz")
    system = model.assemble()
    assert system.gain_names == [
        "kp1", "kp2", "kd1", "kd2", "ki1", "ki2", "amplifier_hz1", "notch1_hz1",
    ]  # fmt: skip
    assert model.free_corners() == [("amplifier_hz1", 2000.0), ("notch1_hz1", 3000.0)]
    # the saved form loads back to the same model (and gain names)
    model.save(tmp_path / "again.toml")
    again = RotorModel.load(tmp_path / "again.toml")
    assert again == model and again.assemble().gain_names == system.gain_names
    bad = path.read_text().replace('"notch1_hz", "amplifier_hz"', '"notch_hz"')
    path.write_text(bad)
    with pytest.raises(ModelError) as excinfo:
        RotorModel.load(path)
    one_line(excinfo, "free[0]", "notch_hz", "notch1_hz")


# ---------------------------------------------------------------------------
# 7. nothing freed: nothing changed
# ---------------------------------------------------------------------------
def test_without_free_the_gain_vector_is_as_before(fixed_system):
    assert fixed_system.gain_names == ["kp1", "kp2", "kd1", "kd2", "ki1", "ki2"]
    assert fixed_system.n_gains == 6 and fixed_system.corner_names == []
    assert fixed_system.model.free_corners() == []
    np.testing.assert_array_equal(fixed_system.gains(ki=KI), G6)
    assert "corners" not in fixed_system.split(G6)
    with pytest.raises(ValueError, match="amplifier_hz1") as excinfo:
        fixed_system.gains(corners={"amplifier_hz1": 2000.0})
    one_line(excinfo, "amplifier_hz1", "none")
    pd = ambopt.load_model("flywheel").assemble()
    assert pd.gain_names == ["kp1", "kp2", "kd1", "kd2"] and pd.n_gains == 4


def test_freeing_corners_leaves_j_and_the_gain_gradient_unchanged(
    fixed_system, free_system, nominal
):
    g_free, ev_free = nominal
    ev_fixed = every_mode_index(fixed_system).evaluate(G6)
    assert ev_fixed.gradient.size == 6 and ev_free.gradient.size == 14
    # (seen: bit-identical in the release build; the sanitizer build's rounding
    # differs)
    assert pytest.approx(ev_fixed.J, rel=1e-12) == ev_free.J
    # rtol 1e-9: the same sums by two paths (1.5e-10 apart in the sanitizer build
    # for dJ/dki1: the integrators' slow modes' sensitivities are refined in long
    # double, solve_refined, whose stopping decisions follow the rounding)
    np.testing.assert_allclose(ev_free.gradient[:6], ev_fixed.gradient, rtol=1e-9)
    # the paper's 10 retained modes, too
    a = PerformanceIndex(fixed_system, SPEED, ki=KI).evaluate(G6)
    b = PerformanceIndex(free_system, SPEED, ki=KI).evaluate(g_free)
    assert pytest.approx(a.J, rel=1e-12) == b.J
    # (1.6e-10 seen in the sanitizer build: the refined sensitivities, as above)
    np.testing.assert_allclose(b.gradient[:6], a.gradient, rtol=1e-9)
    # and the eigenvalues
    omega = SPEED * RPM
    lam_a = np.array(_core.rotor_modes(fixed_system._core, omega, G6, False, -1).values)
    lam_b = np.array(
        _core.rotor_modes(free_system._core, omega, g_free, False, -1).values
    )
    assert match_error(lam_a, lam_b) < 1e-13
