"""ISO 14839-3 sensitivity peaks of every control axis of the flywheel at 101 speeds
(0 .. 20000 rpm): ambopt's ``sensitivity_margins`` against a plain numpy/scipy
implementation.

The numpy/scipy side does it the obvious way on the independent real-coordinate
model of ``tests/reference_models.py`` (4 real DOFs per node, 88 DOFs): at each speed
the plant receptance G(j w) of the 4 control axes (k_y only) by dense LU solves at
2000 log-spaced frequencies over 1 Hz .. 10 kHz, S = (I + G C)^-1, and the 4 largest
local maxima of each |S_ii| refined by bounded Brent (scipy.optimize.minimize_scalar).
It is timed on 3 of the speeds only (0, 10000, 20000 rpm); the per-speed times are
compared. Both sides must give the same peaks, to 1e-8 relative, at the same
frequencies, to 1e-4 relative: a plain LU of this ill-conditioned pencil (stiffness
entries ~1e10 N/m, bearings ~1e5 N/m) is good to ~1e-9 and jitters by ~1e-10 from
one frequency to the next, which locates a flat maximum (kappa = -d2 ln|S| /
d(ln f)^2 ~ 3) only to ~sqrt(2e-10 / kappa) ~ 1e-5 (tests/test_margins.py refines
its solves and checks to 1e-10 and 1e-6).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import ambopt
import numpy as np
import pytest
from ambopt.margins import sensitivity_margins

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import reference_models as rm

SPEEDS = np.linspace(0.0, 20000.0, 101)
TIMED = [0, 50, 100]  # indices of the speeds the numpy side is timed on
N_FREQ = 2000
BAND_HZ = (1.0, 1e4)
RPM = math.pi / 30.0


class NumpyMargins:
    """Peaks of |S_ii| of the real model's control axes by dense scans."""

    def __init__(self, model: ambopt.RotorModel, kp, kd):
        elements = [
            {
                "length": s.length / s.elements,
                "ro": s.outer_radius,
                "ri": s.inner_radius,
                "E": s.youngs_modulus,
                "rho": s.density,
            }
            for s in model.sections
            for _ in range(s.elements)
        ]
        disks = [
            {
                "node": d.node,
                "m": d.mass,
                "Ip": d.polar_inertia,
                "Id": d.diametral_inertia,
            }
            for d in model.disks
        ]
        for r in model.rings:
            m, ip, idiam = r.inertia()
            disks.append({"node": r.node, "m": m, "Ip": ip, "Id": idiam})
        bearings = [
            {"node": b.node, "k": b.position_stiffness, "c": 0.0}
            for b in model.bearings
        ]
        mats = rm.real_rotor_matrices(elements, disks, bearings, model.n_nodes)
        self.M, self.C, self.G, self.K = (mats[k] for k in ("M", "C", "G", "K"))
        self.axes = rm.axis_dofs([b.node for b in model.bearings])
        self.kappa = np.array([b.kappa for b in model.bearings])
        self.kp, self.kd = kp, kd
        self.nb = len(model.bearings)

    def s_diag(self, rpm, f_hz):
        s = 2j * np.pi * np.atleast_1d(f_hz)
        G = rm.real_receptance(
            self.M, self.C + rpm * RPM * self.G, self.K, self.axes, s
        )
        S = rm.loop_sensitivity(G, rm.pd_axis_gains(self.kappa, self.kp, self.kd, s))
        return np.diagonal(S, axis1=1, axis2=2)

    def peaks(self, rpm):
        """(peak, frequency [Hz]) per axis in ambopt's order (bearing 1 y, 1 z, ..)."""
        x = np.geomspace(*BAND_HZ, N_FREQ)
        grid = np.abs(self.s_diag(rpm, x))
        out = []
        for b in range(self.nb):
            for i in (b, self.nb + b):  # y, z

                def size(f, i=i):
                    return np.abs(self.s_diag(rpm, f)[:, i])

                out.append(rm.scan_maximum(size, x, grid[:, i]))
        return out


@pytest.fixture(scope="module")
def model():
    return ambopt.load_model("flywheel")


@pytest.fixture(scope="module")
def system(model):
    return model.assemble()


@pytest.fixture(scope="module")
def plain(model, system):
    g = system.gains()
    return NumpyMargins(model, g[:2], g[2:])


@pytest.fixture(scope="module")
def numpy_reference(plain):
    return [plain.peaks(SPEEDS[i]) for i in TIMED]


TIMES: dict[str, float] = {}


def assert_same_peaks(margins, reference):
    for m, ref in zip(margins, reference, strict=True):
        for axis, (peak, f0) in zip(m.axes, ref, strict=True):
            assert axis.peak == pytest.approx(peak, rel=1e-8)
            assert axis.frequency_hz == pytest.approx(f0, rel=1e-4)


def report():
    """Per-speed times and ratios (printed with -s; also in extra_info)."""
    if "numpy" not in TIMES:
        return
    n = TIMES["numpy"]
    for key in sorted(k for k in TIMES if k != "numpy"):
        a = TIMES[key]
        print(
            f"\nsensitivity peaks per speed: {key} {a * 1e3:.3f} ms, "
            f"numpy/scipy {n * 1e3:.1f} ms, ratio {n / a:.0f}x"
        )


@pytest.mark.benchmark(
    group="ISO 14839-3 peaks, 4 axes: per 101 speeds (ambopt) / 3 speeds (numpy)"
)
@pytest.mark.parametrize("threads", [0, 1])  # 0: both cores
def test_ambopt_margins(benchmark, system, numpy_reference, threads):
    start = time.perf_counter()
    margins = benchmark(sensitivity_margins, system, SPEEDS, threads=threads)
    wall = time.perf_counter() - start
    stats = getattr(benchmark, "stats", None)
    per_run = stats.stats.min if stats is not None else wall
    key = f"ambopt threads={threads}"
    TIMES[key] = per_run / SPEEDS.size
    benchmark.extra_info["seconds_per_speed"] = TIMES[key]
    assert [m.speed_rpm for m in margins] == list(SPEEDS)
    for m in margins:
        assert len(m.axes) == 4
        p = [a.peak for a in m.axes]
        assert all(np.isfinite(p)) and p[0] == p[1] and p[2] == p[3]  # y, z alike
    assert_same_peaks([margins[i] for i in TIMED], numpy_reference)
    report()


@pytest.mark.benchmark(
    group="ISO 14839-3 peaks, 4 axes: per 101 speeds (ambopt) / 3 speeds (numpy)"
)
def test_numpy_margins(benchmark, system, plain, numpy_reference):
    def per_speed():
        return [plain.peaks(SPEEDS[i]) for i in TIMED]

    start = time.perf_counter()
    result = benchmark.pedantic(per_speed, rounds=1, iterations=1)
    TIMES["numpy"] = (time.perf_counter() - start) / len(TIMED)
    benchmark.extra_info["seconds_per_speed"] = TIMES["numpy"]
    assert result == numpy_reference  # deterministic
    assert_same_peaks(sensitivity_margins(system, SPEEDS[TIMED]), result)
    report()
