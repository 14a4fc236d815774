"""prox_drake: capture people inside scanned 3D scenes with Drake MathematicalPrograms.

Layers (see ARCHITECTURE.md): ``body`` (numpy body models with analytic Jacobians),
``scene`` (signed distance fields), ``camera``, ``io`` (PROX layout), ``synth``
(synthetic benchmark), ``eval`` (metrics).  Only the program/solve/viewer modules
import pydrake.
"""

import os as _os

# One BLAS thread unless the caller chose otherwise (effective when numpy is not imported yet):
# the fit's linear algebra is small (~100x100 step QPs), where a threaded OpenBLAS on shared
# cores costs ~10x per solve (benchmarks/RESULTS.md, "Step QP solvers (session 7)"); frames
# and windows parallelise across processes instead (prox_drake.batch).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
