"""API 617 Level-I stability screening: the log decrement versus an applied
destabilizing cross-coupling Q, and the Q0 at which it reaches zero.

Q is applied as a passive cross-coupled support (:class:`~ambopt.model.
PassiveBearing`) at each chosen node (the impellers), k_yz = w_n Q, k_zy = -w_n Q
(``weights`` w_n, default 1 each: the same Q at every node): in complex coordinates
-j w_n Q on the diagonal of K at the node's displacement DOF. A positive Q drives
forward whirl unstable.

Nothing is solved on a grid. The retained modes at Q = 0 (the rotor's own supports)
are continued in Q: a first-order prediction from

    d lambda / d Q = -w^T (dK/dQ) u = j sum_n w_n u_n w_n^left,

for the normalization w^T T'(lambda) u = 1 (eq. 2-13; w = u for a symmetric rotor,
paper eq. 2-19 with dK/dQ for dK/dk), then the core's Newton correction on the band
system (``_core.correct_modes``) with the guard of the speed continuation (a step
whose correction is large against the predicted change is halved). Modes keep the
label they have at Q = 0 (label by continuity). Q0 is the root of Re lambda(Q) = 0
of the screened mode (the first forward mode, 1F), found by Newton's method on that
continuation, with the same exact derivative.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import MAX_COEFFICIENT, RPM, check_count, check_speed
from ambopt.errors import NumericalError

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["Level1Result", "level1"]

# The continuation's guard (as the core's speed continuation, sensitivity.hpp):
# a corrected eigenvalue may differ from its prediction by this fraction of the
# predicted change.
GUARD = 0.25
GUARD_FLOOR = 1e-8
MIN_STEP_EXPONENT = 24  # the smallest step: 2^-24 of the interval
NEWTON_STEPS = 60
MARCH_STEPS = 200  # steps towards the first sign change (they double: ample)


@dataclass(frozen=True)
class Level1Result:
    """Log decrements versus the applied cross-coupling Q, and Q0.

    Attributes
    ----------
    speed_rpm : float
        Rotor speed [rpm].
    gains : ndarray
        The gain vector.
    nodes : tuple of int
        Nodes where Q is applied.
    weights : ndarray
        Share of Q at each node (k_yz = w_n Q).
    q : ndarray
        Applied cross-coupling [N/m], ascending.
    eigenvalues : ndarray of complex, shape (len(q), n_modes)
        The continued modes [rad/s], column k the branch labelled ``labels[k]``
        at Q = 0.
    labels : list of str
        Labels of the branches (at Q = 0).
    mode : str
        The screened mode (default 1F).
    q0 : float or None
        The smallest Q >= 0 [N/m] at which the screened mode's log decrement is
        zero (0 if it is unstable without applied Q); None if it stays stable up
        to ``q_max``.
    q_max : float
        The end of the search for Q0 [N/m].
    """

    speed_rpm: float
    gains: np.ndarray
    nodes: tuple[int, ...]
    weights: np.ndarray
    q: np.ndarray
    eigenvalues: np.ndarray
    labels: list[str]
    mode: str
    q0: float | None
    q_max: float

    def to_pandas(self) -> Any:
        """One row per (Q, branch).

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.level1_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def log_decrements(self) -> np.ndarray:
        """-2 pi Re lambda / |Im lambda| of every branch, shape (len(q), n_modes);
        +-inf for a non-oscillating mode (|Im lambda| <= 0.02 |Re lambda|, as the
        labels' R: its Im is round-off)."""
        lam = self.eigenvalues
        with np.errstate(divide="ignore", invalid="ignore"):
            out = -2.0 * np.pi * lam.real / np.abs(lam.imag)
        still = np.abs(lam.imag) <= 0.02 * np.abs(lam.real)
        out[still] = np.copysign(np.inf, -lam.real[still])
        return out

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Damped frequencies |Im lambda| / 2 pi [Hz], shape (len(q), n_modes)."""
        return np.abs(self.eigenvalues.imag) / (2 * math.pi)

    @property
    def log_decrement(self) -> np.ndarray:
        """The screened mode's log decrement at each Q."""
        return self.log_decrements[:, self.labels.index(self.mode)]

    def to_dict(self) -> dict[str, Any]:
        """``{"rows": [{"q", "log_dec", "label"}, ...], "q0", ...}``: the screened
        mode's log decrement per Q [N/m], Q0 [N/m] (None: not reached), and every
        branch's log decrements under ``"modes"``."""
        ld = self.log_decrement
        return {
            "speed_rpm": self.speed_rpm,
            "nodes": list(self.nodes),
            "weights": self.weights.tolist(),
            "rows": [
                {"q": float(q), "log_dec": _finite(d), "label": self.mode}
                for q, d in zip(self.q, ld)
            ],
            "q0": self.q0,
            "q_max": self.q_max,
            "modes": {
                lab: [_finite(d) for d in self.log_decrements[:, k]]
                for k, lab in enumerate(self.labels)
            },
        }

    def table(self) -> str:
        """Readable table: Q, then the log decrement of every branch."""
        head = f"{'Q [N/m]':>12}" + "".join(f"{lab:>9}" for lab in self.labels)
        lines = [
            f"API 617 Level I at {self.speed_rpm:g} rpm, Q at nodes "
            f"{', '.join(map(str, self.nodes))}: log decrements",
            head,
        ]
        for i, q in enumerate(self.q):
            lines.append(
                f"{q:12.5g}" + "".join(f" {d:8.4g}" for d in self.log_decrements[i])
            )
        q0 = (
            f"not reached up to {self.q_max:.4g} N/m"
            if self.q0 is None
            else f"{self.q0:.6g} N/m"
        )
        lines.append(f"Q0 ({self.mode} log decrement = 0): {q0}")
        return "\n".join(lines)

    def plot(self, path: Any = None, ax: Any = None) -> Any:
        """Log decrement versus Q of every branch, the screened one bold and Q0
        marked (matplotlib); written to ``path`` if given."""
        from ambopt.plot import plot_level1

        return plot_level1(self, path, ax)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def level1(
    system: RotorSystem,
    speed_rpm: float,
    nodes: Sequence[int],
    q: Sequence[float] | np.ndarray,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    ki: Gains | None = None,
    n_modes: int = 6,
    weights: Sequence[float] | None = None,
    mode: str = "1F",
    q_max: float | None = None,
) -> Level1Result:
    """API 617 Level-I screening: log decrements versus applied cross-coupling.

    Parameters
    ----------
    system : RotorSystem
        The assembled rotor (its own passive supports stay).
    speed_rpm : float
        Rotor speed [rpm] (e.g. the maximum continuous speed).
    nodes : sequence of int
        Nodes where Q acts (the impellers, or the mid-span).
    q : sequence of float
        Applied cross-coupling values [N/m] to report (any order; reported
        ascending).
    kp, kd, ki : sequence of float, optional
        Gains per bearing (default: the model's).
    n_modes : int, optional
        Retained modes continued in Q (the smallest |lambda|; default 6).
    weights : sequence of float, optional
        Q's share at each node, k_yz = w_n Q (default: 1 at every node).
    mode : str, optional
        The mode screened for Q0 (default "1F", the first forward mode).
    q_max : float, optional
        Q0 is searched in [0, q_max] N/m (default: where the largest weight x Q
        is 1000 times the stiffest bearing's |k_y| + kappa |kp| or support's |k|;
        q0 is None if the mode is still stable there). 0 if the mode is unstable
        at Q = 0.

    Returns
    -------
    Level1Result

    Raises
    ------
    ValueError
        For a node, Q, weight, count or mode out of range.
    NumericalError
        Not for a branch the continuation cannot follow: that mode's column is
        NaN from there on, with a warning (Q0 is still searched for ``mode``).
    """
    speed = check_speed(speed_rpm)
    n_nodes = system.n_nodes
    nodes_t = _nodes(nodes, n_nodes)
    w = _weights(weights, len(nodes_t))
    qs = _q_values(q, w)
    count = check_count("n_modes", n_modes, system.max_modes)
    base = system.modes(speed, kp, kd, count, ki=ki)
    if mode not in base.labels:
        raise ValueError(
            f"mode must be one of the retained modes ({', '.join(base.labels)}), "
            f"got {mode!r}; raise n_modes (--modes) to retain it"
        )
    path = _Path(system, speed * RPM, base.gains, nodes_t, w)
    rows = _continue_rows(path, base, qs)
    target = base.labels.index(mode)
    limit = _q_max(system, base.gains, q_max, w)
    try:
        q0 = path.root(
            path.start(base.eigenvalues, base.vectors, base.left), target, limit
        )
    except NumericalError as exc:
        warnings.warn(f"Q0 not found (q0 = None): {exc}", stacklevel=2)
        q0 = None
    return Level1Result(
        float(speed), base.gains, nodes_t, w, qs, rows, base.labels, mode, q0, limit
    )


def _continue_rows(path: _Path, base: Any, qs: np.ndarray) -> np.ndarray:
    """The retained modes continued along the reported Q values, all together;
    after a failure of the joint step each mode alone, so that one branch the
    continuation cannot follow (a crossing of two modes it does not screen)
    loses only its own column: NaN from there on, with a warning naming it."""
    n = len(base)
    rows = np.full((len(qs), n), complex(np.nan, np.nan))
    state = path.start(base.eigenvalues, base.vectors, base.left)
    single: list[_State | None] | None = None  # per mode, after a joint failure
    lost = []
    for i, qi in enumerate(qs):
        if single is None:
            try:
                state = path.advance(state, float(qi))
                rows[i] = state.values
                continue
            except NumericalError:
                single = [state.mode(k) for k in range(n)]
        for k, sk in enumerate(single):
            if sk is None:
                continue
            try:
                nxt = path.advance(sk, float(qi))
            except NumericalError:
                single[k] = None
                lost.append(f"{base.labels[k]} past Q = {sk.q:.6g} N/m")
                continue
            single[k] = nxt
            rows[i, k] = nxt.values[0]
    if lost:
        warnings.warn(
            "the continuation in Q could not follow "
            + ", ".join(lost)
            + " (a mode crossing or a degenerate pair): NaN from there on",
            stacklevel=3,
        )
    return rows


@dataclass
class _State:
    q: float
    values: np.ndarray
    vectors: np.ndarray
    left: np.ndarray | None

    def mode(self, k: int) -> _State:
        """Mode k alone."""
        left = None if self.left is None else self.left[:, [k]]
        return _State(self.q, self.values[[k]], self.vectors[:, [k]], left)


class _Path:
    """Eigenpairs continued in Q at one speed and gains."""

    def __init__(
        self,
        system: RotorSystem,
        omega: float,
        gains: np.ndarray,
        nodes: tuple[int, ...],
        weights: np.ndarray,
    ) -> None:
        self._core = system._core
        self._omega = omega
        self._gains = gains
        self._dofs = 2 * np.asarray(nodes)
        self._weights = weights
        self._nodes = np.asarray(nodes, float)

    def _rotor(self, q: float) -> Any:
        rows = np.zeros((len(self._nodes), 5))
        rows[:, 0] = self._nodes
        rows[:, 3] = self._weights * q  # k_yz
        return self._core.with_supports(rows)

    def start(
        self, values: np.ndarray, vectors: np.ndarray | None, left: np.ndarray | None
    ) -> _State:
        assert vectors is not None
        return _State(0.0, np.array(values), np.array(vectors), left)

    def slope(self, s: _State) -> np.ndarray:
        """d lambda / d Q of every mode [rad/s per N/m]."""
        u = s.vectors[self._dofs]
        w = u if s.left is None else s.left[self._dofs]
        return 1j * (self._weights[:, None] * u * w).sum(axis=0)

    def _correct(self, s: _State, q: float, keep: np.ndarray) -> _State | None:
        """The modes `keep` of s corrected at q from the first-order prediction, or
        None if the guard rejects the step."""
        values, vectors = s.values[keep], s.vectors[:, keep]
        left = None if s.left is None else s.left[:, keep]
        predicted = values + self.slope(_State(s.q, values, vectors, left)) * (q - s.q)
        c = _core.correct_modes(
            self._rotor(q), self._omega, self._gains, predicted, vectors, False
        )
        new = np.array(c.values)
        ok = np.asarray(c.status) == 0
        # + a floor above the eigenvalues' own accuracy (1e-13 on the flywheel,
        # ~1e-9 on meshes of thousands of elements), far below a jump to another
        # branch
        tol = GUARD * np.abs(predicted - values) + GUARD_FLOOR * np.abs(values)
        if not (ok.all() and np.all(np.abs(new - predicted) <= tol)):
            return None
        out_left = np.array(c.left) if np.asarray(c.left).size else None
        return _State(q, new, np.array(c.vectors), out_left)

    def advance(self, s: _State, q: float, keep: np.ndarray | None = None) -> _State:
        """s continued to q in adaptive steps: a step the guard rejects is halved
        and retried, an accepted one lets the next grow by half (so a close
        approach of two branches costs small steps only where it is)."""
        keep = np.arange(len(s.values)) if keep is None else keep
        span = q - s.q
        if span == 0.0:
            return s
        cur, h = s, span
        smallest = abs(span) * 2.0**-MIN_STEP_EXPONENT
        while cur.q != q:
            h = span / abs(span) * min(abs(h), abs(q - cur.q))
            nxt = self._correct(cur, q if abs(q - cur.q) <= abs(h) else cur.q + h, keep)
            if nxt is None:
                h /= 2.0
                if abs(h) < smallest:
                    raise NumericalError(
                        f"the continuation in Q could not follow the modes past Q = "
                        f"{cur.q:.6g} N/m (on the way to {q:.6g}): steps below "
                        f"{abs(h):.3g} N/m were rejected (a mode crossing or a "
                        "degenerate pair)"
                    )
                continue
            cur, h = nxt, 1.5 * h
        return cur

    def root(self, s: _State, target: int, q_max: float) -> float | None:
        """The smallest Q in [0, q_max] where Re lambda of mode `target` reaches
        zero, or None if it stays negative there.

        Marching in Q along the continuation, each step the Newton step to
        Re lambda = 0 when the slope drives the mode towards it (else a step that
        doubles), until the sign changes; then Newton inside the bracket, kept
        there by bisection."""
        keep = np.array([0])
        a = _State(s.q, s.values[[target]], s.vectors[:, [target]],
                   None if s.left is None else s.left[:, [target]])  # fmt: skip
        if a.values[0].real >= 0.0:
            return 0.0  # unstable without applied Q: no margin
        step = q_max / 1024.0
        b: _State | None = None
        for _ in range(MARCH_STEPS):
            if b is not None:
                break
            dre = float(self.slope(a)[0].real)
            newton = -a.values[0].real / dre if dre > 0.0 else math.inf
            dq = min(newton * 1.02, 2.0 * step, q_max - a.q)  # aim just past it
            if dq <= 0.0:
                return None
            nxt = self.advance(a, a.q + dq, keep)
            step = dq
            if nxt.values[0].real >= 0.0:
                b = nxt
            else:
                a = nxt
                if a.q >= q_max:
                    return None
        if b is None:
            raise NumericalError(
                f"no sign change of Re lambda found in {MARCH_STEPS} steps up to Q = "
                f"{a.q:.6g} N/m"
            )
        for _ in range(NEWTON_STEPS):  # Newton in [a.q, b.q], from the nearer end
            near = a if -a.values[0].real <= b.values[0].real else b
            dre = float(self.slope(near)[0].real)
            q = near.q - near.values[0].real / dre if dre != 0.0 else math.nan
            if not a.q < q < b.q:
                q = 0.5 * (a.q + b.q)
            step = abs(q - near.q)
            mid = self.advance(near, q, keep)
            lam = complex(mid.values[0])
            if (
                abs(lam.real) <= 1e-13 * abs(lam)
                or step <= 1e-12 * abs(q)
                or b.q - a.q <= 1e-13 * b.q
            ):
                return float(mid.q)
            if lam.real < 0.0:
                a = mid
            else:
                b = mid
        raise NumericalError(
            f"Q0 was not resolved in {NEWTON_STEPS} Newton steps in "
            f"[{a.q:.6g}, {b.q:.6g}] N/m"
        )


def _q_max(
    system: RotorSystem, gains: np.ndarray, q_max: float | None, weights: np.ndarray
) -> float:
    """The end of the Q0 search [N/m]: given, or 1000 x the stiffest support."""
    if q_max is not None:
        v = float(q_max)
        if not (math.isfinite(v) and 0.0 < v <= MAX_COEFFICIENT / float(weights.max())):
            raise ValueError(
                f"q_max must be in (0, {MAX_COEFFICIENT / float(weights.max()):g}] N/m "
                f"(|k_yz| = weight x Q <= {MAX_COEFFICIENT:g}), got {q_max}"
            )
        return v
    model = system.model
    stiff = [abs(b.position_stiffness) + b.kappa * abs(gains[i])
             for i, b in enumerate(model.bearings)]  # fmt: skip
    stiff += [abs(p.stiffness) for p in model.passive_bearings]
    largest = max(stiff, default=0.0) or 1e6
    # k_yz = weight x Q up to 1000 x the stiffest support
    return min(1e3 * largest, MAX_COEFFICIENT) / float(weights.max())


def _nodes(nodes: Sequence[int], n_nodes: int) -> tuple[int, ...]:
    if isinstance(nodes, bool):
        raise ValueError(f"nodes must be integers, got {nodes!r}")
    if isinstance(nodes, (int, np.integer)):
        nodes = [int(nodes)]
    out = []
    for n in nodes:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise ValueError(f"nodes must be integers, got {n!r}")
        if not 0 <= int(n) < n_nodes:
            raise ValueError(f"nodes must be in [0, {n_nodes - 1}], got {n}")
        out.append(int(n))
    if not out:
        raise ValueError("nodes must name at least one node, got none")
    if len(set(out)) != len(out):
        raise ValueError(f"nodes must be distinct, got {out}")
    return tuple(out)


def _weights(weights: Sequence[float] | None, n: int) -> np.ndarray:
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, float)
    if w.shape != (n,):
        raise ValueError(f"weights must have {n} entries (one per node), got {w.shape}")
    if not (np.all(np.isfinite(w)) and np.all(w > 0.0)):
        raise ValueError(f"weights must be finite and > 0, got {w.tolist()}")
    return w


def _q_values(q: Sequence[float] | np.ndarray, weights: np.ndarray) -> np.ndarray:
    try:
        qs = np.atleast_1d(np.asarray(q, float))
    except (TypeError, ValueError):
        raise ValueError(f"q must be a list of numbers [N/m], got {q!r}") from None
    if qs.ndim != 1:
        raise ValueError(f"q must be a 1-D list of values [N/m], got shape {qs.shape}")
    if len(qs) == 0:
        raise ValueError("q must list at least one value [N/m], got none")
    limit = MAX_COEFFICIENT
    if np.all(np.isfinite(qs)) and float(np.abs(qs).max() * weights.max()) > limit:
        worst = float(qs[np.argmax(np.abs(qs))])
        raise ValueError(
            f"q must be within +-{limit / float(weights.max()):g} N/m (|k_yz| = "
            f"weight x q <= {limit:g}, the support limit), got {worst}"
        )
    if not (np.all(np.isfinite(qs)) and np.all(np.abs(qs) <= limit)):
        bad = qs[~(np.isfinite(qs) & (np.abs(qs) <= limit))][0]
        raise ValueError(f"q must be finite with |q| <= {limit:g} N/m, got {bad}")
    return np.sort(qs)
