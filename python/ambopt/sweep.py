"""Gain schedules: PD-gain optimizations over many speeds x weight sets.

Every point (speed, weight set) runs one of the methods of
:func:`ambopt.optimize.optimize` ("paper", "armijo" or "lbfgsb") with its stopping
rules, and gets the result of a single optimization. All points of a sweep advance
in lockstep, each round one batched call of the compiled core
(``_core.evaluate_batch``: mode continuation, energy certificate, J and its
gradient for every active point, on C++ threads). The paper's method and Armijo are
lockstep loops here (:func:`_descend`); L-BFGS-B keeps scipy's control flow, so each
of its points is an ``optimize()`` on a thread of its own whose evaluations are
gathered into the same batched calls (:mod:`ambopt.lockstep`). The start modes at
each speed are continued along the speed list from one Krylov solve at the first
speed; with ``warm_start`` each point starts instead from the previous speed's
optimum (:func:`_warm`).

Finished points are appended to a checkpoint file (JSON lines) as they finish;
``resume=True`` skips the points already there, so a killed sweep loses at most the
points that were still descending, and gives the same table as an uninterrupted one
(each point's descent does not depend on the others).

Beyond one machine: with ``client=`` (a ``dask.distributed.Client``) the points are
split into chunks, each a Dask task that rebuilds the model from its description
and runs the same lockstep descent on its worker; the start modes are computed
once, here, and shipped with the chunks, so the table is the local one, bit for
bit. Dask is optional (``pip install ambopt[dist]``).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ambopt import _core
from ambopt.errors import NumericalError
from ambopt.objective import PerformanceIndex, Weights, tracked_are_lowest
from ambopt.optimize import METHODS, _count, _positive, one_blas_thread, optimize

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["COLUMNS", "GainSchedule", "sweep"]

RPM = math.pi / 30.0
COLUMNS = (
    "weight_set", "speed_rpm", "kp1", "kp2", "kd1", "kd2", "J", "iterations",
    "converged", "reason",
)  # fmt: skip


@dataclass(frozen=True)
class GainSchedule:
    """The optimized gains of a sweep, one row per (weight set, speed).

    Attributes
    ----------
    rows : list of dict
        Keys ``weight_set`` (index into ``weights``), ``speed_rpm``, ``kp1``..``kdN``,
        ``J``, ``iterations``, ``converged``, ``reason``; sorted by weight set, then
        speed.
    weights : list of Weights
    """

    rows: list[dict[str, Any]]
    weights: list[Weights]

    def table(self, weight_set: int = 0) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["weight_set"] == weight_set]

    def to_dict(self) -> dict[str, Any]:
        return {
            "weights": [w.to_dict() for w in self.weights],
            "rows": self.rows,
        }

    def save(self, path: str | Path) -> Path:
        """Write ``.csv``, ``.json`` or (with pyarrow) ``.parquet`` by the suffix."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".json":
            path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        elif suffix == ".csv":
            with path.open("w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
                writer.writeheader()
                writer.writerows(self.rows)
        elif suffix == ".parquet":
            try:
                import pyarrow as pa
                import pyarrow.parquet as pq
            except ImportError:
                raise ValueError(
                    "writing .parquet needs pyarrow (pip install pyarrow); use .csv "
                    "or .json"
                ) from None
            cols = {k: [r[k] for r in self.rows] for k in self.rows[0]}
            pq.write_table(pa.table(cols), path)
        else:
            raise ValueError(
                f"output must end in .csv, .json or .parquet, got '{path}'"
            )
        return path

    def plot(self, path: str | Path | None = None) -> Any:
        """P gains, D gains and J vs speed, a line per bearing and weight set."""
        from ambopt.plot import plot_schedule

        return plot_schedule(self, path)


def _key(row: dict[str, Any]) -> tuple[int, float]:
    return (int(row["weight_set"]), float(row["speed_rpm"]))


def _record(
    row: dict[str, Any],
    done: dict[tuple[int, float], dict[str, Any]],
    path: Path | None,
) -> None:
    """A finished point: into the table, and appended to the checkpoint file."""
    done[_key(row)] = row
    if path is not None:
        with path.open("a") as fh:
            fh.write(json.dumps(row) + "\n")


class _Settings(NamedTuple):
    """A sweep's settings, the same for every point (see :func:`sweep`)."""

    alpha: np.ndarray  # alpha_p per bearing, then alpha_d per bearing
    eps_r: float
    max_iter: int
    threads: int
    n_modes: int
    control: str
    z0: str
    method: str
    tol: float


# Each point's start: its gains and the retained modes there (_core.TrackedModes).
Starts = dict[tuple[int, float], tuple[np.ndarray, Any]]


def _start_modes(
    system: RotorSystem, speeds: np.ndarray, g0: np.ndarray, n_modes: int
) -> list[Any]:
    """The retained modes at g0 at every speed: one Krylov solve at the first
    speed, then continuation along the speeds (a fresh solve where it fails or the
    retained set changes)."""
    core = system._core
    out = []
    prev = None
    for speed in speeds:
        omega = float(speed) * RPM
        tracked = None
        if prev is not None:
            tracked = _core.track_modes(core, prev, omega, g0)
            if np.any(np.asarray(tracked.status)):
                tracked = None
        if tracked is None or not tracked_are_lowest(core, tracked, n_modes):
            values, vectors, *_ = _core.rotor_modes(core, omega, g0, True, n_modes)
            tracked = _core.correct_modes(core, omega, g0, values, vectors, True)
        out.append(tracked)
        prev = tracked
    return out


def sweep(
    system: RotorSystem,
    speeds_rpm: Sequence[float] | np.ndarray,
    weights: Weights | Sequence[Weights] | None = None,
    kp: Gains | None = None,
    kd: Gains | None = None,
    *,
    n_modes: int = 10,
    control: str = "kappa",
    z0: str = "impulse",
    method: str = "paper",
    alpha_p: float = 0.7,
    alpha_d: float = 5e-6,
    eps_r: float = 1e-3,
    tol: float = 1e-10,
    max_iter: int = 1000,
    threads: int = 0,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    client: Any = None,
    chunk_size: int | None = None,
    warm_start: bool = False,
) -> GainSchedule:
    """Optimize the PD gains at every speed [rpm] for every weight set.

    Each point runs ``method`` ("paper": the paper's steepest descent; "armijo":
    the same direction with the stability-safe backtracking line search; "lbfgsb":
    scipy's L-BFGS-B within the default gain bounds) from the start gains ``kp``,
    ``kd`` (default: the model's), with the same stopping rules as
    :func:`ambopt.optimize.optimize` and the same result at each point. A point
    whose start is unstable, or where a solve fails (NumericalError), is a row with
    ``converged`` False and the reason; the others go on.
    ``threads`` C++ threads evaluate the points of each iteration (0: all cores);
    the table does not
    depend on it. With ``checkpoint`` finished rows are appended to that file (JSON
    lines); ``resume`` reads it first and skips those points. ``progress`` is
    called with (finished points, all points). With ``client`` (a Dask client) the
    points run as Dask tasks of ``chunk_size`` points (default: a quarter of the
    points per worker).

    With ``warm_start`` the speeds run in the order given, and each point starts
    from the converged gains of the same weight set at the previous speed, with
    that point's eigenpairs (a fresh solve at its speed and final gains, Newton-
    corrected) continued to the new speed. The points of one speed (one per weight
    set) descend in lockstep; the table depends only on the rows before, so a
    resumed sweep gives the same table. Without it, every point starts from
    ``kp``, ``kd`` and the points are independent (all in lockstep, or on Dask).
    """
    speeds = np.asarray(speeds_rpm, dtype=float).reshape(-1)
    if speeds.size == 0 or not np.all(np.isfinite(speeds)):
        raise ValueError("speeds_rpm must be a non-empty list of finite speeds [rpm]")
    if np.unique(speeds).size != speeds.size:
        repeated = sorted({float(v) for v in speeds if np.sum(speeds == v) > 1})
        raise ValueError(
            f"speeds_rpm must not repeat a speed (a point is one speed and weight "
            f"set), got {repeated} more than once"
        )
    sets = [Weights.paper()] if weights is None else (
        [weights] if isinstance(weights, Weights) else list(weights)
    )  # fmt: skip
    if not sets or not all(isinstance(w, Weights) for w in sets):
        raise ValueError("weights must be a Weights or a non-empty list of Weights")
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
        raise ValueError(f"threads must be an integer >= 0, got {threads!r}")
    if not 0 <= int(threads) <= 1024:
        raise ValueError(f"threads must be in [0, 1024] (0: all cores), got {threads}")
    alpha = np.concatenate(
        [
            np.full(system.n_bearings, _positive("alpha_p", alpha_p)),
            np.full(system.n_bearings, _positive("alpha_d", alpha_d)),
        ]
    )
    eps_r = _positive("eps_r", eps_r)
    tol = _positive("tol", tol)
    max_iter = _count("max_iter", max_iter)
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if not isinstance(warm_start, bool):
        raise ValueError(f"warm_start must be True or False, got {warm_start!r}")
    if warm_start and client is not None:
        raise ValueError(
            "warm_start runs the speeds one after another: it cannot be combined "
            "with client (run the weight sets as separate sweeps instead)"
        )
    g0 = system.gains(kp, kd)
    nb = system.n_bearings
    # checks the conventions, n_modes and the weights' size once
    PerformanceIndex(
        system, float(speeds[0]), sets[0], n_modes, control, z0, g0[:nb], g0[nb:]
    )

    done: dict[tuple[int, float], dict[str, Any]] = {}
    path = None if checkpoint is None else Path(checkpoint)
    if path is not None and resume and path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                done[_key(row)] = row
    elif path is not None:
        path.write_text("")  # a new sweep
    points = [
        (w, float(s))
        for w in range(len(sets))
        for s in speeds
        if (w, float(s)) not in done
    ]
    total = len(sets) * speeds.size
    if progress:
        progress(len(done), total)
    if points:
        params = _Settings(
            alpha, eps_r, max_iter, int(threads), n_modes, control, z0, method, tol
        )
        if warm_start:
            _warm(system, speeds, points, sets, g0, params, path, done, progress, total)
        else:
            at = dict(zip(speeds.tolist(), _start_modes(system, speeds, g0, n_modes)))
            starts = {p: (g0, at[p[1]]) for p in points}
            if client is None:
                _run(system, points, sets, starts, params, path, done, progress, total)
            else:
                _distributed(
                    client, system, points, sets, starts, params, chunk_size, path,
                    done, progress, total,
                )  # fmt: skip
    rows = sorted(done.values(), key=_key)
    return GainSchedule(rows, sets)


def _warm(
    system: RotorSystem,
    speeds: np.ndarray,
    points: list[tuple[int, float]],
    sets: list[Weights],
    g0: np.ndarray,
    params: _Settings,
    path: Path | None,
    done: dict[tuple[int, float], dict[str, Any]],
    progress: Callable[[int, int], None] | None,
    total: int,
) -> None:
    """Warm-started sweep (see :func:`sweep`): speed by speed, each weight set's
    point from the previous speed's converged gains and eigenpairs."""
    n_modes, nb = params.n_modes, system.n_bearings
    todo = set(points)
    order = speeds.tolist()
    for k, speed in enumerate(order):
        wave = [(w, speed) for w in range(len(sets)) if (w, speed) in todo]
        if not wave:
            continue
        starts: Starts = {}
        cache: dict[bytes, Any] = {}  # weight sets that start from the same gains
        for w, _ in wave:
            if k == 0:
                g, around = g0, [speed]
            else:
                row = done[(w, order[k - 1])]
                g = np.array([row[f"kp{b + 1}"] for b in range(nb)]
                             + [row[f"kd{b + 1}"] for b in range(nb)])  # fmt: skip
                around = [order[k - 1], speed]
            key = g.tobytes()
            if key not in cache:
                cache[key] = _start_modes(system, np.array(around), g, n_modes)[-1]
            starts[(w, speed)] = (g, cache[key])
        _run(system, wave, sets, starts, params, path, done, progress, total)


def _chunk_task(
    model: dict[str, Any],
    points: list[tuple[int, float]],
    sets: list[dict[str, Any]],
    starts: Starts,
    params: _Settings,
) -> list[dict[str, Any]]:
    """One Dask task: the lockstep descent of a chunk of points on a worker."""
    from ambopt.model import RotorModel

    system = RotorModel.from_dict(model).assemble()
    weights = [Weights.from_dict(w) for w in sets]
    done: dict[tuple[int, float], dict[str, Any]] = {}
    _run(system, points, weights, starts, params, None, done, None, 0)
    return list(done.values())


def _distributed(
    client: Any,
    system: RotorSystem,
    points: list[tuple[int, float]],
    sets: list[Weights],
    starts: Starts,
    params: _Settings,
    chunk_size: int | None,
    path: Path | None,
    done: dict[tuple[int, float], dict[str, Any]],
    progress: Callable[[int, int], None] | None,
    total: int,
) -> None:
    try:
        from dask.distributed import as_completed
    except ImportError:  # pragma: no cover
        raise ValueError(
            "a distributed sweep needs Dask: pip install 'ambopt[dist]'"
        ) from None
    if chunk_size is None:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        chunk_size = max(1, math.ceil(len(points) / (4 * workers)))
    chunk_size = _count("chunk_size", chunk_size)
    model = system.model.to_dict()
    weight_dicts = [w.to_dict() for w in sets]
    futures = []
    for k in range(0, len(points), chunk_size):
        chunk = points[k : k + chunk_size]
        chunk_starts = {p: starts[p] for p in chunk}
        futures.append(
            client.submit(
                _chunk_task, model, chunk, weight_dicts, chunk_starts, params,
                pure=False,
            )
        )  # fmt: skip
    for future in as_completed(futures):
        for row in future.result():
            _record(row, done, path)
        if progress:
            progress(len(done), total)


def _row(w: int, speed: float, g: np.ndarray, J: float, iterations: int,
         converged: bool, reason: str, nb: int) -> dict[str, Any]:  # fmt: skip
    row: dict[str, Any] = {"weight_set": w, "speed_rpm": speed}
    for b in range(nb):
        row[f"kp{b + 1}"] = float(g[b])
    for b in range(nb):
        row[f"kd{b + 1}"] = float(g[nb + b])
    row.update(
        J=float(J) if math.isfinite(J) else None,  # None: never evaluated (JSON)
        iterations=int(iterations),
        converged=bool(converged),
        reason=reason,
    )
    return row


def _run(
    system: RotorSystem,
    points: list[tuple[int, float]],
    sets: list[Weights],
    starts: Starts,
    params: _Settings,
    path: Path | None,
    done: dict[tuple[int, float], dict[str, Any]],
    progress: Callable[[int, int], None] | None,
    total: int,
) -> None:
    """The points' optimizations, each finished point recorded as it finishes."""
    if params.method == "lbfgsb":
        _optimize_each(
            system, points, sets, starts, params, path, done, progress, total
        )
    else:
        _descend(system, points, sets, starts, params, path, done, progress, total)


def _optimize_each(
    system: RotorSystem,
    points: list[tuple[int, float]],
    sets: list[Weights],
    starts: Starts,
    params: _Settings,
    path: Path | None,
    done: dict[tuple[int, float], dict[str, Any]],
    progress: Callable[[int, int], None] | None,
    total: int,
) -> None:
    """Each point by :func:`ambopt.optimize.optimize` on a thread of its own, the
    evaluations of all of them gathered into batched core calls
    (:class:`ambopt.lockstep.Lockstep`): for methods whose control flow is not
    ours (scipy's L-BFGS-B)."""
    from ambopt.errors import UnstableSystemError
    from ambopt.lockstep import Lockstep

    alpha, eps_r, max_iter, threads, n_modes, control, z0, method, tol = params
    nb = system.n_bearings
    lockstep = Lockstep(system._core, threads)

    def task(w: int, speed: float) -> Callable[[], Any]:
        g0, modes = starts[(w, speed)]
        return lambda: optimize(
            system, speed, g0[:nb], g0[nb:], method=method, weights=sets[w],
            n_modes=n_modes, control=control, z0=z0, alpha_p=float(alpha[0]),
            alpha_d=float(alpha[nb]), eps_r=eps_r, tol=tol, max_iter=max_iter,
            start_modes=modes, _batch=lockstep.evaluate,
        )  # fmt: skip

    def on_done(k: int, result: Any) -> None:
        w, speed = points[k]
        if isinstance(result, (UnstableSystemError, NumericalError)):
            # this point failed (its start is unstable, or a solve failed): a row
            # that says so, and the sweep goes on
            row = _row(w, speed, starts[points[k]][0], math.inf, 0, False,
                       f"{type(result).__name__}: {result}", nb)  # fmt: skip
        elif isinstance(result, BaseException):
            raise result
        else:
            row = _row(
                w, speed, result.gains, result.J, result.iterations,
                result.converged, result.reason, nb,
            )  # fmt: skip
        _record(row, done, path)
        if progress:
            progress(len(done), total)

    with one_blas_thread():  # once here: the context is process-wide
        lockstep.run([task(w, s) for w, s in points], on_done)


def _descend(
    system: RotorSystem,
    points: list[tuple[int, float]],
    sets: list[Weights],
    starts: Starts,
    params: _Settings,
    path: Path | None,
    done: dict[tuple[int, float], dict[str, Any]],
    progress: Callable[[int, int], None] | None,
    total: int,
) -> None:
    """The lockstep descent of all points (see :func:`sweep`)."""
    alpha, eps_r, max_iter, threads, n_modes, control, z0, method, tol = params
    core = system._core
    nb = system.n_bearings
    kappa, impulse_z0 = control == "kappa", z0 == "impulse"
    P = len(points)
    anchor = [starts[p][1] for p in points]
    gains = np.array([starts[p][0] for p in points], dtype=float)
    J = np.full(P, math.nan)
    grad = np.zeros((P, 2 * nb))
    iters = np.zeros(P, int)
    restarts = np.zeros(P, int)
    workers = threads or (os.cpu_count() or 1)
    active = np.ones(P, bool)

    def evaluate(idx: list[int], g: np.ndarray) -> list[tuple[Any, float, Any, str]]:
        """(modes, J, gradient, reason) at gains g[i] for the points idx."""
        res = _core.evaluate_batch(
            core,
            [anchor[i] for i in idx],
            np.array([points[i][1] * RPM for i in idx]),
            g,
            [sets[points[i][0]].S1 for i in idx],
            [sets[points[i][0]].S2 for i in idx],
            [sets[points[i][0]].T for i in idx],
            kappa,
            impulse_z0,
            threads,
        )
        out: list[tuple[Any, float, Any, str]] = []
        for k, i in enumerate(idx):
            modes, Jk, gk, _, _, certified, error = res[k]
            if error or math.isnan(Jk) or not certified:
                # the core raised, the continuation failed, or the full model's
                # stability is not certified: the careful path of a single
                # optimization (which raises bad arguments, and gives a numerical
                # failure as the point's reason)
                out.append(careful(i, g[k]))
                continue
            if not math.isfinite(Jk):
                out.append((None, math.inf, None, "a retained mode is unstable"))
                continue
            out.append((modes, float(Jk), np.asarray(gk), ""))
        return out

    def careful(i: int, g: np.ndarray) -> tuple[Any, float, Any, str]:
        """(modes, J, gradient, reason) at point i by the serial path of a single
        optimization (a fresh objective there); a numerical failure is a reason."""
        w, speed = points[i]
        try:
            ev = PerformanceIndex(
                system, speed, sets[w], n_modes, control, z0, kp=g[:nb], kd=g[nb:]
            ).evaluate(g)
        except NumericalError as error:
            return None, math.inf, None, f"NumericalError: {error}"
        if not ev.stable:
            return None, math.inf, None, ev.reason
        return ev.tracked, ev.J, ev.gradient, ""

    def finish(i: int, converged: bool, reason: str) -> None:
        active[i] = False
        w, s = points[i]
        _record(_row(w, s, gains[i], J[i], iters[i], converged, reason, nb), done, path)
        if progress:
            progress(len(done), total)

    idx = list(range(P))
    for i, (modes, Jk, gk, reason) in zip(idx, evaluate(idx, gains)):
        if modes is None:
            start = "start failed" if "Error:" in reason else "start gains are unstable"
            finish(i, False, f"{start}: {reason}")
            continue
        anchor[i], J[i], grad[i] = modes, Jk, gk
    step = np.ones(P)  # Armijo: the step length t of each point
    halvings = np.zeros(P, int)
    fresh_iteration = np.ones(P, bool)
    while np.any(active):
        idx = np.nonzero(active)[0].tolist()
        converging = []
        if method == "paper":
            trial = gains[idx] - alpha * grad[idx]
        else:
            for i in idx:
                if fresh_iteration[i]:
                    step[i] = min(2.0 * step[i], 1e6)  # try longer than last time
                    halvings[i] = 0
                    fresh_iteration[i] = False
            trial = gains[idx] - step[idx, None] * alpha * grad[idx]
        for k, (i, (modes, Jk, gk, reason)) in enumerate(
            zip(idx, evaluate(idx, trial))
        ):
            if method == "armijo":
                slope = -float(grad[i] @ (alpha * grad[i]))
                if not slope < 0:
                    finish(i, True, "the gradient vanishes")
                    continue
                if modes is None or not Jk <= J[i] + 1e-4 * step[i] * slope:
                    step[i] *= 0.5  # backtrack
                    halvings[i] += 1
                    if halvings[i] >= 60:
                        finish(i, False, "line search found no decrease")
                    continue
                if Jk == J[i]:
                    finish(i, True, "no further decrease (round-off)")
                    continue
                iters[i] += 1
                fresh_iteration[i] = True
                change = abs(Jk - J[i]) / abs(J[i])
                anchor[i], gains[i], J[i], grad[i] = modes, trial[k], Jk, gk
                if change <= tol:
                    converging.append(i)
                elif iters[i] >= max_iter:
                    finish(i, False, f"max_iter = {max_iter} reached")
                continue
            iters[i] += 1
            if modes is None:
                iters[i] -= 1
                finish(
                    i, False, f"step {iters[i] + 1} left the stable region ({reason})"
                )
                continue
            change = abs(Jk - J[i]) / abs(J[i])
            anchor[i], gains[i], J[i], grad[i] = modes, trial[k], Jk, gk
            if change <= eps_r:
                converging.append(i)
            elif iters[i] >= max_iter:
                finish(i, False, f"max_iter = {max_iter} reached")
        # Are the converged points' modes still the lowest? (Krylov solves that
        # release the GIL: in parallel on the sweep's threads.)
        with ThreadPoolExecutor(workers) as pool:
            lowest = list(
                pool.map(
                    lambda i: tracked_are_lowest(core, anchor[i], n_modes), converging
                )
            )
        for i, ok in zip(converging, lowest):
            if not ok and restarts[i] < 3:
                # a mode crossed into the lowest n_modes: go on with the new set
                restarts[i] += 1
                modes, Jk, gk, reason = careful(i, gains[i])
                if modes is None:
                    finish(i, False, f"restart with the new modes failed: {reason}")
                else:
                    anchor[i], J[i], grad[i] = modes, Jk, gk
                continue
            finish(
                i,
                True,
                f"|J(i) - J(i-1)| / |J(i-1)| <= eps_R = {eps_r:g}"
                if method == "paper"
                else f"relative change of J <= tol = {tol:g}",
            )
