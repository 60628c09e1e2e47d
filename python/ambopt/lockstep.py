"""Concurrent optimizations whose evaluations are gathered into batched core calls.

A sweep's L-BFGS-B points run :func:`ambopt.optimize.optimize` each, since scipy's
minimizer keeps its own control flow. Here every point's optimization runs on a
Python thread of its own, and its objective (``PerformanceIndex(batch=...)``) hands
each evaluation to :meth:`Lockstep.evaluate`, which blocks. When every running
optimization waits for an evaluation, the main thread makes one call of
``_core.evaluate_batch`` for all of them (on C++ threads, the GIL released) and
wakes them with their answers. So the points advance in lockstep, one batched call
per round, and each point's result is that of a single optimization: the same
method, the same stopping rules, the same continuation and J.

The threads only ever wait on the lockstep or run Python; at most ``max_live``
exist at once. An interrupt of the main thread stops them all at their next
evaluation.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from ambopt import _core

if TYPE_CHECKING:
    from ambopt.objective import Weights

__all__ = ["Lockstep"]

T = TypeVar("T")


class _StoppedError(Exception):
    """Raised in the optimizations' threads when the lockstep is stopped."""


class Lockstep:
    """Runs tasks on threads; their evaluations go to the core in batches.

    Parameters
    ----------
    core : _core.Rotor
        The assembled rotor all evaluations use.
    threads : int
        C++ threads of each batched call (0: all cores).
    max_live : int
        Most tasks running at once.
    """

    def __init__(self, core: Any, threads: int = 0, max_live: int = 64) -> None:
        self._core = core
        self._threads = threads
        self._max_live = max_live
        self._cv = threading.Condition()
        self._requests: dict[int, tuple[Any, ...]] = {}  # thread id -> (event, args)
        self._answers: dict[int, Any] = {}
        self._finished: list[tuple[int, Any]] = []  # (task index, result or error)
        self._live = 0
        self._stop = False
        self.calls = 0  # batched calls of the core made
        self.evaluations = 0  # points evaluated in them

    def evaluate(
        self,
        anchor: Any,
        omega: float,
        gains: Any,
        weights: Weights,
        kappa: bool,
        impulse: bool,
    ) -> tuple[Any, ...]:
        """One row of ``_core.evaluate_batch``; called by the tasks' threads."""
        me = threading.get_ident()
        event = threading.Event()
        with self._cv:
            if self._stop:
                raise _StoppedError
            self._requests[me] = (event, anchor, omega, gains, weights, kappa, impulse)
            if len(self._requests) == self._live:
                self._cv.notify()  # the main thread: a round is complete
        event.wait()  # only this thread's answer (or the stop) sets it
        with self._cv:
            if self._stop:
                raise _StoppedError
            return self._answers.pop(me)  # type: ignore[no-any-return]

    def run(
        self,
        tasks: Sequence[Callable[[], T]],
        on_done: Callable[[int, T | BaseException], None],
    ) -> None:
        """Run every task; ``on_done(index, result or exception)`` is called on this
        thread as each one finishes (in the order they finish)."""
        todo = list(range(len(tasks)))[::-1]
        threads: list[threading.Thread] = []

        def body(k: int) -> None:
            out: Any
            try:
                out = tasks[k]()
            except _StoppedError:
                out = None
            except BaseException as error:  # handed to on_done on the main thread
                out = error
            with self._cv:
                self._live -= 1
                if not self._stop:
                    self._finished.append((k, out))
                self._cv.notify()

        def start() -> None:  # with the lock held
            while todo and self._live < self._max_live:
                thread = threading.Thread(target=body, args=(todo.pop(),), daemon=True)
                self._live += 1
                threads.append(thread)
                thread.start()

        batch: dict[int, tuple[Any, ...]] = {}
        try:
            with self._cv:
                start()
            while True:
                with self._cv:
                    self._cv.wait_for(
                        lambda: (
                            bool(self._finished) or len(self._requests) == self._live
                        )
                    )
                    finished, self._finished = self._finished, []
                    start()
                    if not finished and self._live == 0:
                        break
                    ready = not finished and len(self._requests) == self._live
                    batch, self._requests = (
                        (self._requests, {}) if ready else ({}, self._requests)
                    )
                for k, out in finished:
                    on_done(k, out)
                if batch:
                    answers = self._call(batch)
                    with self._cv:
                        self._answers.update(answers)
                    for request in batch.values():
                        request[0].set()
        except BaseException:
            with self._cv:
                self._stop = True
                waiting = list(self._requests.values()) + list(batch.values())
            for request in waiting:
                request[0].set()
            for thread in threads:
                thread.join()
            raise

    def _call(self, batch: dict[int, tuple[Any, ...]]) -> dict[int, Any]:
        """One ``evaluate_batch`` per convention (kappa, impulse) in the batch."""
        answers: dict[int, Any] = {}
        for flags in {(r[5], r[6]) for r in batch.values()}:
            ids = [t for t, r in batch.items() if (r[5], r[6]) == flags]
            rows = [batch[t][1:] for t in ids]
            out = _core.evaluate_batch(
                self._core,
                [r[0] for r in rows],
                np.array([r[1] for r in rows], dtype=float),
                np.array([r[2] for r in rows], dtype=float),
                [r[3].S1 for r in rows],
                [r[3].S2 for r in rows],
                [r[3].T for r in rows],
                flags[0],
                flags[1],
                self._threads,
            )
            self.calls += 1
            self.evaluations += len(rows)
            answers.update(zip(ids, out))
        return answers
