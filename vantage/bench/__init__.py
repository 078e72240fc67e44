"""``vantage bench``: the planner's speed and quality per part, as a table and as JSON.

Timings are steady-state: a small warm-up plan runs first so that one-off costs (lazy library
loading, thread pools) are not charged to the first part. Interpreter start-up and imports are
excluded, as the targets ask.

One module per benchmark: `parts`, `presegment`, `methods`, `table2` and `cluster` (``vantage
bench --cluster``: the same planner run as a job on a local cluster, measured with the
`harness` and read from the job's events by `timeline`); `printers` draws their tables and
`run` picks the one the command line asks for.
"""

from vantage.bench.cluster import CLUSTER_TARGETS, bench_cluster
from vantage.bench.methods import COVERING_DENSITY, bench_methods, covering_bound
from vantage.bench.parts import bench_parts
from vantage.bench.presegment import bench_presegment
from vantage.bench.run import run_bench
from vantage.bench.table2 import bench_table2

__all__ = [
    "CLUSTER_TARGETS",
    "COVERING_DENSITY",
    "bench_cluster",
    "bench_methods",
    "bench_parts",
    "bench_presegment",
    "bench_table2",
    "covering_bound",
    "run_bench",
]
