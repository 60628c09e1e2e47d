"""Passive bearings (``ambopt.PassiveBearing``) against independent references.

The documented force of a support on the rotor is

    f_y = -(k y + k_yz z + c y' + c_yz z'),   f_z = -(-k_yz y + k z - c_yz y' + c z'),

i.e. f = -(k - j k_yz) p - (c - j c_yz) p' with p = y + j z. The references here
never use ambopt's assembly: the rotor is built in REAL coordinates by
``reference_models.real_rotor_matrices`` (4 DOF per node [y, z, theta_y, theta_z],
M q'' + (C + Omega G) q' + K q = f) and the supports' cross-coupling is added to it
from the force law above (K[y, z] += k_yz, K[z, y] -= k_yz, the same for C).

The real model's spectrum is the complex model's plus its conjugate, which cannot
tell a forward from a backward mode (at rest a sign error in k_yz even leaves the real
spectrum unchanged). So the real model is also reduced to complex coordinates here,
by the forward-whirl subspace of ``reference_models``' docstring (z = -j y,
theta_y = +j theta_z): with V mapping (p_i, phi_i) to (y, z, theta_y, theta_z) =
(p_i, -j p_i, j phi_i, phi_i), A V = V A_c for every real matrix A of the isotropic
rotor (checked each time), so the complex pencil A_c = V^H A V / 2 has exactly the
forward-structured eigenpairs of the real one. Its DOFs are p = y + j z and
phi = dp/dx = theta_z - j theta_y, as ambopt documents for its DOFs.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import ambopt
import numpy as np
import pytest
import reference_models as rm
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from ambopt.errors import ModelError, UnstableSystemError
from ambopt.unbalance import Unbalance
from conftest import match_error
from scipy.optimize import brentq

RPM = math.pi / 30.0  # rad/s per rpm


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """The references are many small dense solves: threaded BLAS only slows them
    (by 10x on a loaded machine)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        yield
        return
    with threadpool_limits(1):
        yield


E, RHO, LENGTH, RO = 2.1e11, 7850.0, 1.0, 0.03
DISK = {"m": 20.0, "Ip": 0.4, "Id": 0.2}  # at the middle node
AMB = {
    "current_stiffness": 52.3,
    "position_stiffness": -1.3e5,
    "sensor_gain": 5000.0,
    "amplifier_gain": 2.0,
}
KAPPA = 52.3 * 5000.0 * 2.0

# A support is (node, k [N/m], c [N s/m], k_yz [N/m], c_yz [N s/m]); a magnetic
# bearing is (node, kp, kd) with the AMB constants above.


# --- the model through the API ----------------------------------------------------


def api_model(n_el, supports, amb=None):
    section = ambopt.ShaftSection(
        length=LENGTH, outer_radius=RO, elements=n_el, youngs_modulus=E, density=RHO
    )
    disk = ambopt.Disk(
        node=n_el // 2,
        mass=DISK["m"],
        polar_inertia=DISK["Ip"],
        diametral_inertia=DISK["Id"],
    )
    passive = [
        ambopt.PassiveBearing(
            node, stiffness=k, damping=c, cross_stiffness=kyz, cross_damping=cyz,
            name=f"support {i}",
        )
        for i, (node, k, c, kyz, cyz) in enumerate(supports)
    ]  # fmt: skip
    extra = {}
    if amb is not None:
        extra["bearings"] = [ambopt.MagneticBearing(node=amb[0], **AMB)]
        extra["gains"] = {"kp": [amb[1]], "kd": [amb[2]]}
    return ambopt.RotorModel(
        sections=[section], disks=[disk], passive_bearings=passive, **extra
    )


def api_gains(amb):
    return ([], []) if amb is None else ([amb[1]], [amb[2]])


# --- the independent real-coordinate reference ------------------------------------


def real_reference(n_el, supports, amb=None, closed=True):
    """Real matrices M, C, G, K of the same rotor (reference_models), with the
    supports' cross-coupling added from the documented force law. ``closed``: the
    magnetic bearing with its PD law (k_y + kappa kp, kappa kd), else k_y only."""
    elements = [
        {"length": LENGTH / n_el, "ro": RO, "ri": 0.0, "E": E, "rho": RHO}
    ] * n_el
    disks = [{"node": n_el // 2, **DISK}]
    direct = [{"node": n, "k": k, "c": c} for n, k, c, _, _ in supports]
    if amb is not None:
        node, kp, kd = amb
        ky = AMB["position_stiffness"]
        direct.append(
            {"node": node, "k": ky + (KAPPA * kp if closed else 0.0),
             "c": KAPPA * kd if closed else 0.0}
        )  # fmt: skip
    ref = rm.real_rotor_matrices(elements, disks, direct, n_el + 1)
    for node, _, _, kyz, cyz in supports:
        y, z = 4 * node, 4 * node + 1
        ref["K"][y, z] += kyz  # f_y = -(... + k_yz z + c_yz z')
        ref["K"][z, y] -= kyz  # f_z = -(-k_yz y - c_yz y' + ...)
        ref["C"][y, z] += cyz
        ref["C"][z, y] -= cyz
    return ref


def projector(n_nodes):
    """V: complex DOFs (p_i, phi_i) -> the forward-structured real vector."""
    V = np.zeros((4 * n_nodes, 2 * n_nodes), dtype=complex)
    for i in range(n_nodes):
        V[4 * i, 2 * i] = 1.0  # y
        V[4 * i + 1, 2 * i] = -1j  # z = -j y
        V[4 * i + 2, 2 * i + 1] = 1j  # theta_y = +j theta_z
        V[4 * i + 3, 2 * i + 1] = 1.0  # theta_z
    return V


def complex_pencil(ref, omega):
    """(M_c, D_c, K_c) = V^H (M, C + Omega G, K) V / 2, after checking A V = V A_c."""
    n_nodes = ref["M"].shape[0] // 4
    V = projector(n_nodes)
    out = []
    for A in (ref["M"], ref["C"] + omega * ref["G"], ref["K"]):
        Ac = V.conj().T @ A @ V / 2.0
        assert np.linalg.norm(A @ V - V @ Ac) <= 1e-14 * np.linalg.norm(A)
        out.append(Ac)
    return tuple(out)


def reference_eigenvalues(M, C, K, refine=True):
    s, X = rm.quadratic_eigenpairs(M, C, K)
    return rm.refine_eigenvalues(M, C, K, s, X) if refine else s


def nearest(values, targets):
    """For each target the nearest of ``values``."""
    values = np.asarray(values)
    return np.array([values[np.argmin(np.abs(values - t))] for t in targets])


# --- 1. the force law and the spectrum ----------------------------------------------


def test_support_terms_in_the_complex_matrices():
    """K, D of ambopt equal the complex reduction of the real reference (all
    entries), and a support adds exactly k - j k_yz to K and c - j c_yz to D at its
    node's displacement DOF (two at one node add; also at the AMB's node)."""
    supports = [
        (0, 1e7, 500.0, 2e5, 20.0),
        (12, 1e7, 500.0, 1e5, 0.0),
        (12, -2e6, 100.0, -5e5, 7.0),
        (9, 2e5, 100.0, 5e4, -3.0),
    ]
    amb = (9, 1.0, 2e-3)
    rpm = 7000.0
    system = api_model(12, supports, amb).assemble()
    M, D, K = system.matrices(rpm, *api_gains(amb))
    Mc, Dc, Kc = complex_pencil(real_reference(12, supports, amb), rpm * RPM)
    for got, ref in ((M, Mc), (D, Dc), (K, Kc)):
        assert np.abs(got - ref).max() <= 1e-14 * np.abs(ref).max()
    bare = api_model(12, [], amb).assemble()
    M0, D0, K0 = bare.matrices(rpm, *api_gains(amb))
    dK = np.zeros_like(K)
    dD = np.zeros_like(D)
    for node, k, c, kyz, cyz in supports:
        dK[2 * node, 2 * node] += complex(k, -kyz)
        dD[2 * node, 2 * node] += complex(c, -cyz)
    assert np.abs((K - K0) - dK).max() <= 1e-15 * np.abs(K).max()
    assert np.abs((D - D0) - dD).max() <= 1e-15 * np.abs(D).max()
    assert np.array_equal(M, M0)


CASES = {
    # name: (supports, magnetic bearing, expected stable at every speed tested)
    "cross_coupled_stable": (
        [(0, 1e7, 500.0, 2e5, 20.0), (12, 1e7, 500.0, 1e5, 0.0)], None, True
    ),
    "cross_coupled_unstable": (
        [(0, 1e7, 500.0, 2e6, 0.0), (12, 1e7, 500.0, 2e6, 50.0)], None, False
    ),
    "shared_node_negative_stiffness": (
        [(0, 1e7, 500.0, 2e6, 0.0), (12, 1e7, 500.0, 2e6, 50.0),
         (12, -2e6, 100.0, -5e5, 0.0)], None, False,
    ),
    "cross_damping_only": (
        [(0, 1e7, 300.0, 0.0, 400.0), (12, 8e6, 300.0, 0.0, -150.0)], None, True
    ),
    "amb_pd_and_supports": (
        [(0, 1e7, 500.0, 1e5, 20.0), (12, 1e7, 500.0, 0.0, 0.0),
         (9, 2e5, 100.0, 5e4, 0.0)], (9, 1.0, 2e-3), True,
    ),
    "amb_pd_unstable": (
        [(0, 1e7, 500.0, 1e5, 20.0), (12, 1e7, 500.0, 0.0, 0.0),
         (9, 2e5, 100.0, 3e6, 0.0)], (9, 1.0, 2e-3), False,
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_all_eigenvalues_match_the_real_reference(case):
    supports, amb, stable = CASES[case]
    system = api_model(12, supports, amb).assemble()
    ref = real_reference(12, supports, amb)
    for rpm in (0.0, 4000.0, 15000.0):
        omega = rpm * RPM
        lam = system.modes(rpm, *api_gains(amb)).eigenvalues
        assert lam.size == 2 * system.n_dof
        # the real 4-DOF model: its spectrum is lambda and conj(lambda) (its QZ
        # eigenvalues unrefined, 1e-12 .. 2e-10)
        C = ref["C"] + omega * ref["G"]
        s_real = reference_eigenvalues(ref["M"], C, ref["K"], refine=False)
        assert match_error(s_real, np.concatenate([lam, lam.conj()])) < 1e-9
        # its forward-whirl reduction: lambda itself (forward vs backward), refined
        s_fwd = reference_eigenvalues(*complex_pencil(ref, omega))
        assert match_error(lam, s_fwd) < 1e-12
        if any(kyz or cyz for _, _, _, kyz, cyz in supports):
            assert match_error(lam.conj(), s_fwd) > 1e-3  # the check tells B from F
        # the case does what it says, and ambopt's growth rates are the reference's
        assert (s_fwd.real.max() < 0) == stable
        scale = np.abs(s_fwd).max()
        assert abs(lam.real.max() - s_fwd.real.max()) <= 1e-12 * scale
        assert np.sum(lam.real > 0) == np.sum(s_fwd.real > 0)
        assert system.modes(rpm, *api_gains(amb)).is_stable == stable


def test_forward_whirl_is_what_cross_stiffness_destabilizes():
    """The unstable modes of a cross-coupled rotor are forward (Im lambda > 0,
    labelled F), in ambopt and in the real reference (orbit sense y -> z)."""
    supports, amb, _ = CASES["cross_coupled_unstable"]
    rpm = 6000.0
    modes = api_model(12, supports, amb).assemble().modes(rpm, [], [])
    unstable = np.nonzero(modes.eigenvalues.real > 0)[0]
    assert unstable.size >= 1
    assert all(modes.eigenvalues[k].imag > 0 for k in unstable)
    assert all(modes.labels[k].endswith("F") for k in unstable)
    ref = real_reference(12, supports, amb)
    M, C, K = ref["M"], ref["C"] + rpm * RPM * ref["G"], ref["K"]
    s, X = rm.quadratic_eigenpairs(M, C, K)
    grow = [k for k in range(s.size) if s[k].real > 0 and s[k].imag > 0]
    assert len(grow) == unstable.size
    for k in grow:
        assert rm.whirl_direction(s[k], X[:, k], length_scale=0.1) > 0.99


def test_onset_of_instability_matches_reference():
    """The cross-stiffness (the same at both end supports) at which the rotor
    becomes unstable at 6000 rpm, found by root finding on max Re lambda."""
    rpm = 6000.0

    def supports(q):
        return [(0, 1e7, 500.0, q, 0.0), (12, 1e7, 500.0, q, 0.0)]

    def growth_api(q):
        return (
            api_model(12, supports(q))
            .assemble()
            .eigenvalues(rpm, [], [])
            .eigenvalues.real.max()
        )

    def growth_ref(q):
        pencil = complex_pencil(real_reference(12, supports(q)), rpm * RPM)
        return reference_eigenvalues(*pencil, refine=False).real.max()

    assert growth_api(0.0) < 0 < growth_api(5e6)
    q_api = brentq(growth_api, 0.0, 5e6, xtol=1e-6, rtol=1e-13)
    q_ref = brentq(growth_ref, 0.0, 5e6, xtol=1e-6, rtol=1e-13)
    assert abs(q_api - q_ref) <= 1e-8 * q_ref
    just_above = api_model(12, supports(1.001 * q_api)).assemble().modes(rpm, [], [])
    k = int(np.argmax(just_above.eigenvalues.real))
    assert just_above.eigenvalues[k].real > 0
    assert just_above.labels[k] == "1F"
    # with the sign reversed the forward modes are not the ones that go
    # (k_yz -> -k_yz is the mirror image z -> -z: it destabilizes backward whirl)
    mirrored = api_model(12, supports(-1.5 * q_api)).assemble().modes(rpm, [], [])
    k = int(np.argmax(mirrored.eigenvalues.real))
    assert mirrored.eigenvalues[k].real > 0 and mirrored.labels[k].endswith("B")


# --- 2. the sign, to first order ---------------------------------------------------


SENS_SUPPORTS = [
    (0, 1e7, 500.0, 2e5, 0.0),
    (12, 1e7, 500.0, 0.0, 0.0),
    (12, 3e6, 100.0, -4e4, 10.0),
]


@pytest.mark.parametrize("which", [0, 2])  # at node 0; the second at node 12
def test_cross_stiffness_first_order_sensitivity(which):
    """d lambda / d k_yz = j u_n^2 (u^T (2 lambda M + D) u = 1) against central
    differences of ambopt's eigenvalues and of the reference's; Re of it > 0 for
    forward modes and < 0 for backward ones."""
    rpm, h, n_modes = 6000.0, 100.0, 10
    node = SENS_SUPPORTS[which][0]

    def perturbed(dq):
        out = list(SENS_SUPPORTS)
        n, k, c, kyz, cyz = out[which]
        out[which] = (n, k, c, kyz + dq, cyz)
        return out

    modes = api_model(12, SENS_SUPPORTS).assemble().modes(rpm, [], [])
    lam = modes.eigenvalues[:n_modes]
    u = modes.vectors[:, :n_modes]
    # the vectors are eigenvectors of the reference pencil, normalized as documented
    Mc, Dc, Kc = complex_pencil(real_reference(12, SENS_SUPPORTS), rpm * RPM)
    for k in range(n_modes):
        P = lam[k] ** 2 * Mc + lam[k] * Dc + Kc
        size = abs(lam[k]) ** 2 * np.abs(Mc).max() + abs(lam[k]) * np.abs(Dc).max()
        size += np.abs(Kc).max()
        assert np.linalg.norm(P @ u[:, k]) <= 1e-11 * size * np.linalg.norm(u[:, k])
        assert abs(u[:, k] @ ((2 * lam[k] * Mc + Dc) @ u[:, k]) - 1) < 1e-9
    predicted = 1j * u[2 * node, :] ** 2

    plus = api_model(12, perturbed(h)).assemble().modes(rpm, [], []).eigenvalues
    minus = api_model(12, perturbed(-h)).assemble().modes(rpm, [], []).eigenvalues
    fd_api = (nearest(plus, lam) - nearest(minus, lam)) / (2 * h)

    def ref_values(dq):
        pencil = complex_pencil(real_reference(12, perturbed(dq)), rpm * RPM)
        return nearest(reference_eigenvalues(*pencil), lam)

    fd_ref = (ref_values(h) - ref_values(-h)) / (2 * h)
    size = np.abs(predicted).max()
    assert np.abs(predicted - fd_api).max() <= 1e-7 * size
    assert np.abs(predicted - fd_ref).max() <= 1e-7 * size
    for k in range(n_modes):
        if abs(predicted[k]) < 0.02 * size:
            continue  # the support's node barely moves in this mode
        forward = lam[k].imag > 0
        assert modes.labels[k].endswith("F" if forward else "B")
        assert (fd_ref[k].real > 0) == forward
        assert (predicted[k].real > 0) == forward


def test_cross_stiffness_sign_in_real_coordinates():
    """Only the real reference: a small positive k_yz raises Re s of the forward
    orbits (y -> z) and lowers it for the backward ones; ambopt says the same for
    the modes of the same frequencies, F and B."""
    rpm, h = 6000.0, 1e3
    base = [(0, 1e7, 500.0, 0.0, 0.0), (12, 1e7, 500.0, 0.0, 0.0)]
    bumped = [(0, 1e7, 500.0, h, 0.0), (12, 1e7, 500.0, 0.0, 0.0)]
    omega = rpm * RPM

    def real_modes(supports):
        ref = real_reference(12, supports)
        return rm.quadratic_eigenpairs(ref["M"], ref["C"] + omega * ref["G"], ref["K"])

    s0, X0 = real_modes(base)
    s1, _ = real_modes(bumped)
    lam0 = api_model(12, base).assemble().modes(rpm, [], []).eigenvalues
    lam1 = api_model(12, bumped).assemble().modes(rpm, [], []).eigenvalues
    order = [k for k in np.argsort(np.abs(s0)) if s0[k].imag > 0][:8]
    checked = 0
    for k in order:
        direction = rm.whirl_direction(s0[k], X0[:, k], length_scale=0.1)
        assert abs(direction) > 0.99  # isotropic: circular orbits
        d_re = nearest(s1, [s0[k]])[0].real - s0[k].real
        if abs(d_re) < 1e-9:
            continue
        assert (d_re > 0) == (direction > 0)
        # the complex mode: lambda = s (forward) or conj(s) (backward)
        target = s0[k] if direction > 0 else s0[k].conj()
        j = int(np.argmin(np.abs(lam0 - target)))
        assert abs(lam0[j] - target) < 1e-8 * abs(target)
        d_api = nearest(lam1, [lam0[j]])[0].real - lam0[j].real
        assert abs(d_api - d_re) <= 1e-4 * abs(d_re)
        checked += 1
    assert checked >= 6


def test_gain_sensitivity_with_cross_coupled_supports():
    """ambopt's d lambda / d kp, d kd (eq. 2-23) of a cross-coupled rotor on an AMB
    against central differences of the reference's eigenvalues."""
    supports, amb, _ = CASES["amb_pd_and_supports"]
    rpm = 3000.0
    system = api_model(12, supports, amb).assemble()
    sens = system.sensitivities(rpm, [amb[1]], [amb[2]], n_modes=6)
    lam = sens.modes.eigenvalues
    for m, (dkp, dkd) in enumerate([(1e-4, 0.0), (0.0, 1e-7)]):
        values = []
        for sign in (1, -1):
            trial = (amb[0], amb[1] + sign * dkp, amb[2] + sign * dkd)
            pencil = complex_pencil(real_reference(12, supports, trial), rpm * RPM)
            values.append(nearest(reference_eigenvalues(*pencil), lam))
        fd = (values[0] - values[1]) / (2 * (dkp + dkd))
        got = np.asarray(sens.dlambda)[:, m]
        assert np.abs(got - fd).max() <= 1e-6 * np.abs(fd).max()


# --- 3. the energy certificate and the API's stability verdicts ------------------


ENERGY_CASES = {
    # name: (supports, magnetic bearing, what energy_stable must say)
    "direct_two_nodes": ([(0, 1e7, 500.0, 0, 0), (12, 1e7, 500.0, 0, 0)], None, True),
    "undamped": ([(0, 1e7, 0.0, 0, 0), (12, 8e6, 0.0, 0, 0)], None, True),
    "tiny_cross_stiffness": (
        [(0, 1e7, 500.0, 1e-3, 0), (12, 1e7, 500.0, 0, 0)], None, False
    ),
    # skew damping does no work (like the gyroscopic term): still certified
    "cross_damping_only": (
        [(0, 1e7, 500.0, 0, 10.0), (12, 1e7, 500.0, 0, 0)], None, True
    ),
    "one_node_twice": ([(0, 1e7, 500.0, 0, 0), (0, 1e7, 500.0, 0, 0)], None, False),
    # K = Kc + diag(k) is still positive definite: a valid certificate (ambopt
    # gives True), though not a required one (None: either, verified if True)
    "negative_k_still_definite": (
        [(0, 1e7, 500.0, 0, 0), (12, 1e7, 500.0, 0, 0), (6, -5e5, 0.0, 0, 0)],
        None, None,
    ),
    "negative_k_indefinite": (
        [(0, 1e7, 500.0, 0, 0), (12, 1e7, 500.0, 0, 0), (6, -5e7, 0.0, 0, 0)],
        None, False,
    ),
    "amb_and_one_support": ([(0, 1e7, 500.0, 0, 0)], (9, 1.0, 2e-3), True),
    "amb_node_only": ([(9, 1e7, 500.0, 0, 0)], (9, 1.0, 2e-3), False),
    "amb_and_cross_damping": ([(0, 1e7, 500.0, 0, 1.0)], (9, 1.0, 2e-3), True),
    "amb_and_cross_stiffness": ([(0, 1e7, 500.0, 1.0, 0)], (9, 1.0, 2e-3), False),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(ENERGY_CASES))
def test_energy_certificate(case):
    supports, amb, expected = ENERGY_CASES[case]
    system = api_model(12, supports, amb).assemble()
    kp, kd = api_gains(amb)
    certified = system._core.energy_stable(system.gains(kp, kd))
    assert certified == system.energy_stable(kp, kd)
    if expected is not None:
        assert certified == expected
    cross = any(kyz or cyz for _, _, _, kyz, cyz in supports)
    assert system._core.cross_coupled == cross == system.model.cross_coupled
    ref = real_reference(12, supports, amb)
    k_min = rm.scaled_min_eigenvalue(ref["K"])  # the real K's symmetric part
    if certified:
        assert not any(kyz for _, _, _, kyz, _ in supports)  # no circulatory force
        assert k_min > 0
        for rpm in (0.0, 5000.0, 20000.0):
            s = reference_eigenvalues(*complex_pencil(ref, rpm * RPM))
            assert s.real.max() <= 1e-9 * np.abs(s).max()
    elif case == "negative_k_indefinite":  # a statically unstable rotor: it diverges
        assert k_min < 0
        s = reference_eigenvalues(ref["M"], ref["C"], ref["K"])
        grows = s[s.real > 0]
        assert grows.size and np.abs(grows.imag).min() < 1e-6 * np.abs(grows).min()
    elif case == "one_node_twice":  # free to tilt about the node: K is singular
        assert abs(k_min) < 1e-9
    elif cross:
        # not certified: computed (the tiny k_yz one is in fact stable)
        s = reference_eigenvalues(ref["M"], ref["C"], ref["K"])
        assert s.real.max() < 0


def test_undamped_cross_damping_is_conservative():
    """Skew-symmetric damping alone acts like a gyroscopic force: with c = 0 and
    c_yz != 0 every mode stays on the imaginary axis (reference and ambopt), as
    the energy certificate (kept for cross damping alone) says: no mode grows."""
    supports = [(0, 1e7, 0.0, 0.0, 800.0), (12, 8e6, 0.0, 0.0, -300.0)]
    system = api_model(12, supports).assemble()
    assert system.energy_stable([], [])
    for rpm in (0.0, 9000.0):
        lam = system.modes(rpm, [], []).eigenvalues
        pencil = complex_pencil(real_reference(12, supports), rpm * RPM)
        s = reference_eigenvalues(*pencil)
        assert np.abs(s.real).max() <= 1e-10 * np.abs(s).max()
        assert np.abs(lam.real).max() <= 1e-10 * np.abs(lam).max()
        assert match_error(lam, s) < 1e-10
        assert match_error(lam.conj(), s) > 1e-3  # c_yz makes F and B differ at rest


def test_unstable_cross_coupled_rotor_is_reported_unstable():
    supports, _, _ = CASES["cross_coupled_unstable"]
    system = api_model(12, supports).assemble()
    assert not system.energy_stable([], [])
    assert not system.modes(3000.0, [], []).is_stable
    assert not system.modes(3000.0, [], [], n_modes=4).is_stable
    assert not system.eigenvalues(3000.0, [], []).is_stable
    with pytest.raises(UnstableSystemError, match="unstable"):
        system.unbalance_response([3000.0], Unbalance(6, 1e-4), [], [], nodes=[6])
    speeds = [0.0, 3000.0, 6000.0]
    campbell = system.campbell(speeds, [], [], n_modes=4)
    ranges = campbell.unstable_ranges()
    assert "1F" in ranges and not any(label.endswith("B") for label in ranges)
    ref = real_reference(12, supports)
    for i, rpm in enumerate(speeds):  # the followed branches are the reference's
        s = reference_eigenvalues(*complex_pencil(ref, rpm * RPM))
        row = campbell.eigenvalues[i]
        assert np.abs(nearest(s, row) - row).max() <= 1e-10 * np.abs(row).max()
    # a stable cross-coupled rotor (not certified) still gets its response
    stable, _, _ = CASES["cross_coupled_stable"]
    response = (
        api_model(12, stable)
        .assemble()
        .unbalance_response([3000.0], Unbalance(6, 1e-4), [], [], nodes=[6])
    )
    assert np.all(np.isfinite(response.U)) and response.amplitude[0, 0] > 0


def test_continuation_in_speed_with_cross_coupled_supports():
    """continue_modes (first-order prediction in speed and Newton correction) on a
    cross-coupled rotor lands on the reference's eigenvalues."""
    supports, _, _ = CASES["shared_node_negative_stiffness"]
    system = api_model(12, supports).assemble()
    start = system.modes(0.0, [], [], n_modes=6)
    moved = system.continue_modes(start, 9000.0, [], [])
    s = reference_eigenvalues(
        *complex_pencil(real_reference(12, supports), 9000.0 * RPM)
    )
    lam = moved.eigenvalues
    assert np.abs(nearest(s, lam) - lam).max() <= 1e-10 * np.abs(lam).max()
    assert moved.labels == start.labels


def test_unstable_cross_coupled_amb_rotor_has_no_margins():
    supports, amb, _ = CASES["amb_pd_unstable"]
    system = api_model(12, supports, amb).assemble()
    kp, kd = api_gains(amb)
    assert not system.modes(3000.0, kp, kd).is_stable
    with pytest.raises(UnstableSystemError):
        system.sensitivity_margins([3000.0], kp, kd)
    with pytest.raises(UnstableSystemError):
        system.axis_responses(3000.0, kp, kd, frequency_hz=[10.0, 100.0])
    with pytest.raises(UnstableSystemError):
        system.unbalance_response([3000.0], Unbalance(6, 1e-4), kp, kd)


# --- 4. frequency domain --------------------------------------------------------


def test_unbalance_response_of_a_passive_only_rotor():
    """The orbit p = U e^{j Omega t} against the real steady state: forward part
    (Y + j Z) / 2 equal to U, backward part (conj Y + j conj Z) / 2 zero."""
    supports = [(0, 1e7, 500.0, 1e5, 20.0), (12, 1e7, 500.0, 5e4, 0.0),
                (12, -1e6, 50.0, 0.0, 0.0)]  # fmt: skip
    system = api_model(12, supports).assemble()
    unbalances = [Unbalance(6, 1e-4, 30.0), Unbalance(3, 5e-5, -90.0)]
    nodes = [0, 3, 6, 12]
    speeds = np.array([1000.0, 3600.0, 12000.0])
    response = system.unbalance_response(speeds, unbalances, [], [], nodes=nodes)
    ref = real_reference(12, supports)
    for i, rpm in enumerate(speeds):
        Q = rm.unbalance_steady_state(
            ref["M"], ref["C"], ref["G"], ref["K"], rpm * RPM,
            [(u.node, u.amount, math.radians(u.phase_deg)) for u in unbalances],
            refine=2,
        )  # fmt: skip
        Y, Z = Q[[4 * n for n in nodes]], Q[[4 * n + 1 for n in nodes]]
        forward = (Y + 1j * Z) / 2
        backward = (Y.conj() + 1j * Z.conj()) / 2
        size = np.abs(forward).max()
        assert np.abs(backward).max() <= 1e-12 * size
        assert np.abs(response.U[i] - forward).max() <= 1e-10 * size


@pytest.mark.parametrize("closed", [True, False])
def test_bearing_receptance_forward_and_backward(closed):
    """H(s) at the AMB's node (complex coordinates) at s = +j w and -j w against the
    real dynamic stiffness solved at s = j w with a forward force (f_y, f_z) =
    (cos, sin) = Re((1, -j) e^{jwt}) and a backward one Re((1, j) e^{jwt})."""
    supports, amb, _ = CASES["amb_pd_and_supports"]
    system = api_model(12, supports, amb).assemble()
    g = system.gains(*api_gains(amb))
    ref = real_reference(12, supports, amb, closed=closed)
    dofs = [4 * amb[0], 4 * amb[0] + 1]
    for rpm in (0.0, 8000.0):
        omega = rpm * RPM
        C = ref["C"] + omega * ref["G"]
        for w in (300.0, 1500.0):
            Hr = rm.real_receptance(ref["M"], C, ref["K"], dofs, 1j * w, refine=2)
            Y, Z = Hr @ np.array([1.0, -1j])  # forward: f = e^{+jwt}
            forward = (Y + 1j * Z) / 2
            assert abs((Y.conj() + 1j * Z.conj()) / 2) <= 1e-12 * abs(forward)
            Y, Z = Hr @ np.array([1.0, 1j])  # backward: f = e^{-jwt}
            backward = (Y.conj() + 1j * Z.conj()) / 2
            assert abs((Y + 1j * Z) / 2) <= 1e-12 * abs(backward)
            got_f = ambopt._core.bearing_receptance(
                system._core, omega, g, 1j * w, closed
            )
            got_b = ambopt._core.bearing_receptance(
                system._core, omega, g, -1j * w, closed
            )
            assert abs(got_f[0, 0] - forward) <= 1e-10 * abs(forward)
            assert abs(got_b[0, 0] - backward) <= 1e-10 * abs(backward)
            if rpm > 0 or closed:  # cross-coupling makes F and B differ (also at rest)
                assert abs(forward - backward) > 1e-3 * abs(forward)


def test_axis_sensitivity_and_its_peak_with_cross_coupled_supports():
    """ISO sensitivity S = (I + G C)^-1 of the y and z axes from the real plant (the
    rotor with k_y and the cross-coupled supports) against ambopt's, and the peak of
    sensitivity_margins against a scan of the reference."""
    supports, amb, _ = CASES["amb_pd_and_supports"]
    system = api_model(12, supports, amb).assemble()
    kp, kd = api_gains(amb)
    plant = real_reference(12, supports, amb, closed=False)
    dofs = rm.axis_dofs([amb[0]])
    rpm = 8000.0
    C = plant["C"] + rpm * RPM * plant["G"]

    def reference_s(f_hz):
        s = 2j * math.pi * np.asarray(f_hz, dtype=float)
        G = rm.real_receptance(plant["M"], C, plant["K"], dofs, s, refine=1)
        return rm.loop_sensitivity(G, rm.pd_axis_gains([KAPPA], kp, kd, s))

    f = np.array([5.0, 50.0, 65.0, 200.0, 600.0, 3000.0])
    S = reference_s(f)
    got = system.axis_responses(rpm, kp, kd, frequency_hz=f).S[:, 0]
    assert np.abs(got - S[:, 0, 0]).max() <= 1e-10
    assert np.abs(got - S[:, 1, 1]).max() <= 1e-10
    margins = system.sensitivity_margins([rpm], kp, kd)[0]
    peak = margins.axes[0]
    assert {a.axis for a in margins.axes} == {"y", "z"}
    grid = np.geomspace(1.0, 1e4, 2000)
    s_grid = 2j * math.pi * grid
    G = rm.real_receptance(plant["M"], C, plant["K"], dofs, s_grid)
    scan = np.abs(
        rm.loop_sensitivity(G, rm.pd_axis_gains([KAPPA], kp, kd, s_grid))[:, 0, 0]
    )
    assert scan.max() <= peak.peak * (1 + 1e-9)
    assert abs(abs(reference_s([peak.frequency_hz])[0, 0, 0]) - peak.peak) <= 1e-9
    assert peak.peak >= scan.max() * (1 - 1e-4)


# --- 5. model files and bad input -----------------------------------------------


def file_model():
    supports = [(0, 1e7, 500.0, 2e5, 20.0), (12, 1e7, 500.0, 0.0, 0.0),
                (12, -2.5e6, 0.0, -5e4, 3.25), (9, 2e5, 100.0, 5e4, 0.0)]  # fmt: skip
    return api_model(12, supports, (9, 1.0, 2e-3))


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_model_file_round_trip(tmp_path, suffix):
    model = file_model()
    path = tmp_path / f"rotor{suffix}"
    model.save(path)
    if suffix == ".toml":
        assert path.read_text().count("[[passive_bearings]]") == 4
    loaded = ambopt.RotorModel.load(path)
    assert loaded == model
    assert loaded.passive_bearings == model.passive_bearings
    again = ambopt.RotorModel.from_dict(model.to_dict())
    assert again == model
    assert json.loads(json.dumps(model.to_dict())) == model.to_dict()
    a = model.assemble().eigenvalues(5000.0).eigenvalues
    b = loaded.assemble().eigenvalues(5000.0).eigenvalues
    assert np.array_equal(a, b)


def test_hand_written_toml_with_defaults(tmp_path):
    text = (
        'name = "on supports"\n\n[[sections]]\nlength = 1.0\nouter_radius = 0.03\n'
        "elements = 12\nyoungs_modulus = 2.1e11\ndensity = 7850.0\n\n"
        "[[disks]]\nnode = 6\nmass = 20.0\npolar_inertia = 0.4\n"
        "diametral_inertia = 0.2\n\n"
        "[[passive_bearings]]\nnode = 0\nstiffness = 1e7\ndamping = 500.0\n"
        "cross_stiffness = 2e5\n\n"
        '[[passive_bearings]]\nname = "seal"\nnode = 12\nstiffness = 1e7\n'
        "damping = 500\ncross_damping = 20\n"
    )
    path = tmp_path / "hand.toml"
    path.write_text(text)
    model = ambopt.load_model(path)
    assert [p.name for p in model.passive_bearings] == ["", "seal"]
    assert model.passive_bearings[0].cross_damping == 0.0
    assert model.passive_bearings[1].cross_stiffness == 0.0
    expected = api_model(12, [(0, 1e7, 500.0, 2e5, 0.0), (12, 1e7, 500.0, 0.0, 20.0)])
    a = model.assemble().eigenvalues(3000.0, [], []).eigenvalues
    b = expected.assemble().eigenvalues(3000.0, [], []).eigenvalues
    assert np.array_equal(a, b)


# Bug found by this file and fixed: to_dict kept numpy scalars (json.dumps failed).
def test_numpy_scalars_save_to_json(tmp_path):
    model = api_model(12, [(0, 1e7, 500.0, 0.0, 0.0)]).with_passive_bearings(
        [ambopt.PassiveBearing(np.int64(12), stiffness=np.float64(1e7))]
    )
    path = tmp_path / "numpy.json"
    model.save(path)
    assert ambopt.RotorModel.load(path) == model


BAD = [
    ({"damping": -1.0}, "damping", "-1.0"),
    ({"damping": math.nan}, "damping", "nan"),
    ({"stiffness": math.nan}, "stiffness", "nan"),
    ({"stiffness": -math.inf}, "stiffness", "-inf"),
    ({"cross_stiffness": math.inf}, "cross_stiffness", "inf"),
    ({"cross_damping": math.nan}, "cross_damping", "nan"),
    ({"stiffness": 2e14}, "stiffness", "200000000000000.0"),
    ({"damping": 1e15}, "damping", "1000000000000000.0"),
    ({"stiffness": "1e6"}, "stiffness", "1e6"),
    ({"cross_stiffness": True}, "cross_stiffness", "True"),
    ({"node": 13}, "node", "13"),
    ({"node": -1}, "node", "-1"),
    ({"node": 2.0}, "node", "2.0"),
]


@pytest.mark.parametrize(("change", "name", "value"), BAD)
def test_bad_support_is_a_one_line_model_error(change, name, value):
    fields = {"node": 0, "stiffness": 1e7, **change}
    where = f"passive_bearings[1].{name}"
    with pytest.raises(ModelError) as info:
        api_model(12, [(12, 1e7, 500.0, 0.0, 0.0)]).with_passive_bearings(
            [ambopt.PassiveBearing(**fields)]
        )
    message = str(info.value)
    assert "\n" not in message and where in message and value in message
    # the same from a model file's data
    data = file_model().to_dict()
    data["passive_bearings"][1] = fields
    with pytest.raises(ModelError) as info:
        ambopt.RotorModel.from_dict(json.loads(json.dumps(data)))
    message = str(info.value)
    assert "\n" not in message and where in message and value in message


@pytest.mark.parametrize(
    ("entry", "words"),
    [
        ({"node": 0, "k": 1e7}, ["passive_bearings[0]", "unknown", "k"]),
        ({"stiffness": 1e7}, ["passive_bearings[0]", "missing", "node"]),
        (3, ["passive_bearings[0]", "3"]),
    ],
)
def test_bad_support_table_in_model_file(tmp_path, entry, words):
    data = file_model().to_dict()
    data["passive_bearings"] = [entry]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError) as info:
        ambopt.RotorModel.load(path)
    message = str(info.value)
    assert "\n" not in message and all(w in message for w in words)


def test_core_checks_supports_too():
    core = api_model(12, [(0, 1e7, 500.0, 0.0, 0.0)]).assemble()._core
    for row, words in (
        ([0, 1e7, -1.0, 0, 0], ["damping", "-1"]),
        ([13, 1e7, 1.0, 0, 0], ["node", "13"]),
        ([0, np.nan, 1.0, 0, 0], ["stiffness", "nan"]),
        ([0, 1e7, 1.0, np.inf, 0], ["cross_stiffness", "inf"]),
        ([0.5, 1e7, 1.0, 0, 0], ["node", "0.5"]),
    ):
        with pytest.raises(ValueError, match=words[0]) as info:
            core.with_supports(np.array([row], dtype=float))
        assert all(w in str(info.value) for w in words)
    with pytest.raises(ValueError, match="shape"):
        core.with_supports(np.zeros((1, 4)))


def test_core_with_supports_equals_a_model_with_them():
    base = [(0, 1e7, 500.0, 0.0, 0.0), (12, 1e7, 500.0, 0.0, 0.0)]
    extra = [(12, 5e5, 10.0, 3e5, 5.0), (6, 0.0, 0.0, 1e5, 0.0)]
    core = api_model(12, base).assemble()._core
    added = core.with_supports(np.array(extra, dtype=float))
    assert not core.cross_coupled and added.cross_coupled
    assert core.energy_stable(np.zeros(0)) and not added.energy_stable(np.zeros(0))
    omega = 5000.0 * RPM
    got = ambopt._core.rotor_modes(added, omega, np.zeros(0), False, -1).values
    full = api_model(12, base + extra).assemble()
    assert (
        match_error(np.asarray(got), full.eigenvalues(5000.0, [], []).eigenvalues)
        < 1e-12
    )
    # the original is untouched
    bare = ambopt._core.rotor_modes(core, omega, np.zeros(0), False, -1).values
    ref = api_model(12, base).assemble().eigenvalues(5000.0, [], []).eigenvalues
    assert match_error(np.asarray(bare), ref) < 1e-12


# --- 6. mesh refinement ---------------------------------------------------------


def test_refined_model_keeps_supports_on_their_nodes():
    supports = [(0, 1e7, 500.0, 1e6, 10.0), (6, 1e7, 500.0, 0.0, 0.0),
                (3, 1e5, 5.0, 1e4, 0.0), (3, 2e5, 0.0, 0.0, -7.0)]  # fmt: skip
    coarse = api_model(6, supports)
    rpm, count = 6000.0, 8
    omega = rpm * RPM

    def lowest(model):
        lam = model.assemble().modes(rpm, [], [], n_modes=count).eigenvalues
        assert lam.size == count
        return lam

    targets = {}
    for factor in (2, 4, 8):
        moved = [(factor * n, k, c, kyz, cyz) for n, k, c, kyz, cyz in supports]
        targets[factor] = sparse_lowest_modes(
            sparse_real_reference(6 * factor, moved), omega, count
        )[0]
    for factor in (2, 4):
        fine = coarse.refined(factor)
        assert [p.node for p in fine.passive_bearings] == [
            factor * n for n, *_ in supports
        ]
        for a, b in zip(fine.passive_bearings, coarse.passive_bearings):
            assert replace(a, node=b.node) == b
        # exactly the reference rotor on the finer mesh, supports at moved nodes
        assert match_error(lowest(fine), targets[factor]) < 1e-10
    # convergence of the lowest modes toward the fine reference (48 elements)
    target = targets[8]
    errors = [
        np.max(
            np.abs(nearest(lowest(coarse.refined(f)), target) - target) / np.abs(target)
        )
        for f in (1, 2, 4)
    ]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-4


# --- 7. large models --------------------------------------------------------------


def sparse_real_reference(n_el, supports):
    """The real reference of api_model(n_el, supports) in sparse storage, from
    reference_models' element matrices (checked against real_rotor_matrices on a
    small mesh in the test)."""
    ke, me, ge = rm._rotor_element(LENGTH / n_el, E, RHO, RO, 0.0, True)
    r, c = (x.ravel() for x in np.meshgrid(np.arange(8), np.arange(8), indexing="ij"))
    rows = np.concatenate([r + 4 * e for e in range(n_el)])
    cols = np.concatenate([c + 4 * e for e in range(n_el)])
    n = 4 * (n_el + 1)
    out = {
        name: sp.coo_matrix(
            (np.tile(a.ravel(), n_el), (rows, cols)), shape=(n, n)
        ).tolil()
        for name, a in (("K", ke), ("M", me), ("G", ge))
    }
    out["C"] = sp.lil_matrix((n, n))
    i = 4 * (n_el // 2)
    for j, v in (
        (i, DISK["m"]),
        (i + 1, DISK["m"]),
        (i + 2, DISK["Id"]),
        (i + 3, DISK["Id"]),
    ):
        out["M"][j, j] += v
    out["G"][i + 2, i + 3] += DISK["Ip"]
    out["G"][i + 3, i + 2] -= DISK["Ip"]
    for node, k, c, kyz, cyz in supports:
        y, z = 4 * node, 4 * node + 1
        for name, direct, cross in (("K", k, kyz), ("C", c, cyz)):
            out[name][y, y] += direct
            out[name][z, z] += direct
            out[name][y, z] += cross
            out[name][z, y] -= cross
    return {name: a.tocsr() for name, a in out.items()}


def sparse_lowest_modes(ref, omega, count):
    """The ``count`` eigenvalues of smallest |lambda| of the forward-whirl reduction,
    by shift-invert Arnoldi (scipy) at 0 and mixed-precision Newton refinement
    (residuals in long double)."""
    n_nodes = ref["M"].shape[0] // 4
    V = sp.csr_matrix(projector(n_nodes))
    M, D, K = (
        (V.conj().T @ A @ V / 2).tocsc()
        for A in (ref["M"], ref["C"] + omega * ref["G"], ref["K"])
    )
    n = M.shape[0]
    lu = sla.splu(K)

    def apply(z):  # [[0, I], [-K, -D]]^-1 [[I, 0], [0, M]] z
        return np.concatenate([-lu.solve(M @ z[n:] + D @ z[:n]), z[:n]])

    op = sla.LinearOperator((2 * n, 2 * n), matvec=apply, dtype=complex)
    mu, X = sla.eigs(op, k=count + 4, which="LM", tol=1e-9)
    lam = 1.0 / mu
    keep = np.argsort(np.abs(lam))[:count]
    lam, X = lam[keep], X[:n, keep]
    LD = np.clongdouble
    parts = [A.tocoo() for A in (M, D, K)]

    def residual(l, x):
        xl, l, out = x.astype(LD), LD(l), np.zeros(n, dtype=LD)
        for A, f in zip(parts, (l * l, l, LD(1))):
            np.add.at(out, A.row, f * A.data.astype(LD) * xl[A.col])
        return out.astype(complex)

    refined = []
    for k in range(count):
        l, x = complex(lam[k]), X[:, k]
        c = x.conj() / np.vdot(x, x)
        for _ in range(4):
            P = sla.splu((l * l * M + l * D + K).tocsc())
            a = P.solve(residual(l, x))
            b = P.solve((2 * l * M + D) @ x)
            dl = (c @ x - 1 - c @ a) / (c @ b)
            x, l = x - a - b * dl, l + dl
        refined.append(l)
    return np.array(refined), (M, D, K)


def test_sparse_reference_is_the_dense_one():
    supports = [(0, 1e7, 500.0, 3e5, 10.0), (6, -1e5, 50.0, 0.0, 0.0)]
    sparse = sparse_real_reference(6, supports)
    dense = real_reference(6, supports)
    for name in ("M", "C", "G", "K"):
        assert (
            np.abs(sparse[name].toarray() - dense[name]).max()
            <= 1e-15 * np.abs(dense[name]).max()
        )


@pytest.mark.parametrize("k_yz", [3e5, 3e6])  # stable; forward whirl unstable
def test_large_model_lowest_modes_krylov(k_yz):
    n_el = 600
    supports = [
        (0, 1e7, 500.0, k_yz, 10.0),
        (n_el, 1e7, 500.0, 0.0, 0.0),
        (n_el, 5e6, 200.0, 1e5, 0.0),
        (n_el // 4, -1e5, 50.0, 0.0, 0.0),
    ]
    system = api_model(n_el, supports).assemble()
    assert system.n_dof > ambopt.modal.MAX_DENSE_DOF
    rpm = 6000.0
    modes = system.modes(rpm, [], [], n_modes=6)
    assert len(modes) == 6
    ref, (M, D, K) = sparse_lowest_modes(
        sparse_real_reference(n_el, supports), rpm * RPM, 6
    )
    assert match_error(modes.eigenvalues, ref) < 1e-9
    assert (modes.eigenvalues.real.max() < 0) == (ref.real.max() < 0) == (k_yz < 1e6)
    # the vectors solve the reference pencil
    for k in range(6):
        lam, u = modes.eigenvalues[k], modes.vectors[:, k]
        r = (lam**2 * M + lam * D + K) @ u
        size = abs(lam) ** 2 * abs(M).max() + abs(lam) * abs(D).max() + abs(K).max()
        assert np.linalg.norm(r) <= 1e-10 * size * np.linalg.norm(u)
        assert abs(u @ ((2 * lam * M + D) @ u) - 1) < 1e-8


def test_krylov_and_full_paths_agree_below_the_dense_limit():
    n_el = 60
    supports = [
        (0, 1e7, 500.0, 2e6, 10.0),
        (n_el, 1e7, 500.0, 0.0, 0.0),
        (n_el, 5e6, 200.0, 1e5, 0.0),
        (n_el // 4, -1e5, 50.0, 0.0, 0.0),
    ]
    system = api_model(n_el, supports).assemble()
    rpm = 6000.0
    few = system.modes(rpm, [], [], n_modes=6)
    full = system.modes(rpm, [], []).retained(6)
    assert few.labels == full.labels
    assert (
        np.abs(few.eigenvalues - full.eigenvalues).max()
        <= 1e-10 * np.abs(full.eigenvalues).max()
    )
    assert not few.is_stable
    ref, _ = sparse_lowest_modes(sparse_real_reference(n_el, supports), rpm * RPM, 6)
    assert match_error(few.eigenvalues, ref) < 1e-10


def test_a_rotor_on_passive_supports_alone():
    """From the review: with no magnetic bearing, the unbalance response defaulted
    to no node at all, and the AMB analyses crashed (ZeroDivisionError in the H2
    table) or said 'gain must be one of , ...'. Now the orbits are at the supports
    and each AMB analysis is one line saying why it does not apply."""
    model = ambopt.RotorModel(
        sections=[ambopt.ShaftSection(1.0, 0.03, 10, 2.1e11, 7800.0)],
        disks=[ambopt.Disk(5, 10.0, 0.1, 0.05)],
        passive_bearings=[
            ambopt.PassiveBearing(1, 1e7, 100.0),
            ambopt.PassiveBearing(9, 1e7, 100.0),
        ],
    )
    system = model.assemble()
    resp = system.unbalance_response([1000.0, 2000.0], ambopt.Unbalance(5, 1e-5))
    assert resp.nodes == [1, 9] and np.all(resp.amplitude > 0)
    from ambopt.objective import PerformanceIndex

    for call in (
        lambda: system.h2_table(3000.0),
        lambda: system.sensitivity_margins(3000.0),
        lambda: system.gain_scan("1B", "kp1"),
        lambda: PerformanceIndex(system, 3000.0),
    ):
        with pytest.raises(ValueError, match="no magnetic bearings") as info:
            call()
        assert "\n" not in str(info.value)


def test_default_bounds_count_the_passive_support_at_the_bearing():
    """Regression: the default low bound of kp was 1.001 x where the AMB alone
    cancels its k_y; with a passive support at the same node the static stiffness
    vanishes at a lower kp, so a stable start below the AMB's own zero was refused
    ("start gains must lie within the bounds")."""
    from ambopt.model import PassiveBearing
    from ambopt.optimize import optimize

    model = ambopt.load_model("flywheel")
    k_support = 1e5
    model = model.with_passive_bearings(
        [PassiveBearing(node=b.node, stiffness=k_support) for b in model.bearings]
    )
    system = model.assemble()
    b = model.bearings[0]
    amb_zero = -b.position_stiffness / b.kappa
    held_zero = -(b.position_stiffness + k_support) / b.kappa
    kp = 0.8 * amb_zero  # below the AMB's own zero, above the held one
    assert held_zero < kp < amb_zero
    assert system.modes(5000.0, [kp, kp], [1e-3, 1e-3]).is_stable
    result = optimize(system, 5000.0, [kp, kp], [1e-3, 1e-3], method="lbfgsb",
                      max_iter=3)  # fmt: skip
    low = np.array(result.settings["bounds"])[:2, 0]
    np.testing.assert_allclose(low, 1.001 * held_zero, rtol=1e-12)


def test_default_bounds_count_a_support_on_a_pedestal_in_series():
    """A passive support on a pedestal holds the node statically with k k_p /
    (k + k_p), not k (found by review)."""
    from ambopt.model import PassiveBearing, Pedestal
    from ambopt.optimize import _static_stiffness

    plain = PassiveBearing(node=4, stiffness=3e5)
    assert _static_stiffness(plain) == 3e5
    on = PassiveBearing(node=4, stiffness=3e5, pedestal=Pedestal(5.0, 1e5))
    assert _static_stiffness(on) == pytest.approx(3e5 * 1e5 / 4e5, rel=1e-15)


def test_default_kp_bound_never_excludes_the_start():
    """The low bound of kp is 1.001 x the node's zero of static stiffness, but at
    most the start (a start just above the zero keeps a bound: itself); a start
    below the zero (held by supports elsewhere) gets none from it."""
    from ambopt.optimize import _bounds

    model = ambopt.load_model("flywheel")
    system = model.assemble()
    b = model.bearings[0]
    kp_zero = -b.position_stiffness / b.kappa
    for kp, expected in (
        (2.0 * kp_zero, 1.001 * kp_zero),
        (1.0005 * kp_zero, 1.0005 * kp_zero),
        (0.9 * kp_zero, 0.25 * 0.9 * kp_zero),
    ):
        low = _bounds(system, np.array([kp, kp, 1e-3, 1e-3]), None)[:2, 0]
        np.testing.assert_allclose(low, expected, rtol=1e-12)


def test_the_core_and_python_share_the_coefficient_limit():
    """checks.MAX_COEFFICIENT is the limit the core applies to a support (its own
    check, reached here past the model layer's): accepted at it, refused above."""
    from ambopt import _core
    from ambopt.checks import MAX_COEFFICIENT

    model = ambopt.load_model("flywheel")
    elements, bodies, bearings, _ = model._core_arrays()
    for k, accepted in ((MAX_COEFFICIENT, True), (1.01 * MAX_COEFFICIENT, False)):
        supports = np.array([[4.0, k, 0.0, 0.0, 0.0]])
        if accepted:
            _core.Rotor(elements, bodies, bearings, supports=supports)
        else:
            with pytest.raises(ValueError, match=r"1e\+?14"):
                _core.Rotor(elements, bodies, bearings, supports=supports)
