"""Test-session set-up: the same single-threaded BLAS the runtime pins for its processes
(runtime/__init__.py), so τ computed in the test process is bit-identical to the agents'."""
import importlib

importlib.import_module("poricov.runtime")  # sets OPENBLAS_NUM_THREADS & co. before numpy is imported
