"""Independent reference for dynamic AMB controllers on the real-coordinate FE rotor.

Plain numpy/scipy, written from the specification of the dynamic bearing controllers
and from first principles; nothing is imported from the package under test (the
rotor matrices come from :mod:`reference_models`, which is itself independent).

Conventions
-----------
Units are SI: m, N, N/m, s, rad/s; frequencies given in Hz are converted with
``omega = 2 pi hz``.  The rotor is the real two-plane FE model of
:func:`reference_models.real_rotor_matrices`: four DOFs ``[y, z, theta_y, theta_z]``
per node (index ``4 node + {0, 1, 2, 3}``), spin ``+Omega`` about ``+x``,
``M q'' + (C + Omega G) q' + K q = f``.

Bearings are plain dicts ``{"node", "k_y", "kappa", "controller"}`` (``k_y`` the
position stiffness [N/m], ``kappa = current_stiffness * sensor_gain *
amplifier_gain`` [N/m per unit controller gain], ``controller`` a dict in the
model-file layout, see :data:`CONTROLLER_KEYS`).  The bearing force on each real
axis ``a`` in ``{y, z}`` of bearing ``b`` is ``f_a = -(k_y a_b + kappa v_a)`` with
``v_a = C_b(s) e_a`` and ``e_a`` the same axis' displacement at the sensor node
(``controller["sensor_node"]``, default the bearing's node).  Both axes carry
identical, independent copies of the controller.

Control axes are ordered ``[y_1 .. y_nb, z_1 .. z_nb]`` (as
:func:`reference_models.axis_dofs`) everywhere: forces in, displacements,
velocities and control forces out, and the controller-state blocks.

Gains vector: ``[kp_1 .. kp_nb, kd_1 .. kd_nb]`` or
``[kp_1 .. kp_nb, kd_1 .. kd_nb, ki_1 .. ki_nb]`` (``ki = 0`` when omitted).

Controller transfer function (``s`` in rad/s)::

    C(s) = F(s) (kp + ki / s + kd s w_d / (s + w_d))        (ideal kd s without
                                                              derivative_filter_hz)
    F(s) = A(s) prod(lowpass) prod(notch) Pade(s) Transfer(s) SS(s)

see :func:`controller_tf` for every factor.

Closed loop (:func:`closed_loop_state_space`): the state is
``x = [q, q', x_c]`` with ``x_c`` the controller states of the axes in axis order
(each axis block is the realization of :func:`controller_realization`), the input
``w`` the real external forces on the control axes.

Complex coordinates.  For the isotropic rotor the real closed loop commutes with a
rotation about ``x``; in the basis ``p = a + j b`` / ``r = a - j b`` of every pair of
states that rotate like ``(y, z)`` (``(y, z)`` itself, the tilts ``(theta_z,
-theta_y)``, their velocities, and the controller states of the ``y`` and ``z``
axes of a bearing) it splits into the complex model (``p = y + j z``, the
package's coordinates, forward whirl ``Im lambda > 0``) and its complex conjugate.
For a 2x2 pair block ``[[alpha, -beta], [beta, alpha]]`` the complex entry is
``alpha + j beta``.  A real eigenvector of the complex model's ``lambda`` has
``z = -j y`` (``y - j z = 0``), one of the conjugate's has ``z = +j y``.

Accuracy (flywheel, 5000 rpm; see tests/test_reference_controllers.py).  Plain
LAPACK eigenvalues of ``A`` are good to ~2e-10 relative with the ideal PD and to
only ~2e-7 on the rigid-body modes with dynamic controllers (a Pade delay makes the
eigenvectors ill-conditioned, cond V ~ 1e8); ``refine=`` (Newton on
``det T(s) = 0`` with ``T`` built from ``C(s)`` directly, residual in long
double) brings them to ~1e-13.  Likewise the dense Lyapunov solve needs the
balancing (unbalanced it is wrong by >10%) and, with a delay, the iterative
refinement that :func:`closed_loop_cost` does by default (plain: ~1e-6, refined:
~1e-13 of the double-precision matrices).

Example::

    import reference_controllers as rc
    model = rc.load_reference_model("flywheel", structural_damping=1e-6)
    model = model.with_controllers([{"amplifier_hz": 2000.0}] * 2)
    omega, gains = 5000 * 3.14159265 / 30, [0.4, 0.4, 1e-3, 1e-3, 5.0, 5.0]
    lam = rc.complex_model_eigenvalues(model, model.bearings, omega, gains, refine=6)
    J = rc.closed_loop_cost(model, model.bearings, omega, gains, S1, S2, T)
    S = rc.axis_sensitivity(model, model.bearings, omega, gains, 0, f_hz)
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import reference_models as rm
import scipy.linalg
import scipy.signal

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "CONTROLLER_KEYS",
    "ClosedLoop",
    "ReferenceModel",
    "UnstableClosedLoopError",
    "axis_sensitivity",
    "characteristic_function",
    "characteristic_matrix",
    "closed_loop_cost",
    "closed_loop_eigenvalues",
    "closed_loop_state_space",
    "complex_closed_loop_matrix",
    "complex_model_eigenvalues",
    "controller_realization",
    "controller_tf",
    "filter_tf",
    "load_reference_model",
    "pade_coefficients",
    "pade_delay",
    "realization_tf",
    "ring_inertia",
    "sensitivity_matrices",
    "split_real_spectrum",
]

TWO_PI = 2.0 * math.pi
DEFAULT_PADE_ORDER = 3
DEFAULT_LOWPASS_ORDER = 1  # not fixed by the specification (see the report)
DEFAULT_LOWPASS_DAMPING = 1.0 / math.sqrt(2.0)
CONTROLLER_KEYS = frozenset(
    {
        "derivative_filter_hz",
        "amplifier_hz",
        "delay_s",
        "pade_order",
        "sensor_node",
        "lowpass",
        "notch",
        "transfer",
        "state_space",
    }
)
_LOWPASS_KEYS = frozenset({"hz", "order", "damping"})
_NOTCH_KEYS = frozenset({"hz", "width_hz", "depth"})
MODELS_DIR = Path(__file__).resolve().parents[1] / "python" / "ambopt" / "models"


class UnstableClosedLoopError(RuntimeError):
    """The closed loop has an eigenvalue with ``Re lambda >= 0``."""


# ---------------------------------------------------------------------------
# Controller transfer function, straight from the formulas
# ---------------------------------------------------------------------------
def _check_keys(d: Mapping[str, Any], allowed: frozenset, where: str) -> None:
    unknown = set(d) - allowed
    if unknown:
        raise ValueError(f"unknown {where} keys: {sorted(unknown)}")


def _controller(controller: Mapping[str, Any] | None) -> Mapping[str, Any]:
    controller = {} if controller is None else controller
    _check_keys(controller, CONTROLLER_KEYS, "controller")
    for f in controller.get("lowpass", []):
        _check_keys(f, _LOWPASS_KEYS, "lowpass")
    for f in controller.get("notch", []):
        _check_keys(f, _NOTCH_KEYS, "notch")
    return controller


def pade_coefficients(order: int) -> np.ndarray:
    """``c_0 .. c_n`` (ascending powers) of ``N(x)`` in
    ``exp(-x) ~ N(-x) / N(x)``: ``c_k = (2n-k)! n! / ((2n)! k! (n-k)!)``."""
    n = int(order)
    if n < 0:
        raise ValueError("pade_order must be >= 0")
    f = math.factorial
    return np.array(
        [f(2 * n - k) * f(n) / (f(2 * n) * f(k) * f(n - k)) for k in range(n + 1)]
    )


def pade_delay(s: np.ndarray | complex, tau: float, order: int) -> np.ndarray:
    """``N(-s tau) / N(s tau)``, the order-``order`` Pade approximant of
    ``exp(-s tau)``."""
    c = pade_coefficients(order)[::-1]  # descending for polyval
    x = np.asarray(s, dtype=complex) * tau
    return np.polyval(c, -x) / np.polyval(c, x)


def _lowpass_params(f: Mapping[str, Any]) -> tuple[int, float, float]:
    order = int(f.get("order", DEFAULT_LOWPASS_ORDER))
    if order not in (1, 2):
        raise ValueError(f"lowpass order must be 1 or 2, got {order}")
    return (
        order,
        TWO_PI * float(f["hz"]),
        float(f.get("damping", DEFAULT_LOWPASS_DAMPING)),
    )


def _notch_params(f: Mapping[str, Any]) -> tuple[float, float, float]:
    hz = float(f["hz"])
    w = TWO_PI * hz
    zeta = float(f["width_hz"]) / (2.0 * hz)
    g = 0.0 if f.get("depth") is None else 10.0 ** (-float(f["depth"]) / 20.0)
    return w, zeta, g


def _state_space_arrays(ss: Mapping[str, Any]):
    a = np.atleast_2d(np.asarray(ss.get("a", []), dtype=float))
    n = 0 if a.size == 0 else a.shape[0]
    a = a.reshape(n, n)
    b = np.asarray(ss.get("b", []), dtype=float).reshape(n, 1)
    c = np.asarray(ss.get("c", []), dtype=float).reshape(1, n)
    d = float(np.asarray(ss.get("d", 0.0), dtype=float).reshape(()))
    return a, b, c, d


def _transfer_arrays(tf: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    num = np.trim_zeros(np.atleast_1d(np.asarray(tf["num"], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(tf["den"], dtype=float)), "f")
    if den.size == 0:
        raise ValueError("transfer den is zero")
    if num.size > den.size:
        raise ValueError("transfer must be proper (len(num) <= len(den))")
    if num.size == 0:
        num = np.zeros(1)
    return num, den


def filter_tf(controller: Mapping[str, Any] | None, s: np.ndarray | complex):
    """``F(s)``, the product of all the optional factors of the controller."""
    ctl = _controller(controller)
    s = np.asarray(s, dtype=complex)
    F = np.ones_like(s)
    if ctl.get("amplifier_hz") is not None:
        wa = TWO_PI * float(ctl["amplifier_hz"])
        F = F * wa / (s + wa)
    for f in ctl.get("lowpass", []):
        order, w, zeta = _lowpass_params(f)
        if order == 1:
            F = F * w / (s + w)
        else:
            F = F * w**2 / (s**2 + 2.0 * zeta * w * s + w**2)
    for f in ctl.get("notch", []):
        w, zeta, g = _notch_params(f)
        F = F * (s**2 + 2 * zeta * g * w * s + w**2) / (s**2 + 2 * zeta * w * s + w**2)
    tau = float(ctl.get("delay_s", 0.0) or 0.0)
    if tau != 0.0:
        F = F * pade_delay(s, tau, int(ctl.get("pade_order", DEFAULT_PADE_ORDER)))
    if ctl.get("transfer") is not None:
        num, den = _transfer_arrays(ctl["transfer"])
        F = F * np.polyval(num, s) / np.polyval(den, s)
    if ctl.get("state_space") is not None:
        a, b, c, d = _state_space_arrays(ctl["state_space"])
        flat = s.reshape(-1)
        h = np.empty(flat.shape, dtype=complex)
        eye = np.eye(a.shape[0])
        for i, si in enumerate(flat):
            h[i] = d + (c @ np.linalg.solve(si * eye - a, b))[0, 0] if a.size else d
        F = F * h.reshape(s.shape)
    return F


def controller_tf(
    controller: Mapping[str, Any] | None,
    kp: float,
    kd: float,
    ki: float,
    s: np.ndarray | complex,
) -> np.ndarray:
    """``C(s) = F(s) (kp + ki / s + kd s w_d / (s + w_d))`` evaluated directly
    (complex, same shape as ``s`` [rad/s]); the ideal ``kd s`` when the controller
    has no ``derivative_filter_hz``.  Dimensionless gain from the sensor
    displacement [m] to the controller output (times ``kappa`` gives N)."""
    ctl = _controller(controller)
    s = np.asarray(s, dtype=complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        pid = kp + (ki / s if ki != 0.0 else 0.0)
        if ctl.get("derivative_filter_hz") is not None:
            wd = TWO_PI * float(ctl["derivative_filter_hz"])
            pid = pid + kd * s * wd / (s + wd)
        else:
            pid = pid + kd * s
        # (at a pole of the derivative filter: inf * 0 is NaN, for the caller to see)
        return filter_tf(ctl, s) * pid


# ---------------------------------------------------------------------------
# State-space realization of one controller (one axis)
# ---------------------------------------------------------------------------
@dataclass
class _SS:
    """``x' = a x + b u``, ``y = c x + d u``; ``b`` n x m, ``c`` 1 x n, ``d`` 1 x m."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray

    @property
    def n(self) -> int:
        return self.a.shape[0]


def _tf_factor(num, den, scale: float = 1.0) -> _SS:
    """Realization of ``H(s / scale)`` with ``H = num / den`` (descending powers of
    the normalized variable): the prototype is realized by ``tf2ss`` and its time
    scaled, ``a -> scale a``, ``b -> scale b``, which keeps the entries O(1) times
    ``scale`` whatever the filter frequency."""
    a, b, c, d = scipy.signal.tf2ss(np.asarray(num, float), np.asarray(den, float))
    n = a.shape[0]
    return _SS(
        scale * a.reshape(n, n),
        scale * b.reshape(n, 1),
        c.reshape(1, n),
        np.asarray(d, float).reshape(1, 1),
    )


def _series(first: _SS, second: _SS) -> _SS:
    """``second`` after ``first`` (``second`` SISO)."""
    n1, n2 = first.n, second.n
    a = np.block(
        [
            [first.a, np.zeros((n1, n2))],
            [second.b @ first.c, second.a],
        ]
    )
    b = np.vstack([first.b, second.b @ first.d])
    c = np.hstack([second.d @ first.c, second.c])
    d = second.d @ first.d
    return _SS(a, b, c, d)


def _filter_factors(ctl: Mapping[str, Any]) -> list[_SS]:
    out: list[_SS] = []
    if ctl.get("amplifier_hz") is not None:
        out.append(_tf_factor([1.0], [1.0, 1.0], TWO_PI * float(ctl["amplifier_hz"])))
    for f in ctl.get("lowpass", []):
        order, w, zeta = _lowpass_params(f)
        if order == 1:
            out.append(_tf_factor([1.0], [1.0, 1.0], w))
        else:
            out.append(_tf_factor([1.0], [1.0, 2.0 * zeta, 1.0], w))
    for f in ctl.get("notch", []):
        w, zeta, g = _notch_params(f)
        out.append(_tf_factor([1.0, 2.0 * zeta * g, 1.0], [1.0, 2.0 * zeta, 1.0], w))
    tau = float(ctl.get("delay_s", 0.0) or 0.0)
    order = int(ctl.get("pade_order", DEFAULT_PADE_ORDER))
    if tau != 0.0 and order > 0:
        c = pade_coefficients(order)[::-1]
        num = c * (-1.0) ** np.arange(order, -1, -1)  # N(-x), descending
        out.append(_tf_factor(num, c, 1.0 / tau))
    if ctl.get("transfer") is not None:
        num, den = _transfer_arrays(ctl["transfer"])
        out.append(_tf_factor(num, den))
    if ctl.get("state_space") is not None:
        a, b, c, d = _state_space_arrays(ctl["state_space"])
        out.append(_SS(a, b, c, np.array([[d]])))
    return out


def controller_realization(
    controller: Mapping[str, Any] | None,
    kp: float,
    kd: float,
    ki: float,
    *,
    keep_integrator: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space realization of one axis' controller with the two inputs
    ``[e, e']`` (sensor displacement and its velocity, both available from the rotor
    state) and the output ``v``::

        x_c' = a x_c + b [e, e'],     v = c x_c + d [e, e'].

    Built as the PID part (``kp`` feedthrough; an integrator state ``x_i' = e``
    with output ``ki x_i`` when ``ki != 0`` or ``keep_integrator``; the filtered
    derivative ``kd w_d (e - x_f)``, ``x_f' = w_d (e - x_f)``, or, without
    ``derivative_filter_hz``, the ideal ``kd e'``) followed in series by the
    factors of ``F(s)`` in the order amplifier, lowpass filters, notches, Pade,
    transfer, state_space, each realized on its own (:func:`_tf_factor`).

    Returns ``a (n, n)``, ``b (n, 2)``, ``c (1, n)``, ``d (1, 2)``; ``n`` may be 0.
    """
    ctl = _controller(controller)
    blocks_a: list[np.ndarray] = []
    blocks_b: list[np.ndarray] = []
    blocks_c: list[np.ndarray] = []
    d = np.array([[float(kp), 0.0]])
    if ki != 0.0 or keep_integrator:
        blocks_a.append(np.zeros((1, 1)))
        blocks_b.append(np.array([[1.0, 0.0]]))
        blocks_c.append(np.array([[float(ki)]]))
    if ctl.get("derivative_filter_hz") is not None:
        wd = TWO_PI * float(ctl["derivative_filter_hz"])
        blocks_a.append(np.array([[-wd]]))
        blocks_b.append(np.array([[wd, 0.0]]))
        blocks_c.append(np.array([[-kd * wd]]))
        d = d + np.array([[kd * wd, 0.0]])
    else:
        d = d + np.array([[0.0, float(kd)]])
    pid = _SS(
        scipy.linalg.block_diag(*blocks_a) if blocks_a else np.zeros((0, 0)),
        np.vstack(blocks_b) if blocks_b else np.zeros((0, 2)),
        np.hstack(blocks_c) if blocks_c else np.zeros((1, 0)),
        d,
    )
    total = pid
    for factor in _filter_factors(ctl):
        total = _series(total, factor)
    return total.a, total.b, total.c, total.d


def realization_tf(realization, s: np.ndarray | complex) -> np.ndarray:
    """``C(s)`` of a realization of :func:`controller_realization`:
    ``d_0 + c (sI - a)^-1 b_0 + s (d_1 + c (sI - a)^-1 b_1)``."""
    a, b, c, d = realization
    s = np.asarray(s, dtype=complex)
    flat = s.reshape(-1)
    out = np.empty(flat.shape, dtype=complex)
    eye = np.eye(a.shape[0])
    for i, si in enumerate(flat):
        h = d[0].astype(complex)
        if a.shape[0]:
            h = h + (c @ np.linalg.solve(si * eye - a, b))[0]
        out[i] = h[0] + si * h[1]
    return out.reshape(s.shape)


# ---------------------------------------------------------------------------
# Model input
# ---------------------------------------------------------------------------
def ring_inertia(
    outer_radius: float, inner_radius: float, length: float, density: float
) -> tuple[float, float, float]:
    """Mass [kg], polar and diametral inertia [kg m^2] about its centre of a rigid
    hollow cylinder: ``m = rho pi (ro^2 - ri^2) L``, ``Ip = m (ro^2 + ri^2) / 2``,
    ``Id = m (3 (ro^2 + ri^2) + L^2) / 12``."""
    r2 = outer_radius**2 + inner_radius**2
    m = density * math.pi * (outer_radius**2 - inner_radius**2) * length
    return m, m * r2 / 2.0, m * (3.0 * r2 + length**2) / 12.0


@dataclass
class ReferenceModel:
    """A model file in the reference's plain form.

    ``matrices``: real ``M, C, G, K`` of the rotor alone (no bearings) from
    :func:`reference_models.real_rotor_matrices`; ``bearings``: the bearing dicts
    (``node``, ``k_y`` [N/m], ``kappa`` [N/m], ``controller``); ``gains``: the
    file's ``[kp.., kd.., ki..]`` (``ki`` zero when absent).
    """

    matrices: dict[str, np.ndarray]
    bearings: list[dict[str, Any]]
    gains: np.ndarray
    n_nodes: int
    elements: list[dict[str, Any]] = field(default_factory=list)
    disks: list[dict[str, Any]] = field(default_factory=list)
    beam: str = "rayleigh"

    @property
    def nb(self) -> int:
        return len(self.bearings)

    def with_controllers(self, controllers: Sequence[Mapping[str, Any] | None]):
        """A copy with the bearings' controllers replaced (one per bearing)."""
        if len(controllers) != self.nb:
            raise ValueError("need one controller per bearing")
        bearings = [
            {**b, "controller": dict(c or {})}
            for b, c in zip(self.bearings, controllers)
        ]
        return ReferenceModel(
            self.matrices,
            bearings,
            self.gains.copy(),
            self.n_nodes,
            self.elements,
            self.disks,
            self.beam,
        )


def load_reference_model(
    name_or_path: str | Path, *, structural_damping: float | None = None
) -> ReferenceModel:
    """Read a model file (``.toml`` or ``.json``; a bare name such as ``"flywheel"``
    is looked up among the package's built-in model files, read as data) into the
    reference's inputs.  Sections are laid end to end, section ``s`` giving
    ``elements`` equal elements; disks and rigid rings (:func:`ring_inertia`) are
    lumped at their nodes; ``rotary_inertia`` selects the Rayleigh beam; the
    structural damping ``C = eta K`` (``eta`` [s], the file's
    ``structural_damping`` unless overridden; ``K`` the rotor's own stiffness).
    Shear deformation is not modelled by the reference (``NotImplementedError``).
    A bearing's controller is its ``controller`` table (empty: ideal PD)."""
    path = Path(name_or_path)
    if path.suffix.lower() not in (".toml", ".json"):
        path = MODELS_DIR / f"{name_or_path}.toml"
    text = path.read_text(encoding="utf-8")
    data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    if data.get("shear", False):
        raise NotImplementedError("the reference has no shear deformation")
    eta = float(
        data.get("structural_damping", 0.0)
        if structural_damping is None
        else structural_damping
    )
    beam = "rayleigh" if data.get("rotary_inertia", True) else "euler"
    elements = []
    for sec in data["sections"]:
        n_el = int(sec["elements"])
        for _ in range(n_el):
            elements.append(
                {
                    "length": float(sec["length"]) / n_el,
                    "ro": float(sec["outer_radius"]),
                    "ri": float(sec.get("inner_radius", 0.0)),
                    "E": float(sec["youngs_modulus"]),
                    "rho": float(sec["density"]),
                }
            )
    disks = [
        {
            "node": int(d["node"]),
            "m": float(d["mass"]),
            "Ip": float(d["polar_inertia"]),
            "Id": float(d["diametral_inertia"]),
        }
        for d in data.get("disks", [])
    ]
    for r in data.get("rings", []):
        m, ip, idiam = ring_inertia(
            float(r["outer_radius"]),
            float(r.get("inner_radius", 0.0)),
            float(r["length"]),
            float(r["density"]),
        )
        disks.append({"node": int(r["node"]), "m": m, "Ip": ip, "Id": idiam})
    n_nodes = len(elements) + 1
    matrices = rm.real_rotor_matrices(elements, disks, [], n_nodes, beam)
    matrices["C"] = matrices["C"] + eta * matrices["K"]
    bearings = [
        {
            "node": int(b["node"]),
            "k_y": float(b["position_stiffness"]),
            "kappa": float(b["current_stiffness"])
            * float(b["sensor_gain"])
            * float(b["amplifier_gain"]),
            "controller": dict(b.get("controller", {}) or {}),
        }
        for b in data["bearings"]
    ]
    nb = len(bearings)
    g = data.get("gains", {})
    gains = np.concatenate(
        [
            np.asarray(g.get(key, np.zeros(nb)), dtype=float).reshape(nb)
            for key in ("kp", "kd", "ki")
        ]
    )
    return ReferenceModel(matrices, bearings, gains, n_nodes, elements, disks, beam)


def _matrices(matrices) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(matrices, ReferenceModel):
        matrices = matrices.matrices
    if isinstance(matrices, Mapping):
        return tuple(np.asarray(matrices[k], dtype=float) for k in "MCGK")
    M, C, G, K = matrices
    return tuple(np.asarray(x, dtype=float) for x in (M, C, G, K))


def _split_gains(gains: Sequence[float], nb: int):
    g = np.asarray(gains, dtype=float).reshape(-1)
    if g.size == 2 * nb:
        g = np.concatenate([g, np.zeros(nb)])
    if g.size != 3 * nb:
        raise ValueError(f"gains must have 2 nb or 3 nb = {3 * nb} entries")
    return g[:nb], g[nb : 2 * nb], g[2 * nb :]


def _sensor_node(b: Mapping[str, Any]) -> int:
    ctl = b.get("controller") or {}
    node = ctl.get("sensor_node")
    return int(b["node"]) if node is None else int(node)


# ---------------------------------------------------------------------------
# Closed loop
# ---------------------------------------------------------------------------
@dataclass
class ClosedLoop:
    """The real first-order closed loop ``x' = A x + B w``.

    ``x = [q (n), q' (n), x_c]``, ``x_c`` the controller-state blocks of the axes
    ``[y_1 .. y_nb, z_1 .. z_nb]`` (``controller_slices``); ``w`` the real
    external forces [N] on the axes at the bearing nodes (same axis order).
    Outputs (rows in axis order): ``C_disp`` bearing displacements [m],
    ``C_vel`` their velocities [m/s], ``C_force`` the control forces
    ``u = kappa v`` [N] (the bearing force on the rotor is ``-(k_y a + u)``); no
    direct feedthrough from ``w``.
    """

    A: np.ndarray
    B: np.ndarray
    C_disp: np.ndarray
    C_vel: np.ndarray
    C_force: np.ndarray
    n_dof: int
    axis_dofs: np.ndarray
    sensor_dofs: np.ndarray
    controller_slices: list[slice]

    @property
    def nb(self) -> int:
        return len(self.axis_dofs) // 2

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def pairs(self) -> list[tuple[int, int, float]]:
        """State index pairs ``(a, b, sign)``: the complex coordinate of the pair is
        ``x_a + j sign x_b``, i.e. ``y + j z`` for the translations, ``theta_z - j
        theta_y`` for the tilts (which whirl like ``(y, z)``; this choice makes the
        complex model at rest real), ``x_y + j x_z`` for the controller states;
        ``q`` first, then ``q'``, then the controller states of the bearings."""
        n = self.n_dof
        out = []
        for off in (0, n):
            for node in range(n // 4):
                out.append((off + 4 * node, off + 4 * node + 1, 1.0))
                out.append((off + 4 * node + 3, off + 4 * node + 2, -1.0))
        nb = self.nb
        for b in range(nb):
            sy, sz = self.controller_slices[b], self.controller_slices[nb + b]
            for i, j in zip(range(sy.start, sy.stop), range(sz.start, sz.stop)):
                out.append((i, j, 1.0))
        return out

    def frequency_response(self, s: np.ndarray | complex, output: str = "force"):
        """``C_out (sI - A)^-1 B`` at every ``s``: ``(len(s), 2 nb, 2 nb)``;
        ``output`` in ``{"disp", "vel", "force"}``.  Solved in the coordinates
        that balance ``A`` (diagonal similarity, as in :func:`closed_loop_cost`):
        the plain solve loses ~1e-8 relative at low frequencies."""
        C = {"disp": self.C_disp, "vel": self.C_vel, "force": self.C_force}[output]
        _, (d, _) = scipy.linalg.matrix_balance(self.A, permute=False, separate=True)
        A = self.A * (1.0 / d)[:, None] * d[None, :]
        B = self.B / d[:, None]
        C = C * d[None, :]
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        eye = np.eye(self.n_states)
        return np.array([C @ np.linalg.solve(si * eye - A, B) for si in s])


def closed_loop_state_space(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    *,
    keep_integrator: bool = False,
) -> ClosedLoop:
    """The real closed loop of the rotor (``matrices``: ``M, C, G, K`` of the rotor
    alone, a dict, a 4-tuple or a :class:`ReferenceModel`) at spin ``omega``
    [rad/s] with the bearings' controllers at ``gains`` (see the module doc)."""
    M, C, G, K = _matrices(matrices)
    n = M.shape[0]
    nb = len(bearings)
    kp, kd, ki = _split_gains(gains, nb)
    nodes = [int(b["node"]) for b in bearings]
    axis = rm.axis_dofs(nodes)
    sensor = rm.axis_dofs([_sensor_node(b) for b in bearings])
    kappa = np.array([float(b["kappa"]) for b in bearings])
    ky = np.array([float(b["k_y"]) for b in bearings])
    reals = [
        controller_realization(
            b.get("controller"), kp[i], kd[i], ki[i], keep_integrator=keep_integrator
        )
        for i, b in enumerate(bearings)
    ]
    slices = []
    start = 2 * n
    for i in range(2 * nb):
        nc = reals[i % nb][0].shape[0]
        slices.append(slice(start, start + nc))
        start += nc
    N = start
    D = C + omega * G
    Kt = K.copy()
    for i in range(2 * nb):
        Kt[axis[i], axis[i]] += ky[i % nb]
    # Second-order rows before M^-1: M q'' = -Kt q - D q' - E_a kappa v + E_a w
    F = np.zeros((n, N))  # force rows as a function of the state
    F[:, :n] = -Kt
    F[:, n : 2 * n] = -D
    A = np.zeros((N, N))
    A[:n, n : 2 * n] = np.eye(n)
    C_force = np.zeros((2 * nb, N))
    for i in range(2 * nb):
        a, b, c, d = reals[i % nb]
        sl = slices[i]
        C_force[i, sl] = kappa[i % nb] * c[0]
        C_force[i, sensor[i]] += kappa[i % nb] * d[0, 0]
        C_force[i, n + sensor[i]] += kappa[i % nb] * d[0, 1]
        A[sl, sl] = a
        A[sl, sensor[i]] += b[:, 0]
        A[sl, n + sensor[i]] += b[:, 1]
        F[axis[i], :] -= C_force[i]
    A[n : 2 * n, :] = np.linalg.solve(M, F)
    E = np.zeros((n, 2 * nb))
    E[axis, np.arange(2 * nb)] = 1.0
    B = np.zeros((N, 2 * nb))
    B[n : 2 * n] = np.linalg.solve(M, E)
    C_disp = np.zeros((2 * nb, N))
    C_disp[np.arange(2 * nb), axis] = 1.0
    C_vel = np.zeros((2 * nb, N))
    C_vel[np.arange(2 * nb), n + axis] = 1.0
    return ClosedLoop(A, B, C_disp, C_vel, C_force, n, axis, sensor, slices)


def characteristic_function(matrices, bearings, omega, gains):
    """The function ``T(s, dtype=complex)`` of :func:`characteristic_matrix`, with
    the constant parts converted once (for many ``s``)."""
    M, C, G, K = _matrices(matrices)
    nb = len(bearings)
    kp, kd, ki = _split_gains(gains, nb)
    axis = rm.axis_dofs([int(b["node"]) for b in bearings])
    sensor = rm.axis_dofs([_sensor_node(b) for b in bearings])
    Kt = K.copy()
    for i in range(2 * nb):
        Kt[axis[i], axis[i]] += float(bearings[i % nb]["k_y"])
    D = C + omega * G
    cache = {
        dt: (M.astype(dt), D.astype(dt), Kt.astype(dt))
        for dt in (np.dtype(complex), np.dtype(np.clongdouble))
    }
    kappa = [float(b["kappa"]) for b in bearings]
    ctls = [b.get("controller") for b in bearings]

    def T(s: complex, dtype=complex) -> np.ndarray:
        Mx, Dx, Kx = cache[np.dtype(dtype)]
        sc = np.asarray(s, dtype=dtype)
        out = sc * sc * Mx + sc * Dx + Kx
        for b in range(nb):
            cs = kappa[b] * controller_tf(ctls[b], kp[b], kd[b], ki[b], complex(s))
            for i in (b, nb + b):
                out[axis[i], sensor[i]] += np.asarray(cs, dtype=dtype)
        return out

    return T


def characteristic_matrix(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    s: complex,
    *,
    dtype=complex,
) -> np.ndarray:
    """``T(s) = s^2 M + s (C + omega G) + K + sum_axes e_a (k_y e_a + kappa C_b(s)
    e_s)^T`` (``e_a``, ``e_s`` the unit vectors of an axis at the bearing and at the
    sensor node) with ``C_b`` from :func:`controller_tf`, no realization involved:
    the closed-loop eigenvalues are the zeros of ``det T`` (plus any controller
    pole that is uncontrollable or unobservable, e.g. a derivative filter with
    ``kd = 0``).  ``dtype``: ``complex`` or ``numpy.clongdouble``."""
    return characteristic_function(matrices, bearings, omega, gains)(s, dtype)


def _newton_rational(Tfun, lam: complex, x: np.ndarray, iterations: int):
    """Newton on ``[T(lam) x; c^H x - 1] = 0`` with the residual from
    ``Tfun(lam, clongdouble)`` and ``T'`` by a central difference; returns
    ``(lam, converged)``; an iteration that drifts by more than 1e-6 relative
    from the start is abandoned (the start is returned)."""
    n = x.size
    x = x / np.linalg.norm(x)
    c = x.conj()
    lam0 = lam
    converged = False
    for _ in range(iterations):
        TL = Tfun(lam, np.clongdouble)
        if not np.all(np.isfinite(TL)):  # at a pole of C: an uncontrollable one
            return lam0, False
        r = TL @ x.astype(np.clongdouble)
        h = 1e-6 * max(abs(lam), 1.0)
        dT = (Tfun(lam + h, complex) - Tfun(lam - h, complex)) / (2 * h)
        J = np.zeros((n + 1, n + 1), dtype=complex)
        J[:n, :n] = TL.astype(complex)
        J[:n, n] = dT @ x
        J[n, :n] = c
        rhs = np.concatenate([r.astype(complex), [c @ x - 1.0]])
        dx = np.linalg.solve(J, -rhs)
        x = x + dx[:n]
        lam = lam + dx[n]
        if not np.isfinite(lam) or abs(lam - lam0) > 1e-6 * max(abs(lam0), 1.0):
            return lam0, False
        if abs(dx[n]) <= 1e-15 * abs(lam):
            converged = True
            break
    return lam, converged


def _refine_all(Tfun, lam, V, nq, iterations):
    out = lam.copy()
    for k in range(lam.size):
        x = V[:nq, k]
        if np.linalg.norm(x) > 1e-8 * np.linalg.norm(V[:, k]):
            out[k] = _newton_rational(Tfun, lam[k], x, iterations)[0]
    return out


def closed_loop_eigenvalues(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    *,
    refine: int = 0,
    keep_integrator: bool = False,
) -> np.ndarray:
    """All eigenvalues [rad/s] of the real closed loop (``scipy.linalg.eig`` of
    ``A``, i.e. LAPACK with balancing), sorted by imaginary then real part.  With
    ``refine > 0`` each eigenvalue is Newton-refined (that many steps at most) on
    ``det T(s) = 0`` (:func:`characteristic_matrix`, residual in long double);
    eigenvalues where that does not converge (uncontrollable/unobservable
    controller poles) are left as they are."""
    cl = closed_loop_state_space(
        matrices, bearings, omega, gains, keep_integrator=keep_integrator
    )
    if not refine:
        lam = scipy.linalg.eigvals(cl.A)
    else:
        lam, V = scipy.linalg.eig(cl.A)
        Tfun = characteristic_function(matrices, bearings, omega, gains)
        lam = _refine_all(Tfun, lam, V, cl.n_dof, refine)
    return lam[np.lexsort((lam.real, lam.imag))]


def _complexify(X: np.ndarray, rows, cols) -> tuple[np.ndarray, float]:
    """Complex block ``X[a_r, a_c] + j s_r X[b_r, a_c]`` of a real matrix that
    commutes with the rotation on the pairs ``(a, b, s)`` (see
    :meth:`ClosedLoop.pairs`), and the relative size of the part violating that
    symmetry (0 for an isotropic system)."""
    ar, br, sr = (np.array(v) for v in zip(*rows))
    ac, bc, sc = (np.array(v) for v in zip(*cols))
    ar, br, ac, bc = (v.astype(int) for v in (ar, br, ac, bc))
    alpha = X[np.ix_(ar, ac)]
    beta = sr[:, None] * X[np.ix_(br, ac)]
    bad = max(
        np.abs(sr[:, None] * sc[None, :] * X[np.ix_(br, bc)] - alpha).max(initial=0),
        np.abs(sc[None, :] * X[np.ix_(ar, bc)] + beta).max(initial=0.0),
    )
    scale = max(np.abs(X).max(initial=0.0), np.finfo(float).tiny)
    return alpha + 1j * beta, float(bad / scale)


def complex_closed_loop_matrix(cl: ClosedLoop, tol: float = 1e-12) -> np.ndarray:
    """The complex-coordinate closed-loop matrix (``p = y + j z`` of every pair of
    :meth:`ClosedLoop.pairs`, in that order): the block of ``A`` in the rotating
    basis.  Raises if ``A`` is not isotropic to ``tol`` (relative)."""
    pairs = cl.pairs()
    Ac, bad = _complexify(cl.A, pairs, pairs)
    if bad > tol:
        raise ValueError(f"closed loop not isotropic (relative asymmetry {bad:.2e})")
    return Ac


def split_real_spectrum(
    cl: ClosedLoop, ambiguity: float = 1e-2
) -> tuple[np.ndarray, np.ndarray]:
    """Split the real spectrum by its eigenvectors: an eigenvector with
    ``y - j z ~ 0`` (``z = -j y``) on every state pair belongs to the complex model,
    one with ``y + j z ~ 0`` to its conjugate.  Returns ``(complex_model,
    conjugate_model)``; raises if some eigenvector is not clearly one or the
    other (``min / max`` of the two norms above ``ambiguity``) or the halves differ
    in size: degenerate or nearly degenerate spectra (``omega = 0``; nearly real
    controller poles, where the complex model's ``lambda`` and the conjugate's
    ``conj(lambda)`` nearly coincide, mix the two eigenvectors) need
    :func:`complex_model_eigenvalues`."""
    lam, V = scipy.linalg.eig(cl.A)
    a, b, sign = (np.array(v) for v in zip(*cl.pairs()))
    a, b = a.astype(int), b.astype(int)
    plus = np.linalg.norm(V[a] + 1j * sign[:, None] * V[b], axis=0)
    minus = np.linalg.norm(V[a] - 1j * sign[:, None] * V[b], axis=0)
    ratio = np.minimum(plus, minus) / np.maximum(plus, minus)
    if ratio.max() > ambiguity:
        raise ValueError(f"eigenvectors not separable (worst ratio {ratio.max():.1e})")
    mine = minus < plus
    if 2 * mine.sum() != lam.size:
        raise ValueError("the halves of the spectrum differ in size")
    return lam[mine], lam[~mine]


def complex_model_eigenvalues(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    *,
    refine: int = 0,
    keep_integrator: bool = False,
) -> np.ndarray:
    """The eigenvalues [rad/s] of the complex-coordinate closed loop (``p = y + j
    z``; forward whirl has ``Im lambda > 0``): the eigenvalues of
    :func:`complex_closed_loop_matrix`, exact for degenerate spectra too.  With
    ``refine > 0``, Newton on the complex characteristic matrix (the complex block
    of :func:`characteristic_matrix`).  Sorted by imaginary then real part."""
    cl = closed_loop_state_space(
        matrices, bearings, omega, gains, keep_integrator=keep_integrator
    )
    Ac = complex_closed_loop_matrix(cl)
    if not refine:
        lam = scipy.linalg.eigvals(Ac)
    else:
        lam, V = scipy.linalg.eig(Ac)
        Treal = characteristic_function(matrices, bearings, omega, gains)
        qpairs = cl.pairs()[: cl.n_dof // 2]  # (y, z, +1), (theta_z, theta_y, -1)
        ar, br, sr = (np.array(v) for v in zip(*qpairs))
        ar, br = ar.astype(int), br.astype(int)
        sel, sel_b = np.ix_(ar, ar), np.ix_(br, ar)

        def Tfun(s, dtype=complex):
            T = Treal(s, dtype)
            return T[sel] + 1j * sr[:, None] * T[sel_b]

        lam = _refine_all(Tfun, lam, V, cl.n_dof // 2, refine)
    return lam[np.lexsort((lam.real, lam.imag))]


# ---------------------------------------------------------------------------
# Performance index
# ---------------------------------------------------------------------------
def _weight(W, nb: int) -> np.ndarray:
    W = np.asarray(W, dtype=float)
    if W.ndim == 1:
        W = np.diag(W)
    if W.shape != (nb, nb):
        raise ValueError(f"weights must be {nb} x {nb}")
    if not np.allclose(W, W.T, rtol=0, atol=1e-14 * np.abs(W).max(initial=1.0)):
        raise ValueError("weights must be symmetric")
    return 0.5 * (W + W.T)


def closed_loop_cost(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    S1,
    S2,
    T,
    *,
    balance: bool = True,
    refine: int = 2,
    method: str = "lyapunov",
    keep_integrator: bool = False,
) -> float:
    """The performance index ``J = sum_b int_0^inf (p^* S1 p + p'^* S2 p' + u^* T u)
    dt`` for unit complex force impulses at the bearings, one at a time (a real
    unit impulse [N s] on the ``y`` axis of bearing ``b``: ``x(0+) = B e_{y_b}``),
    ``p`` the complex bearing displacements, ``u = kappa v`` the complex control
    forces; ``p^* S p = y^T S y + z^T S z``.  ``S1, S2, T``: symmetric
    ``nb x nb`` (or their diagonals).

    ``method="lyapunov"``: ``A^T P + P A + Q = 0`` by
    ``scipy.linalg.solve_continuous_lyapunov`` (Bartels-Stewart), after a diagonal
    similarity ``x = D x_s`` that balances ``A`` (``scipy.linalg.matrix_balance``,
    no permutation; ``J`` is invariant) unless ``balance=False``, and ``refine``
    steps of iterative refinement (residual ``A^T P + P A + Q`` in long double,
    correction from the same solver): the plain solve is good to only ~1e-6
    relative on the flywheel with a Pade delay (it changes with the BLAS thread
    count), the refined one to ~1e-13; ``J = tr(X0^T P X0)``.
    ``method="modal"``: the same by the eigendecomposition of ``A``
    (``P_m = -Q_m / (conj(l_i) + l_j)``), an independent check (less accurate
    when the eigenvectors are ill-conditioned).
    Raises :class:`UnstableClosedLoopError` if ``max Re lambda >= 0``.
    """
    cl = closed_loop_state_space(
        matrices, bearings, omega, gains, keep_integrator=keep_integrator
    )
    nb = cl.nb
    S1, S2, T = (_weight(W, nb) for W in (S1, S2, T))
    I2 = np.eye(2)
    Q = (
        cl.C_disp.T @ np.kron(I2, S1) @ cl.C_disp
        + cl.C_vel.T @ np.kron(I2, S2) @ cl.C_vel
        + cl.C_force.T @ np.kron(I2, T) @ cl.C_force
    )
    X0 = cl.B[:, :nb]  # unit impulses on y_1 .. y_nb
    A = cl.A
    lam, V = scipy.linalg.eig(A)
    if lam.real.max() >= 0.0:
        raise UnstableClosedLoopError(
            f"closed loop unstable: max Re lambda = {lam.real.max():.6g} 1/s"
        )
    if method == "modal":
        Z = np.linalg.solve(V, X0)
        Qm = V.conj().T @ Q @ V
        Pm = -Qm / (lam.conj()[:, None] + lam[None, :])
        return float(np.trace(Z.conj().T @ Pm @ Z).real)
    if method != "lyapunov":
        raise ValueError("method must be 'lyapunov' or 'modal'")
    if balance:
        _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
        A = A * (1.0 / scale)[:, None] * scale[None, :]
        Q = Q * scale[:, None] * scale[None, :]
        X0 = X0 / scale[:, None]
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -Q)
    P = 0.5 * (P + P.T)
    if refine:
        L = np.longdouble
        AL, QL = A.astype(L), Q.astype(L)
        for _ in range(refine):
            PL = P.astype(L)
            R = AL.T @ PL + PL @ AL + QL
            dP = scipy.linalg.solve_continuous_lyapunov(A.T, -R.astype(float))
            P = P + 0.5 * (dP + dP.T)
    return float(np.trace(X0.T @ P @ X0))


# ---------------------------------------------------------------------------
# Frequency domain: ISO 14839-3 sensitivity
# ---------------------------------------------------------------------------
def sensitivity_matrices(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    f_hz,
    *,
    refine: int = 2,
) -> np.ndarray:
    """``S = (I + G K)^-1`` at ``f_hz`` [Hz]: ``(len(f), 2 nb, 2 nb)``, axes
    ``[y_1 .. y_nb, z_1 .. z_nb]``.  ``G(jw)``: real receptance of the rotor with
    the position stiffnesses ``k_y`` only, from forces on the bearing axes to the
    displacements of the sensor axes (the same axes when collocated), by
    :func:`reference_models.real_receptance` (``refine`` steps of iterative
    refinement); ``K(jw) = diag(kappa_b C_b(jw))`` from :func:`controller_tf`."""
    M, C, G, K = _matrices(matrices)
    nb = len(bearings)
    kp, kd, ki = _split_gains(gains, nb)
    axis = rm.axis_dofs([int(b["node"]) for b in bearings])
    sensor = rm.axis_dofs([_sensor_node(b) for b in bearings])
    Kt = K.copy()
    for i in range(2 * nb):
        Kt[axis[i], axis[i]] += float(bearings[i % nb]["k_y"])
    dofs = list(dict.fromkeys([*axis.tolist(), *sensor.tolist()]))
    s = TWO_PI * 1j * np.atleast_1d(np.asarray(f_hz, dtype=float))
    R = rm.real_receptance(M, C + omega * G, Kt, dofs, s, refine=refine)
    rows = [dofs.index(d) for d in sensor]
    cols = [dofs.index(d) for d in axis]
    plant = R[:, rows][:, :, cols]
    c = np.stack(
        [
            float(b["kappa"])
            * controller_tf(b.get("controller"), kp[i], kd[i], ki[i], s)
            for i, b in enumerate(bearings)
        ],
        axis=1,
    )
    return rm.loop_sensitivity(plant, np.concatenate([c, c], axis=1), side="output")


def axis_sensitivity(
    matrices,
    bearings: Sequence[Mapping[str, Any]],
    omega: float,
    gains: Sequence[float],
    bearing: int,
    f_hz,
    *,
    axis: str = "y",
    refine: int = 2,
) -> np.ndarray:
    """ISO 14839-3 sensitivity ``S[i, i]`` (complex, ``(len(f),)``) of the ``axis``
    (``"y"`` or ``"z"``) of bearing ``bearing`` (0-based) at ``f_hz`` [Hz], from
    :func:`sensitivity_matrices` (input and output side agree on the diagonal)."""
    nb = len(bearings)
    i = int(bearing) + (nb if axis == "z" else 0)
    S = sensitivity_matrices(matrices, bearings, omega, gains, f_hz, refine=refine)
    return S[:, i, i]
