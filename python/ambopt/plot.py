"""Matplotlib figures (needs the ``plot`` extra: ``pip install ambopt[plot]``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ambopt.campbell import CampbellDiagram

__all__ = ["plot_campbell"]


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        raise ImportError(
            "plotting needs matplotlib: pip install 'ambopt[plot]'"
        ) from None
    # Without a display matplotlib falls back to its Agg (PNG) backend by itself.
    return plt


def plot_campbell(
    diagram: CampbellDiagram,
    path: str | Path | None = None,
    ax: Any = None,
    title: str | None = None,
) -> Any:
    """Campbell diagram: damped frequency [Hz] of each mode vs speed [rpm].

    Backward modes are dashed, forward solid; the 1x synchronous line is dotted
    and its crossings with the modes (critical speeds) are marked. Saved as PNG to
    ``path`` when given. Returns the matplotlib axes.
    """
    plt = _pyplot()
    own = ax is None
    if own:
        _, ax = plt.subplots(figsize=(7.5, 5.0), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    curves = diagram.curves()
    numbers = sorted({int(lab[:-1]) for lab in curves})
    for lab, (x, y) in curves.items():
        num, whirl = int(lab[:-1]), lab[-1]
        color = colors[numbers.index(num) % len(colors)]
        style = {"B": "--", "F": "-", "R": ":"}[whirl]
        ax.plot(x, y, style, color=color, lw=1.6, label=lab)
    s = diagram.speeds_rpm
    sync = np.abs(np.array([s.min(), s.max()])) / 60.0
    if s.min() < 0 < s.max():
        sync = np.array([abs(s.min()), 0.0, s.max()]) / 60.0
        ax.plot([s.min(), 0.0, s.max()], sync, ":", color="k", lw=1.2, label="1x")
    else:
        ax.plot([s.min(), s.max()], sync, ":", color="k", lw=1.2, label="1x")
    for crossings in diagram.critical_speeds().values():
        for c in crossings:
            ax.plot([c], [abs(c) / 60.0], "o", ms=6, mfc="none", color="k")
    ax.set_xlabel("rotor speed [rpm]")
    ax.set_ylabel("damped natural frequency [Hz]")
    nb = len(diagram.gains) // 2
    kp = ", ".join(f"{g:g}" for g in diagram.gains[:nb])
    kd = ", ".join(f"{g:g}" for g in diagram.gains[nb:])
    ax.set_title(title or f"Campbell diagram (kp = [{kp}], kd = [{kd}])")
    ax.grid(True, alpha=0.3)
    ax.set_xlim(s.min(), s.max())
    ax.set_ylim(bottom=0)
    ax.legend(ncol=2, fontsize=8, loc="upper left")
    if path is not None:
        ax.figure.tight_layout()
        ax.figure.savefig(path)
        if own:
            plt.close(ax.figure)
    return ax
