"""poricov.runtime — agent processes and their Zenoh sessions (node/), the supervisor (swarm/),
the in-process simulator (sim/), run set-up (setup/), fault injection (chaos/), benchmarks
(bench/) and the `poricov` CLI (cli.py, commands/). The only package that imports zenoh.

Importing it pins BLAS to one thread per process, unless the user set a thread count: the agents
must compute bit-identical τ and World from the same data (a multithreaded BLAS sums in an order
that depends on its thread count and scheduling, so the last bits differ between processes), and
N agent processes on a few cores oversubscribe them anyway. Before numpy is loaded the
environment variables do it; in a program that loaded numpy first (a robot's own program
embedding an agent) threadpoolctl limits the loaded BLAS.
"""

import os as _os
import sys as _sys

_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_user_set = any(v in _os.environ for v in _BLAS_VARS)
for _var in _BLAS_VARS:
    _os.environ.setdefault(_var, "1")
if "numpy" in _sys.modules and not _user_set:
    from threadpoolctl import threadpool_limits as _limits

    _limits(limits=1, user_api="blas")
