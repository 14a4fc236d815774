"""A sequence window as one Drake ``MathematicalProgram`` for SNOPT/IPOPT (imports pydrake).

The reference-solver counterpart of ``sequence.fit_window``: the same blocks
(``sequence.window_problem``) become one named binding each, over exactly the variables the
block uses (a frame's 81 pose/translation values plus the shared shape for a frame term; two
or three frames for a temporal term, with the window's time steps in seconds built in:
``window_problem(..., times=)``), so SNOPT and IPOPT see the block sparsity of the window's
Jacobian.  Bindings are named ``"<term> [frame t]"`` (temporal terms: the first frame
they touch), the bounds ``"joint limits [frame t]"`` and ``"shape bounds"``.

Not tuned for speed: the Gauss-Newton path is the production solver (measured in
``benchmarks/bench_sequence.py``); this exists to cross-check it and to run the reference
solvers on small windows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.solvers import MathematicalProgram

from prox_drake.fit.blocks import LinearBlock
from prox_drake.fit.program import (
    SolveReport,
    block_constraint_function,
    block_cost_function,
    block_violations,
    cost_per_term,
    run_nlp,
)
from prox_drake.fit.sequence import WindowProblem


@dataclass
class WindowProgram:
    """A built window program.

    Attributes:
        prog: the MathematicalProgram; x: its (win.size,) decision variables (window order).
        problem: the blocks it was built from; costs / constraints: (block, binding) pairs.
    """

    prog: MathematicalProgram
    x: np.ndarray
    problem: WindowProblem
    costs: list = field(default_factory=list)
    constraints: list = field(default_factory=list)


def build_window_program(problem: WindowProblem) -> WindowProgram:
    """One binding per block of ``problem`` (see the module docstring)."""
    win = problem.win
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(win.size, "x")
    out = WindowProgram(prog=prog, x=x, problem=problem)
    lb, ub = problem.lb, problem.ub
    groups = [("shape bounds", win.shape_idx)] + [(f"joint limits [frame {t}]", v) for t, v in
                                                   enumerate(win.frame_vars)]
    for name, idx in groups:
        idx = idx[np.isfinite(lb[idx]) | np.isfinite(ub[idx])]
        if len(idx):
            prog.AddBoundingBoxConstraint(lb[idx], ub[idx], x[idx]).evaluator().set_description(name)
    for block, t in zip(problem.cost_blocks, problem.cost_frames):
        b = prog.AddCost(block_cost_function(block, win.size), x[block.vars])
        b.evaluator().set_description(f"{block.name} [frame {t}]" if t >= 0 else block.name)
        out.costs.append((block, b))
    for block, t in zip(problem.con_blocks, problem.con_frames):
        lo, hi = block.bounds()
        if isinstance(block, LinearBlock):
            b = prog.AddLinearConstraint(block.A, lo, hi, x[block.vars])
        else:
            b = prog.AddConstraint(block_constraint_function(block, win.size), lo, hi, x[block.vars])
        b.evaluator().set_description(f"{block.name} [frame {t}]")
        out.constraints.append((block, b))
    return out


def solve_window_program(wp: WindowProgram, x0: np.ndarray | None = None, solver: str = "ipopt",
                         options: dict | None = None, feasibility: float = 1e-4) -> SolveReport:
    """Solve with IPOPT (default; measured better than SNOPT on thousands of variables) or
    SNOPT from ``x0`` (default: the problem's start); report cost per term and violations."""
    x0 = wp.problem.x0 if x0 is None else np.asarray(x0, float)
    result, elapsed, iterations, status = run_nlp(wp.prog, x0, solver, options, label="window_")
    x = result.GetSolution(wp.x)
    cost_terms = cost_per_term(wp.costs, x)
    lb, ub = wp.problem.lb, wp.problem.ub
    worst = float(max(np.max(np.where(np.isfinite(lb), lb - x, 0.0), initial=0.0),
                      np.max(np.where(np.isfinite(ub), x - ub, 0.0), initial=0.0)))
    violated = ["joint limits"] if worst > feasibility else []
    rows_worst, rows_violated = block_violations(wp.constraints, x, feasibility)
    worst, violated = max(worst, rows_worst), violated + rows_violated
    return SolveReport(x=x, success=bool(result.is_success()), status=status, solver=solver, iterations=iterations,
                       time=elapsed, cost_terms=cost_terms, max_violation=worst, violated=violated)
