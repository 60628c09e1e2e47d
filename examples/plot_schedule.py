"""
A gain schedule over speed and weights
======================================

The optimal gains at 11 speeds for two weight sets (the paper's, and one that
penalizes the control effort 10 times more), every round of all 22 descents one
batched call of the core on C++ threads.
"""

import ambopt
from ambopt import Weights
from ambopt.sweep import sweep

system = ambopt.load_model("flywheel").assemble()
sets = [Weights.paper(), Weights.paper().scaled(t=10)]
schedule = sweep(system, range(0, 20001, 2000), sets, threads=0, warm_start=True)
print(schedule.rows[0])
schedule.plot()
