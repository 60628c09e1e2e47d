"""
A controller as built: integrator, filters, amplifier, delay
============================================================

A filtered PID with a second-order low-pass, a notch, an amplifier bandwidth and a
transport delay on both bearings; its closed-loop modes (the integrator's labelled
C) and sensitivity peaks.
"""

import dataclasses

import ambopt
from ambopt.controllers import Controller, Lowpass, Notch

ctl = Controller(
    derivative_filter_hz=1500,
    amplifier_hz=2000,
    lowpass=[Lowpass(8000, order=2)],
    notch=[Notch(3000, width_hz=300, depth=20)],
    delay_s=2e-5,
)
model = ambopt.load_model("flywheel")
model = dataclasses.replace(
    model,
    structural_damping=2e-7,
    bearings=[dataclasses.replace(b, controller=ctl) for b in model.bearings],
)
system = model.assemble()
modes = system.modes(5000, ki=[1, 1], n_modes=12)
print(modes.table())
system.axis_responses(5000, ki=[1, 1]).plot()
