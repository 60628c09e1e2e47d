"""
The paper reproduced: the gain descent at 5000 rpm
==================================================

The paper's steepest descent over [kp1, kp2, kd1, kd2] from kp = 0.4, kd = 0.001
(Section 4, Figs. 5-7), and the true minimum of J by L-BFGS-B for comparison.
``ambopt reproduce`` runs the whole paper (Figs. 3-9 and a report).
"""

import ambopt
import matplotlib.pyplot as plt
from ambopt.optimize import optimize

system = ambopt.load_model("flywheel").assemble()
result = optimize(system, 5000, kp=[0.4, 0.4], kd=[0.001, 0.001])
print(f"paper's descent: J = {result.J:.5f}, kp = {result.kp}, kd = {result.kd}")
best = optimize(system, 5000, method="lbfgsb")
print(f"L-BFGS-B:        J = {best.J:.5f}, kp = {best.kp}, kd = {best.kd}")
# (result.plot(directory) writes the paper's Figs. 5-7 as PNGs; here J by hand)
fig, ax = plt.subplots()
iterations = [h["iteration"] for h in result.history]
ax.plot(iterations, [h["J"] for h in result.history], "o-")
ax.axhline(best.J, ls="--", color="k", label="L-BFGS-B minimum")
ax.set(xlabel="iteration", ylabel="J", title="Fig. 5: the performance index")
ax.legend()
