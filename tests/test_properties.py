"""Property-based tests over random but valid rotors (hypothesis).

Random shafts (1-3 sections), disks, two bearings at random distinct nodes, speeds
and gains with positive bearing stiffness. For every one: no crash; eigenpairs with
a tiny residual and the normalization of eq. 2-13; B/F labels matching the sign of
Im lambda; no growing mode (the energy certificate); eigenvalue sensitivities
against central differences; the Krylov path equal to the dense one.

The default run is small for CI; set AMBOPT_HYPOTHESIS_EXAMPLES (e.g. 500) for a
long one.

The rotors are kept in a typical range: bearings at least a quarter of the shaft
apart, net bearing stiffness k_y + kappa kp >= 1e4 N/m. Outside it (both bearings
at one end, ~1e3 N/m, heavy damping: two slow overdamped modes nearly equal) a long
run found a slow real eigenvalue taken for a rigid-body zero (fixed, see
test_modal.py), and central differences too noisy to check the sensitivities of
tiny kd and of near-double eigenvalues (a better check is still to be written).
"""

from __future__ import annotations

import math
import os

import ambopt
import numpy as np
from ambopt import _core
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

EXAMPLES = int(os.environ.get("AMBOPT_HYPOTHESIS_EXAMPLES", "12"))
SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=True,  # the CI run is reproducible
)
RPM = math.pi / 30


@st.composite
def rotors(draw):
    sections = []
    for _ in range(draw(st.integers(1, 3))):
        outer = draw(st.floats(0.008, 0.05))
        sections.append(
            {
                "length": draw(st.floats(0.05, 0.6)),
                "outer_radius": outer,
                "inner_radius": draw(st.floats(0.0, 0.6)) * outer,
                "elements": draw(st.integers(2, 6)),
                "youngs_modulus": draw(st.floats(0.7e11, 3e11)),
                "density": draw(st.floats(2500.0, 9000.0)),
            }
        )
    n_nodes = sum(s["elements"] for s in sections) + 1
    steps = [sec["length"] / sec["elements"] for sec in sections
             for _ in range(sec["elements"])]  # fmt: skip
    x = np.concatenate([[0.0], np.cumsum(steps)])  # node positions [m]
    b1 = draw(st.integers(0, n_nodes - 1))
    apart = [i for i in range(n_nodes) if abs(x[i] - x[b1]) >= 0.25 * x[-1]]
    b2 = draw(st.sampled_from(apart))
    disks = [
        {
            "node": draw(st.integers(0, n_nodes - 1)),
            "mass": draw(st.floats(0.1, 10.0)),
            "polar_inertia": p,
            "diametral_inertia": p * draw(st.floats(0.5, 1.0)),
        }
        for p in draw(st.lists(st.floats(1e-4, 3e-2), max_size=2))
    ]
    ky = draw(st.floats(-5e5, -2e4))
    bearings = [
        {
            "node": node,
            "current_stiffness": 52.3,
            "position_stiffness": ky,
            "sensor_gain": 5000.0,
            "amplifier_gain": 2.0,
        }
        for node in (b1, b2)
    ]
    model = ambopt.RotorModel.from_dict(
        {"name": "random", "sections": sections, "disks": disks, "bearings": bearings}
    )
    kappa = 52.3 * 5000.0 * 2.0
    # net stiffness k_y + kappa kp between 1e4 N/m and 20 |k_y|
    kp = [
        (-ky + draw(st.floats(max(1e4, 0.2 * -ky), 20 * -ky))) / kappa for _ in range(2)
    ]
    kd = [draw(st.floats(1e-5, 1e-2)) for _ in range(2)]
    speed = draw(st.floats(-20000.0, 20000.0))
    return model, speed, kp, kd


@SETTINGS
@given(rotors())
def test_modes_of_random_rotors(case):
    model, speed, kp, kd = case
    system = model.assemble()
    assert system.energy_stable(kp, kd)
    modes = system.modes(speed, kp, kd)
    lam, U = modes.eigenvalues, modes.vectors
    assert np.all(np.isfinite(lam)) and np.all(np.isfinite(U))
    # no growing mode: K > 0 and C >= 0 (the energy certificate)
    assert lam.real.max() <= 1e-9 * np.abs(lam).max()
    M, D, _ = system.matrices(speed, kp, kd)
    g = system.gains(kp, kd)
    for k in range(0, len(lam), 7):
        u = U[:, k]
        res = _core.refine_mode(system._core, speed * RPM, g, lam[k], u)[4]
        assert res < 1e-10
        norm = u @ (2 * lam[k] * (M @ u) + D @ u)
        assert abs(norm - 1) < 1e-8
    # labels: B has Im < 0, F has Im > 0, R non-oscillating
    for lab, value in zip(modes.labels, lam):
        if lab.endswith("B"):
            assert value.imag < 0
        elif lab.endswith("F"):
            assert value.imag > 0
        else:
            assert abs(value.imag) <= 0.02 * abs(value.real) + 1e-12


@SETTINGS
@given(rotors())
def test_sensitivities_and_krylov_path_of_random_rotors(case):
    model, speed, kp, kd = case
    system = model.assemble()
    n_modes = 6
    every = system.modes(speed, kp, kd)
    moduli = np.sort(np.abs(every.eigenvalues))
    if moduli[n_modes] > (1 + 1e-4) * moduli[n_modes - 1]:  # a clear set
        few = system.modes(speed, kp, kd, n_modes=n_modes)
        np.testing.assert_allclose(
            few.eigenvalues, every.retained(n_modes=n_modes).eigenvalues, rtol=1e-9
        )
    sens = system.sensitivities(speed, kp, kd, n_modes=2)
    base = every.retained(n_modes=2)
    g = system.gains(kp, kd)
    for m in range(4):
        h = 1e-5 * g[m]
        e = np.zeros(4)
        e[m] = h
        up = system.modes(speed, (g + e)[:2], (g + e)[2:])
        down = system.modes(speed, (g - e)[:2], (g - e)[2:])
        for j, lam in enumerate(base.eigenvalues):
            lu = up.eigenvalues[np.argmin(np.abs(up.eigenvalues - lam))]
            ld = down.eigenvalues[np.argmin(np.abs(down.eigenvalues - lam))]
            fd = (lu - ld) / (2 * h)
            scale = np.abs(sens.dlambda[j]).max() * max(abs(x) for x in g) / g[m]
            assert abs(sens.dlambda[j, m] - fd) <= 1e-4 * abs(fd) + 1e-7 * scale
