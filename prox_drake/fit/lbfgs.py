"""The PROX-style penalty baseline: every term as a cost, minimised with scipy's L-BFGS-B.

PROX minimises a weighted sum (SDF penetration as a hinge penalty) with L-BFGS; this solver
does the same with our terms so that "hard constraints vs penalties" is a measured
comparison.  Joint and shape limits are kept as L-BFGS-B box bounds.  Plain numpy/scipy.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from prox_drake.fit.blocks import _XView
from prox_drake.fit.program import SolveReport
from prox_drake.fit.state import FitState


def total_cost(state: FitState, costs, x: np.ndarray):
    """Sum of the cost terms at x, its gradient (n,), and the cost per term."""
    n = state.layout.size
    state.at(x)
    view = _XView(np.zeros(n))
    view.x[:] = x
    f, grad, per_term = 0.0, np.zeros(n), {}
    for term in costs:
        vars_ = term.variables(state.layout)
        value, g = term.cost(state if len(vars_) == n else view)
        f += value
        grad[vars_] += g
        per_term[term.name] = per_term.get(term.name, 0.0) + value
    return f, grad, per_term


def solve_lbfgs(state: FitState, costs, lb, ub, x0, max_iterations: int = 300) -> SolveReport:
    """L-BFGS-B over the stacked costs with box bounds (no other constraints)."""
    t0 = time.perf_counter()
    bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b) for a, b in zip(lb, ub)]
    res = minimize(lambda x: total_cost(state, costs, x)[:2], np.clip(x0, lb, ub), jac=True, method="L-BFGS-B",
                   bounds=bounds, options={"maxiter": max_iterations, "maxcor": 30})
    _, _, per_term = total_cost(state, costs, res.x)
    return SolveReport(x=res.x, success=bool(res.success), status=str(res.message), solver="lbfgs",
                       iterations=int(res.nit), time=time.perf_counter() - t0, cost_terms=per_term,
                       max_violation=0.0, violated=[])
