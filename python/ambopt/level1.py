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
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core
from ambopt.checks import RPM, check_count, check_speed
from ambopt.errors import NumericalError

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["Level1Result", "level1"]

# Largest |Q| [N/m] (the core's limit on a support coefficient).
MAX_Q = 1e14
# The continuation's guard (as the core's speed continuation, sensitivity.hpp):
# a corrected eigenvalue may differ from its prediction by this fraction of the
# predicted change.
GUARD = 0.25
MAX_HALVINGS = 8
NEWTON_STEPS = 40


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
        Q [N/m] at which the screened mode's log decrement is zero; None if its
        real part does not reach zero (Q does not destabilize it).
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

    @property
    def log_decrements(self) -> np.ndarray:
        """-2 pi Re lambda / |Im lambda| of every branch, shape (len(q), n_modes)
        (inf for a non-oscillating mode)."""
        lam = self.eigenvalues
        with np.errstate(divide="ignore"):
            return -2.0 * np.pi * lam.real / np.abs(lam.imag)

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
                f"{q:12.5g}" + "".join(f"{d:9.4f}" for d in self.log_decrements[i])
            )
        q0 = "not reached" if self.q0 is None else f"{self.q0:.6g} N/m"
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

    Returns
    -------
    Level1Result

    Raises
    ------
    ValueError
        For a node, Q, weight, count or mode out of range.
    NumericalError
        If the continuation cannot follow the modes.
    """
    speed = check_speed(speed_rpm)
    n_nodes = system.n_nodes
    nodes_t = _nodes(nodes, n_nodes)
    w = _weights(weights, len(nodes_t))
    qs = _q_values(q)
    count = check_count("n_modes", n_modes, 2 * system.n_dof)
    base = system.modes(speed, kp, kd, count, ki=ki)
    if mode not in base.labels:
        raise ValueError(
            f"mode must be one of the retained modes ({', '.join(base.labels)}), "
            f"got {mode!r}; raise n_modes to retain it"
        )
    path = _Path(system, speed * RPM, base.gains, nodes_t, w)
    state = path.start(base.eigenvalues, base.vectors, base.left)
    rows = np.empty((len(qs), len(base)), complex)
    for i, qi in enumerate(qs):
        state = path.advance(state, float(qi))
        rows[i] = state.values
    target = base.labels.index(mode)
    q0 = path.root(path.start(base.eigenvalues, base.vectors, base.left), target)
    return Level1Result(
        float(speed), base.gains, nodes_t, w, qs, rows, base.labels, mode, q0
    )


@dataclass
class _State:
    q: float
    values: np.ndarray
    vectors: np.ndarray
    left: np.ndarray | None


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
        tol = GUARD * np.abs(predicted - values) + 1e-10 * np.abs(values)
        if not (ok.all() and np.all(np.abs(new - predicted) <= tol)):
            return None
        out_left = np.array(c.left) if np.asarray(c.left).size else None
        return _State(q, new, np.array(c.vectors), out_left)

    def advance(self, s: _State, q: float, keep: np.ndarray | None = None) -> _State:
        """s continued to q, halving the step where the guard asks."""
        keep = np.arange(len(s.values)) if keep is None else keep
        if q == s.q:
            return s
        steps = 1
        for _ in range(MAX_HALVINGS + 1):
            cur, ok = s, True
            for k in range(1, steps + 1):
                nxt = self._correct(cur, s.q + (q - s.q) * k / steps, keep)
                if nxt is None:
                    ok = False
                    break
                cur = nxt
            if ok:
                return cur
            steps *= 2
        raise NumericalError(
            f"the continuation in Q could not follow the modes from Q = {s.q:.6g} "
            f"to {q:.6g} N/m in {steps // 2} steps (a mode crossing or a "
            "degenerate pair)"
        )

    def root(self, s: _State, target: int) -> float | None:
        """Q where Re lambda of mode `target` is zero (Newton on the
        continuation), or None if Q does not move it there."""
        keep = np.array([target])
        cur = _State(s.q, s.values[keep], s.vectors[:, keep],
                     None if s.left is None else s.left[:, keep])  # fmt: skip
        one = np.array([0])
        for it in range(NEWTON_STEPS):
            lam = complex(cur.values[0])
            dre = float(self.slope(cur)[0].real)
            if it == 0 and not (dre > 0.0 or (dre < 0.0 and lam.real > 0.0)):
                return None  # Q > 0 moves the mode away from the stability edge
            if dre == 0.0:
                return None
            dq = -lam.real / dre
            if abs(cur.q + dq) > MAX_Q:
                return None
            cur = self.advance(cur, cur.q + dq, one)
            lam = complex(cur.values[0])
            if abs(lam.real) <= 1e-13 * abs(lam) or abs(dq) <= 1e-13 * max(
                abs(cur.q), 1.0
            ):
                return float(cur.q)
        raise NumericalError(
            f"Newton's method for Q0 did not converge in {NEWTON_STEPS} steps"
        )


def _nodes(nodes: Sequence[int], n_nodes: int) -> tuple[int, ...]:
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


def _q_values(q: Sequence[float] | np.ndarray) -> np.ndarray:
    qs = np.atleast_1d(np.asarray(q, float))
    if qs.ndim != 1 or len(qs) == 0:
        raise ValueError("q must list at least one value [N/m]")
    if not (np.all(np.isfinite(qs)) and np.all(np.abs(qs) <= MAX_Q)):
        bad = qs[~(np.isfinite(qs) & (np.abs(qs) <= MAX_Q))][0]
        raise ValueError(f"q must be finite with |q| <= {MAX_Q:g} N/m, got {bad}")
    return np.sort(qs)
