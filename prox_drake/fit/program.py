"""Build and solve one Drake ``MathematicalProgram`` from numpy terms (imports pydrake).

Each term becomes one named binding over exactly the variables it uses: costs through
``AddCost(func, vars)``, constraints through ``AddConstraint(func, lb, ub, vars)``, joint and
shape limits as one bounding box, camera-depth bounds as a linear constraint.  The Python
callbacks compute values and Jacobians in numpy and hand them to Drake as AutoDiff
(chain rule applied to Drake's seed, which is not always the identity).
"""

from __future__ import annotations

import os
import re
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    CommonSolverOption,
    IpoptSolver,
    MathematicalProgram,
    SnoptSolver,
    SolverOptions,
)

from prox_drake.fit.blocks import frame_blocks
from prox_drake.fit.state import FitState
from prox_drake.fit.terms import Term


def split_autodiff(z):
    """Values and seed of a binding's argument (float array or AutoDiffXd array)."""
    if z.dtype == object:
        return ExtractValue(z).reshape(-1), ExtractGradient(z)
    return np.asarray(z, dtype=float), None


@dataclass
class Program:
    """A built program with the handles needed to report on it.

    Attributes:
        prog: the MathematicalProgram; x: its decision variables (layout order).
        costs: (cost block, binding) pairs; constraints: (term, binding) pairs.
    """

    prog: MathematicalProgram
    x: np.ndarray
    state: FitState
    costs: list = field(default_factory=list)
    constraints: list = field(default_factory=list)
    bound_rows: tuple | None = None


def build_program(state: FitState, costs: list[Term], constraints: list[Term], lb: np.ndarray, ub: np.ndarray,
                  linear: list | None = None) -> Program:
    """Assemble the program.

    Args:
        state: FitState shared by the body terms (it caches the body per iterate).
        costs: cost terms (``residuals``/``cost``); constraints: terms with ``values``/``bounds``.
        lb, ub: bounds on x (joint limits, shape bounds; +-inf where free).
        linear: terms with ``linear()`` -> (A, lo, hi) over ``variables(layout)``.
    """
    layout = state.layout
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(layout.size, "x")
    out = Program(prog=prog, x=x, state=state)
    finite = np.isfinite(lb) | np.isfinite(ub)
    if np.any(finite):
        idx = np.flatnonzero(finite)
        b = prog.AddBoundingBoxConstraint(lb[idx], ub[idx], x[idx])
        b.evaluator().set_description("joint and shape limits")
        out.bound_rows = (idx, lb[idx], ub[idx])
    for term in linear or []:
        A, lo, hi = term.linear()
        b = prog.AddLinearConstraint(A, lo, hi, x[term.variables(layout)])
        b.evaluator().set_description(term.name)
    for block in frame_blocks(state, costs, [], [])[0]:
        b = prog.AddCost(block_cost_function(block), x[block.vars])
        b.evaluator().set_description(block.name)
        out.costs.append((block, b))
    for block in frame_blocks(state, [], constraints, [])[1]:
        lo, hi = block.bounds()
        b = prog.AddConstraint(block_constraint_function(block), lo, hi, x[block.vars])
        b.evaluator().set_description(block.name)
        out.constraints.append((block, b))
    return out


def block_cost_function(block, size: int | None = None):
    """Drake callback of one cost block: ``|r|^2`` and its gradient ``2 r^T J`` on the block's
    variables (the block maps them into a vector of ``size``: default its frame's layout)."""
    x = np.zeros(block.state.layout.size if size is None else size)

    def f(z):
        v, seed = split_autodiff(z)
        x[block.vars] = v
        r, J = block.residuals(x, with_jacobian=seed is not None)
        if seed is None:
            return float(r @ r)
        return AutoDiffXd(float(r @ r), (2.0 * r @ J) @ seed)

    return f


def block_constraint_function(block, size: int | None = None):
    """Drake callback of one constraint block: its values ``g`` and Jacobian ``G`` on the
    block's variables (mapped into a vector of ``size``: default its frame's layout)."""
    x = np.zeros(block.state.layout.size if size is None else size)

    def f(z):
        v, seed = split_autodiff(z)
        x[block.vars] = v
        g, G = block.values(x, with_jacobian=seed is not None)
        if seed is None:
            return g
        return InitializeAutoDiff(g, G @ seed)

    return f


def cost_per_term(costs, x: np.ndarray) -> dict:
    """``{term name: sum of |r|^2}`` over (cost block, binding) pairs at ``x``."""
    out: dict = {}
    for block, _ in costs:
        r, _ = block.residuals(x, with_jacobian=False)
        out[block.name] = out.get(block.name, 0.0) + float(r @ r)
    return out


def block_violations(constraints, x: np.ndarray, feasibility: float) -> tuple[float, list[str]]:
    """Largest violation over (constraint block, binding) pairs at ``x`` and the descriptions
    of the bindings violated by more than ``feasibility``."""
    worst, names = 0.0, []
    for block, b in constraints:
        g, _ = block.values(x, with_jacobian=False)
        lo, hi = block.bounds()
        v = float(max(np.max(lo - g, initial=0.0), np.max(g - hi, initial=0.0)))
        worst = max(worst, v)
        if v > feasibility:
            names.append(b.evaluator().get_description())
    return worst, names


@dataclass
class SolveReport:
    """What a solve did.

    Attributes:
        x: solution (layout order); success: solver's verdict; status: solver status text;
        solver: name; iterations: major iterations (from the solver log; -1 if unknown);
        time: wall seconds; cost_terms: term name -> cost at the solution;
        max_violation: largest constraint violation (>= 0), over every binding;
        violated: names of bindings violated by more than ``feasibility``;
        rounds: active-set rounds of the stage (non-penetration rows added between rounds);
        history: per iteration (Gauss-Newton: the start, then each accepted step; every
        active-set round of the stage in turn; empty for SNOPT / IPOPT / L-BFGS) a dict with
        ``cost`` (total), ``violation`` (largest constraint violation, >= 0) and ``terms``
        (term name -> cost).
    """

    x: np.ndarray
    success: bool
    status: str
    solver: str
    iterations: int
    time: float
    cost_terms: dict
    max_violation: float
    violated: list
    rounds: int = 1
    history: list = field(default_factory=list)

    def compact_history(self) -> dict | None:
        """``{"cost": [...], "violation": [...]}`` per iteration (4 / 3 significant digits, for
        the results' metadata), or None when the solver kept no history."""
        if not self.history:
            return None
        return {"cost": [float(f"{h['cost']:.4g}") for h in self.history],
                "violation": [float(f"{h['violation']:.3g}") for h in self.history]}


def run_nlp(prog, x0: np.ndarray, solver: str = "snopt", options: dict | None = None, label: str = ""):
    """Solve a MathematicalProgram with SNOPT or IPOPT (our default tolerances, overridden by
    ``options``) from ``x0``.  Returns (result, wall seconds, iterations from the solver's log,
    status string)."""
    opts = SolverOptions()
    if solver == "snopt":
        s = SnoptSolver()
        defaults = {"Major optimality tolerance": 1e-4, "Major feasibility tolerance": 1e-5,
                    "Major iterations limit": 300, "Iterations limit": 100000}
    elif solver == "ipopt":
        s = IpoptSolver()
        defaults = {"max_iter": 300, "tol": 1e-4, "constr_viol_tol": 1e-5, "print_level": 0}
    else:
        raise ValueError(f"unknown solver {solver!r} (snopt or ipopt)")
    defaults.update(options or {})
    for key, value in defaults.items():
        opts.SetOption(s.solver_id(), key, value)
    fd, log = tempfile.mkstemp(prefix=f"{solver}_{label}", suffix=".log")
    os.close(fd)
    opts.SetOption(CommonSolverOption.kPrintFileName, log)
    t0 = time.perf_counter()
    try:
        result = s.Solve(prog, np.asarray(x0, float), opts)
        elapsed = time.perf_counter() - t0
        iterations = _iterations_from_log(log, solver)
    finally:
        os.unlink(log)
    if solver == "snopt":
        status = f"SNOPT info {result.get_solver_details().info}"
    else:
        status = result.get_solver_details().ConvertStatusToString()
    return result, elapsed, iterations, status


def solve(program: Program, x0: np.ndarray, solver: str = "snopt", options: dict | None = None,
          feasibility: float = 1e-4) -> SolveReport:
    """Solve with SNOPT (default) or IPOPT from ``x0``; report per-term costs and violations."""
    result, elapsed, iterations, status = run_nlp(program.prog, x0, solver, options)
    x = result.GetSolution(program.x)
    cost_terms = cost_per_term(program.costs, x)
    max_violation, violated = _violations(program, x, feasibility)
    return SolveReport(x=x, success=bool(result.is_success()), status=status, solver=solver,
                       iterations=iterations, time=elapsed, cost_terms=cost_terms,
                       max_violation=max_violation, violated=violated)


def _violations(program: Program, x: np.ndarray, feasibility: float):
    worst = 0.0
    names = []
    if program.bound_rows is not None:
        idx, lo, hi = program.bound_rows
        v = float(max(np.max(lo - x[idx], initial=0.0), np.max(x[idx] - hi, initial=0.0)))
        worst = max(worst, v)
        if v > feasibility:
            names.append("joint and shape limits")
    rows_worst, rows_violated = block_violations(program.constraints, x, feasibility)
    return max(worst, rows_worst), names + rows_violated


def _iterations_from_log(path: str, solver: str) -> int:
    """Major iterations from the solver's print file (Drake does not report them)."""
    try:
        text = open(path, errors="replace").read()
    except OSError:
        return -1
    if solver == "snopt":
        m = re.findall(r"No\. of major iterations\s+(\d+)", text)
    else:
        m = re.findall(r"Number of Iterations\.+:\s*(\d+)", text)
    return int(m[-1]) if m else -1
