"""The dense active-set QP solver against Clarabel (through Drake) on random convex QPs."""

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from prox_drake.fit.dense_qp import solve_dense_qp


def _clarabel(H, q, A, lo, hi, dlo, dhi):
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(len(q), "x")
    prog.AddQuadraticCost(H, q, x, is_convex=True)
    prog.AddBoundingBoxConstraint(np.where(np.isfinite(dlo), dlo, -1e20), np.where(np.isfinite(dhi), dhi, 1e20), x)
    if len(A):
        prog.AddLinearConstraint(A, np.where(np.isfinite(lo), lo, -1e20), np.where(np.isfinite(hi), hi, 1e20), x)
    result = ClarabelSolver().Solve(prog)
    assert result.is_success()
    return result.GetSolution(x), result.get_optimal_cost()


def _problem(rng, n, m):
    M = rng.normal(size=(n + 5, n))
    H = M.T @ M + 0.1 * np.eye(n)
    q = rng.normal(size=n) * 5
    A = rng.normal(size=(m, n))
    # Rows like the linearised SDF: one-sided lower bounds g + G dx >= tol, mostly inactive.
    lo = rng.normal(size=m) - 1.0
    hi = np.full(m, np.inf)
    hi[: m // 5] = lo[: m // 5] + 3.0  # a few two-sided rows
    dlo = -rng.uniform(0.2, 2.0, n)
    dhi = rng.uniform(0.2, 2.0, n)
    dlo[0] = dhi[0] = 0.0  # a frozen variable
    return H, q, A, lo, hi, dlo, dhi


def test_matches_clarabel():
    """Where it answers, it is Clarabel's minimiser; it answers on most random QPs (it may
    decline a hard one: the Gauss-Newton step then falls back to Clarabel)."""
    declined = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        H, q, A, lo, hi, dlo, dhi = _problem(rng, n=int(rng.integers(5, 40)), m=int(rng.integers(0, 60)))
        x = solve_dense_qp(H, q, A, lo, hi, dlo, dhi)
        if x is None:
            declined += 1
            continue
        x_ref, f_ref = _clarabel(H, q, A, lo, hi, dlo, dhi)
        f = 0.5 * x @ H @ x + q @ x
        assert f <= f_ref + 1e-6 * max(1.0, abs(f_ref))  # as good as the interior point
        assert np.all(A @ x >= lo - 1e-9) and np.all(A @ x <= hi + 1e-9)
        assert np.all(x >= dlo - 1e-12) and np.all(x <= dhi + 1e-12)
        np.testing.assert_allclose(x, x_ref, atol=1e-5)  # strictly convex: one minimiser
    assert declined <= 4  # measured: 4 of these 40 (many active rows) need more than 40 passes


def test_unconstrained_is_newton_step():
    rng = np.random.default_rng(3)
    H, q, *_ = _problem(rng, 8, 0)
    inf = np.full(8, np.inf)
    x = solve_dense_qp(H, q, np.zeros((0, 8)), np.zeros(0), np.zeros(0), -inf, inf)
    np.testing.assert_allclose(x, -np.linalg.solve(H, q))


def _clarabel_elastic(H, q, A, lo, hi, dlo, dhi, price):
    """The elastic QP as gn.py builds it: one slack per finite row side at an l1 price."""
    n, m = len(q), len(A)
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(n, "x")
    s_lo = prog.NewContinuousVariables(m, "s_lo")
    s_hi = prog.NewContinuousVariables(m, "s_hi")
    prog.AddQuadraticCost(H, q, x, is_convex=True)
    prog.AddBoundingBoxConstraint(dlo, dhi, x)
    prog.AddBoundingBoxConstraint(0.0, 1e20, np.concatenate([s_lo, s_hi]))
    prog.AddLinearCost(np.full(2 * m, price), np.concatenate([s_lo, s_hi]))
    big = np.hstack([A, np.eye(m), -np.eye(m)])
    prog.AddLinearConstraint(big, np.where(np.isfinite(lo), lo, -1e20), np.where(np.isfinite(hi), hi, 1e20),
                             np.concatenate([x, s_lo, s_hi]))
    result = ClarabelSolver().Solve(prog)
    assert result.is_success()
    return result.GetSolution(x), result.get_optimal_cost()


def test_elastic_rows_match_the_slack_qp():
    """With an l1 price, rows whose multiplier would exceed it are left violated: the answer is
    the elastic QP's (slacks eliminated), including infeasible row sets."""
    answered = 0
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        n, m = int(rng.integers(5, 25)), int(rng.integers(5, 40))
        H, q, A, lo, hi, _, _ = _problem(rng, n, m)
        lo[: m // 3] += 3.0  # many rows far from the unconstrained step, some in conflict
        dlo, dhi = np.full(n, -2.0), np.full(n, 2.0)
        price = float(rng.uniform(0.5, 5.0))
        x = solve_dense_qp(H, q, A, lo, hi, dlo, dhi, elastic_price=price)
        if x is None:
            continue
        answered += 1
        x_ref, f_ref = _clarabel_elastic(H, q, A, lo, hi, dlo, dhi, price)
        viol = lambda y: np.maximum(lo - A @ y, 0).sum() + np.maximum(A @ y - hi, 0).sum()  # noqa: E731
        f = 0.5 * x @ H @ x + q @ x + price * viol(x)
        assert f <= f_ref + 1e-6 * max(1.0, abs(f_ref))
        np.testing.assert_allclose(x, x_ref, atol=1e-4)
    assert answered >= 16


def test_warm_start_gives_the_same_minimiser():
    """A working set carried from one QP to a perturbed one (successive Gauss-Newton steps)
    reaches the same minimiser as a cold start of the perturbed QP, hard and elastic."""
    checked = 0
    for seed in range(30):
        rng = np.random.default_rng(100 + seed)
        H, q, A, lo, hi, dlo, dhi = _problem(rng, n=int(rng.integers(5, 30)), m=int(rng.integers(10, 50)))
        for price in (None, 3.0):
            warm: dict = {}
            if solve_dense_qp(H, q, A, lo, hi, dlo, dhi, elastic_price=price, warm=warm) is None:
                continue
            q2 = q + rng.normal(size=len(q)) * 0.3
            cold = solve_dense_qp(H, q2, A, lo, hi, dlo, dhi, elastic_price=price)
            hot = solve_dense_qp(H, q2, A, lo, hi, dlo, dhi, elastic_price=price, warm=warm)
            if cold is None or hot is None:
                continue
            assert np.allclose(hot, cold, atol=1e-7)
            checked += 1
    assert checked >= 30
