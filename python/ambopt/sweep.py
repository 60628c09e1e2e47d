"""Gain schedules: PD-gain optimizations over many speeds x weight sets.

Every point (speed, weight set) is one :class:`ambopt.optimize.Optimization` (the
method "paper", "armijo" or "lbfgsb" with its stopping rules, restarts and final
stability check), so each row is the result of a single optimization there. All
points of a sweep advance in lockstep (:func:`ambopt.lockstep.drive`): each round
one batched call of the compiled core evaluates the trial gains of every live point
on C++ threads. The start modes at each speed are continued along the speed list
from one Krylov solve at the first speed; with ``warm_start`` each point starts
instead from the previous speed's optimum (:meth:`_Sweep.warm`).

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
import warnings
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt import _core, tables
from ambopt.checks import (
    RPM,
    check_bool,
    check_callable,
    check_count,
    check_speeds,
    check_threads,
    gain_kind,
    gain_labels,
)
from ambopt.descent import one_blas_thread
from ambopt.lockstep import drive
from ambopt.margins import peaks, zone
from ambopt.model import RotorModel
from ambopt.objective import MAX_ANCHORS, tracked_are_lowest
from ambopt.optimize import Optimization, Settings
from ambopt.plot import plot_schedule
from ambopt.weights import Weights, check_weights

if TYPE_CHECKING:
    from ambopt.system import Gains, RotorSystem

__all__ = ["COLUMNS", "GainSchedule", "columns", "sweep"]

# Points descending at once: as many as fit in LIVE_MEMORY (each keeps up to
# MAX_ANCHORS eigenpair sets with their sensitivities), from 8 to 256; for L-BFGS-B
# at most 64 (a thread each).
LIVE_MEMORY = 256 * 2**20  # bytes

Point = tuple[int, float]  # (weight set, speed [rpm])
# Each point's start: its gains and the retained modes there (_core.TrackedModes).
Starts = dict[Point, tuple[np.ndarray, Any]]


def columns(
    n_bearings: int, n_gains: int | None = None, corners: Sequence[str] = ()
) -> tuple[str, ...]:
    """The columns of a schedule's rows for ``n_bearings`` bearings (and
    ``n_gains`` gains: 3 per bearing for a controlled model, then its free
    ``corners``)."""
    gains = gain_labels(n_bearings, n_gains, corners)
    return (
        "weight_set", "speed_rpm", *gains, "J", "iterations", "converged", "reason",
        "max_sensitivity", "zone",
    )  # fmt: skip


COLUMNS = columns(2)  # the columns for two bearings (kept for compatibility)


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

    def to_pandas(self) -> Any:
        """The rows, one per (weight set, speed).

        A pandas DataFrame (``pip install 'ambopt[pandas]'``).
        """
        return tables.schedule_frame(self)

    def _repr_html_(self) -> str | None:
        return tables.html(self.to_pandas)

    @property
    def columns(self) -> tuple[str, ...]:
        """The keys of every row, in order (:func:`columns`)."""
        nb = self.weights[0].n_bearings
        controlled = bool(self.rows) and "ki1" in self.rows[0]
        corners = [k for k in self.rows[0] if gain_kind(k).endswith("_hz")] if (
            self.rows
        ) else []  # fmt: skip
        return columns(nb, 3 * nb + len(corners) if controlled else None, corners)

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
                writer = csv.DictWriter(fh, fieldnames=list(self.columns))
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
            cols = {k: [r[k] for r in self.rows] for k in self.columns}
            pq.write_table(pa.table(cols), path)
        else:
            raise ValueError(
                f"output must end in .csv, .json or .parquet, got '{path}'"
            )
        return path

    def plot(self, path: str | Path | None = None) -> Any:
        """P gains, D gains and J vs speed, a line per bearing and weight set."""
        return plot_schedule(self, path)


def _key(row: dict[str, Any]) -> Point:
    return (int(row["weight_set"]), float(row["speed_rpm"]))


def read_checkpoint(path: Path) -> dict[Point, dict[str, Any]]:
    """The rows of a checkpoint file (JSON lines) by point. A torn last line (the
    process was killed while writing it) is dropped with a warning, and cut from
    the file so that new rows append cleanly: that point is computed again. A line
    that cannot be read anywhere else raises ValueError naming the file and line."""
    text = path.read_text()
    lines = text.split("\n")
    done: dict[Point, dict[str, Any]] = {}
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            done[_key(row)] = row
        except (ValueError, KeyError, TypeError) as error:
            if i == len(lines) - 1:  # no newline after it: torn while written
                warnings.warn(
                    f"checkpoint {path}: its last line is incomplete (an interrupted "
                    "write); dropped, that point is computed again",
                    RuntimeWarning,
                    stacklevel=3,
                )
                path.write_text(text[: len(text) - len(line)])
                break
            detail = error.msg if isinstance(error, json.JSONDecodeError) else (
                f"missing {error}" if isinstance(error, KeyError) else str(error)
            )  # fmt: skip
            raise ValueError(
                f"checkpoint {path}, line {i + 1} cannot be read ({detail}); fix or "
                "remove that line, or start the sweep anew without resume"
            ) from None
    return done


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
            if not np.asarray(tracked.ok).all():
                tracked = None
        if tracked is None or not tracked_are_lowest(core, tracked, n_modes):
            s = _core.rotor_modes(core, omega, g0, True, n_modes)
            tracked = _core.correct_modes(core, omega, g0, s.values, s.vectors, True)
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
    ki: Gains | None = None,
    threads: int = 0,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    client: Any = None,
    chunk_size: int | None = None,
    warm_start: bool = False,
    margins: bool = True,
    **options: Any,
) -> GainSchedule:
    """Optimize the PD gains at every speed [rpm] for every weight set.

    Each point runs ``method`` ("paper": the paper's steepest descent; "armijo":
    the same direction with the stability-safe backtracking line search; "lbfgsb":
    scipy's L-BFGS-B within the default gain bounds) from the start gains ``kp``,
    ``kd`` (default: the model's), with the same stopping rules as
    :func:`ambopt.optimize.optimize` and the same result at each point.
    With ``margins`` every row also gets ``max_sensitivity``, the largest ISO
    14839-3 sensitivity peak of all control axes at its speed and optimized gains,
    and its ``zone`` (A-D at 3 / 4 / 5; None for failed points); one batched core
    call per round of finished points.
    ``options`` are the method keywords of :func:`~ambopt.optimize.optimize`,
    with its defaults: ``method``, ``n_modes``, ``control``, ``z0``,
    ``alpha_p``, ``alpha_d``, ``eps_r``, ``tol``, ``max_iter``
    (:class:`~ambopt.optimize.Settings`). A point
    whose start is unstable, or where a solve fails (NumericalError), is a row with
    ``converged`` False and the reason; the others go on.
    ``threads`` C++ threads evaluate the points of each iteration (0: all cores);
    the table does not depend on it. With ``checkpoint`` finished rows are appended
    to that file (JSON lines); ``resume`` reads it first and skips those points.
    ``progress`` is called with (finished points, all points). With ``client`` (a
    Dask client) the points run as Dask tasks of ``chunk_size`` points (default: a
    quarter of the points per worker).

    With ``warm_start`` the speeds run in the order given, and each point starts
    from the converged gains of the same weight set at the previous speed, with
    that point's eigenpairs (a fresh solve at its speed and final gains, Newton-
    corrected) continued to the new speed. The points of one speed (one per weight
    set) descend in lockstep; the table depends only on the rows before, so a
    resumed sweep gives the same table. Without it, every point starts from
    ``kp``, ``kd`` and the points are independent (all in lockstep, or on Dask).
    """
    speeds = check_speeds(speeds_rpm, distinct=True)
    if isinstance(weights, (Weights, type(None))):
        weights = [weights]  # type: ignore[list-item]
    if not isinstance(weights, Sequence) or not weights:
        raise ValueError("weights must be a Weights or a non-empty list of Weights")
    sets = []
    for k, w in enumerate(weights):
        try:
            sets.append(check_weights(w, system.n_bearings))
        except ValueError as error:
            raise ValueError(f"weight set {k}: {error}") from None
    settings = Settings.checked(system, **options)
    threads = check_threads(threads)
    check_bool("resume", resume)
    check_callable("progress", progress)
    if check_bool("warm_start", warm_start) and client is not None:
        raise ValueError(
            "warm_start runs the speeds one after another: it cannot be combined "
            "with client (run the weight sets as separate sweeps instead)"
        )
    g0 = system.gains(kp, kd, ki)
    job = _Sweep(
        system, sets, settings, threads, progress, check_bool("margins", margins)
    )
    job.open(None if checkpoint is None else Path(checkpoint), resume)
    points = [
        (w, float(s))
        for w in range(len(sets))
        for s in speeds
        if (w, float(s)) not in job.done
    ]
    job.total = len(sets) * speeds.size
    job.report()
    if points and warm_start:
        job.warm(speeds, points, g0)
    elif points:
        at = dict(
            zip(speeds.tolist(), _start_modes(system, speeds, g0, settings.n_modes))
        )
        starts = {p: (g0, at[p[1]]) for p in points}
        if client is None:
            job.run(starts)
        else:
            job.distributed(client, starts, chunk_size)
    return GainSchedule(sorted(job.done.values(), key=_key), sets)


class _Sweep:
    """One sweep's fixed parts and its table so far (rows by point)."""

    def __init__(
        self,
        system: RotorSystem,
        sets: list[Weights],
        settings: Settings,
        threads: int,
        progress: Callable[[int, int], None] | None = None,
        margins: bool = True,
    ) -> None:
        self.system, self.sets, self.settings = system, sets, settings
        self.threads, self.progress = threads, progress
        self.margins = margins
        self.done: dict[Point, dict[str, Any]] = {}
        self.path: Path | None = None
        self.total = 0

    def open(self, path: Path | None, resume: bool) -> None:
        """The checkpoint file: read back with ``resume``, else started anew."""
        self.path = path
        if path is not None and resume and path.is_file():
            self.done.update(read_checkpoint(path))
        elif path is not None:
            path.write_text("")  # a new sweep

    def report(self) -> None:
        if self.progress:
            self.progress(len(self.done), self.total)

    def record(self, rows: list[dict[str, Any]]) -> None:
        """Finished points: into the table, and appended to the checkpoint file
        (all of them before progress is reported, which may raise)."""
        for row in rows:
            self.done[_key(row)] = row
        if self.path is not None:
            with self.path.open("a") as fh:
                fh.writelines(json.dumps(row) + "\n" for row in rows)
        self.report()

    def run(self, starts: Starts) -> None:
        """The points' optimizations in lockstep, each row recorded as it ends."""
        runs = (
            Optimization(
                self.system,
                speed,
                g,
                self.sets[w],
                self.settings,
                start_modes=modes,
                tag=(w, speed),
            )
            for (w, speed), (g, modes) in starts.items()
        )
        lbfgsb = self.settings.method == "lbfgsb"
        with one_blas_thread() if lbfgsb else nullcontext():  # once for all threads
            drive(runs, self._finished, self.threads, self._max_live())

    def _max_live(self) -> int:
        s = self.system
        per_run = MAX_ANCHORS * s.n_dof * self.settings.n_modes * (s.n_bearings + 1)
        per_run *= 2 * 16  # complex vectors and their sensitivities [bytes]
        live = min(256, max(8, LIVE_MEMORY // per_run))
        return min(live, 64) if self.settings.method == "lbfgsb" else live

    def _finished(self, runs: list[Optimization]) -> None:
        """The rows of the runs that ended in a round, with the ISO 14839-3
        sensitivity peak of the optimized gains (one batched core call)."""
        ok = [r for r in runs if r.result is not None]
        peak: dict[int, tuple[float, str]] = {}
        if ok and self.margins:
            speeds = np.array([r.tag[1] for r in ok], dtype=float)
            gains = np.array([r.result.gains for r in ok])  # type: ignore[union-attr]
            found = peaks(
                self.system, speeds, gains, self.settings.band_hz, threads=self.threads,
                strict=False,
            )  # fmt: skip
            for r, p in zip(ok, np.asarray(found.peak).max(axis=1)):
                if np.isfinite(p):
                    peak[id(r)] = (float(p), zone(float(p)))
        self.record([self._row(r, peak.get(id(r))) for r in runs])

    def _row(self, run: Optimization, peak: tuple[float, str] | None) -> dict[str, Any]:
        w, speed = run.tag
        row: dict[str, Any] = {"weight_set": w, "speed_rpm": speed}
        result = run.result
        gains = run.start if result is None else result.gains
        for name, value in zip(run.system.gain_names, gains):
            row[name] = float(value)
        if result is None:
            # this point failed (its start is unstable, or a solve failed): a row
            # that says so, and the sweep goes on
            reason = f"{type(run.error).__name__}: {run.error}"
            row.update(J=None, iterations=0, converged=False, reason=reason)
        else:
            row.update(
                J=float(result.J),
                iterations=int(result.iterations),
                converged=bool(result.converged),
                reason=result.reason,
            )
        row["max_sensitivity"], row["zone"] = peak if peak else (None, None)
        return row

    def warm(self, speeds: np.ndarray, points: list[Point], g0: np.ndarray) -> None:
        """Warm-started sweep (see :func:`sweep`): speed by speed, each weight set's
        point from the previous speed's converged gains and eigenpairs."""
        n_modes, nb = self.settings.n_modes, self.system.n_bearings
        todo = set(points)
        order = speeds.tolist()
        for k, speed in enumerate(order):
            wave = [(w, speed) for w in range(len(self.sets)) if (w, speed) in todo]
            starts: Starts = {}
            cache: dict[bytes, Any] = {}  # weight sets that start from the same gains
            for w, _ in wave:
                if k == 0:
                    g, around = g0, [speed]
                else:
                    row = self.done[(w, order[k - 1])]
                    g = np.array([row[f"kp{b + 1}"] for b in range(nb)]
                                 + [row[f"kd{b + 1}"] for b in range(nb)])  # fmt: skip
                    around = [order[k - 1], speed]
                key = g.tobytes()
                if key not in cache:
                    cache[key] = _start_modes(
                        self.system, np.array(around), g, n_modes
                    )[-1]
                starts[(w, speed)] = (g, cache[key])
            self.run(starts)

    def distributed(self, client: Any, starts: Starts, chunk_size: int | None) -> None:
        """The points as Dask tasks of ``chunk_size`` points each."""
        try:
            from dask.distributed import as_completed
        except ImportError:  # pragma: no cover
            raise ValueError(
                "a distributed sweep needs Dask: pip install 'ambopt[dist]'"
            ) from None
        points = list(starts)
        if chunk_size is None:
            workers = max(1, len(client.scheduler_info().get("workers", {})))
            chunk_size = max(1, math.ceil(len(points) / (4 * workers)))
        chunk_size = check_count("chunk_size", chunk_size)
        model = self.system.model.to_dict()
        sets = [w.to_dict() for w in self.sets]
        futures = [
            client.submit(
                _chunk_task,
                model,
                sets,
                self.settings,
                self.threads,
                self.margins,
                {p: starts[p] for p in points[k : k + chunk_size]},
                pure=False,
            )
            for k in range(0, len(points), chunk_size)
        ]
        for future in as_completed(futures):
            self.record(future.result())


def _chunk_task(
    model: dict[str, Any],
    sets: list[dict[str, Any]],
    settings: Settings,
    threads: int,
    margins: bool,
    starts: Starts,
) -> list[dict[str, Any]]:
    """One Dask task: the lockstep descent of a chunk of points on a worker."""
    system = RotorModel.from_dict(model).assemble()
    job = _Sweep(
        system, [Weights.from_dict(w) for w in sets], settings, threads, None, margins
    )
    job.run(starts)
    return list(job.done.values())
