"""Many optimizations advanced in lockstep: each round one batched call of the core.

:func:`drive` runs :class:`~ambopt.optimize.Optimization` objects, each a single
optimization's whole run (its stepper, restarts, result). Every round it gathers
the trial gains of every run that waits for an evaluation and evaluates them
together (:func:`ambopt.objective.evaluate_many`: one ``_core.evaluate_batch``
call, the points on C++ threads with the GIL released); the runs that ask whether
their retained modes are still the lowest get their Krylov solves on a thread pool
(they release the GIL too). :func:`ambopt.optimize.optimize` drives one run this
way and a sweep a thousand, so each point of a sweep is a single optimization by
construction, and its result does not depend on the thread count (each point is
computed alone).

L-BFGS-B runs scipy on a thread of its stepper (:class:`ambopt.descent.LbfgsbStep`),
whose evaluations come here as asks like the others'; at most ``max_live`` runs
are live at once, which bounds those threads and the memory of the live runs.
An exception (an interrupt) stops every live run.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

from ambopt.objective import evaluate_many

if TYPE_CHECKING:
    from ambopt.optimize import Optimization

__all__ = ["drive"]


def drive(
    runs: Iterable[Optimization],
    on_done: Callable[[list[Optimization]], None] | None = None,
    threads: int = 1,
    max_live: int = 64,
) -> None:
    """Run every optimization to its end, ``max_live`` at a time.

    ``runs`` is consumed lazily (a generator builds each run when there is room
    for it); ``on_done(runs)`` is called with the runs that ended in a round, each
    with ``run.result`` or ``run.error`` set. ``threads`` C++ threads evaluate each
    round (0: all cores).
    """
    pending = iter(runs)
    live: list[Optimization] = []
    pool: ThreadPoolExecutor | None = None
    try:
        while True:
            while len(live) < max_live:
                run = next(pending, None)
                if run is None:
                    break
                live.append(run)
            if not live:
                return
            asking = [r for r in live if r.state == "evaluate"]
            if asking:
                answers = evaluate_many(
                    [(r.objective, r.ask()) for r in asking], threads
                )
                for run, answer in zip(asking, answers):
                    run.tell(answer)
            checking = [r for r in live if r.state == "check"]
            if len(checking) > 1 and threads != 1:  # (Krylov solves, GIL released)
                if pool is None:
                    pool = ThreadPoolExecutor(threads or os.cpu_count() or 1)
                list(pool.map(lambda r: r.check(), checking))
            else:  # (one thread: no hand-offs to a pool)
                for run in checking:
                    run.check()
            finished = [r for r in live if r.state == "done"]
            for run in finished:
                live.remove(run)
            if finished and on_done is not None:
                on_done(finished)
    finally:
        for run in live:
            run.close()
        if pool is not None:
            pool.shutdown()
