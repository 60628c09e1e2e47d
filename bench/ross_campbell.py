"""Campbell diagram of the flywheel: ambopt's continuation against ROSS's
``Rotor.run_campbell`` (ROSS 2.3.0), frequencies and timings.

A stand-alone script like ``ross_amb_sensitivity.py`` (not a test or a pytest
benchmark; ROSS is not a dependency of ambopt and is imported inside ``main``
only; without it the script exits with status 0). Run it with a Python where both
are importable, e.g.::

    PYTHONDONTWRITEBYTECODE=1 PYTHONPATH=python /tmp/ross/bin/python \\
        bench/ross_campbell.py [--speeds 21 101] [--json FILE]

The ROSS rotor is built by ``ross_amb_sensitivity.build_ross`` (one ShaftElement
per ambopt element, disks and rings as DiskElements, MagneticBearingElements with
ambopt's k_y, k_i and PD gains; their frequency-domain coefficients are then
k_y + kappa kp and kappa kd, as ambopt's bearings). Both run on one thread. The
frequencies compared at each speed are ambopt's 10 branches |Im lambda| / 2 pi,
each against the nearest of ROSS's 16 lowest ``wd`` (ROSS's 6 DOF per node add
axial and torsional modes that the lateral model has not). ROSS runs with
``frequencies=16`` (what the comparison needs), ambopt with its 10 modes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))


def median_time(f, repeat: int) -> tuple[float, object]:
    out, times = None, []
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="flywheel")
    p.add_argument("--speeds", type=int, nargs="+", default=[21, 101])
    p.add_argument("--max-rpm", type=float, default=20000.0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", help="write the numbers to this file")
    args = p.parse_args(argv)
    from ross_amb_sensitivity import build_ross, import_ross, quiet_fds

    rs = import_ross()
    if rs is None:
        return 0
    import ambopt

    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
    except ImportError:
        print("(threadpoolctl missing: set OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1)")
    model = ambopt.load_model(args.model)
    system = model.assemble()
    nb = system.n_bearings
    g = system.gains()
    kp, kd = g[:nb], g[nb:]
    rotor, _, _ = build_ross(rs, model, kp, kd)
    out = {"ross_version": rs.__version__, "model": model.name, "runs": []}
    print(f"ROSS {rs.__version__}, ambopt model {model.name!r}, kp {kp}, kd {kd}")
    for count in args.speeds:
        speeds = np.linspace(0.0, args.max_rpm, count)
        t_ambopt, diagram = median_time(
            lambda speeds=speeds: system.campbell(speeds), args.repeat
        )
        with quiet_fds(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t_ross, camp = median_time(
                lambda s=speeds: rotor.run_campbell(s * np.pi / 30, frequencies=16), 1
            )
        # ROSS's 6 DOF per node add axial and torsional modes (speed-independent,
        # undamped): each ambopt branch is compared with ROSS's nearest frequency
        ross_hz = np.asarray(camp.wd) / (2 * np.pi)
        ours = diagram.frequencies_hz
        rel = np.array([
            [np.min(np.abs(ross_hz[i] - f)) / f for f in ours[i]]
            for i in range(len(speeds))
        ])  # fmt: skip
        row = {
            "speeds": count,
            "ambopt_s": t_ambopt,
            "ross_s": t_ross,
            "ratio": t_ross / t_ambopt,
            "max_relative_frequency_difference": float(rel.max()),
        }
        out["runs"].append(row)
        print(
            f"  {count:4d} speeds x 10 modes: ambopt {1e3 * t_ambopt:8.1f} ms, ROSS "
            f"{t_ross:7.2f} s ({row['ratio']:.0f}x); frequencies agree to "
            f"{rel.max():.1e} (relative, worst mode and speed)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
