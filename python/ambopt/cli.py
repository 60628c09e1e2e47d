"""The ``ambopt`` command line.

    ambopt modes MODEL --speed RPM [--kp KP1 KP2] [--kd KD1 KD2] [--modes N] [--json]
    ambopt campbell MODEL --speeds START:STOP:COUNT [--kp ..] [--kd ..] [--modes N]
                          [--plot FILE.png] [--json]
    ambopt reduce MODEL --speed RPM [--kp ..] [--kd ..] [--modes N] [--json]
                        [--plot FILE.png]
    ambopt sensitivity MODEL --speed RPM [--kp ..] [--kd ..] [--modes N] [--json]
    ambopt margin MODEL (--speed RPM | --speeds START:STOP:COUNT) [--kp ..] [--kd ..]
                        [--limits 3,4,5] [--json] [--plot FILE.png]
    ambopt unbalance MODEL --node N --amount KGM [--phase DEG]
                           --speeds START:STOP:COUNT [--kp ..] [--kd ..]
                           [--at NODE ...] [--json] [--plot FILE.png]
    ambopt reproduce [--out DIR]
    ambopt sweep MODEL --speeds START:STOP:COUNT [--method paper|armijo|lbfgsb]
                       [--kp ..] [--kd ..] [--weights FILE]
                       [--scale S1|S2|T:F1,F2,..] [--modes N] [--threads N]
                       [--warm-start] [--out FILE.csv|.json|.parquet]
                       [--checkpoint FILE] [--resume]
                       [--plot FILE.png] [--scheduler ADDRESS]
                       [--scheduler-timeout SECONDS] [--json]
    ambopt optimize MODEL --speed RPM [--method paper|armijo|lbfgsb] [--kp ..]
                          [--kd ..] [--modes N] [--weights FILE] [--control C]
                          [--z0 Z] [--max-iter N] [--params kp,kd,ki] [--json]
                          [--corner NAME=HZ ..] [--plot DIR]
    ambopt cost MODEL --speed RPM [--kp ..] [--kd ..] [--ki ..] [--modes N|all]
                      [--weights FILE] [--corner NAME=HZ ..] [--json]

Every command that takes --kp and --kd also takes --ki (integral gains [1/s]) for
a model with bearing controllers. A controller's freed corners (its ``free`` list)
are gains too, named e.g. amplifier_hz1: ``--params kp,kd,amplifier_hz`` frees them
in optimize and sweep, ``--corner amplifier_hz1=1800`` sets one for cost and
optimize (default: the model's).

MODEL is a built-in model name (``flywheel``) or a .toml/.json model file. Gains
default to the model's nominal gains. Bad input ends with a one-line message on
stderr and exit status 2; a numerical failure with exit status 3.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from ambopt import __version__
from ambopt.checks import check_count, gain_dict, gain_kind, gain_parts
from ambopt.errors import NumericalError, UnstableSystemError
from ambopt.interop import from_ross
from ambopt.margins import check_limits
from ambopt.model import builtin_models, load_model
from ambopt.objective import CONTROL_CONVENTIONS, Z0_CONVENTIONS, PerformanceIndex
from ambopt.optimize import METHODS, optimize
from ambopt.reproduce import reproduce
from ambopt.sweep import sweep
from ambopt.system import RotorSystem
from ambopt.unbalance import Unbalance
from ambopt.weights import Weights

__all__ = ["main"]


def parse_speed_range(
    text: str, option: str = "--speeds", unit: str = "rpm"
) -> np.ndarray:
    """'START:STOP:COUNT' -> COUNT evenly spaced values (COUNT >= 1) of the
    command-line ``option`` (for the messages)."""
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"{option} must be START:STOP:COUNT ({unit}), got '{text}'")
    try:
        start, stop = float(parts[0]), float(parts[1])
        count = int(parts[2])
    except ValueError:
        raise ValueError(
            f"{option} must be START:STOP:COUNT with numbers and an "
            f"integer COUNT, got '{text}'"
        ) from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise ValueError(f"{option} START and STOP must be finite, got '{text}'")
    if not 1 <= count <= 100_000:
        raise ValueError(f"{option} COUNT must be in [1, 100000], got {count}")
    if count > 1 and start == stop:
        raise ValueError(
            f"{option} START and STOP must differ when COUNT > 1, got '{text}'"
        )
    return np.linspace(start, stop, count)


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line on stderr (exit status 2), like every other error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="ambopt",
        description="Flexible rotors on active magnetic bearings: FE model, complex "
        "modes, Campbell diagrams, PD-gain optimization, time responses. "
        "'ambopt reproduce' runs the whole paper.",
    )
    p.add_argument("--version", action="version", version=f"ambopt {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    rp = sub.add_parser(
        "reproduce",
        help="the whole paper on the built-in flywheel: Figs. 3-9, a Campbell "
        "diagram, report.md and results.json",
    )
    rp.add_argument(
        "--out", default="ambopt-paper", metavar="DIR",
        help="output folder (default: ambopt-paper)",
    )  # fmt: skip
    rp.set_defaults(handler=_reproduce)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "model",
            help=f"built-in model ({', '.join(builtin_models())})"
            " or a .toml/.json model file",
        )
        sp.add_argument(
            "--kp",
            type=float,
            nargs="+",
            metavar="KP",
            help="P gains, one per bearing (default: the model's)",
        )
        sp.add_argument(
            "--kd",
            type=float,
            nargs="+",
            metavar="KD",
            help="D gains [s], one per bearing (default: the model's)",
        )
        sp.add_argument(
            "--ki",
            type=float,
            nargs="+",
            metavar="KI",
            help="I gains [1/s], one per bearing, for a model with controllers "
            "(default: the model's, or 0)",
        )
        sp.add_argument("--json", action="store_true", help="print JSON")

    def corner_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--corner", action="append", default=None, metavar="NAME=HZ",
            help="a free controller corner's value [Hz], e.g. amplifier_hz1=1800 "
            "(repeatable; default: the model's)",
        )  # fmt: skip

    def method_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--method", choices=METHODS, default=None,
            help="paper: the paper's steepest descent (default); armijo: with the "
            "stability-safe line search; lbfgsb: scipy's L-BFGS-B with gain bounds; "
            "constrained: SLSQP under --max-sensitivity (its default)",
        )  # fmt: skip
        sp.add_argument(
            "--max-sensitivity", type=float, default=None, metavar="LIMIT",
            help="ISO 14839-3 limit on every axis's sensitivity peak (e.g. 3)",
        )  # fmt: skip
        sp.add_argument(
            "--params", default=None, metavar="LIST",
            help="the free gains, comma-separated kinds or names, e.g. kp,kd,ki or "
            "kp1,kd2 (default: kp,kd)",
        )  # fmt: skip

    m = sub.add_parser("modes", help="complex modes at one speed")
    m.set_defaults(handler=_modes)
    common(m)
    m.add_argument("--speed", type=float, default=0.0, help="rotor speed [rpm]")
    m.add_argument(
        "--modes",
        type=int,
        default=None,
        help="show the lowest N modes (default: all in JSON, 10 in text)",
    )

    c = sub.add_parser("campbell", help="Campbell diagram over a speed range")
    c.set_defaults(handler=_campbell)
    common(c)
    c.add_argument(
        "--speeds",
        required=True,
        metavar="START:STOP:COUNT",
        help="speed range [rpm], e.g. 0:20000:101",
    )
    c.add_argument("--modes", type=int, default=10, help="lowest N modes (default 10)")
    c.add_argument("--plot", metavar="FILE.png", help="write the diagram as PNG")

    r = sub.add_parser("reduce", help="H2 model reduction error vs retained modes")
    r.set_defaults(handler=_reduce)
    common(r)
    r.add_argument("--speed", type=float, default=0.0, help="rotor speed [rpm]")
    r.add_argument(
        "--modes",
        type=int,
        default=10,
        help="retained modes of the reduced model (default 10: 1B..5F); "
        "the table goes up to max(20, 2 N)",
    )
    r.add_argument("--plot", metavar="FILE.png", help="write the Fig. 3 plot as PNG")

    s = sub.add_parser("sensitivity", help="eigenvalue sensitivities to the gains")
    s.set_defaults(handler=_sensitivity)
    common(s)
    s.add_argument("--speed", type=float, default=0.0, help="rotor speed [rpm]")
    s.add_argument(
        "--modes", type=int, default=10, help="retained modes (default 10: 1B..5F)"
    )

    w = sub.add_parser(
        "sweep", help="gain schedule: the paper's descent at many speeds x weight sets"
    )
    w.set_defaults(handler=_sweep)
    common(w)
    w.add_argument("--speeds", required=True, metavar="START:STOP:COUNT",
                   help="speed range [rpm], e.g. 0:20000:21")  # fmt: skip
    w.add_argument(
        "--weights", metavar="FILE",
        help="weight sets: .toml/.json (S1, S2, T, or sets = [...]) or .csv (columns "
        "S1_1, S1_2, S2_1, .., T_2); default: the paper's",
    )  # fmt: skip
    w.add_argument(
        "--scale", action="append", default=[], metavar="W:F1,F2,..",
        help="weight sets: scale S1, S2 or T of the base weights by each factor "
        "(repeat for a grid), e.g. --scale T:0.1,1,10",
    )  # fmt: skip
    w.add_argument("--modes", type=int, default=10, help="retained modes (default 10)")
    method_arg(w)
    w.add_argument("--threads", type=int, default=0,
                   help="C++ threads (default 0: all cores)")  # fmt: skip
    w.add_argument("--max-iter", type=int, default=1000, help="most iterations")
    w.add_argument(
        "--out", metavar="FILE", help="write the table (.csv, .json, .parquet)"
    )
    w.add_argument("--checkpoint", metavar="FILE",
                   help="append finished points to FILE (JSON lines)")  # fmt: skip
    w.add_argument("--resume", action="store_true",
                   help="skip the points already in --checkpoint")  # fmt: skip
    w.add_argument(
        "--warm-start", action="store_true",
        help="speeds in order, each point from the previous speed's optimum",
    )  # fmt: skip
    w.add_argument("--plot", metavar="FILE.png", help="gains and J vs speed")
    w.add_argument(
        "--scheduler", metavar="ADDRESS",
        help="run the points as tasks on this Dask cluster (needs ambopt[dist])",
    )  # fmt: skip
    w.add_argument(
        "--scheduler-timeout", type=float, default=10.0, metavar="SECONDS",
        help="how long to try to reach --scheduler (default 10 s)",
    )  # fmt: skip

    ct = sub.add_parser(
        "cost", help="J (eq. 3-4) and its exact gradient at one speed and set of gains"
    )
    ct.set_defaults(handler=_cost)
    common(ct)
    ct.add_argument("--speed", type=float, required=True, help="rotor speed [rpm]")
    ct.add_argument(
        "--modes", default="10", metavar="N|all",
        help="retained modes (default 10), or 'all': every closed-loop mode",
    )  # fmt: skip
    ct.add_argument("--weights", metavar="FILE", help=".toml/.json with S1, S2, T")
    ct.add_argument("--control", choices=CONTROL_CONVENTIONS, default="kappa")
    ct.add_argument("--z0", choices=Z0_CONVENTIONS, default="impulse")
    corner_arg(ct)

    o = sub.add_parser("optimize", help="optimize the PD gains at one speed (Sec. 3-4)")
    o.set_defaults(handler=_optimize)
    common(o)
    o.add_argument("--speed", type=float, required=True, help="rotor speed [rpm]")
    method_arg(o)
    corner_arg(o)
    o.add_argument(
        "--modes", type=int, default=10, help="retained modes (default 10: 1B..5F)"
    )
    o.add_argument(
        "--weights",
        metavar="FILE",
        help=".toml/.json with S1, S2, T (diagonals or matrices; default: the "
        "paper's S1 = diag(2e3, 1e4), S2 = diag(10, 50), T = diag(2e-5, 1e-4))",
    )
    o.add_argument(
        "--control",
        choices=CONTROL_CONVENTIONS,
        default="kappa",
        help="u = kappa (kp p + kd p') as eq. 3-1 (default) or as printed in 3-3",
    )
    o.add_argument(
        "--z0",
        choices=Z0_CONVENTIONS,
        default="impulse",
        help="Z0 = B_R B_R^* (unit impulses at the bearings, default) or I",
    )
    o.add_argument("--max-iter", type=int, default=1000, help="most iterations")
    o.add_argument(
        "--plot", metavar="DIR", help="write Figs. 5-7 (J, P and D gains) into DIR"
    )
    g = sub.add_parser(
        "margin", help="ISO 14839-3 sensitivity peaks and zones of every control axis"
    )
    g.set_defaults(handler=_margin)
    common(g)
    where = g.add_mutually_exclusive_group(required=True)
    where.add_argument("--speed", type=float, help="rotor speed [rpm]")
    where.add_argument("--speeds", metavar="START:STOP:COUNT", help="speed range [rpm]")
    g.add_argument(
        "--limits", default="3,4,5", metavar="AB,BC,CD",
        help="peak |S| at the zone boundaries A/B, B/C, C/D (default 3,4,5)",
    )  # fmt: skip
    g.add_argument("--plot", metavar="FILE.png", help="Bode plots of S, T, G_o")

    lv = sub.add_parser(
        "level1",
        help="API 617 Level-I screening: log decrement vs applied cross-coupling Q",
    )
    lv.set_defaults(handler=_level1)
    common(lv)
    lv.add_argument("--speed", type=float, required=True, help="rotor speed [rpm]")
    lv.add_argument(
        "--node", type=int, action="append", required=True, metavar="N",
        help="node where Q acts (repeatable: the same Q at each)",
    )  # fmt: skip
    lv.add_argument(
        "--q", required=True, metavar="START:STOP:COUNT",
        help="applied cross-coupling Q [N/m], e.g. 0:2e5:21",
    )  # fmt: skip
    lv.add_argument(
        "--modes", type=int, default=6,
        help="modes continued in Q (default 6); the screened one is 1F",
    )  # fmt: skip
    lv.add_argument(
        "--mode", default="1F",
        help="the mode screened for Q0 (default 1F, the first forward mode)",
    )  # fmt: skip
    lv.add_argument(
        "--weights", type=float, nargs="+", metavar="W",
        help="Q's share at each --node, k_yz = W Q (default 1 each)",
    )  # fmt: skip
    lv.add_argument(
        "--q-max", type=float, default=None, metavar="Q",
        help="search Q0 up to this Q [N/m] (default: 1000 x the stiffest support)",
    )  # fmt: skip
    lv.add_argument("--plot", metavar="FILE.png", help="write the plot as PNG")

    ir = sub.add_parser(
        "import-ross",
        help="convert a rotor saved by ROSS (Rotor.save, .toml/.json) to an ambopt "
        "model file",
    )
    ir.set_defaults(handler=_import_ross)
    ir.add_argument("ross_file", help="the ROSS rotor file (.toml or .json)")
    ir.add_argument(
        "--out", required=True, metavar="MODEL.toml",
        help="the ambopt model file to write (.toml or .json)",
    )  # fmt: skip
    ir.add_argument(
        "--symmetrize", action="store_true",
        help="import anisotropic bearings and seals as their isotropic mean (and "
        "skew part), with a warning naming each and the size of the change",
    )  # fmt: skip

    u = sub.add_parser("unbalance", help="steady-state unbalance response vs speed")
    u.set_defaults(handler=_unbalance)
    common(u)
    u.add_argument("--node", type=int, required=True, help="unbalance node (from 0)")
    u.add_argument("--amount", type=float, required=True, metavar="KGM",
                   help="unbalance m e [kg m]")  # fmt: skip
    u.add_argument("--phase", type=float, default=0.0, metavar="DEG",
                   help="unbalance phase [deg] (default 0)")  # fmt: skip
    u.add_argument("--speeds", required=True, metavar="START:STOP:COUNT",
                   help="speed range [rpm]")  # fmt: skip
    u.add_argument("--at", type=int, nargs="+", metavar="NODE",
                   help="nodes of the orbits (default: the bearings')")  # fmt: skip
    u.add_argument("--plot", metavar="FILE.png", help="amplitudes vs speed")
    return p


def _print_json(args: argparse.Namespace, out: dict[str, Any]) -> None:
    """``out`` as JSON on stdout, with the figure written (``--plot``) named."""
    if getattr(args, "plot", None):
        out["plot"] = args.plot
    print(json.dumps(out, indent=2))


def _check_png(path: str | None) -> None:
    if path and not path.lower().endswith(".png"):
        raise ValueError(f"--plot must name a .png file, got '{path}'")


def _system(args: argparse.Namespace) -> RotorSystem:
    return load_model(args.model).assemble()


def _modes_arg(system: RotorSystem, n_modes: int) -> int:
    return check_count("--modes", n_modes, system.max_modes)


# --- one handler per sub-command (set as the sub-parser's default "handler") ---


def _reproduce(args: argparse.Namespace) -> None:
    if not args.out:
        raise ValueError("--out must name a folder")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ValueError(
            "reproduce draws figures and needs matplotlib: pip install 'ambopt[plot]'"
        ) from None
    reproduce(args.out)


def _modes(args: argparse.Namespace) -> None:
    system = _system(args)
    n_modes = None if args.modes is None else _modes_arg(system, args.modes)
    if n_modes is None and not args.json:
        n_modes = min(10, system.max_modes)  # the text shows the lowest 10
    # a subset is a Krylov solve (any model size); all modes the dense one
    modes = system.modes(args.speed, args.kp, args.kd, n_modes, ki=args.ki)
    if args.json:
        print(json.dumps(modes.to_dict(n_modes), indent=2))
    else:
        print(modes.table(n_modes))


def _sensitivity(args: argparse.Namespace) -> None:
    system = _system(args)
    sens = system.sensitivities(
        args.speed, args.kp, args.kd, n_modes=args.modes, ki=args.ki
    )
    print(json.dumps(sens.to_dict(), indent=2) if args.json else sens.table())


def _campbell(args: argparse.Namespace) -> None:
    system = _system(args)
    _check_png(args.plot)
    speeds = parse_speed_range(args.speeds)
    diagram = system.campbell(speeds, args.kp, args.kd, n_modes=args.modes, ki=args.ki)
    if args.plot:
        diagram.plot(args.plot)
    if args.json:
        _print_json(args, diagram.to_dict())
        return
    print(
        f"Campbell diagram of '{system.model.name}': {len(speeds)} speeds "
        f"{speeds[0]:g}..{speeds[-1]:g} rpm, {args.modes} modes"
    )
    crit = diagram.critical_speeds()
    for lab, values in crit.items():
        speeds_text = ", ".join(f"{v:.0f}" for v in values)
        print(f"  {lab} crosses 1x at {speeds_text} rpm")
    if not crit:
        print("  no mode crosses the 1x line in this range")
    if args.plot:
        print(f"wrote {args.plot}")


def _reduce(args: argparse.Namespace) -> None:
    system = _system(args)
    _check_png(args.plot)
    _modes_arg(system, args.modes)
    total = 2 * system.n_dof
    table = system.h2_table(
        args.speed,
        args.kp,
        args.kd,
        max_modes=min(total, max(20, 2 * args.modes)),
        ki=args.ki,
    )
    full = system.modal_model(args.speed, args.kp, args.kd, ki=args.ki)
    reduced = full.retained(n_modes=args.modes)
    error = full.h2_error(reduced)
    if args.plot:
        table.plot(args.plot, highlight=args.modes)
    if args.json:
        out = {
            "speed_rpm": args.speed,
            **gain_dict(table.gains, system.n_bearings),
            "h2": table.to_dict(),
            "retained": {
                "modes": args.modes,
                "labels": reduced.labels,
                "error": error,
                "relative_error": error / table.full,
            },
        }
        print(json.dumps(out, indent=2))
        return
    print(table.table())
    print(
        f"reduced model ({args.modes} modes, {reduced.labels[0]}..."
        f"{reduced.labels[-1]}): relative H2 error {error / table.full:.3%} "
        "(norm ratio ||H - H_R||_2 / ||H||_2)"
    )
    if args.plot:
        print(f"wrote {args.plot}")


def _corners(args: argparse.Namespace) -> dict[str, float] | None:
    """--corner NAME=HZ options as a mapping (None if none given)."""
    if not args.corner:
        return None
    out = {}
    for item in args.corner:
        name, sep, value = item.partition("=")
        try:
            hz = float(value)
        except ValueError:
            hz = math.nan
        if not sep or not name or not math.isfinite(hz):
            raise ValueError(
                f"--corner must be NAME=HZ with a number HZ, e.g. amplifier_hz1=1800, "
                f"got '{item}'"
            )
        out[name.strip()] = hz
    return out


def _cost(args: argparse.Namespace) -> None:
    system = _system(args)
    weights = Weights.load(args.weights) if args.weights else None
    corners = _corners(args)
    g = system.gains(args.kp, args.kd, args.ki, corners)
    if args.modes == "all":
        n_modes = int(system._core.n_modes(g))
    else:
        try:
            n_modes = int(args.modes)
        except ValueError:
            raise ValueError(
                f"--modes must be a count or 'all', got '{args.modes}'"
            ) from None
    kp, kd, ki = gain_parts(g, system.n_bearings)
    index = PerformanceIndex(
        system, args.speed, weights, n_modes, args.control, args.z0, kp, kd, ki=ki,
        corners=corners,
    )  # fmt: skip
    ev = index.evaluate(g)
    if not ev.stable:
        raise UnstableSystemError(f"J does not exist: {ev.reason}")
    assert ev.gradient is not None
    out = {
        "speed_rpm": float(args.speed),
        **gain_dict(g, system.n_bearings, system.corner_names),
        "n_modes": n_modes,
        "J": float(ev.J),
        "gradient": {n: float(x) for n, x in zip(system.gain_names, ev.gradient)},
        "max_real": float(ev.max_real),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"J = {ev.J:.10g} at {args.speed:g} rpm ({n_modes} retained modes)")
    for name, x in out["gradient"].items():
        unit = " [1/Hz]" if gain_kind(name).endswith("_hz") else ""
        print(f"  dJ/d{name:<4} = {x: .10g}{unit}")


def _optimize(args: argparse.Namespace) -> None:
    system = _system(args)
    weights = Weights.load(args.weights) if args.weights else None
    if args.plot:
        Path(args.plot).mkdir(parents=True, exist_ok=True)  # fail before the work
    result = optimize(
        system,
        args.speed,
        args.kp,
        args.kd,
        ki=args.ki,
        corners=_corners(args),
        params=args.params,
        method=args.method,
        weights=weights,
        n_modes=args.modes,
        control=args.control,
        z0=args.z0,
        max_iter=args.max_iter,
        max_sensitivity=args.max_sensitivity,
    )
    paths = result.plot(args.plot) if args.plot else []
    if args.json:
        out = result.to_dict()
        if paths:
            out["plots"] = [str(p) for p in paths]
        print(json.dumps(out, indent=2))
        return
    print(result.table())
    for path in paths:
        print(f"wrote {path}")


def parse_limits(text: str) -> tuple[float, float, float]:
    """'3,4,5' -> the zone boundaries (checked)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(
            f"--limits must be three numbers A/B,B/C,C/D, got '{text}'"
        ) from None
    try:
        return check_limits(values)
    except ValueError as error:
        raise ValueError(f"--{error}") from None


def _margin(args: argparse.Namespace) -> None:
    system = _system(args)
    _check_png(args.plot)
    limits = parse_limits(args.limits)
    speeds = [args.speed] if args.speeds is None else parse_speed_range(args.speeds)
    margins = system.sensitivity_margins(
        speeds, args.kp, args.kd, limits=limits, ki=args.ki
    )
    if args.plot:
        system.axis_responses(speeds[0], args.kp, args.kd, ki=args.ki).plot(args.plot)
    if args.json:
        if args.speeds is None:
            out = margins[0].to_dict()
        else:
            out = {
                "speeds": [
                    {"speed_rpm": m.speed_rpm, "axes": m.to_dict()["axes"]}
                    for m in margins
                ],
                "limits": margins[0].to_dict()["limits"],
            }
        _print_json(args, out)
        return
    for m in margins:
        print(m.table())
    if args.plot:
        print(f"wrote {args.plot}")


def _level1(args: argparse.Namespace) -> None:
    system = _system(args)
    _check_png(args.plot)
    q = parse_speed_range(args.q, "--q", "N/m")
    result = system.level1(
        args.speed, args.node, q, args.kp, args.kd, ki=args.ki,
        n_modes=_modes_arg(system, args.modes), weights=args.weights,
        mode=args.mode, q_max=args.q_max,
    )  # fmt: skip
    if args.plot:
        result.plot(args.plot)
    if args.json:
        _print_json(args, result.to_dict())
        return
    print(result.table())
    if args.plot:
        print(f"wrote {args.plot}")


def _import_ross(args: argparse.Namespace) -> None:
    model, notes = from_ross(args.ross_file, args.symmetrize)
    for note in notes:
        warnings.warn(note, stacklevel=1)
    model.save(args.out)
    pedestals = sum(b.pedestal is not None for b in model.bearings) + sum(
        p.pedestal is not None for p in model.passive_bearings
    )
    print(
        f"wrote {args.out}: {model.n_elements} elements, {model.n_nodes} nodes, "
        f"{len(model.disks)} disks, {len(model.bearings)} magnetic bearings, "
        f"{len(model.passive_bearings)} passive bearings, "
        f"{len(model.point_masses)} point masses, {pedestals} pedestals"
    )


def _unbalance(args: argparse.Namespace) -> None:
    system = _system(args)
    _check_png(args.plot)
    speeds = parse_speed_range(args.speeds)
    response = system.unbalance_response(
        speeds, Unbalance(args.node, args.amount, args.phase), args.kp, args.kd,
        nodes=args.at, ki=args.ki,
    )  # fmt: skip
    if args.plot:
        response.plot(args.plot)
    if args.json:
        _print_json(args, response.to_dict())
        return
    print(
        f"unbalance {args.amount:g} kg m at node {args.node}, {len(speeds)} speeds "
        f"{speeds[0]:g}..{speeds[-1]:g} rpm"
    )
    found = response.peaks()
    if not found:
        top = response.amplitude.max(axis=0)
        print(
            "  no resonance peak inside this speed range; largest orbit radius: "
            + ", ".join(
                f"node {n}: {a * 1e6:.4g} um" for n, a in zip(response.nodes, top)
            )
        )
    for peak in found:
        af = peak["amplification_factor"]
        print(
            f"  node {peak['node']}: peak {peak['amplitude'] * 1e6:.4g} um at "
            f"{peak['speed_rpm']:.0f} rpm"
            + ("" if af is None else f", amplification factor {af:.3g}")
        )
    if args.plot:
        print(f"wrote {args.plot}")


def weight_sets(base: Weights, scales: Sequence[str]) -> list[Weights]:
    """The grid of weight sets from '--scale W:F1,F2,..' options (W one of S1, S2,
    T): every combination of the factors, applied to ``base``."""
    factors = {"S1": [1.0], "S2": [1.0], "T": [1.0]}
    for text in scales:
        name, _, values = text.partition(":")
        if name not in factors or not values:
            raise ValueError(f"--scale must be S1, S2 or T:F1,F2,.., got '{text}'")
        try:
            fs = [float(v) for v in values.split(",")]
        except ValueError:
            raise ValueError(f"--scale factors must be numbers, got '{text}'") from None
        if not all(math.isfinite(f) and f > 0 for f in fs):
            raise ValueError(f"--scale factors must be finite and > 0, got '{text}'")
        factors[name] = fs
    return [
        base.scaled(s1, s2, t)
        for s1 in factors["S1"]
        for s2 in factors["S2"]
        for t in factors["T"]
    ]


def _sweep(args: argparse.Namespace) -> None:
    system = _system(args)
    speeds = parse_speed_range(args.speeds)
    bases = Weights.load_sets(args.weights) if args.weights else [Weights.paper()]
    sets = [w for base in bases for w in weight_sets(base, args.scale)]
    _check_png(args.plot)
    if args.resume and not args.checkpoint:
        raise ValueError("--resume needs --checkpoint FILE")
    if args.out and Path(args.out).suffix.lower() not in (".csv", ".json", ".parquet"):
        raise ValueError(f"--out must end in .csv, .json or .parquet, got '{args.out}'")

    bar: Any = None
    try:
        from tqdm import tqdm  # a bar when tqdm is there, else a counter
    except ImportError:
        tqdm = None

    def progress(finished: int, total: int) -> None:
        nonlocal bar
        if args.json:
            return
        if tqdm is not None:
            if bar is None:
                bar = tqdm(total=total, unit="point", desc="sweep", file=sys.stderr)
            bar.update(finished - bar.n)
        else:
            print(f"\r  {finished}/{total} points", end="", file=sys.stderr, flush=True)

    client = None
    if args.scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise ValueError(
                "--scheduler needs Dask: pip install 'ambopt[dist]'"
            ) from None
        wait = args.scheduler_timeout
        if not (math.isfinite(wait) and wait > 0):
            raise ValueError(f"--scheduler-timeout must be > 0 [s], got {wait}")
        try:
            client = Client(args.scheduler, timeout=wait)
        except (OSError, TimeoutError) as exc:
            raise ValueError(
                f"--scheduler {args.scheduler}: the Dask scheduler cannot be reached "
                f"within {wait:g} s ({exc}); is it running? (--scheduler-timeout sets "
                "the wait)"
            ) from None
    try:
        schedule = sweep(
            system, speeds, sets, args.kp, args.kd, ki=args.ki, n_modes=args.modes,
            params=args.params,
            method=args.method, max_iter=args.max_iter, threads=args.threads,
            checkpoint=args.checkpoint, resume=args.resume, progress=progress,
            client=client, warm_start=args.warm_start,
            max_sensitivity=args.max_sensitivity,
        )  # fmt: skip
    finally:
        if client is not None:
            client.close()
    if bar is not None:
        bar.close()
    elif not args.json:
        print(file=sys.stderr)
    if args.out:
        schedule.save(args.out)
    if args.plot:
        schedule.plot(args.plot)
    if args.json:
        print(json.dumps(schedule.to_dict(), indent=2))
        return
    for w in range(len(sets)):
        print(f"weight set {w}: {sets[w].to_dict()}")
        head = ["speed_rpm", *system.gain_names, "J", "iterations", "converged"]
        print("  " + " ".join(f"{h:>10}" for h in head))
        for r in schedule.table(w):
            print("  " + " ".join(
                f"{r[h]:>10.4g}" if isinstance(r[h], float) else f"{r[h]!s:>10}"
                for h in head
            ))  # fmt: skip
    for path in (args.out, args.plot):
        if path:
            print(f"wrote {path}")


def _join_negative_values(argv: list[str]) -> list[str]:
    """'--speeds -20000:0:101' -> '--speeds=-20000:0:101', and so for --q (argparse
    would take a value starting with '-' that is not a plain number for an
    option)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if (
            argv[i] in ("--speeds", "--q")
            and i + 1 < len(argv)
            and argv[i + 1].startswith("-")
        ):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _show_warning(message: Warning | str, *_: Any, **__: Any) -> None:
    """Warnings as one line on stderr, like the errors."""
    print(f"ambopt: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ambopt`` console script; returns the exit status."""
    args = _parser().parse_args(
        _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = _show_warning
            args.handler(args)
    except ValueError as exc:
        print(f"ambopt: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ambopt: error: cannot write or read a file: {exc}", file=sys.stderr)
        return 2
    except NumericalError as exc:
        print(f"ambopt: numerical failure: {exc}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
