"""runtime — processes, Zenoh sessions, supervisor, recorder and the `poricov` CLI.

The only package that imports zenoh (lazily, in the commands that need it)."""

import os as _os

# One BLAS thread per process, unless the user says otherwise. Two reasons: the agents must
# compute bit-identical τ from the same data (a multithreaded BLAS sums in an order that depends
# on its thread count and scheduling, and the last bits differ between processes), and N agent
# processes on a few cores oversubscribe them anyway. Set before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
