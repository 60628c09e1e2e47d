"""
Campbell diagram with the damping view
======================================

The lowest ten modes of the flywheel from 0 to 20000 rpm, continued along the speed
axis (Newton on the band system, no eigen-solve per speed), with each mode's damping
ratio beside its frequency.
"""

import ambopt

system = ambopt.load_model("flywheel").assemble()
diagram = system.campbell(range(0, 20001, 200), kp=[0.4, 0.4], kd=[0.001, 0.001])
print(diagram.critical_speeds())
diagram.plot()
