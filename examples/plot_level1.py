"""
API 617 Level-I stability screening
===================================

The log decrement of every retained mode versus an applied destabilizing
cross-coupling Q at the mid-span node, and Q0 where the first forward mode's log
decrement reaches zero (found by continuation and Newton, not on the grid).
"""

import ambopt
import numpy as np

system = ambopt.load_model("flywheel").assemble()
result = system.level1(5000, nodes=[10], q=np.linspace(0, 2e5, 21))
print(f"Q0 = {result.q0:.6g} N/m")
result.plot()
