"""Closed-loop time responses of the full FE model (paper Figs. 8-9).

The response is the exact solution of M p'' + D p' + K p = g (eq. 2-1) by modal
superposition of the first-order form (eq. 2-2, 2-3): with the eigenpairs normalized
by u^T (2 lambda M + D) u = 1,

    p(t) = sum_k u_k zeta_k(t),   p'(t) = sum_k lambda_k u_k zeta_k(t),
    zeta_k(t) = exp(lambda_k t) zeta_k(0),
    zeta_k(0) = u_k^T ((lambda_k M + D) p(0) + M p'(0)),

and a constant force F adds the static solution K^-1 F (starting from p(0) - K^-1 F).
Every time sample is exact (no time step); with all modes this is the full model,
with ``n_modes`` the reduced modal model of eq. 2-5.

Scenarios:

- :func:`levitation`: the rotor at rest, offset by ``offset`` [m] in y at every
  node (both bearings), released under control.
- :func:`impulse`: a force impulse [N s] in y at one bearing of the centred rotor.
- :func:`step`: a constant force [N] in y at one bearing from t = 0 (its steady
  state is the static deflection K^-1 F).

Outputs per bearing: the displacement p = y + jz [m], the control current
i = k_c k_s (kp p + kd p') [A] and the AMB force k_i i + k_y p [N].

With bearing controllers (:mod:`ambopt.controllers`) the controller states start at
rest; the superposition runs over every closed-loop mode (the controllers' too),
with the controller part of the left eigenvectors and the static state of the
force (an integrator holds the bearing at the centre), and the current is
k_c k_s C(s) p (see ``_controlled``). Pedestals (:class:`~ambopt.model.Pedestal`)
start at rest too; their DOFs extend the modes (q = B / (B + P) p at the node), the
current is k_c k_s C(s) (p - q) and the AMB force k_i i + k_y (p - q).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt.checks import check_bearing, check_real, gain_dict, gain_parts
from ambopt.errors import UnstableSystemError

if TYPE_CHECKING:
    from ambopt.modal import Modes
    from ambopt.system import Gains, RotorSystem

__all__ = ["TimeResponse", "impulse", "levitation", "response", "step"]

SCENARIOS = ("levitation", "impulse", "step")


@dataclass(frozen=True)
class TimeResponse:
    """A closed-loop time response at the bearings.

    Attributes
    ----------
    scenario : str
        "levitation", "impulse", "step" or "custom".
    speed_rpm : float
    gains : ndarray
        [kp_1 .. kp_nb, kd_1 .. kd_nb].
    n_modes : int or None
        Modes superposed (None: all, the full FE model).
    t : ndarray, (T,)
        Time [s].
    displacement, velocity : ndarray of complex, (nb, T)
        p = y + jz [m] and p' [m/s] at each bearing.
    current : ndarray of complex, (nb, T)
        Control current i = k_c k_s (kp p + kd p') [A] (y + jz components).
    force : ndarray of complex, (nb, T)
        AMB force k_i i + k_y p [N].
    reference : ndarray, (nb,)
        Size the metrics of each bearing are relative to [m]: the initial offset
        (levitation), the peak displacement (impulse) or the static deflection
        (step, the largest over the bearings).
    final : ndarray of complex, (nb,)
        The steady state the response tends to [m].
    """

    scenario: str
    speed_rpm: float
    gains: np.ndarray
    n_modes: int | None
    t: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    current: np.ndarray
    force: np.ndarray
    reference: np.ndarray
    final: np.ndarray

    def metrics(self) -> list[dict[str, float]]:
        """Per bearing: ``peak_displacement_m`` (max |p|), ``overshoot_percent``
        (levitation: the largest excursion past the centre against the offset;
        step: past the static deflection against it, NaN at a bearing the
        force does not deflect statically; impulse: NaN),
        ``settling_time_s`` (the last time |p - final| exceeds 2 % of the reference;
        NaN if that is the end of the window), ``peak_current_A`` and
        ``peak_force_N`` (max of the moduli)."""
        out = []
        for b in range(self.displacement.shape[0]):
            p, final, ref = self.displacement[b], self.final[b], self.reference[b]
            dev = p - final
            if self.scenario == "levitation":
                direction = dev[0] / abs(dev[0])
                overshoot = max(0.0, -float((dev * np.conj(direction)).real.min()))
                if not math.isfinite(overshoot):
                    overshoot = math.nan
            elif (
                self.scenario == "step" and abs(final) > 1e-9 * np.abs(self.final).max()
            ):
                along = (p * np.conj(final / abs(final))).real
                overshoot = max(0.0, float(along.max()) - abs(final))
            else:
                overshoot = math.nan
            outside = np.nonzero(np.abs(dev) > 0.02 * ref)[0]
            if outside.size == 0:
                settling = 0.0
            elif outside[-1] == len(self.t) - 1:
                settling = math.nan  # still outside the band at the end
            else:
                settling = float(self.t[outside[-1] + 1])
            out.append(
                {
                    "bearing": b + 1,
                    "peak_displacement_m": float(np.abs(p).max()),
                    "overshoot_percent": 100.0 * overshoot / ref,
                    "settling_time_s": settling,
                    "peak_current_A": float(np.abs(self.current[b]).max()),
                    "peak_force_N": float(np.abs(self.force[b]).max()),
                }
            )
        return out

    def to_dict(self, samples: bool = False) -> dict[str, Any]:
        nb = self.displacement.shape[0]
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "speed_rpm": self.speed_rpm,
            **gain_dict(self.gains, nb),
            "n_modes": self.n_modes,
            "duration_s": float(self.t[-1]),
            "reference_m": [float(x) for x in self.reference],
            "metrics": _json_floats(self.metrics()),
        }
        if samples:
            out["t"] = self.t.tolist()
            out["y"] = self.displacement.real.tolist()
            out["z"] = self.displacement.imag.tolist()
        return out


def _json_floats(rows: list[dict[str, float]]) -> list[dict[str, Any]]:
    """NaN (not settled) as None, which JSON can hold."""
    return [
        {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in row.items()
        }
        for row in rows
    ]


MAX_SAMPLES = 200_000  # per response: modes x samples complex exponentials


def _times(duration: float, samples: int) -> np.ndarray:
    d = check_real("duration", duration, "s")
    if not d > 0:
        raise ValueError(f"duration must be > 0 [s], got {d}")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise ValueError(
            f"samples must be an integer in [2, {MAX_SAMPLES}], got {samples!r}"
        )
    if not 2 <= int(samples) <= MAX_SAMPLES:
        raise ValueError(f"samples must be in [2, {MAX_SAMPLES}], got {samples}")
    return np.linspace(0.0, d, int(samples))


def _check_t(t: Any) -> np.ndarray:
    try:
        a = np.asarray(t, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("t must be a list of times [s]") from None
    if a.ndim != 1 or not 2 <= a.size <= MAX_SAMPLES:
        raise ValueError(f"t must be a 1-D list of 2 to {MAX_SAMPLES} times [s]")
    if not np.all(np.isfinite(a)) or a[0] < 0 or np.any(np.diff(a) <= 0):
        raise ValueError("t must be finite, increasing and start at >= 0 [s]")
    return a


def response(
    system: RotorSystem,
    speed_rpm: float,
    kp: Gains | None,
    kd: Gains | None,
    p0: np.ndarray,
    v0: np.ndarray,
    t: np.ndarray,
    force: np.ndarray | None = None,
    n_modes: int | None = None,
    scenario: str = "custom",
    reference: float | None = None,
    *,
    ki: Gains | None = None,
) -> TimeResponse:
    """Response to initial conditions p(0) = p0, p'(0) = v0 (complex, one per DOF
    [m], [m/s]) and an optional constant force (complex, one per DOF [N]), at times
    t [s], by modal superposition of all modes or the lowest ``n_modes``. The
    metrics are relative to ``reference`` [m] (default: each bearing's peak
    displacement).

    Raises
    ------
    UnstableSystemError
        If a superposed mode is unstable (the response grows without bound).
    """
    n = system.n_dof
    g = system.gains(kp, kd, ki)
    nb = system.n_bearings
    t = _check_t(t)
    if scenario not in (*SCENARIOS, "custom"):
        raise ValueError(f"scenario must be one of {', '.join(SCENARIOS)}, custom")
    if reference is not None:
        reference = check_real("reference", reference, "m")
        if not reference > 0:
            raise ValueError(f"reference must be > 0 [m], got {reference}")
    arrays = {}
    for name, a in (("p0", p0), ("v0", v0), ("force", force)):
        if a is None:
            arrays[name] = np.zeros(n, complex)
            continue
        a = np.asarray(a)
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be {n} finite numbers (one per DOF)")
        arrays[name] = a.astype(complex)
    kp_, kd_, ki_ = gain_parts(g, nb)
    modes: Modes = system.modes(speed_rpm, kp_, kd_, ki=ki_)
    if not modes.is_stable:  # every mode, even those a reduced response leaves out
        k = int(np.argmax(modes.eigenvalues.real))
        raise UnstableSystemError(
            f"mode {modes.labels[k]} is unstable (Re lambda = "
            f"{modes.eigenvalues[k].real:.6g} 1/s >= 0) at gains {g.tolist()}"
        )
    if n_modes is not None:
        modes = modes.retained(n_modes=n_modes)
    assert modes.vectors is not None
    M, D, K = system.matrices(speed_rpm, kp_, kd_, ki=ki_)
    U, lam = modes.vectors, modes.eigenvalues
    dofs = system.bearing_dofs
    bearings = system.model.bearings
    gap = None  # the bearings' p - q (on pedestals), for their force
    if system.rational:
        W = U if modes.left is None else modes.left
        p, v, current, static, gap = _controlled(
            system, g, M, D, K, lam, U, W, arrays["p0"], arrays["v0"],
            arrays["force"], t,
        )  # fmt: skip
    else:
        static = np.linalg.solve(K, arrays["force"])  # K^-1 F
        q0 = arrays["p0"] - static
        # zeta_k(0) = u_k^T ((lambda_k M + D) q0 + M v0)
        Mq, rest = M @ q0, D @ q0 + M @ arrays["v0"]
        zeta0 = lam * (U.T @ Mq) + U.T @ rest
        E = np.exp(np.outer(lam, t)) * zeta0[:, None]  # modes x time
        Ub = U[dofs, :]
        p = Ub @ E + static[dofs, None]
        v = (Ub * lam) @ E
        sensor_amp = np.array([b.sensor_gain * b.amplifier_gain for b in bearings])
        current = sensor_amp[:, None] * (g[:nb, None] * p + g[nb:, None] * v)
    i_stiff = np.array([b.current_stiffness for b in bearings])
    ky = np.array([b.position_stiffness for b in bearings])
    amb_force = i_stiff[:, None] * current + ky[:, None] * (p if gap is None else gap)
    peak = np.abs(p).max(axis=1)
    ref = (
        np.where(peak > 0, peak, 1.0)
        if reference is None
        else np.full(nb, float(reference))
    )
    return TimeResponse(
        scenario,
        float(speed_rpm),
        g,
        None if n_modes is None else int(n_modes),
        np.asarray(t, float),
        p,
        v,
        current,
        amb_force,
        ref,
        static[dofs],
    )


def _pedestal_columns(
    system: RotorSystem, g: np.ndarray, lam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pedestals' DOFs q (after the rotor's, the bearings' then the passive
    supports', as the core orders them) as extra rows: (E, Es, Me, De, Ke, sigma).

    E, Es (n + n_q, nb): each bearing's actuator and sensor vectors, e_a - e_q on a
    pedestal (the bearing acts on p - q); Me, De, Ke (n_q x n_q blocks and the
    couplings, as full (n + n_q) matrices to add); sigma (n_q, r): q_k / p_k at the
    pedestal's node for mode k, B / (B + P) (the eliminated q, assembly.hpp
    Pedestal)."""
    core, n = system._core, system.n_dof
    dofs, sensors = system.bearing_dofs, np.asarray(core.sensor_dofs)
    owners: list[Any] = [
        (b, br) for b, br in enumerate(system.model.bearings) if br.pedestal
    ]
    owners += [(None, sp) for sp in system.model.passive_bearings if sp.pedestal]
    ne = n + len(owners)
    E = np.zeros((ne, len(dofs)), complex)
    E[dofs, np.arange(len(dofs))] = 1.0
    Es = np.zeros((ne, len(dofs)), complex)
    Es[sensors, np.arange(len(dofs))] = 1.0
    Me, De, Ke = (np.zeros((ne, ne), complex) for _ in range(3))
    sigma = np.empty((len(owners), lam.size), complex)
    nb, n_supports = len(dofs), 0
    for i, (b, part) in enumerate(owners):
        q, ped = n + i, part.pedestal
        Me[q, q], De[q, q], Ke[q, q] = ped.mass, ped.damping, ped.stiffness
        e = np.zeros(ne, complex)
        e[2 * part.node], e[q] = 1.0, -1.0
        if b is not None:  # a bearing: k_y between p and q, its loop on p - q
            E[q, b] = Es[q, b] = -1.0
            Ke += part.position_stiffness * np.outer(e, e)
            term = b
        else:  # a passive support: (k - j k_yz) + (c - j c_yz) s between p and q
            Ke += (part.stiffness - 1j * part.cross_stiffness) * np.outer(e, e)
            De += (part.damping - 1j * part.cross_damping) * np.outer(e, e)
            term = nb + n_supports  # the core's rational terms: bearings, supports
            n_supports += 1
        sigma[i] = 1.0 - np.array(
            [core.pedestal_factor(term, g, complex(x)) for x in lam]
        )
    return E, Es, Me, De, Ke, sigma


def _controlled(
    system: RotorSystem,
    g: np.ndarray,
    M: np.ndarray,
    D: np.ndarray,
    K: np.ndarray,
    lam: np.ndarray,
    U: np.ndarray,
    W: np.ndarray,
    p0: np.ndarray,
    v0: np.ndarray,
    force: np.ndarray,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """(p, p', current at the bearings, static p, the bearings' p - q or None)
    with bearing controllers and pedestals, their states at rest (q = q' = 0, x = 0)
    at t = 0.

    The pedestals' DOFs q extend M, D, K (:func:`_pedestal_columns`; a mode's q is
    sigma_k times its p at the pedestal's node, the left vector's alike). With
    x' = A_b x + b_b r_b, v_b = c_b x + d0_b r_b + d1_b r_b' (the core's
    realization of C_b, r_b = Es_b^T p the sensor's displacement, relative to a
    pedestal) the closed loop is a quadratic eigenproblem in (p, q, x) whose left
    eigenvectors are (w_k, -kappa (E_b^T w_k) c_b (lambda_k - A_b)^-1): so, from
    the static state (q_s, x_s) of the constant force,
    zeta_k(0) = w_k^T ((lambda_k M + D + kappa d1 E Es^T)(p0 - q_s) + M v0)
              + sum_b kappa_b (E_b^T w_k) c_b (lambda_k - A_b)^-1 x_s,b,
    and the controller output of mode k is C_b(lambda_k) (Es_b^T u_k)."""
    core, nb, n = system._core, system.n_bearings, system.n_dof
    dofs = system.bearing_dofs
    kappa = np.array([b.kappa for b in system.model.bearings])
    E, Es, Me, De, Ke, sigma = _pedestal_columns(system, g, lam)
    ne = E.shape[0]
    Me[:n, :n] += M
    De[:n, :n] += D
    Ke[:n, :n] += K
    nodes = [2 * p.node for p in system.model.bearings if p.pedestal]
    nodes += [2 * p.node for p in system.model.passive_bearings if p.pedestal]
    Ue = np.vstack([U, sigma * U[nodes, :]])
    We = np.vstack([W, sigma * W[nodes, :]])
    parts = [core.controller_realization(b, g) for b in range(nb)]
    sizes = [np.asarray(z[0]).shape[0] for z in parts]
    nx = sum(sizes)
    # the static state: K q + sum kappa E_b (c x_b + d0 r_b) = F, A_b x_b + b_b r_b = 0
    S = np.zeros((ne + nx, ne + nx), complex)
    S[:ne, :ne] = Ke
    Dv = De.copy()  # D + kappa d1 E Es^T
    at = ne
    for b, (A, bb, c, d0, d1) in enumerate(parts):
        k, e, es = sizes[b], E[:, b], Es[:, b]
        S[:ne, :ne] += kappa[b] * d0 * np.outer(e, es)
        S[:ne, at : at + k] = kappa[b] * np.outer(e, np.asarray(c))
        S[at : at + k, :ne] = np.outer(np.asarray(bb), es)
        S[at : at + k, at : at + k] = np.asarray(A)
        Dv += kappa[b] * d1 * np.outer(e, es)
        at += k
    rhs = np.concatenate([force, np.zeros(ne - n + nx)])
    try:
        zs = np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:
        raise UnstableSystemError(
            "the closed loop has no static state under this force (an eigenvalue at 0)"
        ) from None
    static, xs = zs[:ne], zs[ne:]
    q0 = np.concatenate([p0, np.zeros(ne - n)]) - static  # (the pedestals at rest)
    ve = np.concatenate([v0, np.zeros(ne - n)])
    zeta0 = lam * (We.T @ (Me @ q0)) + We.T @ (Dv @ q0 + Me @ ve)
    at = 0
    for b, (A, _bb, c, _d0, _d1) in enumerate(parts):
        k = sizes[b]
        if k:
            c = np.asarray(c)
            x = xs[at : at + k]
            A = np.asarray(A)
            eye = np.eye(k)
            zeta0 = zeta0 + kappa[b] * (E[:, b] @ We) * np.array(
                [c @ np.linalg.solve(lk * eye - A, x) for lk in lam]
            )
        at += k
    Ex = np.exp(np.outer(lam, t)) * zeta0[:, None]
    Ub = U[dofs, :]
    p = Ub @ Ex + static[dofs, None]
    v = (Ub * lam) @ Ex
    # controller outputs: kappa C_b(lambda_k) r_b,k per mode, and the static one
    kc = np.array(
        [
            [core.controller_transfer(b, g, complex(lk))[0] for lk in lam]
            for b in range(nb)
        ]
    )
    Ur = Es.T @ Ue  # (nb, r): the sensors' r = p_s - q of each mode
    r_static = Es.T @ static
    v_static = np.empty(nb, complex)
    at = 0
    for b, (_A, _bb, c, d0, _d1) in enumerate(parts):
        k = sizes[b]
        v_static[b] = np.asarray(c) @ xs[at : at + k] + d0 * r_static[b]
        at += k
    i_stiff = np.array([b.current_stiffness for b in system.model.bearings])
    # current i = k_s k_c v = kappa v / k_i
    current = ((kc * Ur) @ Ex + (kappa * v_static)[:, None]) / i_stiff[:, None]
    gap = None
    if ne > n:  # the actuators' p - q
        gap = (E.T @ Ue) @ Ex + (E.T @ static)[:, None]
    return p, v, current, static[:n], gap


def _bearing(system: RotorSystem, bearing: int) -> int:
    """The DOF of bearing number ``bearing`` (from 1), checked."""
    return int(system.bearing_dofs[check_bearing(bearing, system.n_bearings)])


def _size(name: str, value: float, unit: str) -> float:
    v = check_real(name, value, unit)
    if not abs(v) >= 1e-100:
        raise ValueError(
            f"{name} must be nonzero (|{name}| >= 1e-100) [{unit}], got {v}"
        )
    return v


def levitation(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    offset: float = 0.2e-3,
    duration: float = 0.3,
    samples: int = 6001,
    n_modes: int | None = None,
    *,
    ki: Gains | None = None,
) -> TimeResponse:
    """Levitation: the rotor at rest, offset by ``offset`` [m] in y (a rigid
    translation: every node, both bearings), released under control at t = 0."""
    off = _size("offset", offset, "m")
    n = system.n_dof
    p0 = np.zeros(n, complex)
    p0[0::2] = off  # displacement DOF of every node; slopes stay 0
    return response(
        system, speed_rpm, kp, kd, p0, np.zeros(n), _times(duration, samples),
        n_modes=n_modes, scenario="levitation", reference=abs(off), ki=ki,
    )  # fmt: skip


def impulse(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    bearing: int = 1,
    impulse: float = 0.1,
    duration: float = 0.3,
    samples: int = 6001,
    n_modes: int | None = None,
    *,
    ki: Gains | None = None,
) -> TimeResponse:
    """An impulse ``impulse`` [N s] in y at ``bearing`` (1-based) of the centred
    rotor at rest: p'(0+) = M^-1 e_b I."""
    J = _size("impulse", impulse, "N s")
    dof = _bearing(system, bearing)
    n = system.n_dof
    e = np.zeros(n)
    e[dof] = J
    v0 = np.linalg.solve(system._core.M(), e)  # p'(0+) = M^-1 e_b I
    return response(
        system, speed_rpm, kp, kd, np.zeros(n), v0, _times(duration, samples),
        n_modes=n_modes, scenario="impulse", ki=ki,
    )  # fmt: skip


def step(
    system: RotorSystem,
    speed_rpm: float = 0.0,
    kp: Gains | None = None,
    kd: Gains | None = None,
    bearing: int = 1,
    force: float = 10.0,
    duration: float = 0.3,
    samples: int = 6001,
    n_modes: int | None = None,
    *,
    ki: Gains | None = None,
) -> TimeResponse:
    """A constant force ``force`` [N] in y at ``bearing`` from t = 0, the rotor
    centred and at rest; it settles at the static deflection K^-1 F."""
    F = _size("force", force, "N")
    dof = _bearing(system, bearing)
    n = system.n_dof
    f = np.zeros(n)
    f[dof] = F
    out = response(
        system, speed_rpm, kp, kd, np.zeros(n), np.zeros(n),
        _times(duration, samples), force=f, n_modes=n_modes, scenario="step", ki=ki,
    )  # fmt: skip
    # every bearing against the largest static deflection (a force at one bearing
    # leaves the other's static deflection at zero: statics of two supports)
    largest = float(np.abs(out.final).max())
    return replace(out, reference=np.full(len(out.final), largest or 1.0))
