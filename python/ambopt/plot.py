"""Matplotlib figures (needs the ``plot`` extra: ``pip install ambopt[plot]``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambopt.checks import check_bearing

if TYPE_CHECKING:
    from ambopt.campbell import CampbellDiagram
    from ambopt.level1 import Level1Result
    from ambopt.margins import AxisResponses
    from ambopt.optimize import OptimizationResult
    from ambopt.reduction import H2Table
    from ambopt.sensitivity import GainScan
    from ambopt.simulate import TimeResponse
    from ambopt.sweep import GainSchedule
    from ambopt.unbalance import UnbalanceResponse

__all__ = [
    "plot_axis_responses",
    "plot_campbell",
    "plot_convergence",
    "plot_gain_scan",
    "plot_h2_table",
    "plot_level1",
    "plot_responses",
    "plot_schedule",
    "plot_unbalance",
]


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
    damping: bool = True,
) -> Any:
    """Campbell diagram: damped frequency [Hz] of each mode vs speed [rpm].

    Backward modes are dashed, forward solid; the 1x synchronous line is dotted
    and its crossings with the modes (critical speeds) are marked. With
    ``damping`` (and no ``ax`` given) a second panel beside shows each mode's
    damping ratio vs speed; speed ranges where a mode grows are shaded red in
    both. Saved as PNG to ``path`` when given. Returns the frequency axes.
    """
    plt = _pyplot()
    own = ax is None
    zax = None
    if own and damping:
        _, (ax, zax) = plt.subplots(
            1, 2, figsize=(11.0, 5.0), dpi=120, width_ratios=(3, 2)
        )
    elif own:
        _, ax = plt.subplots(figsize=(7.5, 5.0), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    curves = diagram.curves()
    numbers = sorted({int(lab[:-1]) for lab in curves})
    zeta = diagram.damping_ratios
    index = {lab: k for k, lab in enumerate(diagram.labels())}
    for lab, (x, y) in curves.items():
        num, whirl = int(lab[:-1]), lab[-1]
        color = colors[numbers.index(num) % len(colors)]
        style = {"B": "--", "F": "-", "R": ":", "C": "-."}[whirl]
        ax.plot(x, y, style, color=color, lw=1.6, label=lab)
        if zax is not None:
            zax.plot(x, zeta[:, index[lab]], style, color=color, lw=1.6, label=lab)
    for ranges in diagram.unstable_ranges().values():
        for a, b in ranges:
            for axis in (ax, zax):
                if axis is not None:
                    axis.axvspan(a, b, color="red", alpha=0.15, lw=0)
    if zax is not None:
        zax.axhline(0.0, color="k", lw=0.8)
        zax.set_xlabel("rotor speed [rpm]")
        zax.set_ylabel("damping ratio zeta [-]")
        zax.set_title("damping (red: a mode grows)")
        zax.grid(True, alpha=0.3)
        zax.set_xlim(diagram.speeds_rpm.min(), diagram.speeds_rpm.max())
        zax.locator_params(axis="x", nbins=5)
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
    gains = "; ".join(
        f"{k} = [{', '.join(f'{g:g}' for g in v)}]"
        for k, v in diagram.gain_dict.items()
    )
    ax.set_title(title or f"Campbell diagram ({gains})")
    ax.grid(True, alpha=0.3)
    ax.set_xlim(s.min(), s.max())
    ax.set_ylim(bottom=0)
    ax.legend(ncol=2, fontsize=8, loc="upper left")
    return _finish(ax, path, own)


def _finish(ax: Any, path: str | Path | None, own: bool) -> Any:
    if path is not None:
        ax.figure.tight_layout()
        ax.figure.savefig(path)
        if own:
            _pyplot().close(ax.figure)
    return ax


def plot_h2_table(
    table: H2Table,
    path: str | Path | None = None,
    ax: Any = None,
    highlight: int | None = 10,
) -> Any:
    """Relative H2 reduction error ||E||_2 / ||H||_2 vs retained modes (Fig. 3)."""
    plt = _pyplot()
    own = ax is None
    if own:
        _, ax = plt.subplots(figsize=(6.5, 4.5), dpi=120)
    ax.semilogy(table.modes, 100 * table.relative_error, "o-", lw=1.6)
    if highlight is not None and highlight in set(table.modes.tolist()):
        k = table.modes.tolist().index(highlight)
        err = 100 * table.relative_error[k]
        ax.plot(
            [highlight],
            [err],
            "s",
            ms=10,
            mfc="none",
            color="C3",
            label=f"{highlight} modes: {err:.2f} %",
        )
        ax.legend()
    ax.set_xlabel("number of retained modes")
    ax.set_ylabel("relative H2 error ||H - H_R||_2 / ||H||_2 [%]")
    ax.set_title(f"H2 model reduction error at {table.speed_rpm:g} rpm")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xticks(table.modes)
    return _finish(ax, path, own)


def plot_level1(
    result: Level1Result, path: str | Path | None = None, ax: Any = None
) -> Any:
    """API 617 Level I: log decrement of every continued mode vs the applied
    cross-coupling Q, the screened mode bold, Q0 marked."""
    plt = _pyplot()
    own = ax is None
    if own:
        _, ax = plt.subplots(figsize=(6.5, 4.5), dpi=120)
    ld = result.log_decrements
    for k, lab in enumerate(result.labels):
        bold = lab == result.mode
        ax.plot(result.q, ld[:, k], "-", lw=2.4 if bold else 1.0,
                alpha=1.0 if bold else 0.6, label=lab)  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.8)
    if result.q0 is not None:
        ax.axvline(result.q0, color="C3", ls="--", lw=1.0,
                   label=f"Q0 = {result.q0:.4g} N/m")  # fmt: skip
    ax.set_xlabel("applied cross-coupling Q [N/m]")
    ax.set_ylabel("log decrement")
    ax.set_title(
        f"API 617 Level I at {result.speed_rpm:g} rpm (Q at nodes "
        f"{', '.join(map(str, result.nodes))})"
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _finish(ax, path, own)


def plot_gain_scan(
    scan: GainScan, path: str | Path | None = None, ax: Any = None
) -> Any:
    """Re and Im of one eigenvalue vs a gain, exact and first order (Fig. 4)."""
    plt = _pyplot()
    own = ax is None
    if own:
        _, axes = plt.subplots(2, 1, figsize=(6.5, 6.0), dpi=120, sharex=True)
    else:
        axes = ax
    for a, part, name in ((axes[0], np.real, "Re"), (axes[1], np.imag, "Im")):
        a.plot(scan.values, part(scan.exact), "-", lw=1.8, label="exact (re-solved)")
        a.plot(
            scan.values,
            part(scan.first_order),
            "--",
            lw=1.6,
            label="first order (eq. 2-19)",
        )
        a.axvline(scan.nominal, color="k", lw=0.8, ls=":")
        a.set_ylabel(f"{name} lambda [rad/s]")
        a.grid(True, alpha=0.3)
    axes[0].legend()
    axes[1].set_xlabel(scan.gain)
    axes[0].set_title(
        f"eigenvalue {scan.label} vs {scan.gain} at {scan.speed_rpm:g} "
        f"rpm (max. error {100 * scan.relative_error.max():.2f} %)"
    )
    if path is not None:
        axes[0].figure.tight_layout()
        axes[0].figure.savefig(path)
        if own:
            plt.close(axes[0].figure)
    return axes


FIGURE_NAMES = (
    "fig5_performance_index.png",
    "fig6_p_gains.png",
    "fig7_d_gains.png",
)


def plot_convergence(
    result: OptimizationResult,
    directory: str | Path,
    reference: OptimizationResult | None = None,
) -> list[Path]:
    """Figures 5, 6, 7 of the paper: J, the P gains and the D gains vs iteration.

    ``reference`` (e.g. a converged L-BFGS-B run) adds its final values as
    horizontal lines. Returns the paths of the three PNGs written to ``directory``.
    """
    plt = _pyplot()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    it = np.array([h["iteration"] for h in result.history])
    J = np.array([h["J"] for h in result.history])
    kp = np.array([h["kp"] for h in result.history])
    kd = np.array([h["kd"] for h in result.history])
    where = f"{result.method} method at {result.speed_rpm:g} rpm"
    paths = [out / name for name in FIGURE_NAMES]

    fig, ax = plt.subplots(figsize=(6.5, 4.5), dpi=120)
    ax.plot(it, J, "o-", ms=3.5, lw=1.6, label="J (eq. 3-4)")
    if reference is not None:
        ax.axhline(
            reference.J,
            color="C3",
            ls="--",
            lw=1.2,
            label=f"minimum ({reference.method}): {reference.J:.5g}",
        )
    ax.set_xlabel("iteration")
    ax.set_ylabel("performance index J")
    ax.set_title(f"Performance index convergence, {where}")
    ax.grid(True, alpha=0.3)
    ax.legend()
    _finish(ax, paths[0], True)

    for path, values, name, unit in (
        (paths[1], kp, "P gain k_p", ""),
        (paths[2], kd, "D gain k_d", " [s]"),
    ):
        fig, ax = plt.subplots(figsize=(6.5, 4.5), dpi=120)
        for b in range(values.shape[1]):
            ax.plot(
                it,
                values[:, b],
                "o-",
                ms=3.5,
                lw=1.6,
                color=f"C{b}",
                label=f"bearing {b + 1}",
            )
            if reference is not None:
                final = (reference.kp if values is kp else reference.kd)[b]
                ax.axhline(
                    final,
                    color=f"C{b}",
                    ls="--",
                    lw=1.0,
                    label=f"bearing {b + 1}, minimum ({reference.method})",
                )
        ax.set_xlabel("iteration")
        ax.set_ylabel(name + unit)
        ax.set_title(f"{name.split()[0]}-gain convergence, {where}")
        ax.grid(True, alpha=0.3)
        ax.legend()
        _finish(ax, path, True)
    del fig
    return paths


def plot_responses(
    cases: Sequence[tuple[str, Sequence[TimeResponse]]],
    bearing: int,
    path: str | Path | None = None,
    title: str | None = None,
) -> Any:
    """One bearing's y displacement [um] vs time [ms] for several gain sets
    (``cases``: (label, [responses, one per scenario])), a panel per scenario:
    the paper's Figs. 8 (bearing 1) and 9 (bearing 2)."""
    plt = _pyplot()
    if not cases or not cases[0][1]:
        raise ValueError("cases must hold at least one (label, [responses]) pair")
    nb = cases[0][1][0].displacement.shape[0]
    check_bearing(bearing, nb)
    n_rows = len(cases[0][1])
    fig, axes = plt.subplots(
        n_rows, 1, figsize=(7.0, 3.2 * n_rows), dpi=120, squeeze=False
    )
    names = {
        "levitation": "levitation from an offset",
        "impulse": "impulse disturbance",
        "step": "step force",
        "custom": "response",
    }
    for row in range(n_rows):
        ax = axes[row, 0]
        for i, (label, responses) in enumerate(cases):
            r = responses[row]
            m = r.metrics()[bearing - 1]
            settle = m["settling_time_s"]
            extra = (
                f", 2 % settling {1e3 * settle:.0f} ms" if np.isfinite(settle) else ""
            )
            ax.plot(
                1e3 * r.t,
                1e6 * r.displacement[bearing - 1].real,
                lw=1.5,
                color=f"C{i}",
                label=f"{label}{extra}",
            )
        r0 = cases[0][1][row]
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"y at bearing {bearing} [um]")
        ax.set_title(f"{names.get(r0.scenario, r0.scenario)} at {r0.speed_rpm:g} rpm")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("time [ms]")
    fig.suptitle(title or f"Control response at bearing {bearing}")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path)
        plt.close(fig)
    return axes


def plot_schedule(schedule: GainSchedule, path: str | Path | None = None) -> Any:
    """Gain schedule: P gains, D gains and J vs speed [rpm], per weight set."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 8.5), dpi=120, sharex=True)
    rows = schedule.rows
    nb = sum(1 for k in rows[0] if k.startswith("kp"))
    sets = sorted({r["weight_set"] for r in rows})
    styles = ["-", "--", ":", "-."]
    for w in sets:
        table = [r for r in rows if r["weight_set"] == w]
        speed = np.array([r["speed_rpm"] for r in table])
        tag = f"set {w}" if len(sets) > 1 else ""
        style = styles[w % len(styles)]
        for b in range(nb):
            for ax, kind in ((axes[0], "kp"), (axes[1], "kd")):
                ax.plot(
                    speed,
                    [r[f"{kind}{b + 1}"] for r in table],
                    style,
                    color=f"C{b}",
                    label=f"bearing {b + 1} {tag}".strip(),
                )
        axes[2].plot(speed, [r["J"] for r in table], style, color="k", label=tag or "J")
    axes[0].set_ylabel("P gain k_p")
    axes[1].set_ylabel("D gain k_d [s]")
    axes[2].set_ylabel("performance index J")
    axes[2].set_xlabel("rotor speed [rpm]")
    axes[0].set_title("Optimized PD gain schedule")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path)
        plt.close(fig)
    return axes


def _save(fig: Any, path: str | Path | None) -> None:
    fig.tight_layout()
    if path is not None:
        fig.savefig(path)
        _pyplot().close(fig)


def plot_axis_responses(
    responses: AxisResponses, path: str | Path | None = None
) -> Any:
    """Bode plots of the control axes: |S|, |T|, |G_o| [dB] and their phases [deg]
    vs frequency [Hz], a line per bearing (its y and z axes alike), the ISO 14839-3
    zone boundaries drawn on |S|."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12.0, 6.5), dpi=110, sharex=True)
    f = responses.frequency_hz
    for col, (name, values) in enumerate(
        (("sensitivity S", responses.S), ("complementary T", responses.T),
         ("open loop G_o", responses.Go))
    ):  # fmt: skip
        for b in range(values.shape[1]):
            axes[0, col].semilogx(
                f, 20 * np.log10(np.abs(values[:, b])), color=f"C{b}",
                label=f"bearing {b + 1} (y, z)",
            )  # fmt: skip
            axes[1, col].semilogx(f, np.degrees(np.angle(values[:, b])), color=f"C{b}")
        axes[0, col].set_title(name)
        axes[1, col].set_xlabel("frequency [Hz]")
        for row in axes[:, col]:
            row.grid(True, which="both", alpha=0.3)
    for limit, label in zip(responses.limits, ("A/B", "B/C", "C/D")):
        axes[0, 0].axhline(20 * np.log10(limit), color="0.4", ls=":", lw=1)
        axes[0, 0].text(
            f[0], 20 * np.log10(limit), f" {label}", va="bottom", fontsize=7
        )
    axes[0, 0].set_ylabel("magnitude [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Control axes at {responses.speed_rpm:g} rpm (ISO 14839-3)")
    _save(fig, path)
    return axes


def plot_unbalance(response: UnbalanceResponse, path: str | Path | None = None) -> Any:
    """Unbalance response vs speed: orbit radius (0-peak) and phase at each node,
    bearing force and control current per bearing; peaks marked."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11.0, 7.0), dpi=110, sharex=True)
    rpm = response.speeds_rpm
    for k, node in enumerate(response.nodes):
        axes[0, 0].semilogy(rpm, np.abs(response.U[:, k]) * 1e6, label=f"node {node}")
        phase = np.degrees(np.unwrap(np.angle(response.U[:, k])))  # no 360 jumps
        axes[1, 0].plot(rpm, phase, label=f"node {node}")
    for peak in response.peaks():
        axes[0, 0].plot(peak["speed_rpm"], peak["amplitude"] * 1e6, "kv", ms=5)
    for b in range(response.force.shape[1]):
        axes[0, 1].plot(rpm, response.force[:, b], label=f"bearing {b + 1}")
        axes[1, 1].plot(rpm, response.current[:, b], label=f"bearing {b + 1}")
    axes[0, 0].set_ylabel("orbit radius (0-peak) [um]")
    axes[1, 0].set_ylabel("phase to the unbalance [deg], unwrapped")
    axes[0, 1].set_ylabel("bearing force amplitude [N]")
    axes[1, 1].set_ylabel("control current amplitude [A]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("rotor speed [rpm]")
    fig.suptitle("Unbalance response")
    _save(fig, path)
    return axes
