"""The PROX-style penalty baseline: every term as a cost, minimised with scipy's L-BFGS-B.

PROX minimises a weighted sum (SDF penetration as a hinge penalty) with L-BFGS; this solver
does the same with our terms so that "hard constraints vs penalties" is a measured
comparison.  Joint and shape limits are kept as L-BFGS-B box bounds.  Plain numpy/scipy.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from prox_drake.fit.blocks import frame_blocks
from prox_drake.fit.program import SolveReport
from prox_drake.fit.state import FitState


def total_cost(blocks, x: np.ndarray):
    """Sum of the cost blocks at x, its gradient (n,), and the cost per term."""
    f, grad, per_term = 0.0, np.zeros(len(x)), {}
    for block in blocks:
        r, J = block.residuals(x)
        value = float(r @ r)
        f += value
        np.add.at(grad, block.vars, 2.0 * r @ J)
        per_term[block.name] = per_term.get(block.name, 0.0) + value
    return f, grad, per_term


def solve_lbfgs(state: FitState, costs, lb, ub, x0, max_iterations: int = 300) -> SolveReport:
    """L-BFGS-B over the stacked costs with box bounds (no other constraints)."""
    t0 = time.perf_counter()
    bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b) for a, b in zip(lb, ub)]
    blocks = frame_blocks(state, costs, [], [])[0]
    res = minimize(lambda x: total_cost(blocks, x)[:2], np.clip(x0, lb, ub), jac=True, method="L-BFGS-B",
                   bounds=bounds, options={"maxiter": max_iterations, "maxcor": 30})
    _, _, per_term = total_cost(blocks, res.x)
    return SolveReport(x=res.x, success=bool(res.success), status=str(res.message), solver="lbfgs",
                       iterations=int(res.nit), time=time.perf_counter() - t0, cost_terms=per_term,
                       max_violation=0.0, violated=[])
