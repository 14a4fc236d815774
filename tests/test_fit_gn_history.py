"""The Gauss-Newton solve report's per-iteration history (and its compact form for results)."""

from __future__ import annotations

import json

import numpy as np

from prox_drake.fit.gn import solve_blocks


class _Residual:
    """r(x) = A x - b over all variables (a linear least-squares block)."""

    def __init__(self, A, b, name):
        self.A, self.b, self.name = np.asarray(A, float), np.asarray(b, float), name
        self.vars = np.arange(self.A.shape[1])

    def residuals(self, x, with_jacobian=True):
        return self.A @ x[self.vars] - self.b, (self.A if with_jacobian else None)


class _Row:
    """g(x) = x0 + x1 >= 1 (one linear constraint row)."""

    name = "sum row"
    vars = np.arange(2)

    def values(self, x, with_jacobian=True):
        return np.array([x[0] + x[1]]), (np.array([[1.0, 1.0]]) if with_jacobian else None)

    def bounds(self):
        return np.array([1.0]), np.array([np.inf])


def test_history_records_start_and_every_accepted_step():
    costs = [_Residual(np.eye(2), [0.2, 0.1], "data"), _Residual(0.1 * np.eye(2), [0.0, 0.0], "prior")]
    rep = solve_blocks(costs, [_Row()], np.full(2, -5.0), np.full(2, 5.0), np.array([3.0, -4.0]))
    h = rep.history
    assert len(h) == rep.iterations + 1  # the start, then one entry per accepted step
    assert h[0]["violation"] > 0.9 and h[-1]["violation"] <= 1e-4  # started infeasible (x0 + x1 = -1)
    assert h[-1]["cost"] == sum(rep.cost_terms.values()) and set(h[-1]["terms"]) == {"data", "prior"}
    assert all(abs(e["cost"] - sum(e["terms"].values())) < 1e-12 for e in h)
    compact = rep.compact_history()
    assert len(compact["cost"]) == len(h) and json.loads(json.dumps(compact)) == compact
    assert compact["cost"][-1] == float(f"{h[-1]['cost']:.4g}")
