"""
ISO 14839-3 margins and the unbalance response
==============================================

The sensitivity function of every control axis with its peak and zone (A/B/C/D at
3/4/5), and the orbit at the bearings for an unbalance at the disk, with the peaks'
amplification factors and separation margins.
"""

import ambopt
from ambopt import Unbalance

system = ambopt.load_model("flywheel").assemble()
margins = system.sensitivity_margins(5000, kp=[0.4, 0.4], kd=[0.001, 0.001])[0]
print(margins.table())
system.axis_responses(5000).plot()

response = system.unbalance_response(
    range(100, 30001, 100), Unbalance(node=14, amount=1e-5)
)
print(response.peaks(operating_range_rpm=(3000, 20000)))
response.plot()
