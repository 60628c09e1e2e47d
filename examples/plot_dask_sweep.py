"""
A gain schedule on a Dask cluster
=================================

The same sweep as on one machine, its points sent in chunks as Dask tasks: here to a
LocalCluster in this process; pass the ``Client`` of a real cluster (or
``ambopt sweep ... --scheduler tcp://host:8786``) to spread a large sweep.
"""

import ambopt
from ambopt import Weights
from ambopt.sweep import sweep
from dask.distributed import Client, LocalCluster

system = ambopt.load_model("flywheel").assemble()
cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=False)
with cluster, Client(cluster) as client:
    schedule = sweep(system, range(0, 20001, 4000), [Weights.paper()], client=client)
print(schedule.rows[-1])
schedule.plot()
