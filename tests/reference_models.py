"""Independent reference models for cross-checking the rotor finite-element core.

Everything here is derived from textbook beam theory (Euler-Bernoulli, Rayleigh and
Timoshenko beams) and from first principles for the rotor finite elements
(Nelson & McVaugh 1976 style, Hermite cubic elements).  Only numpy and scipy are
used; nothing is imported from the package under test.

Units are SI throughout: lengths in m, Young's and shear moduli in Pa, densities in
kg/m^3, masses in kg, inertias in kg m^2, stiffnesses in N/m, damping in N s/m,
spin speeds and natural frequencies in rad/s.

Coordinate and sign conventions of the finite-element models
-------------------------------------------------------------
The shaft axis is ``x``; ``x, y, z`` form a right-handed triad and the spin vector is
``+Omega`` along ``+x``.  Each node carries the four real DOFs
``[y, z, theta_y, theta_z]`` where ``y = v`` and ``z = w`` are the lateral
translations and ``theta_y``, ``theta_z`` are *right-handed* small rotations of the
cross-section about the ``+y`` and ``+z`` axes.  Rotating the section normal
``e_x`` by ``theta = (0, theta_y, theta_z)`` gives
``n = e_x + theta x e_x = (1, theta_z, -theta_y)``, hence for a Euler-Bernoulli
beam (normal stays tangent to the centre line)::

    theta_z = +dv/dx,        theta_y = -dw/dx.

Gyroscopic matrix.  A spinning thin slice/disk has angular momentum
``H = Ip Omega n + Id (n x dn/dt) = Ip Omega (1, theta_z, -theta_y)
+ Id (0, dtheta_y/dt, dtheta_z/dt)`` to first order, so ``dH/dt = M_ext`` reads::

    Id theta_y'' + Omega Ip theta_z' = M_y
    Id theta_z'' - Omega Ip theta_y' = M_z

i.e. in ``M q'' + (C + Omega G) q' + K q = 0`` the disk block of ``G`` on
``[theta_y, theta_z]`` is ``[[0, +Ip], [-Ip, 0]]`` (skew-symmetric).  For the shaft
the same holds per unit length with ``Ip -> 2 rho I``, integrated over the element
with the Hermite interpolation of ``theta_y`` and ``theta_z``.

Forward whirl is a rotation of the shaft centre from ``+y`` towards ``+z`` (same
sense as the spin).  For an eigenvalue ``s = +j omega`` (``omega > 0``) a forward
circular orbit has ``z = -j y`` (``y = cos(omega t)``, ``z = sin(omega t)``) and
``theta_y = +j theta_z``; a backward orbit has ``z = +j y``.  With the signs above
the forward branch stiffens with spin (see :func:`whirl_direction`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.linalg
from scipy.optimize import brentq

__all__ = [
    "eb_free_free",
    "gyroscopic_eigenpairs",
    "planar_matrices",
    "quadratic_eigenpairs",
    "quadratic_eigenvalues",
    "rayleigh_free_free",
    "rayleigh_pinned_whirl",
    "real_rotor_matrices",
    "section_properties",
    "timoshenko_pinned",
    "whirl_direction",
]


# ---------------------------------------------------------------------------
# Section properties
# ---------------------------------------------------------------------------
def section_properties(ro: float, ri: float) -> tuple[float, float]:
    """Area and diametral second moment of area of a hollow circular section.

    Parameters
    ----------
    ro : float
        Outer radius [m].
    ri : float
        Inner radius [m], ``0 <= ri < ro``.

    Returns
    -------
    A : float
        Cross-section area ``pi (ro^2 - ri^2)`` [m^2].
    I : float
        Diametral second moment of area ``pi (ro^4 - ri^4) / 4`` [m^4].  The polar
        moment is ``2 I``.
    """
    if not 0.0 <= ri < ro:
        raise ValueError("need 0 <= ri < ro")
    A = np.pi * (ro**2 - ri**2)
    Ib = np.pi * (ro**4 - ri**4) / 4.0
    return float(A), float(Ib)


# ---------------------------------------------------------------------------
# Root finding helper
# ---------------------------------------------------------------------------
def _scan_roots(
    f: Callable[[np.ndarray], np.ndarray],
    lo: float,
    hi: float,
    n: int,
    n_grid: int,
    max_extend: int = 40,
) -> np.ndarray:
    """First ``n`` sign-change roots of a vectorised function on ``(lo, ...)``.

    The interval ``[lo, hi]`` is scanned on a uniform grid of ``n_grid`` points;
    every sign change is refined with :func:`scipy.optimize.brentq`.  When fewer
    than ``n`` roots are found the scan is continued on ``[hi, 2 hi - lo]`` etc.
    """
    roots: list[float] = []
    a = lo
    b = hi
    for _ in range(max_extend):
        x = np.linspace(a, b, n_grid)
        fx = np.asarray(f(x), dtype=float)
        if not np.all(np.isfinite(fx)):
            raise FloatingPointError("non-finite value while scanning for roots")
        idx = np.nonzero(np.sign(fx[:-1]) * np.sign(fx[1:]) < 0)[0]
        for i in idx:

            def fs(t: float) -> float:
                return float(f(np.array([t]))[0])

            roots.append(brentq(fs, x[i], x[i + 1], xtol=1e-15, rtol=1e-14))
            if len(roots) == n:
                return np.array(roots)
        width = b - a
        a, b = b, b + width
    raise RuntimeError(f"found only {len(roots)} of {n} roots")


# ---------------------------------------------------------------------------
# Closed-form / transcendental beam solutions
# ---------------------------------------------------------------------------
def eb_free_free(
    E: float, rho: float, ro: float, ri: float, L: float, n: int
) -> np.ndarray:
    """Natural frequencies of a free-free uniform Euler-Bernoulli beam.

    The roots ``beta L`` of ``cos(beta L) cosh(beta L) = 1`` are found numerically
    (as roots of the well-conditioned ``cos(x) - 1/cosh(x)``), then
    ``omega = (beta L)^2 / L^2 sqrt(E I / (rho A))``.

    Parameters
    ----------
    E : float
        Young's modulus [Pa].
    rho : float
        Density [kg/m^3].
    ro, ri : float
        Outer and inner radius [m].
    L : float
        Beam length [m].
    n : int
        Number of nonzero (elastic) modes.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` natural frequencies [rad/s], ascending.
    """
    A, Ib = section_properties(ro, ri)
    bl = _eb_free_free_roots(n)
    return bl**2 / L**2 * np.sqrt(E * Ib / (rho * A))


def _eb_free_free_roots(n: int) -> np.ndarray:
    """Roots ``x = beta L`` of ``cos(x) cosh(x) = 1``, ``x > 0``, ascending."""

    def f(x: float) -> float:
        # cos(x) - sech(x); sech computed without overflow.
        return float(np.cos(x) - 2.0 * np.exp(-x) / (1.0 + np.exp(-2.0 * x)))

    out = np.empty(n)
    for m in range(1, n + 1):
        c = (m + 0.5) * np.pi
        out[m - 1] = brentq(f, c - 0.5, c + 0.5, xtol=1e-15, rtol=1e-15)
    return out


def _rayleigh_exponents(
    omega: np.ndarray, E: float, rho: float, A: float, Ib: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exponents of the Rayleigh-beam equation at rest.

    ``W'''' + a W'' - b W = 0`` with ``a = rho omega^2 / E`` and
    ``b = rho A omega^2 / (E I)``; ``W = exp(lambda x)`` gives
    ``lambda^2 = alpha^2`` or ``lambda^2 = -beta^2`` with
    ``alpha^2 = (sqrt(a^2 + 4 b) - a) / 2`` and ``beta^2 = (sqrt(a^2 + 4 b) + a) / 2``.
    Note ``beta^2 - a = alpha^2`` and ``alpha^2 + a = beta^2``.
    """
    a = rho * omega**2 / E
    b = rho * A * omega**2 / (E * Ib)
    s = np.sqrt(a * a + 4.0 * b)
    beta2 = 0.5 * (s + a)
    alpha2 = 2.0 * b / (s + a)  # = (s - a)/2 without cancellation
    return np.sqrt(alpha2), np.sqrt(beta2), a


def rayleigh_free_free(
    E: float, rho: float, ro: float, ri: float, L: float, n: int
) -> np.ndarray:
    """Natural frequencies of a free-free uniform Rayleigh beam at rest.

    Solves exactly ``W'''' + (rho I w^2 / EI) W'' - (rho A w^2 / EI) W = 0`` with
    free ends ``W'' = 0`` and ``EI W''' + rho I w^2 W' = 0`` at ``x = 0, L``.  The
    general solution is written with the bounded basis
    ``exp(-alpha x), exp(-alpha (L - x)), cos(beta x), sin(beta x)`` (see
    :func:`_rayleigh_exponents`); the moment rows are divided by ``beta^2`` and the
    shear rows by ``alpha beta^2`` so all entries are O(1).  The 4x4 determinant is
    scanned on a fine grid for sign changes and the roots are refined by brentq.

    Parameters
    ----------
    E : float
        Young's modulus [Pa].
    rho : float
        Density [kg/m^3].
    ro, ri : float
        Outer and inner radius [m].
    L : float
        Beam length [m].
    n : int
        Number of nonzero (elastic) modes.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` natural frequencies [rad/s], ascending.
    """
    A, Ib = section_properties(ro, ri)

    def det(omega: np.ndarray) -> np.ndarray:
        al, be, _ = _rayleigh_exponents(omega, E, rho, A, Ib)
        r = al / be
        eL = np.exp(-al * L)
        cL, sL = np.cos(be * L), np.sin(be * L)
        one = np.ones_like(omega)
        zero = np.zeros_like(omega)
        rows = [
            # x = 0: scaled W''
            [r**2, r**2 * eL, -one, zero],
            # x = 0: scaled W''' + a W'
            [-one, eL, zero, -r],
            # x = L: scaled W''
            [r**2 * eL, r**2, -cL, -sL],
            # x = L: scaled W''' + a W'
            [-eL, one, r * sL, -r * cL],
        ]
        mat = np.moveaxis(np.array(rows), -1, 0)
        return np.linalg.det(mat)

    w_eb = eb_free_free(E, rho, ro, ri, L, n)
    # Rotary inertia only lowers the eigenvalues (min-max), so all n roots lie
    # below the n-th EB frequency; scan a little beyond and extend if needed.
    return _scan_roots(det, 0.05 * w_eb[0], 1.001 * w_eb[-1], n, 2000 * (n + 1))


def rayleigh_pinned_whirl(
    E: float, rho: float, ro: float, ri: float, L: float, spin: float, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Whirl frequencies of a spinning pinned-pinned uniform Rayleigh shaft.

    With ``r = v + j w`` (``v``, ``w`` the ``y``, ``z`` deflections), diametral
    inertia ``rho I`` and polar inertia ``rho Ip = 2 rho I`` per unit length, and
    spin ``Omega`` about ``+x``, the equations of motion combine into::

        rho A r_tt - rho I r_xxtt + j rho Ip Omega r_xxt + E I r_xxxx = 0.

    Inserting ``r = sin(k x) exp(j omega t)`` with ``k = m pi / L`` (pinned ends,
    ``r = r_xx = 0``) gives the characteristic equation::

        (rho A + rho I k^2) omega^2 - rho Ip k^2 Omega omega - E I k^4 = 0,

    whose positive root is the forward whirl (orbit ``y -> z``) and whose negative
    root is the backward whirl::

        omega_f,b = [ +/- rho Ip k^2 Omega
                      + sqrt((rho Ip k^2 Omega)^2 + 4 (rho A + rho I k^2) E I k^4) ]
                    / (2 (rho A + rho I k^2)).

    Parameters
    ----------
    E : float
        Young's modulus [Pa].
    rho : float
        Density [kg/m^3].
    ro, ri : float
        Outer and inner radius [m].
    L : float
        Shaft length between the pins [m].
    spin : float
        Spin speed ``Omega`` [rad/s].
    n : int
        Number of modes ``m = 1..n``.

    Returns
    -------
    backward : numpy.ndarray
        ``(n,)`` backward whirl frequencies [rad/s] (positive numbers, decreasing
        with ``spin``).
    forward : numpy.ndarray
        ``(n,)`` forward whirl frequencies [rad/s] (increasing with ``spin``).
    """
    A, Ib = section_properties(ro, ri)
    k = np.arange(1, n + 1) * np.pi / L
    mass = rho * A + rho * Ib * k**2
    g = 2.0 * rho * Ib * k**2 * spin
    root = np.sqrt(g * g + 4.0 * mass * E * Ib * k**4)
    forward = (root + g) / (2.0 * mass)
    # (root - g) written without cancellation for large spin
    backward = 2.0 * E * Ib * k**4 / (root + g)
    return backward, forward


def timoshenko_pinned(
    E: float,
    G: float,
    rho: float,
    ro: float,
    ri: float,
    L: float,
    shear_coef: float,
    n: int,
) -> np.ndarray:
    """Bending-branch natural frequencies of a simply supported Timoshenko beam.

    With ``kappa`` the shear coefficient, the equations
    ``rho A w_tt = kappa G A (w_x - psi)_x`` and
    ``rho I psi_tt = E I psi_xx + kappa G A (w_x - psi)`` with
    ``w = W sin(k x)``, ``psi = Psi cos(k x)``, ``k = m pi / L`` give::

        rho^2 A I omega^4
        - (kappa G A rho I k^2 + rho A E I k^2 + rho A kappa G A) omega^2
        + kappa G A E I k^4 = 0.

    The smaller root in ``omega^2`` is the bending branch; it tends to the Rayleigh
    value ``E I k^4 / (rho A + rho I k^2)`` when ``G -> inf``.

    Parameters
    ----------
    E : float
        Young's modulus [Pa].
    G : float
        Shear modulus [Pa].
    rho : float
        Density [kg/m^3].
    ro, ri : float
        Outer and inner radius [m].
    L : float
        Beam length [m].
    shear_coef : float
        Shear coefficient ``kappa`` [-].
    n : int
        Number of modes ``m = 1..n``.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` natural frequencies [rad/s], ascending in ``m``.
    """
    A, Ib = section_properties(ro, ri)
    k = np.arange(1, n + 1) * np.pi / L
    kga = shear_coef * G * A
    qa = rho * rho * A * Ib
    qb = kga * rho * Ib * k**2 + rho * A * E * Ib * k**2 + rho * A * kga
    qc = kga * E * Ib * k**4
    disc = np.sqrt(qb * qb - 4.0 * qa * qc)
    w2 = 2.0 * qc / (qb + disc)  # smaller root, cancellation-free
    return np.sqrt(w2)


# ---------------------------------------------------------------------------
# Finite elements
# ---------------------------------------------------------------------------
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)
_GAUSS_XI = 0.5 * (_GAUSS_X + 1.0)  # on [0, 1]
_GAUSS_WI = 0.5 * _GAUSS_W


def _hermite(xi: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hermite cubic shape functions for DOFs ``[v1, v1', v2, v2']``.

    Returns values, first and second ``x``-derivatives at ``x = xi h``.
    """
    n = np.array(
        [
            1.0 - 3.0 * xi**2 + 2.0 * xi**3,
            h * (xi - 2.0 * xi**2 + xi**3),
            3.0 * xi**2 - 2.0 * xi**3,
            h * (-(xi**2) + xi**3),
        ]
    )
    dn = (
        np.array(
            [
                -6.0 * xi + 6.0 * xi**2,
                h * (1.0 - 4.0 * xi + 3.0 * xi**2),
                6.0 * xi - 6.0 * xi**2,
                h * (-2.0 * xi + 3.0 * xi**2),
            ]
        )
        / h
    )
    ddn = (
        np.array(
            [
                -6.0 + 12.0 * xi,
                h * (-4.0 + 6.0 * xi),
                6.0 - 12.0 * xi,
                h * (-2.0 + 6.0 * xi),
            ]
        )
        / h**2
    )
    return n, dn, ddn


def _planar_element(
    h: float, E: float, rho: float, ro: float, ri: float, rotary: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Element stiffness and mass for one plane, DOFs ``[v1, v1', v2, v2']``.

    ``K = E I int N''^T N'' dx``, ``M = rho A int N^T N dx
    + rho I int N'^T N' dx`` (the last term only when ``rotary``), integrated
    exactly with 6-point Gauss-Legendre quadrature.
    """
    A, Ib = section_properties(ro, ri)
    k = np.zeros((4, 4))
    m = np.zeros((4, 4))
    for xi, wq in zip(_GAUSS_XI, _GAUSS_WI, strict=True):
        n, dn, ddn = _hermite(xi, h)
        k += wq * h * E * Ib * np.outer(ddn, ddn)
        m += wq * h * rho * A * np.outer(n, n)
        if rotary:
            m += wq * h * rho * Ib * np.outer(dn, dn)
    return k, m


def _rotor_element(
    h: float, E: float, rho: float, ro: float, ri: float, rotary: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-plane 8x8 element matrices ``K, M, G``.

    Element DOFs ``[y1, z1, ty1, tz1, y2, z2, ty2, tz2]``.  Interpolation (rows of
    length 8 acting on the element DOF vector):

    * ``v = Nv q`` with ``N1, N2, N3, N4`` on ``y1, tz1, y2, tz2``
      (because ``tz = v'``);
    * ``w = Nw q`` with ``N1, -N2, N3, -N4`` on ``z1, ty1, z2, ty2``
      (because ``ty = -w'``);
    * ``theta_y = -Nw' q``, ``theta_z = Nv' q``.

    ``K = EI int (Nv''^T Nv'' + Nw''^T Nw'')``,
    ``M = rho A int (Nv^T Nv + Nw^T Nw) + rho I int (Ty^T Ty + Tz^T Tz)`` and
    ``G = 2 rho I int (Ty^T Tz - Tz^T Ty)`` (the slice version of the disk
    gyroscopic block ``[[0, Ip], [-Ip, 0]]`` on ``[theta_y, theta_z]``).
    """
    A, Ib = section_properties(ro, ri)
    iv = [0, 3, 4, 7]
    iw = [1, 2, 5, 6]
    sw = np.array([1.0, -1.0, 1.0, -1.0])
    k = np.zeros((8, 8))
    m = np.zeros((8, 8))
    g = np.zeros((8, 8))
    for xi, wq in zip(_GAUSS_XI, _GAUSS_WI, strict=True):
        n, dn, ddn = _hermite(xi, h)
        nv = np.zeros(8)
        nw = np.zeros(8)
        dnv = np.zeros(8)
        dnw = np.zeros(8)
        ddnv = np.zeros(8)
        ddnw = np.zeros(8)
        nv[iv] = n
        dnv[iv] = dn
        ddnv[iv] = ddn
        nw[iw] = sw * n
        dnw[iw] = sw * dn
        ddnw[iw] = sw * ddn
        ty = -dnw
        tz = dnv
        dx = wq * h
        k += dx * E * Ib * (np.outer(ddnv, ddnv) + np.outer(ddnw, ddnw))
        m += dx * rho * A * (np.outer(nv, nv) + np.outer(nw, nw))
        if rotary:
            m += dx * rho * Ib * (np.outer(ty, ty) + np.outer(tz, tz))
            g += dx * 2.0 * rho * Ib * (np.outer(ty, tz) - np.outer(tz, ty))
    return k, m, g


def _check_beam(beam: str) -> bool:
    if beam not in ("rayleigh", "euler"):
        raise ValueError("beam must be 'rayleigh' or 'euler'")
    return beam == "rayleigh"


def real_rotor_matrices(
    elements: Sequence[dict[str, Any]],
    disks: Sequence[dict[str, Any]],
    bearings: Sequence[dict[str, Any]],
    n_nodes: int,
    beam: str = "rayleigh",
) -> dict[str, np.ndarray]:
    """Real-coordinate two-plane finite-element rotor model.

    Four DOFs per node, ordered ``[y, z, theta_y, theta_z]`` node after node
    (global index ``4 * node + {0, 1, 2, 3}``).  ``theta_y`` and ``theta_z`` are
    right-handed rotations about ``+y`` and ``+z``, so ``theta_z = dy/dx`` and
    ``theta_y = -dz/dx``.  The equation of motion is::

        M q'' + (C + Omega G) q' + K q = 0

    with spin ``+Omega`` about ``+x``.  Forward whirl (``y -> z``) frequencies rise
    with ``Omega``; for ``s = +j omega`` a forward orbit has ``z = -j y``.

    Parameters
    ----------
    elements : sequence of dict
        Shaft elements between consecutive nodes (element ``e`` joins nodes ``e``
        and ``e + 1``), each with keys ``"length"`` [m], ``"ro"``, ``"ri"`` [m],
        ``"E"`` [Pa], ``"rho"`` [kg/m^3].  Hermite cubic Euler-Bernoulli elements
        with consistent translational mass.
    disks : sequence of dict
        Rigid disks with keys ``"node"``, ``"m"`` [kg], ``"Ip"`` (polar) and
        ``"Id"`` (diametral) [kg m^2].
    bearings : sequence of dict
        Isotropic springs/dashpots on the ``y`` and ``z`` translations of
        ``"node"``, keys ``"k"`` [N/m] and ``"c"`` [N s/m].
    n_nodes : int
        Number of nodes; must equal ``len(elements) + 1``.
    beam : {"rayleigh", "euler"}
        ``"rayleigh"`` includes the distributed rotary inertia ``rho I`` and the
        distributed gyroscopic effect (polar inertia ``2 rho I`` per length) of
        the shaft; ``"euler"`` omits both (disks keep their ``Id`` and ``Ip``).

    Returns
    -------
    dict
        Real ``(4 n_nodes, 4 n_nodes)`` arrays ``"M"`` (symmetric, kg / kg m^2),
        ``"C"`` (bearing damping), ``"G"`` (gyroscopic, skew-symmetric, to be
        multiplied by ``Omega``) and ``"K"`` (symmetric).
    """
    rotary = _check_beam(beam)
    if n_nodes != len(elements) + 1:
        raise ValueError("n_nodes must equal len(elements) + 1")
    ndof = 4 * n_nodes
    M = np.zeros((ndof, ndof))
    C = np.zeros((ndof, ndof))
    G = np.zeros((ndof, ndof))
    K = np.zeros((ndof, ndof))
    for e, el in enumerate(elements):
        ke, me, ge = _rotor_element(
            el["length"], el["E"], el["rho"], el["ro"], el["ri"], rotary
        )
        s = slice(4 * e, 4 * e + 8)
        K[s, s] += ke
        M[s, s] += me
        G[s, s] += ge
    for d in disks:
        i = 4 * int(d["node"])
        M[i, i] += d["m"]
        M[i + 1, i + 1] += d["m"]
        M[i + 2, i + 2] += d["Id"]
        M[i + 3, i + 3] += d["Id"]
        G[i + 2, i + 3] += d["Ip"]
        G[i + 3, i + 2] -= d["Ip"]
    for b in bearings:
        i = 4 * int(b["node"])
        for j in (i, i + 1):
            K[j, j] += b["k"]
            C[j, j] += b["c"]
    return {"M": M, "C": C, "G": G, "K": K}


def planar_matrices(
    elements: Sequence[dict[str, Any]],
    disks: Sequence[dict[str, Any]],
    bearings: Sequence[dict[str, Any]],
    n_nodes: int,
    beam: str = "rayleigh",
) -> dict[str, np.ndarray]:
    """One-plane finite-element model, DOFs ``[v, dv/dx]`` per node.

    Same elements as :func:`real_rotor_matrices` restricted to the ``x-y`` plane
    (``v = y``, ``dv/dx = theta_z``); no gyroscopic coupling.

    Parameters
    ----------
    elements, disks, bearings, n_nodes, beam
        As in :func:`real_rotor_matrices`; disks contribute ``"m"`` and ``"Id"``
        only, bearings ``"k"`` and ``"c"`` on ``v``.

    Returns
    -------
    dict
        Real ``(2 n_nodes, 2 n_nodes)`` arrays ``"M"``, ``"C"`` and ``"K"``.
    """
    rotary = _check_beam(beam)
    if n_nodes != len(elements) + 1:
        raise ValueError("n_nodes must equal len(elements) + 1")
    ndof = 2 * n_nodes
    M = np.zeros((ndof, ndof))
    C = np.zeros((ndof, ndof))
    K = np.zeros((ndof, ndof))
    for e, el in enumerate(elements):
        ke, me = _planar_element(
            el["length"], el["E"], el["rho"], el["ro"], el["ri"], rotary
        )
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += ke
        M[s, s] += me
    for d in disks:
        i = 2 * int(d["node"])
        M[i, i] += d["m"]
        M[i + 1, i + 1] += d["Id"]
    for b in bearings:
        i = 2 * int(b["node"])
        K[i, i] += b["k"]
        C[i, i] += b["c"]
    return {"M": M, "C": C, "K": K}


# ---------------------------------------------------------------------------
# Eigenvalue helpers
# ---------------------------------------------------------------------------
def quadratic_eigenpairs(
    M: np.ndarray, C: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eigenpairs of ``(s^2 M + s C + K) x = 0`` (matrices may be complex).

    The problem is first balanced, which leaves the eigenvalues unchanged: a
    two-sided diagonal DOF scaling ``D`` (``D_ii = |M_ii|^(-1/2)`` where
    ``M_ii != 0``) makes translations and rotations commensurate, and the
    eigenvalue is scaled as ``s = gamma mu`` with ``gamma = sqrt(|K| / |M|)``
    (Fan, Lin & Van Dooren 2004).  The scaled problem is solved in the
    first-order form ``mu B u = A u`` with ``u = [y, mu y]``,
    ``A = [[0, I], [-K', -C']]`` and ``B = [[I, 0], [0, M']]`` by
    :func:`scipy.linalg.eig` (QZ), and ``x = D y``.

    Parameters
    ----------
    M, C, K : numpy.ndarray
        ``(n, n)`` mass, damping(+gyroscopic) and stiffness matrices.

    Returns
    -------
    s : numpy.ndarray
        ``(2 n,)`` complex eigenvalues [rad/s] (infinite ones if ``M`` is
        singular).
    X : numpy.ndarray
        ``(n, 2 n)`` displacement parts of the eigenvectors (columns, not
        normalised).
    """
    M = np.asarray(M)
    C = np.asarray(C)
    K = np.asarray(K)
    n = M.shape[0]
    dtype = np.result_type(M, C, K, float)
    dm = np.abs(np.diag(M)).astype(float)
    d = np.ones(n)
    d[dm > 0] = 1.0 / np.sqrt(dm[dm > 0])
    Ms = d[:, None] * M * d[None, :]
    Cs = d[:, None] * C * d[None, :]
    Ks = d[:, None] * K * d[None, :]
    nm, nc, nk = (float(np.linalg.norm(a)) for a in (Ms, Cs, Ks))
    gamma = np.sqrt(nk / nm) if nk > 0 and nm > 0 else 1.0
    delta = 2.0 / (nk + nc * gamma + nm * gamma**2)
    Ms = (delta * gamma**2) * Ms
    Cs = (delta * gamma) * Cs
    Ks = delta * Ks
    eye = np.eye(n, dtype=dtype)
    zero = np.zeros((n, n), dtype=dtype)
    A = np.block([[zero, eye], [-Ks, -Cs]])
    B = np.block([[eye, zero], [zero, Ms]])
    mu, u = scipy.linalg.eig(A, B)
    return gamma * mu, d[:, None] * u[:n, :]


def quadratic_eigenvalues(M: np.ndarray, C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """All ``2 n`` roots of ``det(s^2 M + s C + K) = 0``.

    Parameters
    ----------
    M, C, K : numpy.ndarray
        ``(n, n)`` real or complex matrices.

    Returns
    -------
    numpy.ndarray
        ``(2 n,)`` complex eigenvalues [rad/s].
    """
    return quadratic_eigenpairs(M, C, K)[0]


def gyroscopic_eigenpairs(
    M: np.ndarray,
    G: np.ndarray,
    K: np.ndarray,
    spin: float,
    n_pairs: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Whirl frequencies of an undamped gyroscopic system with ``K`` positive definite.

    For ``M q'' + spin G q' + K q = 0`` (``M``, ``K`` symmetric positive definite,
    ``G`` skew-symmetric) and ``z = [q, q']``::

        P z' = S z,   P = [[K, 0], [0, M]],   S = [[0, K], [-K, -spin G]],

    where ``P`` is symmetric positive definite and ``S`` is skew-symmetric.  With
    the Cholesky factor ``P = R^T R`` and ``y = R z`` this becomes
    ``y' = A y`` with the real skew-symmetric ``A = R^-T S R^-1``, so the
    eigenvalues ``s = j omega`` are exactly imaginary and follow from the
    Hermitian eigenproblem ``(j A) y = -omega y`` (:func:`scipy.linalg.eigh`).

    Parameters
    ----------
    M, G, K : numpy.ndarray
        ``(n, n)`` real mass, gyroscopic and stiffness matrices.
    spin : float
        Spin speed [rad/s].
    n_pairs : int, optional
        If given, only the ``n_pairs`` positive and ``n_pairs`` negative roots
        of smallest magnitude are computed (the spectrum is symmetric).

    Returns
    -------
    omega : numpy.ndarray
        ``(2 n,)`` (or ``(2 n_pairs,)``) signed frequencies [rad/s], ascending;
        ``s = j omega`` and the roots come in pairs ``+/- omega``.
    X : numpy.ndarray
        Complex displacement eigenvectors (columns), one per entry of ``omega``.
    """
    M = np.asarray(M, dtype=float)
    G = np.asarray(G, dtype=float)
    K = np.asarray(K, dtype=float)
    n = M.shape[0]
    zero = np.zeros((n, n))
    P = np.block([[K, zero], [zero, M]])
    S = np.block([[zero, K], [-K, -spin * G]])
    R = scipy.linalg.cholesky(P, lower=False)
    T = scipy.linalg.solve_triangular(R, S.T, trans="T", lower=False).T  # S R^-1
    A = scipy.linalg.solve_triangular(R, T, trans="T", lower=False)  # R^-T S R^-1
    A = 0.5 * (A - A.T)
    if n_pairs is None:
        lam, Y = scipy.linalg.eigh(1j * A)
    else:
        k = min(int(n_pairs), n)
        lam, Y = scipy.linalg.eigh(1j * A, subset_by_index=[n - k, n + k - 1])
    Z = scipy.linalg.solve_triangular(R, Y, lower=False)
    omega = -lam
    order = np.argsort(omega)
    return omega[order], Z[:n, order]


def whirl_direction(s: complex, x: np.ndarray, length_scale: float = 1.0) -> float:
    """Whirl sense of a mode of the real 4-DOF-per-node model.

    Parameters
    ----------
    s : complex
        Eigenvalue [rad/s]; the physical motion is ``Re(x exp(s t))``.
    x : numpy.ndarray
        ``(4 n_nodes,)`` eigenvector in ``[y, z, theta_y, theta_z]`` ordering.
    length_scale : float
        Length [m] used to weigh the tilts against the translations.

    Returns
    -------
    float
        ``+1`` for a purely forward circular orbit (``y -> z``, same sense as the
        spin), ``-1`` for a purely backward one, values in between for elliptic
        orbits.  Translations ``(y, z)`` and tilts ``(theta_z, -theta_y)`` (which
        whirl like ``(y, z)``) are both used.
    """
    x = np.asarray(x)
    a = np.concatenate([x[0::4], length_scale * x[3::4]])
    b = np.concatenate([x[1::4], -length_scale * x[2::4]])
    norm = float(np.sum(np.abs(a) ** 2 + np.abs(b) ** 2))
    if norm == 0.0:
        raise ValueError("zero eigenvector")
    val = -2.0 * float(np.sum(np.imag(np.conj(a) * b))) / norm
    return float(np.sign(np.imag(s))) * val


def refine_eigenvalues(
    M: np.ndarray,
    C: np.ndarray,
    K: np.ndarray,
    s: np.ndarray,
    X: np.ndarray,
    iterations: int = 5,
) -> np.ndarray:
    """Newton-refined eigenvalues of ``(s^2 M + s C + K) x = 0``.

    Each pair is corrected by Newton's method on ``[P(s) x; c^H x - 1]`` with the
    fixed vector ``c = x0 / |x0|^2`` (a linear normalization, valid for any pencil,
    symmetric or not) and the residual ``P(s) x`` evaluated in extended precision
    (``numpy.clongdouble``), so that eigenvalues that are ill-conditioned in double
    precision (the rigid-body modes of a rotor on soft bearings, where ``K`` has
    entries ~1e5 times larger than the bearing stiffness) become accurate to
    ~1e-12 relative.  Dense solves; meant for tests.
    """
    ML, CL, KL = (np.asarray(A, dtype=np.clongdouble) for A in (M, C, K))
    n = M.shape[0]
    out = np.array(s, dtype=complex)
    for k in range(len(out)):
        lam = complex(out[k])
        x = np.asarray(X[:, k], dtype=complex)
        c = x.conj() / np.vdot(x, x)
        for _ in range(iterations):
            lamL = np.clongdouble(lam)
            r = (lamL * lamL * ML + lamL * CL + KL) @ x.astype(np.clongdouble)
            J = np.zeros((n + 1, n + 1), dtype=complex)
            J[:n, :n] = lam * lam * M + lam * C + K
            J[:n, n] = (2 * lam * M + C) @ x
            J[n, :n] = c
            rhs = np.concatenate([r.astype(complex), [c @ x - 1]])
            d = np.linalg.solve(J, -rhs)
            x = x + d[:n]
            lam = lam + d[n]
            if abs(d[n]) <= 1e-15 * abs(lam):
                break
        out[k] = lam
    return out


def condition(M, D, K, lam, u):
    """Absolute condition number of the eigenvalue lambda with eigenvector u
    (Tisseur 2000, with the left eigenvector conj(u): M, D, K are complex
    symmetric): (|lambda|^2 ||M|| + |lambda| ||D|| + ||K||) |u|^2 / |u^T P' u|."""
    sizes = [np.linalg.norm(A, 2) for A in (M, D, K)]
    a = abs(lam)
    return (a**2 * sizes[0] + a * sizes[1] + sizes[2]) * (
        np.linalg.norm(u) ** 2 / abs(u @ ((2 * lam * M + D) @ u))
    )


def exact_pair(M, D, K, lam, u):
    """(lambda, u) of P(lambda) u = 0, u^T P'(lambda) u = 1 (eq. 2-13) to extended
    precision, independently of the library: Newton from the SVD's null vector with
    the residuals in numpy's long double (64-bit mantissa) and the corrections
    solved in double (mixed-precision refinement: each step gains a factor
    ~ eps kappa)."""
    L = np.clongdouble
    Ml, Dl, Kl = M.astype(L), D.astype(L), K.astype(L)
    lam, u = L(lam), u.astype(L)
    u = u / np.sqrt(u @ ((2 * lam * Ml + Dl) @ u))
    n = len(u)
    for _ in range(8):
        P = lam * lam * Ml + lam * Dl + Kl
        dP = 2 * lam * Ml + Dl
        r = np.concatenate([P @ u, [u @ (dP @ u) - 1]])
        J = np.zeros((n + 1, n + 1), complex)
        J[:n, :n], J[:n, n] = P, dP @ u
        J[n, :n], J[n, n] = 2 * (u @ dP), u @ ((2 * Ml) @ u)
        dx = np.linalg.solve(J, -r.astype(complex))
        u, lam = u + dx[:n], lam + dx[n]
    return lam, u


def scaled_min_eigenvalue(K: np.ndarray) -> float:
    """Smallest eigenvalue of the real stiffness K scaled to a unit diagonal
    (S K S, S = diag(K_jj)^(-1/2)), by LAPACK's eigvalsh: > 0 iff K > 0."""
    K = np.asarray(K).real
    s = 1 / np.sqrt(np.diag(K))
    return float(np.linalg.eigvalsh((K * s).T * s).min())


# ---------------------------------------------------------------------------
# Frequency responses of the real-coordinate model (AMB control axes, unbalance)
# ---------------------------------------------------------------------------
# Added for tests/test_margins.py, tests/test_unbalance.py and bench/bench_margins.py.
# Everything below works on the real matrices of :func:`real_rotor_matrices`
# (DOFs [y, z, theta_y, theta_z] per node, M q'' + (C + Omega G) q' + K q = f),
# dense numpy/scipy only.


def axis_dofs(nodes: Sequence[int]) -> np.ndarray:
    """Real DOF indices of the control axes ``[y_1 .. y_nb, z_1 .. z_nb]`` of
    bearings at ``nodes``."""
    nodes = [int(n) for n in nodes]
    return np.array([4 * n for n in nodes] + [4 * n + 1 for n in nodes])


def real_receptance(
    M: np.ndarray,
    D: np.ndarray,
    K: np.ndarray,
    dofs: Sequence[int],
    s: complex | np.ndarray,
    chunk: int = 100,
    refine: int = 0,
) -> np.ndarray:
    """Real transfer matrix ``E^T (s^2 M + s D + K)^-1 E`` from forces on ``dofs``
    to the displacements of ``dofs``, at every ``s`` (dense batched LU solves).

    With ``refine > 0``, that many steps of iterative refinement with the residual
    in extended precision (``numpy.clongdouble``): the result is then the solve of
    the double-precision pencil to ~1e-15, a smooth function of ``s`` (plain LU
    jitters by ~1e-10 relative from one ``s`` to the next on the ill-conditioned
    rotor pencils, which limits how well a flat maximum can be located).

    Returns ``(len(s), len(dofs), len(dofs))`` (or ``(len(dofs), len(dofs))`` for
    a scalar ``s``).
    """
    dofs = np.asarray(dofs, dtype=int)
    scalar = np.ndim(s) == 0
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    n = M.shape[0]
    E = np.zeros((n, dofs.size))
    E[dofs, np.arange(dofs.size)] = 1.0
    out = np.empty((s.size, dofs.size, dofs.size), dtype=complex)
    for start in range(0, s.size, chunk):
        sc = s[start : start + chunk, None, None]
        P = sc * sc * M + sc * D + K
        rhs = np.broadcast_to(E, (sc.shape[0], n, dofs.size))
        X = np.linalg.solve(P, rhs)
        if refine:
            PL = (
                (sc.astype(np.clongdouble) ** 2) * M + sc.astype(np.clongdouble) * D + K
            )
            for _ in range(refine):
                r = rhs - PL @ X.astype(np.clongdouble)
                X = X + np.linalg.solve(P, r.astype(complex))
        out[start : start + chunk] = X[:, dofs, :]
    return out[0] if scalar else out


def pd_axis_gains(
    kappa: Sequence[float], kp: Sequence[float], kd: Sequence[float], s: np.ndarray
) -> np.ndarray:
    """``c_b(s) = kappa_b (kp_b + kd_b s)`` on the axes ``[y_1 .. y_nb, z_1 .. z_nb]``:
    ``(len(s), 2 nb)``."""
    kappa, kp, kd = (np.asarray(x, dtype=float) for x in (kappa, kp, kd))
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    c = kappa[None, :] * (kp[None, :] + kd[None, :] * s[:, None])
    return np.concatenate([c, c], axis=1)


def loop_sensitivity(
    plant: np.ndarray, c: np.ndarray, side: str = "output"
) -> np.ndarray:
    """Full sensitivity matrices of the decentralized loops (force = -C x).

    ``plant``: ``(n_s, m, m)`` real receptance G; ``c``: ``(n_s, m)`` diagonal of C.
    ``side="output"`` gives ``(I + G C)^-1``, ``"input"`` gives ``(I + C G)^-1``.
    """
    m = plant.shape[-1]
    eye = np.eye(m)[None]
    if side == "output":
        L = plant * c[:, None, :]  # G C
    elif side == "input":
        L = c[:, :, None] * plant  # C G
    else:
        raise ValueError("side must be 'output' or 'input'")
    return np.linalg.inv(eye + L)


def scan_maximum(
    f: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    y: np.ndarray | None = None,
    candidates: int = 4,
    xrtol: float = 1e-12,
) -> tuple[float, float]:
    """Maximum of a positive vectorised function over the span of a grid.

    ``f`` is evaluated on the increasing grid ``x > 0`` (or ``y = f(x)`` is given);
    the ``candidates`` largest interior local maxima of the grid are refined by
    :func:`scipy.optimize.minimize_scalar` (bounded, on ``log x``, between the
    neighbouring grid points, to ``xrtol`` relative); a maximum at an end of the
    grid is kept as is.  Returns ``(max f, argmax)``.
    """
    from scipy.optimize import minimize_scalar

    x = np.asarray(x, dtype=float)
    y = np.asarray(f(x) if y is None else y, dtype=float)
    k = int(np.argmax(y))
    best = (float(y[k]), float(x[k]))
    inner = np.nonzero((y[1:-1] >= y[:-2]) & (y[1:-1] >= y[2:]))[0] + 1
    for k in inner[np.argsort(y[inner])[::-1][:candidates]]:
        a, b = np.log(x[k - 1]), np.log(x[k + 1])
        res = minimize_scalar(
            lambda t: -float(f(np.array([np.exp(t)]))[0]),
            bounds=(a, b),
            method="bounded",
            options={"xatol": xrtol, "maxiter": 500},
        )
        if -res.fun > best[0]:
            best = (float(-res.fun), float(np.exp(res.x)))
    return best


def unbalance_forces(
    n_dof: int, omega: float, unbalances: Sequence[tuple[int, float, float]]
) -> np.ndarray:
    """Complex amplitudes ``F`` (``f(t) = Re(F e^{j Omega t})``) of the real forces of
    rotating unbalances ``(node, m e [kg m], phase [rad])``: ``m e Omega^2
    (cos(Omega t + phi), sin(Omega t + phi))`` on ``(y, z)`` of the node."""
    F = np.zeros(n_dof, dtype=complex)
    for node, me, phi in unbalances:
        a = me * omega**2 * np.exp(1j * phi)
        F[4 * int(node)] += a  # cos(W t + phi) = Re(a e^{jWt})
        F[4 * int(node) + 1] += -1j * a  # sin(W t + phi) = Re(-j a e^{jWt})
    return F


def unbalance_steady_state(
    M: np.ndarray,
    C: np.ndarray,
    G: np.ndarray,
    K: np.ndarray,
    omega: float,
    unbalances: Sequence[tuple[int, float, float]],
    refine: int = 0,
) -> np.ndarray:
    """Steady-state complex amplitudes ``q = Re(Q e^{j Omega t})`` of all real DOFs:
    ``(-Omega^2 M + j Omega (C + Omega G) + K) Q = F`` (:func:`unbalance_forces`),
    with ``refine`` steps of iterative refinement (residual in long double) as in
    :func:`real_receptance`."""
    F = unbalance_forces(M.shape[0], omega, unbalances)
    P = -(omega**2) * M + 1j * omega * (C + omega * G) + K
    Q = np.linalg.solve(P, F)
    if refine:
        w = np.clongdouble(omega)
        PL = -(w * w) * M + 1j * w * (C + omega * G) + K
        for _ in range(refine):
            r = F - PL @ Q.astype(np.clongdouble)
            Q = Q + np.linalg.solve(P, r.astype(complex))
    return Q


def orbit_radius(Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Largest radius (major semi-axis) of the orbit ``y = Re(Y e^{jwt})``,
    ``z = Re(Z e^{jwt})``: ``sqrt((|Y|^2 + |Z|^2 + |Y^2 + Z^2|) / 2)``."""
    Y, Z = np.asarray(Y), np.asarray(Z)
    a = np.abs(Y) ** 2 + np.abs(Z) ** 2
    return np.sqrt(0.5 * (a + np.abs(Y * Y + Z * Z)))


# --- the bordered sensitivity solve (eq. 2-23) to ~1e-16 on ill-conditioned
# meshes: scipy's sparse LU with iterative refinement whose residual is computed
# in double-double (error-free products and sums, Dekker/Knuth), independent of
# ambopt's band LU and long-double products (from an independent review's check)


def _two_prod(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    def split(x):
        c = 134217729.0 * x
        hi = c - (c - x)
        return hi, x - hi

    p = a * b
    ah, al = split(a)
    bh, bl = split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _dd_add(h, l, p, q):
    s = h + p
    bb = s - h
    t = ((h - (s - bb)) + (p - bb)) + l + q
    h2 = s + t
    return h2, t - (h2 - s)


def _band_times(B: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Symmetric band (B[d, j] = A[j + d, j]) times x, in x's precision."""
    n, bw = B.shape[1], B.shape[0] - 1
    y = B[0] * x
    for d in range(1, bw + 1):
        y[d:] += B[d, : n - d] * x[: n - d]
        y[: n - d] += B[d, : n - d] * x[d:]
    return y


def _band_times_dd(B: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo) of the real band B times the real x, in double-double."""
    n, bw = B.shape[1], B.shape[0] - 1
    h, lo = _two_prod(B[0], x)
    for d in range(1, bw + 1):
        p, q = _two_prod(B[d, : n - d], x[: n - d])
        h[d:], lo[d:] = _dd_add(h[d:], lo[d:], p, q)
        p, q = _two_prod(B[d, : n - d], x[d:])
        h[: n - d], lo[: n - d] = _dd_add(h[: n - d], lo[: n - d], p, q)
    return h, lo


def eigenvalue_correction_dd(
    bands: dict, omega: float, k_b, c_b, dofs, lam: complex, u: np.ndarray
) -> complex:
    """The first-order correction -u^T r / (u^T T'(lambda) u) of an eigenvalue
    of the symmetric T(lambda) = lambda^2 M + lambda (Cc - j Omega G + C_b) + Kc +
    K_b (bands as bordered_solve_dd's), r = T(lambda) u with Kc u and Cc u in
    double-double and the rest in long double: how far lambda is from the assembled
    model's eigenvalue, whatever the mesh (Kc's entries ~1e19 cancel to ~1e5 in r)."""
    M, C, G, K = (np.asarray(bands[k]) for k in ("M", "Cc", "G", "Kc"))
    dofs = np.asarray(dofs)
    L = np.clongdouble

    def times_dd(B: np.ndarray) -> np.ndarray:  # B u, rounded to long double
        parts = [_band_times_dd(B, part) for part in (u.real.copy(), u.imag.copy())]
        return (parts[0][0].astype(np.longdouble) + parts[0][1]) + 1j * (
            parts[1][0].astype(np.longdouble) + parts[1][1]
        )

    # (Cc = eta Kc cancels as Kc does: with Cc u in long double this correction's
    # own error was 2.6e-9 at x600 with eta = 2e-7)
    Ku = times_dd(K)
    ul = u.astype(L)
    Mu = _band_times(M, ul)
    Du = times_dd(C) - 1j * L(omega) * _band_times(G, ul)
    Du[dofs] += np.asarray(c_b) * ul[dofs]
    Ku[dofs] += np.asarray(k_b) * ul[dofs]
    ll = L(lam)
    r = ll * ll * Mu + ll * Du + Ku
    w = 2 * ll * Mu + Du
    return complex(-(ul @ r) / (ul @ w))


def bordered_solve_dd(
    bands: dict, omega: float, k_b, c_b, dofs, lam: complex, u: np.ndarray,
    F: np.ndarray, iterations: int = 60,
) -> np.ndarray:  # fmt: skip
    """X of [T(lambda), w; w^T, u^T M u] X = F with T = lambda^2 M + lambda (Cc -
    j Omega G + C_b) + Kc + K_b (bands: 'M', 'Cc', 'G', 'Kc' from core.band; the
    bearings' k_b, c_b at `dofs`), w = (2 lambda M + D) u: the symmetric
    sensitivity system of eq. 2-23. Solved by scipy's sparse LU, refined with Kc X
    in double-double and the rest in long double, to ~1e-16 of each column."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    M, C, G, K = (np.asarray(bands[k]) for k in ("M", "Cc", "G", "Kc"))
    n, bw = M.shape[1], M.shape[0] - 1
    dofs = np.asarray(dofs)
    k_b, c_b = np.asarray(k_b), np.asarray(c_b)
    Du = _band_times(C, u) - 1j * omega * _band_times(G, u)
    Du[dofs] += c_b * u[dofs]
    Mu = _band_times(M, u)
    w, uMu = 2 * lam * Mu + Du, u @ Mu
    rows, cols, vals = [], [], []
    for d in range(bw + 1):
        j = np.arange(n - d)
        v = lam * lam * M[d, : n - d] + lam * (
            C[d, : n - d] - 1j * omega * G[d, : n - d]
        )
        v = v + K[d, : n - d]
        rows.append(j + d)
        cols.append(j)
        vals.append(v)
        if d:
            rows.append(j)
            cols.append(j + d)
            vals.append(v)
    rows += [dofs, np.arange(n), np.full(n, n), [n]]
    cols += [dofs, np.full(n, n), np.arange(n), [n]]
    vals += [k_b + lam * c_b, w, w, [uMu]]
    B = sp.csc_matrix(
        (
            np.concatenate(vals).astype(complex),
            (np.concatenate(rows), np.concatenate(cols)),
        ),
        shape=(n + 1, n + 1),
    )
    lu = spla.splu(B)
    L = np.clongdouble

    def residual(x, f):  # f - B x
        xu = x[:n].astype(L)
        rest = (L(lam) * L(lam)) * _band_times(M, xu) + L(lam) * (
            _band_times(C, xu) - 1j * L(omega) * _band_times(G, xu)
        )
        rest[dofs] += (L(lam) * c_b + k_b) * xu[dofs]
        rest += w.astype(L) * L(x[n]) - f[:n].astype(L)
        out = np.empty(n + 1, complex)
        for part, xp, rp in ((0, x[:n].real, rest.real), (1, x[:n].imag, rest.imag)):
            h, lo = _band_times_dd(K, np.ascontiguousarray(xp))
            a = rp.astype(float)
            h, lo = _dd_add(h, lo, a, (rp - a).astype(float))
            r = -(h + lo)
            if part == 0:
                out[:n] = r
            else:
                out[:n] += 1j * r
        out[n] = complex(f[n] - (np.sum(w.astype(L) * xu) + L(uMu) * L(x[n])))
        return out

    X = lu.solve(F.astype(complex))
    for c in range(F.shape[1]):
        for _ in range(iterations):
            dx = lu.solve(residual(X[:, c], F[:, c]))
            X[:, c] += dx
            if np.abs(dx).max() <= 1e-16 * np.abs(X[:, c]).max():
                break
        else:  # (the LU in double no preconditioner: ~x150 of the flywheel and finer)
            raise ArithmeticError(
                f"bordered_solve_dd: column {c} did not converge in {iterations} steps"
            )
    return X
