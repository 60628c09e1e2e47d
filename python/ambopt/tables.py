"""Results as pandas DataFrames (the optional ``pandas`` extra:
``pip install 'ambopt[pandas]'``).

Each result's ``to_pandas()`` calls one of these; the frames are long ("tidy"):
one row per mode, per (speed, branch), per (speed, bearing, axis), ..., with the
units in the column names where they are not plain numbers. In a notebook the
results show as these tables (``_repr_html_``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ambopt.campbell import CampbellDiagram
    from ambopt.level1 import Level1Result
    from ambopt.margins import Margins
    from ambopt.modal import Modes
    from ambopt.reduction import H2Table
    from ambopt.sweep import GainSchedule
    from ambopt.unbalance import UnbalanceResponse

__all__ = [
    "campbell_frame",
    "h2_frame",
    "level1_frame",
    "margins_frame",
    "modes_frame",
    "schedule_frame",
    "unbalance_frame",
]


def pandas() -> Any:
    """The pandas module, or an ImportError saying how to get it."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError(
            "tables as DataFrames need pandas: pip install 'ambopt[pandas]'"
        ) from None
    return pd


def html(frame_of: Any) -> str | None:
    """A result's ``_repr_html_``: its frame as HTML, None without pandas (the
    notebook then shows the plain repr)."""
    try:
        return str(frame_of()._repr_html_())
    except ImportError:
        return None


def _branches(values: np.ndarray) -> dict[str, np.ndarray]:
    """The columns that describe eigenvalues lambda [rad/s]."""
    values = np.asarray(values)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_dec = -2.0 * np.pi * values.real / np.abs(values.imag)
        zeta = np.where(np.abs(values) > 0, -values.real / np.abs(values), 0.0)
    return {
        "re_lambda [1/s]": values.real,
        "im_lambda [rad/s]": values.imag,
        "frequency [Hz]": np.abs(values.imag) / (2 * np.pi),
        "natural_frequency [Hz]": np.abs(values) / (2 * np.pi),
        "damping_ratio": zeta,
        "log_decrement": log_dec,
    }


def modes_frame(modes: Modes) -> Any:
    """One row per mode, in label order."""
    pd = pandas()
    return pd.DataFrame({"label": modes.labels, **_branches(modes.eigenvalues)})


def campbell_frame(diagram: CampbellDiagram) -> Any:
    """One row per (speed, branch)."""
    pd = pandas()
    n_speeds, n_modes = diagram.eigenvalues.shape
    labels = diagram.labels()
    return pd.DataFrame({
        "speed [rpm]": np.repeat(diagram.speeds_rpm, n_modes),
        "label": np.tile(labels, n_speeds),
        **_branches(diagram.eigenvalues.reshape(-1)),
    })  # fmt: skip


def h2_frame(table: H2Table) -> Any:
    """One row per number of retained modes."""
    pd = pandas()
    return pd.DataFrame(table.to_dict()["table"])


def schedule_frame(schedule: GainSchedule) -> Any:
    """The rows of a gain schedule, in its column order."""
    pd = pandas()
    return pd.DataFrame(schedule.rows, columns=list(schedule.columns))


def margins_frame(margins: Margins | Sequence[Margins]) -> Any:
    """One row per (speed, bearing, axis) of one or many speeds' margins."""
    pd = pandas()
    many = list(margins) if isinstance(margins, Sequence) else [margins]
    rows = [{"speed [rpm]": m.speed_rpm, **a.to_dict()} for m in many for a in m.axes]
    return pd.DataFrame(rows)


def unbalance_frame(response: UnbalanceResponse) -> Any:
    """One row per (speed, node): orbit radius [m] and phase [deg]."""
    pd = pandas()
    n_speeds, n_nodes = response.U.shape
    return pd.DataFrame({
        "speed [rpm]": np.repeat(response.speeds_rpm, n_nodes),
        "node": np.tile(response.nodes, n_speeds),
        "amplitude [m]": np.abs(response.U).reshape(-1),
        "phase [deg]": np.degrees(np.angle(response.U)).reshape(-1),
    })  # fmt: skip


def level1_frame(result: Level1Result) -> Any:
    """One row per (Q, branch)."""
    pd = pandas()
    n_q, n_modes = result.eigenvalues.shape
    return pd.DataFrame({
        "q [N/m]": np.repeat(result.q, n_modes),
        "label": np.tile(result.labels, n_q),
        **_branches(result.eigenvalues.reshape(-1)),
    })  # fmt: skip
