"""Gauss-Newton SQP: Levenberg-Marquardt steps whose subproblems are Drake QPs (imports pydrake).

The fit's costs are sums of squares (``losses.py``), so the Gauss-Newton model
``f(x + dx) ~ |r + J dx|^2`` is a far better Hessian than SNOPT's or IPOPT's quasi-Newton
one (measured: SNOPT hits 1000 major iterations on a keypoint fit that Gauss-Newton solves in
about 30 evaluations).  Each iteration solves the convex QP

    min_dx  |r + J dx|^2 + lambda |D dx|^2
    s.t.    lb - x <= dx <= ub - x                  (joint limits, shape bounds)
            lo - g(x) <= G(x) dx <= hi - g(x)       (linearised non-penetration rows, hard)
            A (x + dx) in [a_lo, a_hi]              (linear constraints)

as a ``MathematicalProgram`` (Clarabel), with Marquardt scaling
``D = sqrt(diag(J^T J))``.  A step is accepted when an l1 merit
``f + mu * violation`` decreases; ``lambda`` then shrinks, otherwise it grows and the QP is
re-solved.  Stops when the relative cost decrease and the step are small and the
constraints hold, or at ``max_iterations``.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

from prox_drake.fit.program import SolveReport, _XView
from prox_drake.fit.state import FitState


def _stack_residuals(state: FitState, costs, x: np.ndarray, with_jacobian: bool = True):
    layout = state.layout
    n = layout.size
    state.at(x)
    state.want_jacobian = with_jacobian
    view = _XView(n)
    view.x[:] = x
    rs, Js, per_term = [], [], {}
    for term in costs:
        vars_ = term.variables(layout)
        target = state if len(vars_) == n else view
        s, J = term.residuals(target)
        w = np.sqrt(term.weight)
        rs.append(w * s)
        per_term[term.name] = per_term.get(term.name, 0.0) + term.weight * float(s @ s)
        if with_jacobian:
            full = np.zeros((len(s), n))
            full[:, vars_] = w * J
            Js.append(full)
    state.want_jacobian = True
    r = np.concatenate(rs) if rs else np.zeros(0)
    J = np.concatenate(Js) if with_jacobian and Js else np.zeros((len(r), n))
    return r, J, per_term


def _constraints(state: FitState, constraints, x: np.ndarray, with_jacobian: bool = True):
    state.at(x)
    state.want_jacobian = with_jacobian
    gs, Gs, los, his = [], [], [], []
    for term in constraints:
        g, G = term.values(state)
        lo, hi = term.bounds()
        full = np.zeros((len(g), state.layout.size))
        full[:, term.variables(state.layout)] = G
        gs.append(g), Gs.append(full), los.append(lo), his.append(hi)
    state.want_jacobian = True
    if not gs:
        z = np.zeros(0)
        return z, np.zeros((0, state.layout.size)), z, z
    return np.concatenate(gs), np.concatenate(Gs), np.concatenate(los), np.concatenate(his)


def _violation(g, lo, hi) -> float:
    if len(g) == 0:
        return 0.0
    return float(np.sum(np.maximum(lo - g, 0.0) + np.maximum(g - hi, 0.0)))


def solve_gauss_newton(state: FitState, costs, constraints, lb, ub, linear, x0, max_iterations: int = 30,
                       ftol: float = 1e-4, xtol: float = 1e-6, feasibility: float = 1e-4,
                       merit_weight: float = 1e5) -> SolveReport:
    """Minimise the stacked least-squares costs subject to the constraints (see module doc)."""
    t0 = time.perf_counter()
    layout = state.layout
    n = layout.size
    x = np.clip(np.asarray(x0, float), lb, ub)
    lin = []
    for term in linear or []:
        A, lo, hi = term.linear()
        full = np.zeros((A.shape[0], n))
        full[:, term.variables(layout)] = A
        lin.append((full, lo, hi))
    r, J, per_term = _stack_residuals(state, costs, x)
    g, G, glo, ghi = _constraints(state, constraints, x)
    f = float(r @ r)
    viol = _violation(g, glo, ghi)
    lam = 1e-3
    # Clarabel (interior point) over OSQP: measured on a body started inside furniture,
    # OSQP hit its iteration limit on a third of the step QPs, Clarabel on none (~30 ms each).
    solver = ClarabelSolver()
    opts = SolverOptions()
    iterations = 0
    status = "max iterations"
    for iterations in range(1, max_iterations + 1):
        JtJ = J.T @ J
        grad = 2.0 * J.T @ r
        d2 = np.diag(JtJ).copy()
        d2 = np.maximum(d2, 1e-6 * max(d2.max(initial=1.0), 1.0))
        accepted = False
        for _ in range(8):  # damping retries
            H = 2.0 * (JtJ + lam * np.diag(d2))
            dx = _qp_step(solver, opts, H, grad, lb - x, ub - x, G, glo - g, ghi - g, lin, x)
            if dx is None:
                lam *= 10.0
                continue
            x_new = np.clip(x + dx, lb, ub)
            r_new, _, _ = _stack_residuals(state, costs, x_new, with_jacobian=False)
            g_new = _constraints(state, constraints, x_new, with_jacobian=False)[0] if constraints else np.zeros(0)
            f_new = float(r_new @ r_new)
            viol_new = _violation(g_new, glo, ghi)
            if f_new + merit_weight * viol_new < f + merit_weight * viol:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            status = "no descent"
            break
        step = np.linalg.norm(x_new - x)
        df = f - f_new
        x = x_new
        lam = max(lam * 0.3, 1e-7)
        r, J, per_term = _stack_residuals(state, costs, x)
        g, G, glo, ghi = _constraints(state, constraints, x)
        f = float(r @ r)
        viol = _violation(g, glo, ghi)
        small_viol = len(g) == 0 or float(np.max(np.maximum(glo - g, 0.0), initial=0.0)) <= feasibility
        # A restoration step may raise f (the merit fell through the violation): not converged.
        if small_viol and (0.0 <= df <= ftol * max(f, 1e-12) or step <= xtol * (1.0 + np.linalg.norm(x))):
            status = "converged"
            break
    max_viol = 0.0
    violated = []
    if len(g):
        max_viol = float(max(np.max(glo - g, initial=0.0), np.max(g - ghi, initial=0.0)))
        for term in constraints:
            gi, _ = term.values(state.at(x))
            lo, hi = term.bounds()
            if max(np.max(lo - gi, initial=0.0), np.max(gi - hi, initial=0.0)) > feasibility:
                violated.append(term.name)
    return SolveReport(x=x, success=status == "converged" and max_viol <= feasibility, status=status,
                       solver="gn", iterations=iterations, time=time.perf_counter() - t0,
                       cost_terms=per_term, max_violation=max_viol, violated=violated)


def _qp_step(solver, opts, H, grad, dlo, dhi, G, clo, chi, lin, x, elastic_weight=1e5):
    """Solve the step QP as a Drake MathematicalProgram; None if the QP failed."""
    n = len(grad)
    prog = MathematicalProgram()
    dx = prog.NewContinuousVariables(n, "dx")
    prog.AddQuadraticCost(H, grad, dx, is_convex=True)
    dlo = np.where(np.isfinite(dlo), dlo, -1e20)
    dhi = np.where(np.isfinite(dhi), dhi, 1e20)
    prog.AddBoundingBoxConstraint(dlo, dhi, dx)
    if len(G):
        # Elastic rows (as SNOPT's elastic mode): G dx + s >= lo - g with s >= 0 at an l1 price,
        # so the QP stays feasible when the linearisation cannot satisfy every row at once
        # (a body started deep inside furniture); the merit test then drives s to zero.
        m = len(G)
        slack = prog.NewContinuousVariables(m, "s")
        prog.AddBoundingBoxConstraint(0.0, 1e20, slack)
        prog.AddLinearCost(np.full(m, elastic_weight), slack)
        prog.AddLinearConstraint(np.hstack([G, np.eye(m)]), clo, np.full(m, 1e20), np.concatenate([dx, slack]))
    for A, lo, hi in lin:
        ax = A @ x
        prog.AddLinearConstraint(A, lo - ax, hi - ax, dx)
    result = solver.Solve(prog, None, opts)
    if not result.is_success():
        return None
    return result.GetSolution(dx)
