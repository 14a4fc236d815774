"""Gauss-Newton SQP: Levenberg-Marquardt steps whose subproblems are Drake QPs (imports pydrake).

The fit's costs are sums of squares (``losses.py``), so the Gauss-Newton model
``f(x + dx) ~ sum_b |r_b + J_b dx_b|^2`` is a far better Hessian than SNOPT's or IPOPT's
quasi-Newton one (measured: SNOPT hits its major-iteration limit on keypoint fits that
Gauss-Newton solves in tens of evaluations).  Each iteration solves the convex QP

    min_dx  sum_b |r_b + J_b dx_b|^2 + lambda sum_g |D_g dx_g|^2
    s.t.    lb - x <= dx <= ub - x                      (joint limits, shape bounds)
            lo - g_c(x) <= G_c(x) dx_c <= hi - g_c(x)    (linearised constraint rows, hard)

as a ``MathematicalProgram`` solved by Clarabel: one quadratic cost per term block over that
block's variables and one linear constraint per constraint block, so a whole sequence keeps
its block sparsity.  ``D_g`` is Marquardt's scaling (``sqrt(diag(J^T J))`` within each damping
group, e.g. one group per frame).  Constraint rows are elastic (a slack at an l1 price, as
SNOPT's elastic mode), so the QP stays feasible from a body started inside furniture.  A step
is accepted when the l1 merit ``f + mu * violation`` decreases; lambda then shrinks, otherwise
it grows and the QP is re-solved.  Convergence ("converged"): after an accepted step, the worst
constraint violation is at most ``feasibility`` (1e-4) and either the cost decrease is at most
``ftol`` (1e-4) times the cost or the step is at most ``xtol`` (1e-6) times ``1 + |x|``.  Other
ends: "no descent" (eight damping increases found no merit decrease), "stalled" (steps are
accepted but the merit fell by less than 0.1 % over the last five) and "max iterations"
(``max_iterations``, per stage ``Stage.gn_iterations``); the report carries the status, the
iteration count, the time, the cost per term, the violated bindings and the history (cost,
cost per term and largest violation at the start and after every accepted step).

Clarabel over OSQP: on a body started inside furniture OSQP hit its iteration limit on a third
of the step QPs, Clarabel on none (~30 ms per QP with ~700 rows).
A single frame's step QP is first handed to a small dense active-set solver
(``dense_qp.py``: the exact minimiser in one to a few KKT solves, well under a millisecond);
Clarabel solves it when that solver declines (see ``_qp_step``).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from prox_drake.fit.blocks import frame_blocks
from prox_drake.fit.dense_qp import solve_dense_qp
from prox_drake.fit.hessian import row_blocks
from prox_drake.fit.program import SolveReport

STALL_WINDOW, STALL_TOLERANCE = 5, 1e-3  # "stalled": the merit fell < 0.1 % over 5 accepted steps
DENSE_LIMIT = 400  # up to this many variables the step QP gets one dense Hessian
MERIT_WEIGHT = 1e5  # price of constraint violation in the merit function (cost + weight * violation)


def _eval_costs(blocks, x, with_jacobian=True):
    out, f, per_term = [], 0.0, {}
    for b in blocks:
        r, J = b.residuals(x, with_jacobian)
        out.append((b, r, J))
        c = float(r @ r)
        f += c
        per_term[b.name] = per_term.get(b.name, 0.0) + c
    return out, f, per_term


def _eval_constraints(blocks, x, with_jacobian=True):
    out, viol, worst, names = [], 0.0, 0.0, {}
    for b in blocks:
        g, G = b.values(x, with_jacobian)
        lo, hi = b.bounds()
        v = np.maximum(lo - g, 0.0) + np.maximum(g - hi, 0.0)
        out.append((b, g, G, lo, hi))
        viol += float(v.sum())
        vmax = float(v.max(initial=0.0))
        worst = max(worst, vmax)
        names[b.name] = max(names.get(b.name, 0.0), vmax)
    return out, viol, worst, names


def solve_blocks(cost_blocks, con_blocks, lb, ub, x0, damping_groups=None, max_iterations: int = 30,
                 ftol: float = 1e-4, xtol: float = 1e-6, feasibility: float = 1e-4,
                 merit_weight: float = MERIT_WEIGHT, elastic_weight: float = 1e5, callback=None) -> SolveReport:
    """Gauss-Newton SQP over blocks (see module docstring).

    Args:
        cost_blocks: objects with ``residuals(x, with_jacobian) -> (r, J)``, ``vars``, ``name``.
        con_blocks: objects with ``values(x, with_jacobian) -> (g, G)``, ``bounds()``, ``vars``.
        lb, ub: bounds on x.  x0: start.
        damping_groups: list of index arrays sharing one Marquardt scaling (default: all of x).
        callback: called with (iteration, x, f, violation) after each accepted step.
    """
    t0 = time.perf_counter()
    n = len(x0)
    groups = damping_groups or [np.arange(n)]
    x = np.clip(np.asarray(x0, float), lb, ub)
    costs, f, per_term = _eval_costs(cost_blocks, x)
    cons, viol, worst, _ = _eval_constraints(con_blocks, x)
    lam = 1e-3
    solver = ClarabelSolver()
    warm: dict = {}  # the dense QP's working set, carried from step to step (same rows)
    status, iterations, x_new = "max iterations", 0, x
    merits = [f + merit_weight * viol]
    history = [{"cost": f, "violation": worst, "terms": per_term}]  # the report's per-iteration record
    for iterations in range(1, max_iterations + 1):
        diag = np.zeros(n)
        for b, r, J in costs:
            np.add.at(diag, b.vars, np.sum(J * J, axis=0))
        accepted = False
        for _ in range(8):  # damping retries
            dx = _qp_step(solver, costs, cons, diag, groups, lam, lb - x, ub - x, n, elastic_weight, warm)
            if dx is None:
                lam *= 10.0
                continue
            x_new = np.clip(x + dx, lb, ub)
            _, f_new, _ = _eval_costs(cost_blocks, x_new, with_jacobian=False)
            _, viol_new, _, _ = _eval_constraints(con_blocks, x_new, with_jacobian=False)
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
        costs, f, per_term = _eval_costs(cost_blocks, x)
        cons, viol, worst, _ = _eval_constraints(con_blocks, x)
        history.append({"cost": f, "violation": worst, "terms": per_term})
        if callback is not None:
            callback(iterations, x, f, viol)
        # A restoration step may raise f (the merit fell through the violation): not converged.
        if worst <= feasibility and (0.0 <= df <= ftol * max(f, 1e-12) or step <= xtol * (1.0 + np.linalg.norm(x))):
            status = "converged"
            break
        merits.append(f + merit_weight * viol)
        if len(merits) > STALL_WINDOW and merits[-STALL_WINDOW - 1] - merits[-1] <= STALL_TOLERANCE * merits[-1]:
            # Steps still accepted but the merit no longer moves (typically rows the
            # linearisation cannot satisfy together): more iterations only cost time.
            status = "stalled"
            break
    _, _, worst, names = _eval_constraints(con_blocks, x, with_jacobian=False)
    violated = sorted(name for name, v in names.items() if v > feasibility)
    return SolveReport(x=x, success=status == "converged" and worst <= feasibility, status=status, solver="gn",
                       iterations=iterations, time=time.perf_counter() - t0, cost_terms=per_term,
                       max_violation=worst, violated=violated, history=history)


def _qp_step(solver, costs, cons, diag, groups, lam, dlo, dhi, n, elastic_weight, warm=None):
    """Solve the step QP as a Drake MathematicalProgram; None if the QP failed.

    Single frames (n <= DENSE_LIMIT) first try the dense active-set solver (``dense_qp.py``)
    on the same elastic QP with its slacks eliminated (rows priced at ``elastic_weight``): its
    answer is the exact minimiser.  Clarabel solves the QP when the active-set solver declines
    (~16 % of the steps on the solver benchmark, about half on seated frames in contact with
    hundreds of rows; Clarabel took 8-12 ms per step QP, up to ~100 ms from inside furniture,
    ~30 % of a frame's fit before).
    """
    floor = 1e-6 * max(diag.max(initial=1.0), 1.0)
    if n <= DENSE_LIMIT:
        # One frame: sum the blocks into one dense Hessian (a Drake binding costs ~2-30 ms to
        # add, so one binding per block per iteration dominated the per-frame time).
        H = np.zeros((n, n))
        q = np.zeros(n)
        for b, r, J in costs:
            if len(r):
                H[np.ix_(b.vars, b.vars)] += 2.0 * J.T @ J
                np.add.at(q, b.vars, 2.0 * J.T @ r)
        for g in groups:
            H[g, g] += 2.0 * lam * np.maximum(diag[g], floor)
        free = _dense_step(H, q, cons, dlo, dhi, n, elastic_weight, warm)
        if free is not None:
            return free
    prog = MathematicalProgram()
    dx = prog.NewContinuousVariables(n, "dx")
    if n <= DENSE_LIMIT:
        prog.AddQuadraticCost(H, q, dx, is_convex=True).evaluator().set_description("GN model (damped)")
    else:
        # Sequence windows: the blocks and the Marquardt damping summed into one binding per
        # frame (its own variables, later frames it couples with, the shared shape); the same
        # QP as one binding per block (hessian.py).
        for Q, q_blk, v, owner in row_blocks(costs, groups, n, 2.0 * lam * np.maximum(diag, floor)):
            prog.AddQuadraticCost(Q, q_blk, dx[v], is_convex=True).evaluator().set_description(
                f"GN model, variable group {owner}")
    prog.AddBoundingBoxConstraint(np.where(np.isfinite(dlo), dlo, -1e20), np.where(np.isfinite(dhi), dhi, 1e20),
                                  dx).evaluator().set_description("step bounds (joint and shape limits)")
    for b, g, G, lo, hi in cons:
        if len(g) == 0:
            continue
        m = len(g)
        clo = np.where(np.isfinite(lo), lo - g, -1e20)
        chi = np.where(np.isfinite(hi), hi - g, 1e20)
        # Elastic rows: lo - g <= G dx + s_lo - s_hi <= hi - g with s >= 0 at an l1 price, so the
        # QP stays feasible when the linearisation cannot satisfy every row; the merit drives s
        # to 0.  One slack per finite side, assembled sparse (the identity blocks are large).
        lo_rows, hi_rows = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
        k = len(lo_rows) + len(hi_rows)
        s = prog.NewContinuousVariables(k, "s")
        prog.AddBoundingBoxConstraint(0.0, 1e20, s).evaluator().set_description(f"{b.name} slacks >= 0")
        prog.AddLinearCost(np.full(k, elastic_weight), s).evaluator().set_description(f"{b.name} slack price")
        S = sp.csc_matrix((np.concatenate([np.ones(len(lo_rows)), -np.ones(len(hi_rows))]),
                           (np.concatenate([lo_rows, hi_rows]), np.arange(k))), shape=(m, k))
        A = sp.hstack([sp.csc_matrix(G), S], format="csc")
        prog.AddLinearConstraint(A, clo, chi, np.concatenate([dx[b.vars], s])).evaluator().set_description(
            f"{b.name} (linearised, elastic)")
    result = solver.Solve(prog)
    if not result.is_success():
        return None
    return result.GetSolution(dx)


def _dense_step(H, q, cons, dlo, dhi, n, elastic_weight, warm=None):
    """The single-frame elastic step QP by the dense active-set solver (``dense_qp.py``, the
    slacks eliminated: rows priced at ``elastic_weight``); None when it gives up (then
    Clarabel solves the QP with its slack variables)."""
    rows = [(b, g, G, lo, hi) for b, g, G, lo, hi in cons if len(g)]
    m = sum(len(g) for _, g, _, _, _ in rows)
    A = np.zeros((m, n))
    clo, chi = np.empty(m), np.empty(m)
    k = 0
    for b, g, G, lo, hi in rows:
        A[k:k + len(g), b.vars] = G
        clo[k:k + len(g)], chi[k:k + len(g)] = lo - g, hi - g
        k += len(g)
    return solve_dense_qp(H, q, A, clo, chi, dlo, dhi, elastic_price=elastic_weight, warm=warm)


def solve_gauss_newton(state, costs, constraints, lb, ub, linear, x0, max_iterations: int = 30,
                       ftol: float = 1e-4, xtol: float = 1e-6, feasibility: float = 1e-4,
                       merit_weight: float = MERIT_WEIGHT) -> SolveReport:
    """One frame: its terms as blocks over the frame's own layout vector."""
    cost_blocks, con_blocks = frame_blocks(state, costs, constraints, linear)
    return solve_blocks(cost_blocks, con_blocks, lb, ub, x0, max_iterations=max_iterations, ftol=ftol, xtol=xtol,
                        feasibility=feasibility, merit_weight=merit_weight)
