"""The whole paper on the built-in `flywheel` model: ``ambopt reproduce``.

From the model's data and the documented default conventions (objective.py), this
computes the paper's Figs. 3-9 and a Campbell diagram, and writes into a folder:

- ``fig3_h2_error.png``: H2 reduction error vs retained modes (eq. 2-10);
- ``fig4_eigenvalue_1B_kp1.png``: eigenvalue 1B vs kp1, exact and first order;
- ``fig5_performance_index.png``, ``fig6_p_gains.png``, ``fig7_d_gains.png``: the
  paper's steepest descent (Section 4), with the true minimum dashed;
- ``fig8_response_bearing1.png``, ``fig9_response_bearing2.png``: levitation and
  impulse responses of the full FE model, start vs optimized gains;
- ``campbell.png``: start vs optimized gains;
- ``bode_sensitivity.png``: ISO 14839-3 sensitivity, complementary sensitivity and
  open loop of the control axes at the optimized gains, zones drawn;
- ``report.md``: every headline number next to the paper's;
- ``results.json``: all the numbers.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ambopt.model import load_model
from ambopt.optimize import optimize
from ambopt.plot import _pyplot, plot_campbell, plot_responses
from ambopt.simulate import impulse, levitation

__all__ = ["FILES", "PAPER", "reproduce"]

SPEED = 5000.0  # rpm, Section 4
START_KP, START_KD = (0.4, 0.4), (0.001, 0.001)
N_MODES = 10
OFFSET = 0.2e-3  # m, levitation
IMPULSE = 0.1  # N s at bearing 1
DURATION = 0.2  # s

# What the paper states (Sections 4-5); None where it gives no number.
PAPER: dict[str, Any] = {
    "h2_relative_error_10_modes": 0.01,  # "around 1 %"
    "iterations": 22,
    "kp": [0.55, 0.62],
    "kd": [0.0018, 0.0019],
    "J_start": None,
    "J_final": None,
    "response": "faster and less fluctuating (Figs. 8-9, no numbers)",
}

FILES = (
    "fig3_h2_error.png",
    "fig4_eigenvalue_1B_kp1.png",
    "fig5_performance_index.png",
    "fig6_p_gains.png",
    "fig7_d_gains.png",
    "fig8_response_bearing1.png",
    "fig9_response_bearing2.png",
    "campbell.png",
    "bode_sensitivity.png",
    "report.md",
    "results.json",
)


def _within(scan: Any, fraction: float) -> float:
    near = np.abs(scan.values / scan.nominal - 1.0) <= fraction + 1e-12
    return float(scan.relative_error[near].max())


def _clean(x: Any) -> Any:
    """JSON-ready: numpy scalars to floats, NaN to None."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    return x


def reproduce(
    out: str | Path, progress: Callable[[str], None] | None = print
) -> dict[str, Any]:
    """Run the paper on the built-in `flywheel` model and write the figures,
    ``report.md`` and ``results.json`` into ``out``; returns the results."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _: None)
    t_all = time.perf_counter()
    steps = 7

    def step(i: int, text: str) -> float:
        say(f"[{i}/{steps}] {text} ...")
        return time.perf_counter()

    def done(t0: float, text: str) -> None:
        say(f"      {text} ({time.perf_counter() - t0:.2f} s)")

    system = load_model("flywheel").assemble()
    results: dict[str, Any] = {
        "model": "flywheel",
        "speed_rpm": SPEED,
        "start": {"kp": list(START_KP), "kd": list(START_KD)},
        "n_modes": N_MODES,
        "paper": PAPER,
    }

    t0 = step(1, "H2 model reduction error (Fig. 3)")
    table = system.h2_table(SPEED, START_KP, START_KD, max_modes=20)
    table.plot(out / "fig3_h2_error.png", highlight=N_MODES)
    rel = dict(zip(table.modes.tolist(), table.relative_error.tolist()))
    results["h2"] = {
        "full_m_per_N": table.full,
        "relative_error": {str(k): v for k, v in rel.items()},
        "relative_error_10_modes": rel[N_MODES],
    }
    done(t0, f"10 modes: {100 * rel[N_MODES]:.2f} % (paper: about 1 %)")

    t0 = step(2, "eigenvalue 1B vs kp1, exact and first order (Fig. 4)")
    scan = system.gain_scan("1B", "kp1", speed_rpm=SPEED, kp=START_KP, kd=START_KD)
    scan.plot(out / "fig4_eigenvalue_1B_kp1.png")
    results["fig4"] = {
        "max_relative_error_within_2.5_percent": _within(scan, 0.025),
        "max_relative_error_within_10_percent": _within(scan, 0.10),
        "max_relative_error_within_50_percent": _within(scan, 0.50),
    }
    done(t0, f"first-order error within +-10 %: {100 * _within(scan, 0.1):.2f} %")

    t0 = step(3, "PD-gain optimization, the paper's steepest descent (Figs. 5-7)")
    paper = optimize(system, SPEED, START_KP, START_KD, method="paper")
    best = optimize(system, SPEED, START_KP, START_KD, method="lbfgsb")
    paper.plot(out, reference=best)
    results["optimization"] = {
        "paper_method": paper.to_dict(),
        "minimum": {k: v for k, v in best.to_dict().items() if k != "history"},
        "gap_to_minimum": paper.J / best.J - 1.0,
    }
    done(
        t0,
        f"{paper.iterations} iterations, kp = {np.round(paper.kp, 3).tolist()}, "
        f"kd = {np.round(paper.kd, 5).tolist()} (paper: 22, [0.55, 0.62], "
        "[0.0018, 0.0019])",
    )

    t0 = step(4, "time responses of the full FE model (Figs. 8-9)")
    cases = []
    responses: dict[str, Any] = {}
    runs: list[tuple[str, Any, Any]] = [
        ("start", START_KP, START_KD),
        ("optimized", paper.kp, paper.kd),
    ]
    for label, kp, kd in runs:
        lev = levitation(system, SPEED, kp, kd, OFFSET, DURATION, 8001)
        imp = impulse(system, SPEED, kp, kd, 1, IMPULSE, DURATION, 8001)
        cases.append((f"{label} gains", [lev, imp]))
        responses[label] = {"levitation": lev.to_dict(), "impulse": imp.to_dict()}
    for b in (1, 2):
        plot_responses(
            cases,
            b,
            out / f"fig{7 + b}_response_bearing{b}.png",
            title=f"Control response at bearing {b} (levitation from "
            f"{1e3 * OFFSET:g} mm, impulse {IMPULSE:g} N s at bearing 1)",
        )
    results["responses"] = responses
    s0 = responses["start"]["levitation"]["metrics"][0]["settling_time_s"]
    s1 = responses["optimized"]["levitation"]["metrics"][0]["settling_time_s"]
    done(t0, f"levitation, bearing 1: 2 % settling {_ms(s0)} -> {_ms(s1)} ms")

    t0 = step(5, "Campbell diagrams, start and optimized gains")
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13.0, 5.0), dpi=110, sharey=True)
    speeds = np.linspace(0.0, 20000.0, 81)
    crit: dict[str, Any] = {}
    gain_sets: list[tuple[str, Any, Any]] = [
        ("start", START_KP, START_KD),
        ("optimized", paper.kp, paper.kd),
    ]
    for ax, (label, kp, kd) in zip(axes, gain_sets):
        diagram = system.campbell(speeds, kp, kd, n_modes=N_MODES)
        plot_campbell(
            diagram,
            ax=ax,
            title=f"{label} gains: kp = {np.round(kp, 3).tolist()}, "
            f"kd = {np.round(kd, 5).tolist()}",
        )
        crit[label] = {k: list(v) for k, v in diagram.critical_speeds().items()}
    fig.tight_layout()
    fig.savefig(out / "campbell.png")
    plt.close(fig)
    results["critical_speeds_rpm"] = crit
    done(t0, "0-20000 rpm, 81 speeds")

    t0 = step(6, "ISO 14839-3 sensitivity peaks and zones, start and optimized")
    acceptance: dict[str, Any] = {}
    for label, kp, kd in gain_sets:
        (margins,) = system.sensitivity_margins(SPEED, kp, kd)
        acceptance[label] = margins.to_dict()
    system.axis_responses(SPEED, paper.kp, paper.kd).plot(out / "bode_sensitivity.png")
    results["sensitivity"] = acceptance
    worst = {
        label: max(a["peak"] for a in acceptance[label]["axes"]) for label in acceptance
    }
    zones = {
        label: max(a["zone"] for a in acceptance[label]["axes"]) for label in acceptance
    }
    done(
        t0,
        f"largest peak |S| {worst['start']:.3f} (zone {zones['start']}) -> "
        f"{worst['optimized']:.3f} (zone {zones['optimized']})",
    )

    t0 = step(7, "report.md and results.json")
    results = _clean(results)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "report.md").write_text(report(results))
    done(t0, f"written to {out}")
    say(f"done in {time.perf_counter() - t_all:.1f} s")
    return results


def _ms(seconds: float | None) -> str:
    """A settling time in ms, or "not settled" (None: still outside the band at the
    end of the window)."""
    return "not settled" if seconds is None else f"{1e3 * seconds:.0f}"


def comparison_table(results: dict[str, Any]) -> str:
    """The headline numbers next to the paper's, as a Markdown table."""
    opt = results["optimization"]["paper_method"]
    best = results["optimization"]["minimum"]
    lev = results["responses"]
    rows = [
        "| flywheel, 5000 rpm, start kp = 0.4, kd = 0.001 | paper | ambopt |",
        "|---|---|---|",
        f"| relative H2 error, 10 retained modes (Fig. 3) | about 1 % | "
        f"{100 * results['h2']['relative_error_10_modes']:.2f} % |",
        f"| first-order error of λ(1B), kp1 within ±10 % (Fig. 4) | "
        f'"negligibly small" | '
        f"{100 * results['fig4']['max_relative_error_within_10_percent']:.1f} % |",
        f"| iterations of the steepest descent (Fig. 5) | 22 | {opt['iterations']} |",
        f"| optimal kp1, kp2 (Fig. 6) | 0.55, 0.62 | "
        f"{opt['kp'][0]:.3f}, {opt['kp'][1]:.3f} |",
        f"| optimal kd1, kd2 [s] (Fig. 7) | 0.0018, 0.0019 | "
        f"{opt['kd'][0]:.5f}, {opt['kd'][1]:.5f} |",
        f"| J, start -> final | not given | {opt['J_start']:.5f} -> {opt['J']:.5f} |",
        f"| true minimum of J (L-BFGS-B): J, kp, kd | not given | {best['J']:.5f}; "
        f"{best['kp'][0]:.3f}, {best['kp'][1]:.3f}; "
        f"{best['kd'][0]:.5f}, {best['kd'][1]:.5f} |",
    ]
    for scenario, name in (("levitation", "levitation from 0.2 mm"),
                           ("impulse", "impulse 0.1 N s at bearing 1")):  # fmt: skip
        for b in (0, 1):
            m0 = lev["start"][scenario]["metrics"][b]
            m1 = lev["optimized"][scenario]["metrics"][b]
            rows.append(
                f"| {name}, bearing {b + 1}: 2 % settling [ms], start -> optimized "
                f"(Figs. 8-9) | faster | {_ms(m0['settling_time_s'])} -> "
                f"{_ms(m1['settling_time_s'])} |"
            )
            if scenario == "levitation":
                rows.append(
                    f"| {name}, bearing {b + 1}: overshoot [%], start -> optimized "
                    f"| less fluctuating | {m0['overshoot_percent']:.1f} -> "
                    f"{m1['overshoot_percent']:.1f} |"
                )
            else:
                # (no peak current: right after an impulse it is the kick
                # kappa kd p'(0+), set by kd and the mesh, not by the response)
                rows.append(
                    f"| {name}, bearing {b + 1}: peak displacement [um], start -> "
                    f"optimized | | {1e6 * m0['peak_displacement_m']:.1f} -> "
                    f"{1e6 * m1['peak_displacement_m']:.1f} |"
                )
    return "\n".join(rows) + "\n"


def report(results: dict[str, Any]) -> str:
    opt = results["optimization"]
    return (
        "# ambopt reproduce: the paper on the built-in flywheel model\n\n"
        "Generated by `ambopt reproduce`. Conventions: control force "
        "u = κ(kp p_b + kd p_b') (eq. 3-1), Z0 = B_R B_R^* (unit impulses at both "
        "bearings); weights S1 = diag(2e3, 1e4), S2 = diag(10, 50), "
        "T = diag(2e-5, 1e-4); α_p = 0.7, α_d = 5e-6, ε_R = 1e-3; 10 retained "
        "modes.\n\n" + comparison_table(results) + "\nThe paper's method stops "
        f"{100 * opt['gap_to_minimum']:.1f} % above the true minimum of J "
        "(ε_R = 1e-3). Figures: fig3_h2_error.png ... fig9_response_bearing2.png, "
        "campbell.png, bode_sensitivity.png; all numbers in results.json.\n\n"
        + acceptance_table(results)
    )


def acceptance_table(results: dict[str, Any]) -> str:
    """The ISO 14839-3 sensitivity peaks and zones at the start and optimized gains
    (the paper gives none)."""
    start, final = results["sensitivity"]["start"], results["sensitivity"]["optimized"]
    lim = start["limits"]
    rows = [
        "## Acceptance: ISO 14839-3 sensitivity peaks at "
        f"{results['speed_rpm']:g} rpm\n",
        f"Zones A/B/C/D at peak |S| = {lim['A/B']:g} / {lim['B/C']:g} / "
        f"{lim['C/D']:g}.\n",
        "| axis | start: peak (dB) @ Hz | zone | optimized: peak (dB) @ Hz | zone |",
        "|---|---|---|---|---|",
    ]
    for a, b in zip(start["axes"], final["axes"]):
        rows.append(
            f"| bearing {a['bearing']} {a['axis']} | {a['peak']:.3f} "
            f"({a['peak_db']:.2f}) @ {a['frequency_hz']:.1f} | {a['zone']} | "
            f"{b['peak']:.3f} ({b['peak_db']:.2f}) @ {b['frequency_hz']:.1f} | "
            f"{b['zone']} |"
        )
    return "\n".join(rows) + "\n"
