"""Bearing controllers as they are built: filtered PID, amplifier, filters, delay.

The paper's bearing is an ideal PD law, v = kp p + kd p'. A real AMB loop adds an
integrator, a filtered derivative, a power amplifier of finite bandwidth, low-pass
and notch filters and a sampling delay. With a :class:`Controller` on a bearing, its
controller output is ``v = C(s) p`` with (s in rad/s)::

    C(s) = F(s) (kp + ki / s + kd s w_d / (s + w_d)),   w_d = 2 pi derivative_filter_hz
    F(s) = A(s) * lowpass filters * notch filters * delay * transfer * state_space

and the force on the rotor is ``-(k_y p + kappa v)`` as for the PD bearing (kappa
= k_i k_s k_c). Without a derivative filter the derivative is ideal (kd s). The
factors of F (each optional, absent = 1):

- amplifier: ``w_a / (s + w_a)``, ``w_a = 2 pi amplifier_hz``;
- :class:`Lowpass` of order 1, ``w / (s + w)``, or 2,
  ``w^2 / (s^2 + 2 zeta w s + w^2)`` (``zeta = damping``, default 1/sqrt(2));
- :class:`Notch`: ``(s^2 + 2 zeta g w s + w^2) / (s^2 + 2 zeta w s + w^2)`` with
  ``w = 2 pi hz``, ``zeta = width_hz / (2 hz)`` (``width_hz`` is the notch's -3 dB
  width when full) and ``g = 10^(-depth/20)`` the gain at the centre (``depth`` the
  attenuation in dB; absent, a full notch, g = 0);
- delay ``delay_s`` as the (n, n) Pade approximant of exp(-s tau),
  n = ``pade_order`` (default 3);
- ``transfer``: a general rational factor ``num(s) / den(s)`` (coefficients in
  descending powers of s, proper);
- ``state_space``: a general SISO factor ``c (sI - a)^-1 b + d``.

F is realized here once, as one real state-space system (the factors in series,
each in controllable companion form), and handed to the compiled core with the
derivative filter's corner; the core adds the integrator and the derivative filter
and evaluates C(s) and its derivatives (``cpp/include/ambopt/controller.hpp``).

Corners can be freed (``free``, e.g. ``["amplifier_hz", "lowpass1_hz"]``): each one
freed becomes an entry of the gain vector, after the ki's (bearing by bearing, in
the order derivative filter, amplifier, low-pass 1, 2, .., notch 1, 2, ..), named
after it and its bearing (``amplifier_hz1`` is bearing 1's amplifier corner) and
valued in Hz; J, its gradient and the optimizer then cover it. A freed factor is
frequency-scaled, f(s) = f_0(s f_0 / f): a notch keeps its relative width
``width_hz / hz`` and its depth, a second-order low-pass its damping.

The sensor measures the displacement of the bearing's node, or of ``sensor_node``
(a sensor beside the actuator). Then T(lambda) has kappa C(lambda) at (actuator,
sensor) and is no longer symmetric: modes have left eigenvectors w (T^T w = 0,
w^T T' u = 1) beside the right ones, the modal input of a force is w, the
controller sees u at the sensor, and the sensitivity function of an axis is
1 - H(sensor, actuator) c(s) of the closed loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ambopt.errors import ModelError
from ambopt.validation import check_keys as _check_keys
from ambopt.validation import integer as _integer
from ambopt.validation import number as _number
from ambopt.validation import positive as _positive

__all__ = ["Controller", "Lowpass", "Notch", "pade_coefficients"]

MAX_PADE_ORDER = 8
MAX_FILTER_ORDER = 40  # states of F, all factors together


@dataclass(frozen=True)
class Lowpass:
    """A low-pass filter on the controller output.

    Parameters
    ----------
    hz : float
        Corner frequency [Hz], > 0.
    order : int
        1 or 2 (required).
    damping : float
        Damping ratio of a second-order filter, > 0 (default 1/sqrt(2)).
    """

    hz: float
    order: int
    damping: float = 1.0 / math.sqrt(2.0)

    def _validate(self, where: str) -> None:
        _positive(f"{where}.hz", self.hz, "Hz")
        _integer(f"{where}.order", self.order, 1, 2)
        _positive(f"{where}.damping", self.damping, "-")

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        w = 2.0 * math.pi * self.hz
        if self.order == 1:
            return np.array([w]), np.array([1.0, w])
        return np.array([w * w]), np.array([1.0, 2.0 * self.damping * w, w * w])


@dataclass(frozen=True)
class Notch:
    """A notch filter on the controller output.

    Parameters
    ----------
    hz : float
        Centre frequency [Hz], > 0.
    width_hz : float
        Width [Hz], > 0: the -3 dB width of a full notch (zeta = width / (2 hz)).
    depth : float, optional
        Attenuation at the centre [dB], > 0; absent, a full notch (zero gain).
    """

    hz: float
    width_hz: float
    depth: float | None = None

    def _validate(self, where: str) -> None:
        _positive(f"{where}.hz", self.hz, "Hz")
        _positive(f"{where}.width_hz", self.width_hz, "Hz")
        if self.depth is not None:
            _positive(f"{where}.depth", self.depth, "dB")

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        w = 2.0 * math.pi * self.hz
        zeta = self.width_hz / (2.0 * self.hz)
        g = 0.0 if self.depth is None else 10.0 ** (-self.depth / 20.0)
        return (
            np.array([1.0, 2.0 * zeta * g * w, w * w]),
            np.array([1.0, 2.0 * zeta * w, w * w]),
        )


def pade_coefficients(order: int) -> np.ndarray:
    """c_k of the (n, n) Pade approximant exp(-x) ~ N(-x) / N(x), N(x) = sum c_k x^k,
    c_k = (2n - k)! n! / ((2n)! k! (n - k)!), k = 0 .. n (ascending)."""
    n = order
    f = math.factorial
    return np.array(
        [f(2 * n - k) * f(n) / (f(2 * n) * f(k) * f(n - k)) for k in range(n + 1)]
    )


@dataclass(frozen=True)
class Controller:
    """The controller of one bearing (see the module docstring for C(s)).

    Every field is optional; a Controller with none is the ideal PID
    kp + ki / s + kd s. Gains are not part of it: they are the model's or the
    optimizer's ``kp``, ``kd``, ``ki`` per bearing.

    Parameters
    ----------
    derivative_filter_hz : float, optional
        Corner of the derivative filter [Hz], > 0.
    amplifier_hz : float, optional
        Bandwidth of the power amplifier (first order) [Hz], > 0.
    delay_s : float, optional
        Delay [s], >= 0, as a Pade approximant of order ``pade_order``.
    pade_order : int
        1 .. 8 (default 3).
    sensor_node : int, optional
        The node whose displacement the controller measures (default: the
        bearing's).
    lowpass, notch : sequences of Lowpass, Notch
    transfer : mapping, optional
        ``{"num": [...], "den": [...]}``, descending powers of s, proper.
    state_space : mapping, optional
        ``{"a": [[...]], "b": [...], "c": [...], "d": float}``.
    free : sequence of str
        Corners that are parameters (see the module docstring):
        ``"derivative_filter_hz"``, ``"amplifier_hz"``, ``"lowpass<i>_hz"``,
        ``"notch<i>_hz"`` (i from 1, in the order of ``lowpass`` / ``notch``).
    """

    derivative_filter_hz: float | None = None
    amplifier_hz: float | None = None
    delay_s: float | None = None
    pade_order: int = 3
    sensor_node: int | None = None
    lowpass: tuple[Lowpass, ...] = field(default_factory=tuple)
    notch: tuple[Notch, ...] = field(default_factory=tuple)
    transfer: Mapping[str, Any] | None = None
    state_space: Mapping[str, Any] | None = None
    free: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if isinstance(self.free, (str, bytes)) or not isinstance(self.free, Sequence):
            raise ModelError(
                f"controller.free must be a list of corner names, got {self.free!r}"
            )
        object.__setattr__(self, "free", tuple(self.free))
        for key in ("lowpass", "notch"):
            value = getattr(self, key)
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise ModelError(
                    f"controller.{key} must be a list (of "
                    f"{'Lowpass' if key == 'lowpass' else 'Notch'}), got {value!r}"
                )
            object.__setattr__(self, key, tuple(value))
        # plain data, so that a model saved and loaded again compares equal
        tf, ss = self.transfer, self.state_space
        if isinstance(tf, Mapping):
            object.__setattr__(self, "transfer", {k: _plain(v) for k, v in tf.items()})
        if isinstance(ss, Mapping):
            plain = {k: _plain(v) for k, v in ss.items()}
            plain.setdefault("d", 0.0)
            object.__setattr__(self, "state_space", plain)

    # --- files ---

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], where: str = "controller"
    ) -> Controller:
        """From the model file's ``controller`` table (fields as the parameters)."""
        allowed = {
            "derivative_filter_hz",
            "amplifier_hz",
            "delay_s",
            "pade_order",
            "sensor_node",
            "lowpass",
            "notch",
            "transfer",
            "state_space",
            "free",
        }
        _check_keys(where, data, set(), allowed)
        kwargs = dict(data)
        for key, kind, required, optional in (
            ("lowpass", Lowpass, {"hz", "order"}, {"damping"}),
            ("notch", Notch, {"hz", "width_hz"}, {"depth"}),
        ):
            items = kwargs.get(key, [])
            if not isinstance(items, list):
                raise ModelError(
                    f"{where}.{key} must be a list of tables, got {items!r}"
                )
            for i, item in enumerate(items):
                _check_keys(f"{where}.{key}[{i}]", item, required, required | optional)
            kwargs[key] = tuple(kind(**item) for item in items)
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The model file's ``controller`` table."""
        out: dict[str, Any] = {}
        for key in ("derivative_filter_hz", "amplifier_hz", "delay_s", "sensor_node"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.delay_s is not None or self.pade_order != 3:
            out["pade_order"] = self.pade_order
        if self.lowpass:
            out["lowpass"] = [
                {"hz": f.hz, "order": f.order, "damping": f.damping}
                for f in self.lowpass
            ]
        if self.notch:
            out["notch"] = [
                {
                    k: v
                    for k, v in (
                        ("hz", f.hz),
                        ("width_hz", f.width_hz),
                        ("depth", f.depth),
                    )
                    if v is not None
                }
                for f in self.notch
            ]
        if self.transfer is not None:
            out["transfer"] = dict(self.transfer)
        if self.state_space is not None:
            out["state_space"] = dict(self.state_space)
        if self.free:
            out["free"] = list(self.free)
        return out

    # --- free corners ---

    def corners(self) -> dict[str, tuple[int, float]]:
        """Every corner that can be freed: name -> (factor index, corner [Hz]), the
        factor index -1 for the derivative filter (the order of the gain vector)."""
        out: dict[str, tuple[int, float]] = {}
        if self.derivative_filter_hz is not None:
            out["derivative_filter_hz"] = (-1, float(self.derivative_filter_hz))
        k = 0
        if self.amplifier_hz is not None:
            out["amplifier_hz"] = (k, float(self.amplifier_hz))
            k += 1
        for i, f in enumerate(self.lowpass):
            out[f"lowpass{i + 1}_hz"] = (k, float(f.hz))
            k += 1
        for i, n in enumerate(self.notch):
            out[f"notch{i + 1}_hz"] = (k, float(n.hz))
            k += 1
        return out

    def free_corners(self) -> list[tuple[str, int, float]]:
        """The freed corners as (name, factor index, corner [Hz]), in gain-vector
        order."""
        return [(name, k, hz) for name, (k, hz) in self.corners().items()
                if name in self.free]  # fmt: skip

    def with_corners(self, values: Mapping[str, float]) -> Controller:
        """This controller with corners set to ``values`` (name -> Hz, names as in
        :meth:`corners`); a notch keeps its relative width."""
        known = self.corners()
        for name in values:
            if name not in known:
                raise ValueError(
                    f"corner {name!r} is not in this controller; it has "
                    f"{', '.join(known) or 'none'}"
                )
        kw: dict[str, Any] = {}
        for key in ("derivative_filter_hz", "amplifier_hz"):
            if key in values:
                kw[key] = float(values[key])
        kw["lowpass"] = tuple(
            replace(f, hz=float(values.get(f"lowpass{i + 1}_hz", f.hz)))
            for i, f in enumerate(self.lowpass)
        )
        notches = []
        for i, n in enumerate(self.notch):
            hz = float(values.get(f"notch{i + 1}_hz", n.hz))
            notches.append(replace(n, hz=hz, width_hz=n.width_hz * hz / n.hz))
        kw["notch"] = tuple(notches)
        return replace(self, **kw)

    # --- checks and realization ---

    def validate(self, where: str, node: int, n_nodes: int) -> None:
        """Check every field; ``node`` is the bearing's node. Raises ModelError."""
        if self.derivative_filter_hz is not None:
            _positive(f"{where}.derivative_filter_hz", self.derivative_filter_hz, "Hz")
        if self.amplifier_hz is not None:
            _positive(f"{where}.amplifier_hz", self.amplifier_hz, "Hz")
        if self.delay_s is not None:
            tau = _number(f"{where}.delay_s", self.delay_s)
            if tau < 0.0:
                raise ModelError(f"{where}.delay_s must be >= 0 [s], got {tau}")
        _integer(f"{where}.pade_order", self.pade_order, 1, MAX_PADE_ORDER)
        if self.sensor_node is not None:
            _integer(f"{where}.sensor_node", self.sensor_node, 0, n_nodes - 1)
        for i, f in enumerate(self.lowpass):
            if not isinstance(f, Lowpass):
                raise ModelError(f"{where}.lowpass[{i}] must be a Lowpass, got {f!r}")
            f._validate(f"{where}.lowpass[{i}]")
        for i, n in enumerate(self.notch):
            if not isinstance(n, Notch):
                raise ModelError(f"{where}.notch[{i}] must be a Notch, got {n!r}")
            n._validate(f"{where}.notch[{i}]")
        if self.transfer is not None:
            self._transfer_polynomials(where)
        if self.state_space is not None:
            self._state_space(where)
        known = self.corners()
        for i, name in enumerate(self.free):
            if name not in known:
                raise ModelError(
                    f"{where}.free[{i}] = {name!r} is not a corner of this controller; "
                    f"allowed: {', '.join(known) or 'none (it has no corner)'}"
                )
            if name in self.free[:i]:
                raise ModelError(f"{where}.free[{i}] = {name!r} is listed twice")
        with np.errstate(all="ignore"):
            factors = self._factors(where)
        for A, b, c, d in factors:
            finite = [np.isfinite(x).all() for x in (A, b, c)] + [math.isfinite(d)]
            if not all(finite):
                raise ModelError(
                    f"{where}: the filters' realization is not finite (a transfer or "
                    "filter coefficient too large or too small for double precision)"
                )
        states = sum(a.shape[0] for a, _, _, _ in factors)
        if states > MAX_FILTER_ORDER:
            raise ModelError(
                f"{where}: the filters have {states} states; at most {MAX_FILTER_ORDER}"
            )

    def _transfer_polynomials(self, where: str) -> tuple[np.ndarray, np.ndarray]:
        tf = self.transfer
        w = f"{where}.transfer"
        if not isinstance(tf, Mapping):
            raise ModelError(f"{w} must be a table with num and den, got {tf!r}")
        _check_keys(w, tf, {"num", "den"}, {"num", "den"})
        polys = []
        for key in ("num", "den"):
            v = tf[key]
            if not isinstance(v, (list, tuple)) or not v:
                raise ModelError(
                    f"{w}.{key} must be a non-empty list of numbers, got {v!r}"
                )
            polys.append(
                np.array([_number(f"{w}.{key}[{i}]", x) for i, x in enumerate(v)])
            )
        num, den = polys
        den = np.trim_zeros(den, "f")
        num = np.trim_zeros(num, "f")
        if den.size == 0:
            raise ModelError(f"{w}.den must not be all zero")
        if num.size > den.size:
            raise ModelError(
                f"{w} must be proper: num has degree {num.size - 1} > den's "
                f"{den.size - 1}"
            )
        return (num if num.size else np.zeros(1)), den

    def _state_space(
        self, where: str
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        ss = self.state_space
        w = f"{where}.state_space"
        if not isinstance(ss, Mapping):
            raise ModelError(f"{w} must be a table with a, b, c, d, got {ss!r}")
        _check_keys(w, ss, {"a", "b", "c"}, {"a", "b", "c", "d"})
        try:
            a = np.array(ss["a"], dtype=float)
            b = np.array(ss["b"], dtype=float).ravel()
            c = np.array(ss["c"], dtype=float).ravel()
            d = float(ss.get("d", 0.0))
        except (TypeError, ValueError):
            raise ModelError(f"{w}: a, b, c, d must be numbers") from None
        n = b.size
        if a.shape != (n, n) or c.size != n or n == 0:
            raise ModelError(
                f"{w} must have a (n x n), b (n), c (n) with n >= 1, got a {a.shape}, "
                f"b ({b.size}), c ({c.size})"
            )
        if not (
            np.all(np.isfinite(a))
            and np.all(np.isfinite(b))
            and np.all(np.isfinite(c))
            and math.isfinite(d)
        ):
            raise ModelError(f"{w} must be finite")
        return a, b, c, d

    def _factors(
        self, where: str = "controller"
    ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """F's factors as (A, b, c, d), in series order."""
        out = []
        if self.amplifier_hz is not None:
            w = 2.0 * math.pi * self.amplifier_hz
            out.append(_companion(np.array([w]), np.array([1.0, w])))
        filters: list[Lowpass | Notch] = [*self.lowpass, *self.notch]
        for f in filters:
            out.append(_companion(*f.polynomials()))
        if self.delay_s is not None and self.delay_s > 0.0:
            c = pade_coefficients(self.pade_order)
            powers = self.delay_s ** np.arange(c.size)
            num = (c * powers * (-1.0) ** np.arange(c.size))[::-1]  # N(-s tau)
            den = (c * powers)[::-1]  # N(s tau), descending
            out.append(_companion(num, den))
        if self.transfer is not None:
            out.append(_companion(*self._transfer_polynomials(where)))
        if self.state_space is not None:
            out.append(self._state_space(where))
        return out

    def realization(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, float]:
        """(w_d [rad/s], A, b, c, d) for the core: F(s) = c (sI - A)^-1 b + d in series
        form, w_d infinite for an ideal derivative."""
        A = np.zeros((0, 0))
        b = np.zeros(0)
        c = np.zeros(0)
        d = 1.0
        for Af, bf, cf, df in self._factors():
            # series: first (A, b, c, d), then (Af, bf, cf, df)
            n, m = A.shape[0], Af.shape[0]
            A2 = np.zeros((n + m, n + m))
            A2[:n, :n] = A
            A2[n:, :n] = np.outer(bf, c)
            A2[n:, n:] = Af
            b = np.concatenate([b, bf * d])
            c = np.concatenate([df * c, cf])
            d = df * d
            A = A2
        w_d = (
            math.inf
            if self.derivative_filter_hz is None
            else 2.0 * math.pi * self.derivative_filter_hz
        )
        return w_d, A, b, c, d

    def transfer_function(
        self, s: complex | np.ndarray, kp: float, kd: float, ki: float = 0.0
    ) -> np.ndarray:
        """C(s) at s [rad/s] (evaluated from the realization, for plots and checks)."""
        w_d, A, b, c, d = self.realization()
        s = np.atleast_1d(np.asarray(s, complex))
        F = np.full(s.shape, d, complex)
        if A.size:
            eye = np.eye(A.shape[0])
            F = F + np.array([c @ np.linalg.solve(x * eye - A, b) for x in s])
        deriv = s if math.isinf(w_d) else s * w_d / (s + w_d)
        return F * (kp + ki / s + kd * deriv)


def _plain(v: Any) -> Any:
    """Nested lists of the numbers in v (tuples and arrays become lists)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _companion(
    num: np.ndarray, den: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Controllable companion form of a proper num(s) / den(s) (descending), in
    the frequency-scaled variable s / w0 (w0 the geometric mean of the poles'
    moduli), so that its entries and eigenvectors stay well-conditioned even for
    a Pade delay of microseconds: A = w0 A~, b = w0 b~, c = c~."""
    den = np.asarray(den, float)
    num = np.asarray(num, float)
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num]) / den[0]
    den = den / den[0]
    w0 = abs(den[-1]) ** (1.0 / n) if n and den[-1] != 0.0 else 1.0
    # den(w0 x) / w0^n = sum_k den[k] w0^-k x^(n-k): coefficients in x, descending
    scale = w0 ** -np.arange(n + 1, dtype=float)
    den_x, num_x = den * scale, num * scale
    d = float(num_x[0])
    r = num_x[1:] - d * den_x[1:]  # strictly proper remainder, descending
    A = np.zeros((n, n))
    b = np.zeros(n)
    if n:
        A[0, :] = -den_x[1:]
        A[1:, :-1] = np.eye(n - 1)
        b[0] = 1.0
    return w0 * A, w0 * b, r.copy(), d


def controllers_tuple(items: Sequence[Controller | None]) -> list[Any]:
    """The core's controllers argument: every bearing's (w_d [rad/s], factors of F,
    sensor node, free corners as (factor, Hz)) (an absent controller is the ideal
    PID)."""
    out = []
    for c in items:
        c = c or Controller()
        w_d = (
            math.inf
            if c.derivative_filter_hz is None
            else 2.0 * math.pi * c.derivative_filter_hz
        )
        sensor = -1 if c.sensor_node is None else int(c.sensor_node)
        free = [(k, hz) for _, k, hz in c.free_corners()]
        out.append((w_d, c._factors(), sensor, free))
    return out
