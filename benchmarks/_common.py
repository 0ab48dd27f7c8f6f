"""Imported first by every benchmark script: one thread for numpy/qhull and torch (the
machines have 2 cores, and a benchmark compares single-core times), set before they load.
The helpers the scripts share are in :mod:`density_planner_ros.analysis.benchmarking`."""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
