"""Export to python-control: the real realization of the modal model.

Checked against the dense real-coordinate model of tests/reference_models.py (4 real
DOF per node, written separately from the package), through ``RealLoops`` of
test_margins: with every mode retained, the StateSpace's frequency response must be
the real receptance of the bearing axes [y_1, y_2, z_1, z_2], closed loop at the PD
gains and the plant at kp = kd = 0.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_margins import RealLoops

control = pytest.importorskip("control")

SPEED = 5000.0
KP, KD = (0.45, 0.4), (1.2e-3, 0.9e-3)
FREQ_HZ = np.array([3.0, 19.0, 60.0, 389.0, 1200.0])


def frequency_response(ss, s: np.ndarray) -> np.ndarray:
    """(len(s), outputs, inputs) of a control.StateSpace, by control's own evalfr."""
    return np.array([np.asarray(ss(x)) for x in s])


@pytest.mark.parametrize(("kp", "kd"), [(KP, KD), ((0.0, 0.0), (0.0, 0.0))])
def test_state_space_is_the_real_receptance(flywheel, flywheel_system, kp, kd):
    model = flywheel_system.modal_model(SPEED, kp, kd)  # every mode
    ss = model.to_control()
    nb = flywheel_system.n_bearings
    assert ss.ninputs == ss.noutputs == 2 * nb and ss.nstates == 2 * len(model)
    s = 2j * np.pi * FREQ_HZ
    ref = RealLoops(flywheel)
    expected = (
        ref.closed_receptance(SPEED, s, kp, kd)
        if any(kp) or any(kd)
        else ref.plant(SPEED, s)
    )
    got = frequency_response(ss, s)
    scale = np.abs(expected).max(axis=(1, 2), keepdims=True)
    assert np.abs(got - expected).max() / scale.min() < 1e-7
    # the y-z coupling of a spinning rotor is there (not a block-diagonal export)
    assert np.abs(expected[:, :nb, nb:]).max() > 1e-3 * scale.max()


def test_poles_are_the_modes_and_their_conjugates(flywheel_system):
    model = flywheel_system.modal_model(SPEED, KP, KD, n_modes=10)
    A, B, C, D = model.real_state_space()
    assert np.isrealobj(A) and np.isrealobj(B) and np.isrealobj(C) and not D.any()
    lam = model.modes.eigenvalues
    expected = np.sort_complex(np.concatenate([lam, lam.conj()]))
    poles = np.sort_complex(np.asarray(control.poles(model.to_control())))
    np.testing.assert_allclose(poles, expected, rtol=1e-12, atol=1e-9)
