"""A small dense primal active-set QP solver for the single-frame Gauss-Newton steps (numpy).

Solves

    min_dx  0.5 dx' H dx + q' dx     s.t.  lo <= A dx <= hi,   dlo <= dx <= dhi

for a positive-definite H of a few hundred variables and rows.  Why it exists: a frame's
Gauss-Newton step QP (``gn.py``) has ~90 variables and ~100 linearised non-penetration rows of
which only a handful are active; Clarabel (through Drake) took 8-12 ms per such QP (16
interior-point iterations of ~0.5 ms, measured on this machine), ~30 % of a frame's fit.  A
primal active-set method needs one KKT solve per change of the working set, typically one to
five, each well under a millisecond.

Method (after Nocedal & Wright, *Numerical Optimization*, 2nd ed., Alg. 16.3, started from the
unconstrained minimiser rather than a feasible point, two violated rows added per pass): keep a
working set W of rows held at one of their bounds; solve
the equality-constrained KKT system ``[H A_W'; A_W 0] [dx; nu] = [-q; b_W]``; add violated
rows (the most violated first) to W; when the point is feasible, drop the row whose
multiplier has the wrong sign; stop when none has.  Bounds on dx are rows of the identity.
With an l1 price on the rows (``elastic_price``: the elastic QP with its slacks eliminated), a
held row whose multiplier exceeds the price is moved to an elastic set E instead: it stays
violated and adds its constant price gradient; it returns to W once it is satisfied.  The
result is the exact KKT point of the convex QP.  ``None`` is returned (the caller falls back to
an interior-point solver) when the working sets do not settle within ``max_passes`` or the KKT
matrix is singular (dependent active rows).  Measured on benchmark frames: ~84 % of the step
QPs answered, the rest (many active rows) left to Clarabel; adding more rows per pass made it
cycle more, not less (a dual active-set method, Goldfarb-Idnani, would be the next step).
"""

from __future__ import annotations

import numpy as np


def solve_dense_qp(H: np.ndarray, q: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   dlo: np.ndarray, dhi: np.ndarray, max_passes: int = 40, add_per_pass: int = 2,
                   elastic_price: float | None = None, tol: float = 1e-10,
                   warm: dict | None = None) -> np.ndarray | None:
    """Exact minimiser of the QP above, or None (see the module docstring).

    Args:
        H: (n, n) symmetric positive definite.  q: (n,).
        A: (m, n) rows; lo, hi: (m,) their bounds (+-inf for a free side; lo == hi: equality).
        dlo, dhi: (n,) bounds on dx (+-inf allowed; always hard).
        elastic_price: None (the rows are hard) or the l1 price p of violating a row: the
            problem is then ``min f + p sum_i viol_i(A dx)`` (the elastic QP of ``gn.py`` with
            its slacks eliminated), and a row whose multiplier would exceed p is held violated
            instead, contributing its constant gradient ``-/+ p a_i``.
        tol: feasibility tolerance of the rows (their units).
        warm: optional dict carried between calls on QPs with the same rows (successive
            Gauss-Newton steps): read as the starting working set, and overwritten with the
            final one, so a step whose active rows barely change needs one or two passes.
    """
    n, m = len(q), len(A)
    # Bounds as identity rows after the general ones.
    rows = np.vstack([A, np.eye(n)]) if m else np.eye(n)
    rlo = np.concatenate([lo, dlo])
    rhi = np.concatenate([hi, dhi])
    equal = np.isfinite(rlo) & (rlo == rhi)
    price = np.inf if elastic_price is None else float(elastic_price)
    # W: row -> +1 held at its lower bound, -1 at its upper bound, 0 equality.
    # E: general row -> +1 violated below its lower bound, -1 above its upper one (elastic).
    working: dict[int, int] = {int(i): 0 for i in np.flatnonzero(equal)}
    elastic: dict[int, int] = {}
    added: list[int] = []
    warm_rows = {}
    if warm:
        warm_rows = {i: side for i, side in warm.get("working", {}).items() if i < m + n and not equal[i]}
        working.update(warm_rows)
        elastic.update({i: side for i, side in warm.get("elastic", {}).items() if i < m and i not in working})
    for _ in range(max_passes):
        idx = np.fromiter(working, dtype=int, count=len(working))
        Aw = rows[idx]
        bw = np.array([rlo[i] if s >= 0 else rhi[i] for i, s in working.items()])
        q_eff = q.copy()
        for i, side in elastic.items():  # d/dx of p * (lo - a x) or p * (a x - hi)
            q_eff -= side * price * rows[i]
        k = len(idx)
        K = np.zeros((n + k, n + k))
        K[:n, :n] = H
        K[:n, n:] = Aw.T
        K[n:, :n] = Aw
        try:
            sol = np.linalg.solve(K, np.concatenate([-q_eff, bw]))
            ok = np.all(np.isfinite(sol)) and np.abs(sol).max() < 1e12
        except np.linalg.LinAlgError:
            ok = False
        if not ok:  # dependent rows: keep only the most violated of the last additions
            if warm_rows:  # a warm start that does not factor: start cold instead
                for i in warm_rows:
                    working.pop(i, None)
                elastic.clear()
                warm_rows, added = {}, []
                continue
            if len(added) <= 1:
                return None
            for i in added[1:]:
                del working[i]
            added = added[:1]
            continue
        added = []
        dx, nu = sol[:n], sol[n:]
        v = rows @ dx
        below, above = rlo - v, v - rhi
        changed = False
        # Elastic rows that are no longer violated go back to being held at their bound.
        for i, side in list(elastic.items()):
            if (below[i] if side > 0 else above[i]) < -tol:
                del elastic[i]
                working[i] = 0 if equal[i] else side
                changed = True
        # H dx + q + Aw' nu = 0: a row held at its lower bound needs nu <= 0 (the objective
        # wants to go below it), one at its upper bound nu >= 0.
        sides = np.array([working[int(i)] for i in idx])
        pull = np.where(sides > 0, -nu, np.where(sides < 0, nu, 0.0))  # >= 0 when correct
        # Holding a row costs more than violating it: elastic (an equality row on the side its
        # multiplier pushes to).
        force = np.where(sides != 0, pull, np.abs(nu))
        for j in np.flatnonzero((force > price) & (idx < m)):
            i = int(idx[j])
            del working[i]
            elastic[i] = int(sides[j]) if sides[j] != 0 else (1 if nu[j] < 0 else -1)
            changed = True
        if changed:
            continue
        excess = np.maximum(below, above)
        excess[idx] = -np.inf
        excess[list(elastic)] = -np.inf
        bad = np.flatnonzero(excess > tol)
        scale = max(1.0, np.abs(nu).max()) if len(nu) else 1.0
        wrong = np.where(sides != 0, -pull, -np.inf)
        drop = len(wrong) and wrong.max() > 1e-12 * scale
        if not len(bad) and not drop:
            if warm is not None:
                warm["working"] = {i: side for i, side in working.items() if not equal[i]}
                warm["elastic"] = dict(elastic)
            return dx  # feasible, and every multiplier has the right sign: the KKT point
        if drop:  # release the row that pulls the wrong way first (keeps W small)
            del working[int(idx[int(np.argmax(wrong))])]
        added = [int(i) for i in bad[np.argsort(-excess[bad])][:add_per_pass]]
        for i in added:
            working[i] = 1 if below[i] > above[i] else -1
    return None
