"""Review of the nearly-free-rotor change (issue 16, ambopt/slow_modes.hpp) against
references written here, independently of the code under test.

References:

- ``slow_reference``: the exact slow eigenvalues of the same finite-element model,
  from numpy alone. The mass and gyroscopic matrices come from
  ``reference_models.real_rotor_matrices`` (real coordinates), reduced to complex
  coordinates by the forward-whirl projector (as in test_passive_bearings); the
  shaft's stiffness is written in *deformation coordinates*
  r = [p_0, phi_0, (delta_e, dtheta_e) per element], delta_e = p_{e+1} - p_e -
  h phi_e, dtheta_e = phi_{e+1} - phi_e, where a Hermite element's stiffness is
  B^T (EI / h^3 [[12, -6h], [-6h, 4h^2]]) B: the rigid motions have exactly zero
  stiffness and no coupling to the deformation, so T(lambda) in these coordinates
  carries the small net stiffnesses without cancellation against the shaft. Its
  roots near 0 come from Newton on the bordered system in r (the residual is then
  accurate to the round-off of the small terms), started from the stiff-shaft
  rigid model.
- the analytic rigid-body model from the geometry (stiff shaft), for the
  identical-bearing cases, where the two slow modes are nearly double;
- dense LAPACK eigenvalues of the real-coordinate model for well-supported rotors
  (and as a cross-check of the soft, heavily damped one);
- exactly representable net stiffnesses (kp = 0.5 + m 2^-30: kappa kp and
  k_y + kappa kp are exact in floating point), so that the reference and ambopt
  see the same model to the last bit; exact zeros when k_y + kappa kp == 0.0.
"""

from __future__ import annotations

import math

import ambopt
import numpy as np
import pytest
import reference_models as rm
from ambopt.controllers import Controller
from scipy.optimize import linear_sum_assignment

RPM = math.pi / 30.0
E, RHO, L, R = 2.1e11, 7850.0, 1.0, 0.03
N_EL = 10
DISK = {"node": 5, "mass": 20.0, "polar_inertia": 0.4, "diametral_inertia": 0.2}
NODES = (1, 9)
AMB = {
    "current_stiffness": 50.0,
    "position_stiffness": -5e4,
    "sensor_gain": 1000.0,
    "amplifier_gain": 2.0,
}
KY, KAPPA = -5e4, 1e5  # kappa = 50 * 1000 * 2: kp = 0.5 cancels k_y exactly
KD = (1e-3, 2e-3)  # c = 100, 200 N s/m
ULP = 2.0**-30  # kp = 0.5 + m ULP: k_net = 1e5 m 2^-30 ~ 9.3e-5 m N/m, exact


def kp_exact(*m):
    kp = tuple(0.5 + mi * ULP for mi in m)
    for k in kp:  # the net stiffness is exact in floating point
        assert (KY + KAPPA * k) - KY == KAPPA * k
    return kp


# --- the model through the API -------------------------------------------------


def api_model(
    nodes=NODES,
    disk=DISK,
    controllers=None,
    passive=(),
    rotary=True,
    amb=True,
):
    bearings = []
    if amb:
        bearings = [
            ambopt.MagneticBearing(
                node=n, **AMB, **({"controller": controllers[i]} if controllers else {})
            )
            for i, n in enumerate(nodes)
        ]
    return ambopt.RotorModel(
        sections=[
            ambopt.ShaftSection(
                length=L, outer_radius=R, elements=N_EL, youngs_modulus=E, density=RHO
            )
        ],
        disks=[ambopt.Disk(**disk)],
        bearings=bearings,
        passive_bearings=list(passive),
        rotary_inertia=rotary,
    )


def smallest(values, count=2):
    values = np.asarray(values)
    return values[np.argsort(np.abs(values))][:count]


def nearest_error(values, ref):
    """max over ref of the relative distance to the nearest of values."""
    values = np.asarray(values)
    return max(np.min(np.abs(values - r)) / abs(r) for r in ref)


# --- the independent reference -------------------------------------------------


def _projector(nn):
    V = np.zeros((4 * nn, 2 * nn), dtype=complex)
    for i in range(nn):
        V[4 * i, 2 * i] = 1.0  # y
        V[4 * i + 1, 2 * i] = -1j  # z = -j y (forward)
        V[4 * i + 2, 2 * i + 1] = 1j  # theta_y = +j theta_z
        V[4 * i + 3, 2 * i + 1] = 1.0  # theta_z
    return V


def reference_rotor(disk=DISK, rotary=True):
    """Complex-coordinate M, G of the real reference, the shaft stiffness in
    deformation coordinates (exact rigid null space) and the map T: q = T r."""
    h, nn = L / N_EL, N_EL + 1
    elements = [{"length": h, "ro": R, "ri": 0.0, "E": E, "rho": RHO}] * N_EL
    disks = [
        {
            "node": disk["node"],
            "m": disk["mass"],
            "Ip": disk["polar_inertia"],
            "Id": disk["diametral_inertia"],
        }
    ]
    real = rm.real_rotor_matrices(
        elements, disks, [], nn, "rayleigh" if rotary else "euler"
    )
    V = _projector(nn)
    M, G, Kn = (V.conj().T @ real[key] @ V / 2 for key in ("M", "G", "K"))
    T = np.zeros((2 * nn, 2 * nn))
    T[0, 0] = T[1, 1] = 1.0
    for e in range(N_EL):
        T[2 * e + 2] = T[2 * e] + h * T[2 * e + 1]
        T[2 * e + 2, 2 * e + 2] += 1.0
        T[2 * e + 3] = T[2 * e + 1]
        T[2 * e + 3, 2 * e + 3] += 1.0
    EI = E * math.pi * R**4 / 4
    kd = EI / h**3 * np.array([[12.0, -6 * h], [-6 * h, 4 * h * h]])
    Kr = np.zeros((2 * nn, 2 * nn))
    for e in range(N_EL):
        Kr[2 * e + 2 : 2 * e + 4, 2 * e + 2 : 2 * e + 4] = kd
    return {"M": M, "G": G, "Kn": Kn, "T": T, "Kr": Kr, "nn": nn}


def support_terms(ref, amb_nodes=(), kp=(), kd=(), sensors=None, wd=None, passive=()):
    """T(lambda) - Kc - lambda^2 M - lambda (-j Omega G) in node coordinates, as a
    function of lambda (with its derivative): k_y + kappa C(lambda) of the AMBs (at
    (actuator, sensor)), C = kp + kd s [wd / (s + wd)]; passive (node, k, c, kyz):
    (k - j kyz) + lambda c at the node (the documented force law)."""
    n = 2 * ref["nn"]
    sensors = amb_nodes if sensors is None else sensors

    def terms(lam):
        # the static terms summed first (a cancellation of exact numbers is exact),
        # then the lambda-dependent ones
        K0 = np.zeros((n, n), complex)
        K = np.zeros((n, n), complex)
        dK = np.zeros((n, n), complex)
        for node, sensor, p, d in zip(amb_nodes, sensors, kp, kd, strict=True):
            if wd is None:
                dyn, dc = d * lam, d
            else:
                dyn, dc = d * lam * wd / (lam + wd), d * wd * wd / (lam + wd) ** 2
            if sensor == node:  # one net stiffness k_y + kappa kp
                K0[2 * node, 2 * node] += KY + KAPPA * p
            else:
                K0[2 * node, 2 * node] += KY
                K0[2 * node, 2 * sensor] += KAPPA * p
            K[2 * node, 2 * sensor] += KAPPA * dyn
            dK[2 * node, 2 * sensor] += KAPPA * dc
        for node, k, c, kyz in passive:
            K0[2 * node, 2 * node] += complex(k, -kyz)
            K[2 * node, 2 * node] += lam * c
            dK[2 * node, 2 * node] += c
        return K0 + K, dK

    return terms


def _newton(ref, omega, terms, lam, a):
    T, M, Kr = ref["T"], ref["M"], ref["Kr"]
    D = omega * ref["G"]  # (the projected G carries the -j)
    n = T.shape[0]
    r = np.zeros(n, complex)
    r[:2] = a
    e = np.zeros(n, complex)
    e[:2] = np.conj(a) / np.vdot(a, a)
    for _ in range(60):
        K, dK = terms(lam)
        P = lam * lam * M + lam * D + K
        dP = 2 * lam * M + D + dK
        J = np.zeros((n + 1, n + 1), complex)
        J[:n, :n] = T.T @ P @ T + Kr
        J[:n, n] = T.T @ (dP @ (T @ r))
        J[n, :n] = e
        res = np.concatenate([T.T @ (P @ (T @ r)) + Kr @ r, [e @ r - 1]])
        step = np.linalg.solve(J, -res)
        r += step[:n]
        lam += step[n]
        if abs(step[n]) <= 1e-15 * abs(lam):
            break
    return lam


def slow_reference(ref, omega, terms, count=2):
    """The `count` slow eigenvalues: the stiff-shaft rigid model's (the rigid block
    of T^T (.) T), refined by Newton in deformation coordinates."""
    T = ref["T"]
    K, dK = terms(0.0)
    Ma = (T.T @ ref["M"] @ T)[:2, :2]
    Da = (T.T @ (dK + omega * ref["G"]) @ T)[:2, :2]
    Ka = (T.T @ K @ T)[:2, :2]
    A = np.block(
        [[np.zeros((2, 2)), np.eye(2)],
         [-np.linalg.solve(Ma, Ka), -np.linalg.solve(Ma, Da)]]
    )  # fmt: skip
    w, X = np.linalg.eig(A)
    out = []
    for k in np.argsort(np.abs(w))[:count]:
        a = X[:2, k] / np.abs(X[:2, k]).max()
        out.append(_newton(ref, omega, terms, w[k], a))
    return np.array(out)


def rigid_slow_modes(nodes, k_net, c, speed_rpm, disk=DISK):
    """The two slow eigenvalues of the rigid rotor from the geometry (stiff shaft),
    coordinates (p(0), phi): p(x) = p(0) + x phi."""
    area, inertia = math.pi * R**2, math.pi * R**4 / 4
    ms = RHO * area * L
    xd, md = disk["node"] * L / N_EL, disk["mass"]
    s1 = ms * L / 2 + md * xd
    j = ms * L**2 / 3 + RHO * inertia * L + md * xd**2 + disk["diametral_inertia"]
    ip = RHO * 2 * inertia * L + disk["polar_inertia"]
    Mr = np.array([[ms + md, s1], [s1, j]])
    Kr, Cr = np.zeros((2, 2)), np.zeros((2, 2))
    for node, k, cb in zip(nodes, k_net, c, strict=True):
        v = np.array([1.0, node * L / N_EL])
        Kr += k * np.outer(v, v)
        Cr += cb * np.outer(v, v)
    D = Cr - 1j * speed_rpm * RPM * np.array([[0.0, 0.0], [0.0, ip]])
    A = np.block(
        [[np.zeros((2, 2)), np.eye(2)],
         [-np.linalg.solve(Mr, Kr), -np.linalg.solve(Mr, D)]]
    )  # fmt: skip
    return smallest(np.linalg.eigvals(A))


def match(a, b):
    """Largest relative distance of an optimal one-to-one matching of a and b."""
    a, b = np.asarray(a), np.asarray(b)
    cost = np.abs(a[:, None] - b[None, :])
    i, j = linear_sum_assignment(cost)
    return float((cost[i, j] / np.maximum(np.abs(b[j]), 1.0)).max())


def both_senses(values):
    return np.concatenate([values, np.conj(values)])


def dense_reference(bearings, speed):
    """All eigenvalues of the real-coordinate model (reference_models), dense QZ
    refined in long double: at rest of one plane (the real model's spectrum is
    double there, which its bordered Newton cannot refine), else of both (lambda
    and conj(lambda) of the complex model)."""
    elements = [{"length": L / N_EL, "ro": R, "ri": 0.0, "E": E, "rho": RHO}] * N_EL
    disks = [{"node": 5, "m": 20.0, "Ip": 0.4, "Id": 0.2}]
    if speed == 0.0:
        ref = rm.planar_matrices(elements, disks, bearings, N_EL + 1)
        C = ref["C"]
    else:
        ref = rm.real_rotor_matrices(elements, disks, bearings, N_EL + 1)
        C = ref["C"] + speed * RPM * ref["G"]
    s, X = rm.quadratic_eigenpairs(ref["M"], C, ref["K"])
    return rm.refine_eigenvalues(ref["M"], C, ref["K"], s, X)


def test_the_reference_is_the_same_model():
    """The deformation-coordinate stiffness is the real reference's shaft stiffness
    (T^T Kc T), and the complex reduction's M is ambopt's: both see one model."""
    ref = reference_rotor()
    T = ref["T"]
    assert (
        np.abs(T.T @ ref["Kn"] @ T - ref["Kr"]).max() <= 1e-14 * np.abs(ref["Kr"]).max()
    )
    system = api_model().assemble()
    M, _, _ = system.matrices(0.0, kp_exact(5, 16), KD)
    assert np.abs(M - ref["M"]).max() <= 1e-14 * np.abs(M).max()


# --- genuine slow modes against the reference -----------------------------------


@pytest.mark.parametrize("speed", [0.0, 3000.0])
@pytest.mark.parametrize("rotary", [True, False])
def test_slow_modes_match_the_deformation_coordinate_reference(speed, rotary):
    """kp = 0.5 + (5, 16) 2^-30: k_net = 4.7e-4, 1.5e-3 N/m (1e-8 of k_y).
    modes(), eigenvalues() and the lowest four (shift-invert Arnoldi) agree with
    the reference to 1e-13 (3e-16 measured), Rayleigh and Euler-Bernoulli."""
    kp = kp_exact(5, 16)
    ref = reference_rotor(rotary=rotary)
    expected = slow_reference(ref, speed * RPM, support_terms(ref, NODES, kp, KD))
    system = api_model(rotary=rotary).assemble()
    for values in (
        system.modes(speed, kp, KD).eigenvalues,
        system.eigenvalues(speed, kp, KD).eigenvalues,
        system.modes(speed, kp, KD, n_modes=4).eigenvalues,
    ):
        assert nearest_error(smallest(values), expected) < 1e-13
    assert np.all(expected.real < 0)


@pytest.mark.parametrize("speed", [0.0, 3000.0])
def test_controlled_slow_modes_match_the_reference(speed):
    """The same with a derivative filter (C(lambda) of a controlled rotor): to the
    round-off of k_y + kappa C(lambda) as separate terms (9e-9 measured)."""
    kp = kp_exact(5, 16)
    wd = 2 * math.pi * 2000.0
    ref = reference_rotor()
    expected = slow_reference(
        ref, speed * RPM, support_terms(ref, NODES, kp, KD, wd=wd)
    )
    ctl = [Controller(derivative_filter_hz=2000.0)] * 2
    system = api_model(controllers=ctl).assemble()
    got = smallest(system.modes(speed, kp, KD).eigenvalues)
    # (k_y and kappa C(lambda) are separate terms here: their sum rounds at
    # eps |k_y| ~ 1e-11 N/m, i.e. 1e-8 of lambda)
    assert nearest_error(got, expected) < 1e-7
    assert (
        nearest_error(smallest(system.eigenvalues(speed, kp, KD).eigenvalues), expected)
        < 1e-7
    )


def test_slow_eigenvalues_are_linear_in_the_net_stiffness():
    """lambda(k_net) = -k_net / c (1 + O(lambda m / c ~ 2e-7)): doubling k_net
    doubles each slow eigenvalue, here for k_net = (0.25, 0.75) 2^-30 kappa.."""
    system = api_model().assemble()
    lam = [
        np.sort(smallest(system.modes(0.0, kp_exact(m, 3 * m), KD).eigenvalues).real)
        for m in (0.25, 0.5, 1.0)
    ]
    assert np.allclose(lam[1] / lam[0], 2.0, rtol=1e-6)
    assert np.allclose(lam[2] / lam[0], 4.0, rtol=3e-6)
    assert np.all(lam[0] < 0)


# --- passive supports that cancel ----------------------------------------------

KP_NEG = 0.4  # k_y + kappa 0.4 = -1e4 N/m exactly, cancelled by a passive +1e4
PASSIVE_CASES = {
    # name: ((delta_1, delta_2) [N/m, exact], (kyz_1, kyz_2), (c_1, c_2))
    "net_only": ((16 * KAPPA * ULP, 48 * KAPPA * ULP), (0.0, 0.0), (0.0, 0.0)),
    "cross_coupled_exactly_cancelled": ((0.0, 0.0), (1e-3, 1e-3), (0.0, 0.0)),
    "cross_coupled_and_damped": (
        (16 * KAPPA * ULP, 48 * KAPPA * ULP),
        (1e-4, -2e-4),
        (50.0, 0.0),
    ),
}


def passive_case(name):
    deltas, kyz, cs = PASSIVE_CASES[name]
    k_amb = KY + KAPPA * KP_NEG
    assert k_amb == -1e4
    supports = [
        (node, -k_amb + d, c, q)
        for node, d, q, c in zip(NODES, deltas, kyz, cs, strict=True)
    ]
    passive = [
        ambopt.PassiveBearing(node, stiffness=k, damping=c, cross_stiffness=q)
        for node, k, c, q in supports
    ]
    return supports, api_model(passive=passive).assemble()


@pytest.mark.parametrize("name", sorted(PASSIVE_CASES))
@pytest.mark.parametrize("speed", [0.0, 3000.0])
def test_cancelling_passive_supports_match_the_reference(name, speed):
    """An AMB at -1e4 N/m net (kp = 0.4) plus a PassiveBearing of +1e4 N/m (+ a
    tiny exact delta, and/or a cross-coupling k_yz of 1e-3 N/m) at each bearing:
    the slow modes agree with the reference to 1e-8 (3e-9 measured); the cross-
    coupled ones (lambda ~ +2e-12 + 5e-6 j at rest: destabilized forward whirl)
    with the reference's sign of the real part and growth rate to 3e-2 (6e-3
    measured: 1e-14 1/s absolute)."""
    supports, system = passive_case(name)
    ref = reference_rotor()
    kp = (KP_NEG, KP_NEG)
    terms = support_terms(ref, NODES, kp, KD, passive=supports)
    expected = slow_reference(ref, speed * RPM, terms)
    for values in (
        system.modes(speed, kp, KD).eigenvalues,
        system.eigenvalues(speed, kp, KD).eigenvalues,
    ):
        got = smallest(values)
        # (ambopt adds -1e4 and +1e4 + delta after the lambda terms: its sum
        # rounds at eps 1e4 N/m, 1e-9 of lambda; 3e-9 measured)
        assert nearest_error(got, expected) < 1e-8
        for r in expected:
            g = got[np.argmin(np.abs(got - r))]
            assert np.sign(g.real) == np.sign(r.real)
            assert abs(g.real - r.real) <= 3e-2 * abs(r.real)
    unstable = bool(np.any(expected.real > 0))
    assert system.modes(speed, kp, KD).is_stable == (not unstable)


def test_exactly_cancelling_passive_supports_give_exact_zeros():
    """-1e4 + 1e4 == 0.0: two exact zeros (damped), all else stable, at speed too;
    with a cross-coupling they are genuine instead (not zeros)."""
    exact = [ambopt.PassiveBearing(node, stiffness=1e4, damping=0.0) for node in NODES]
    system = api_model(passive=exact).assemble()
    kp = (KP_NEG, KP_NEG)
    for speed in (0.0, 3000.0):
        values = np.asarray(system.eigenvalues(speed, kp, KD).eigenvalues)
        assert np.count_nonzero(values == 0.0) == 2
        assert np.all(values[values != 0.0].real < 0)
        modes = system.modes(speed, kp, KD)
        assert np.count_nonzero(modes.eigenvalues == 0.0) == 2
        assert not modes.is_stable
    _, crossed = passive_case("cross_coupled_exactly_cancelled")
    assert np.count_nonzero(crossed.eigenvalues(0.0, kp, KD).eigenvalues == 0.0) == 0


# --- a sensor beside its actuator ----------------------------------------------

SENSORS = (0, 10)  # outboard of the bearings at nodes 1 and 9


def sensor_system():
    ctl = [Controller(sensor_node=s, derivative_filter_hz=2000.0) for s in SENSORS]
    return api_model(controllers=ctl).assemble()


def test_sensor_beside_actuator_exact_cancellation_frees_translation_only():
    """k_y + kappa kp == 0 with the sensor one element outboard: the translation
    is exactly free (one exact zero), the tilt is not (kappa kp x_b (x_s - x_b)
    of moment stiffness); the rigid-body and first bending modes are stable (the
    non-collocated loop destabilizes bending modes above 3 kHz: physics, also in
    the reference)."""
    system = sensor_system()
    kp = (0.5, 0.5)
    for speed in (0.0, 3000.0):
        values = np.asarray(system.eigenvalues(speed, kp, KD).eigenvalues)
        assert np.count_nonzero(values == 0.0) == 1
        low = values[(values != 0.0) & (np.abs(values) < 1e4)]
        assert low.size >= 6 and np.all(low.real < 0)
        modes = system.modes(speed, kp, KD)
        assert np.count_nonzero(modes.eigenvalues == 0.0) == 1
        assert match(modes.eigenvalues, values) < 1e-12


@pytest.mark.parametrize("speed", [0.0, 3000.0])
def test_sensor_beside_actuator_slow_mode_matches_the_reference(speed):
    """kp = 0.5 + (5, 16) 2^-30: one slow (translation) mode; the reference's to
    the round-off of k_y + kappa C at separate entries (1e-8 measured)."""
    kp = kp_exact(5, 16)
    ref = reference_rotor()
    terms = support_terms(ref, NODES, kp, KD, sensors=SENSORS, wd=2 * math.pi * 2000.0)
    expected = slow_reference(ref, speed * RPM, terms, count=1)
    system = sensor_system()
    modes = system.modes(speed, kp, KD)
    assert nearest_error(smallest(modes.eigenvalues, 1), expected) < 1e-7
    assert (
        nearest_error(
            smallest(system.eigenvalues(speed, kp, KD).eigenvalues, 1), expected
        )
        < 1e-7
    )
    assert expected[0].real < 0 and smallest(modes.eigenvalues, 1)[0].real < 0


# --- K positive definite: soft, very heavily damped supports ---------------------


@pytest.mark.parametrize("speed", [0.0, 3000.0])
def test_soft_heavily_damped_supports_genuine_tiny_eigenvalues(speed):
    """Passive supports of 1 and 2 N/m with 1e5 N s/m (no AMB): K positive
    definite, slow modes at -1e-5 and -2e-5 1/s (1e-9 of the frequency scale).
    Against the deformation-coordinate reference (1e-13; 3e-16 measured) and the
    dense LAPACK solve of the real model refined in long double (looser: its K
    is rounded; 2.7e-8 measured), and the full spectrum against the dense one
    (3e-13 measured)."""
    supports = [(1, 1.0, 1e5, 0.0), (9, 2.0, 1e5, 0.0)]
    passive = [
        ambopt.PassiveBearing(n, stiffness=k, damping=c) for n, k, c, _ in supports
    ]
    system = api_model(passive=passive, amb=False).assemble()
    ref = reference_rotor()
    expected = slow_reference(ref, speed * RPM, support_terms(ref, passive=supports))
    values = system.modes(speed, [], []).eigenvalues
    assert nearest_error(smallest(values), expected) < 1e-13
    assert match(system.eigenvalues(speed, [], []).eigenvalues, values) == 0.0
    # the dense reference (reference_models, LAPACK QZ refined in long double)
    s = dense_reference([{"node": n, "k": k, "c": c} for n, k, c, _ in supports], speed)
    assert match(values if speed == 0.0 else both_senses(values), s) < 1e-9
    assert nearest_error(smallest(s, 4), expected) < 1e-6


@pytest.mark.parametrize("speed", [0.0, 12000.0])
def test_a_well_supported_rotor_is_unchanged(speed):
    """No eigenvalue near 0 (kp = 1: 5e4 N/m net): every eigenvalue equals the
    dense real-coordinate model's (reference_models, LAPACK QZ refined), and
    modes() == eigenvalues() (2e-12 measured)."""
    kp, kd = (1.0, 1.0), (2e-3, 2e-3)
    system = api_model().assemble()
    values = system.modes(speed, kp, kd).eigenvalues
    bearings = [
        {"node": n, "k": KY + KAPPA * p, "c": KAPPA * d}
        for n, p, d in zip(NODES, kp, kd, strict=True)
    ]
    s = dense_reference(bearings, speed)
    assert match(values if speed == 0.0 else both_senses(values), s) < 1e-10
    assert match(system.eigenvalues(speed, kp, kd).eigenvalues, values) == 0.0


# --- exact zeros ----------------------------------------------------------------


@pytest.mark.parametrize("rotary", [True, False])
def test_exact_cancellation_exact_zeros(rotary):
    """k_y + kappa kp == 0.0 on both bearings: exactly two zeros (translation and
    tilt, both damped), at rest and at speed, modes() and eigenvalues() alike."""
    assert KY + KAPPA * 0.5 == 0.0
    system = api_model(rotary=rotary).assemble()
    for speed in (0.0, 3000.0):
        values = np.asarray(system.eigenvalues(speed, (0.5, 0.5), KD).eigenvalues)
        assert np.count_nonzero(values == 0.0) == 2
        assert np.all(values[values != 0.0].real < 0)
        modes = system.modes(speed, (0.5, 0.5), KD)
        assert match(modes.eigenvalues, values) < 1e-12


# --- the Campbell diagram ---------------------------------------------------------


def test_campbell_follows_the_reference_slow_modes():
    """Continuation in speed (correct_slow_pair): the reference's slow modes at
    every speed to 1e-13 (7e-16 measured), its first row modes()'."""
    kp = kp_exact(5, 16)
    speeds = [0.0, 1000.0, 2000.0, 4000.0]
    system = api_model().assemble()
    diagram = system.campbell(speeds, kp, KD, n_modes=4)
    ref = reference_rotor()
    terms = support_terms(ref, NODES, kp, KD)
    for row, speed in zip(diagram.eigenvalues, speeds, strict=True):
        assert nearest_error(row, slow_reference(ref, speed * RPM, terms)) < 1e-13
    first = smallest(system.modes(0.0, kp, KD).eigenvalues)
    assert nearest_error(diagram.eigenvalues[0], first) < 1e-13


def test_campbell_with_cancelling_passive_supports_and_a_sensor_beside():
    """Campbell continuation of the passive cross-coupled case (symmetric T) and of
    the sensor-beside case (two-sided), against the reference at each speed."""
    speeds = [0.0, 1500.0, 3000.0]
    supports, system = passive_case("cross_coupled_and_damped")
    ref = reference_rotor()
    kp = (KP_NEG, KP_NEG)
    terms = support_terms(ref, NODES, kp, KD, passive=supports)
    diagram = system.campbell(speeds, kp, KD, n_modes=4)
    for row, speed in zip(diagram.eigenvalues, speeds, strict=True):
        assert nearest_error(row, slow_reference(ref, speed * RPM, terms)) < 1e-8
    kp = kp_exact(5, 16)
    terms = support_terms(ref, NODES, kp, KD, sensors=SENSORS, wd=2 * math.pi * 2000.0)
    diagram = sensor_system().campbell(speeds, kp, KD, n_modes=4)
    for row, speed in zip(diagram.eigenvalues, speeds, strict=True):
        expected = slow_reference(ref, speed * RPM, terms, count=1)
        assert nearest_error(row, expected) < 1e-7


def test_campbell_keeps_exact_zeros():
    """Exact cancellation: two exact zeros in every row."""
    system = api_model().assemble()
    diagram = system.campbell([0.0, 1000.0, 2000.0], (0.5, 0.5), KD, n_modes=4)
    for row in diagram.eigenvalues:
        assert np.count_nonzero(row == 0.0) == 2
        assert np.all(row[row != 0.0].real < 0)


# --- bugs the review found, fixed (regressions) -------------------------------------

IDENTICAL = {
    # bearings with the same k_net / c: translation and tilt both at ~ -k/c,
    # apart only by the lambda^2 M term (~ lambda m / c ~ 4e-8 relative)
    "symmetric": (NODES, DISK),
    "asymmetric": ((0, 7), dict(DISK, node=3)),
}


@pytest.mark.parametrize("name", sorted(IDENTICAL))
def test_identical_bearings_two_slow_modes(name):
    """Identical AMBs and gains, kp = 0.5 + 2^-34 (k_net = 5.8e-6 N/m each),
    kd = 1e-3: both slow modes at -k/c = -5.8e-8 1/s (the rigid model's, to its
    O(k / k_shaft)), stable. Before the fix: -5.8e-8 and +1.5e-6 (a stable rotor
    reported unstable; the reduction dropped the second of the nearly double
    pair as the same root)."""
    nodes, disk = IDENTICAL[name]
    kp, kd = (0.5 + 2.0**-34,) * 2, (1e-3, 1e-3)
    k_net = [KY + KAPPA * k for k in kp]
    expected = rigid_slow_modes(nodes, k_net, [KAPPA * d for d in kd], 0.0, disk)
    system = api_model(nodes=nodes, disk=disk).assemble()
    modes = system.modes(0.0, kp, kd)
    got = smallest(modes.eigenvalues)
    assert nearest_error(got, expected) < 1e-6
    assert nearest_error(expected, got) < 1e-6
    assert modes.is_stable


def test_campbell_of_identical_bearings():
    """Before the fix: 'mode 1R at 0 rpm could not be refined' (both tracked modes
    put on the one slow mode the reduction returned)."""
    kp, kd = (0.5 + 2.0**-34,) * 2, (1e-3, 1e-3)
    system = api_model().assemble()
    diagram = system.campbell([0.0, 1000.0], kp, kd, n_modes=4)
    k_net = [KY + KAPPA * k for k in kp]
    for row, speed in zip(diagram.eigenvalues, [0.0, 1000.0], strict=True):
        expected = rigid_slow_modes(NODES, k_net, [KAPPA * d for d in kd], speed)
        assert nearest_error(row, expected) < 1e-6


def test_campbell_agrees_with_modes_for_slow_modes_of_1e_2():
    """modes() and the Campbell continuation share one radius for the reduction
    (slow_mode_radius: 1.7e-3 1/s here; it was 20x larger in rotor_modes than in
    the continuation). kp = 0.5 + (2^14, 3 2^14) 2^-30: slow modes at -0.015,
    -0.023 1/s, beyond it: both by Newton, equal and within 1e-7 of the
    reference; kp = 0.5 + (2^6, 3 2^6) 2^-30 (-6e-5, -9e-5 1/s), inside it: both
    by the reduction, to 1e-12."""
    speeds = [0.0, 2000.0]
    system = api_model().assemble()
    ref = reference_rotor()
    for m, tol in ((2**14, 1e-7), (2**6, 1e-12)):
        kp = kp_exact(m, 3 * m)
        terms = support_terms(ref, NODES, kp, KD)
        diagram = system.campbell(speeds, kp, KD, n_modes=4)
        for row, speed in zip(diagram.eigenvalues, speeds, strict=True):
            expected = slow_reference(ref, speed * RPM, terms)
            got = smallest(system.modes(speed, kp, KD).eigenvalues)
            assert nearest_error(got, expected) < tol
            assert nearest_error(row, expected) < tol
            assert nearest_error(row, got) < max(tol, 1e-9)
