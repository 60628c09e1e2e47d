"""
Eigenpair sensitivities
=======================

d lambda / d gain of the lowest modes from one bordered solve each (eq. 2-23), and
the first-order prediction of the eigenvalue 1B against exact solves as kp1 moves
(the paper's Fig. 4).
"""

import ambopt

system = ambopt.load_model("flywheel").assemble()
sens = system.sensitivities(5000, n_modes=10)
for label, row in zip(sens.modes.labels[:4], sens.dlambda[:4]):
    print(label, row)
scan = system.gain_scan("1B", "kp1", speed_rpm=5000)
scan.plot()
