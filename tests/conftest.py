"""The suite's process settings, made before any test module imports NumPy.

The suite runs in parallel (``pytest -n auto``: one xdist worker per core), so each worker, and each process a
test starts, computes on one BLAS thread: the problems are small, and on these few shared cores the BLAS threads
of every worker spin against one another (``hdr synth`` of three 36 × 64 frames: 11 s with two OpenBLAS threads,
5 s with one, on an idle machine). numba's own thread pool (:mod:`hwdisplay.displays.kernels`) is left as it
is, so the kernels' parallel loops still run on several threads. A value set in the environment wins.
"""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
