"""A small dense primal active-set QP solver for the single-frame Gauss-Newton steps (numpy).

Solves

    min_dx  0.5 dx' H dx + q' dx     s.t.  lo <= A dx <= hi,   dlo <= dx <= dhi

for a positive-definite H of a few hundred variables and rows.  Why it exists: a frame's
Gauss-Newton step QP (``gn.py``) has ~90 variables and ~100 linearised non-penetration rows of
which only a handful are active; Clarabel (through Drake) took 8-12 ms per such QP (16
interior-point iterations of ~0.5 ms, measured on this machine), ~30 % of a frame's fit.  A
primal active-set method needs one KKT solve per change of the working set, typically one to
five, each well under a millisecond.

Method (Nocedal & Wright, *Numerical Optimization*, 2nd ed., Alg. 16.3, with several
constraints added per pass): keep a working set W of rows held at one of their bounds; solve
the equality-constrained KKT system ``[H A_W'; A_W 0] [dx; nu] = [-q; b_W]``; add violated
rows (the most violated first) to W; when the point is feasible, drop the row whose
multiplier has the wrong sign; stop when none has.  Bounds on dx are rows of the identity.
The result is the exact KKT point of the convex QP.  ``None`` is returned (and the caller
falls back to an interior-point solver) when the working set does not settle within
``max_passes``, when the KKT matrix is singular (dependent active rows) or when a multiplier
exceeds ``max_multiplier`` (the caller's elastic QP would then rather violate the row).
"""

from __future__ import annotations

import numpy as np


def solve_dense_qp(H: np.ndarray, q: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   dlo: np.ndarray, dhi: np.ndarray, max_passes: int = 40, add_per_pass: int = 2,
                   max_multiplier: float = np.inf, tol: float = 1e-10) -> np.ndarray | None:
    """Exact minimiser of the QP above, or None (see the module docstring).

    Args:
        H: (n, n) symmetric positive definite.  q: (n,).
        A: (m, n) rows; lo, hi: (m,) their bounds (+-inf for a free side; lo == hi: equality).
        dlo, dhi: (n,) bounds on dx (+-inf allowed).
        max_multiplier: give up when an active row's multiplier exceeds this.
        tol: feasibility tolerance of the rows (their units).
    """
    n = len(q)
    # Bounds as identity rows after the general ones.
    rows = np.vstack([A, np.eye(n)]) if len(A) else np.eye(n)
    rlo = np.concatenate([lo, dlo])
    rhi = np.concatenate([hi, dhi])
    equal = np.isfinite(rlo) & (rlo == rhi)
    # W: row index -> +1 held at its lower bound, -1 at its upper bound, 0 equality.
    working: dict[int, int] = {int(i): 0 for i in np.flatnonzero(equal)}
    added: list[int] = []
    for _ in range(max_passes):
        idx = np.fromiter(working, dtype=int, count=len(working))
        Aw = rows[idx]
        bw = np.array([rlo[i] if s >= 0 else rhi[i] for i, s in working.items()])
        k = len(idx)
        K = np.zeros((n + k, n + k))
        K[:n, :n] = H
        K[:n, n:] = Aw.T
        K[n:, :n] = Aw
        try:
            sol = np.linalg.solve(K, np.concatenate([-q, bw]))
            ok = np.all(np.isfinite(sol)) and np.abs(sol).max() < 1e12
        except np.linalg.LinAlgError:
            ok = False
        if not ok:  # dependent rows: keep only the most violated of the last additions
            if len(added) <= 1:
                return None
            for i in added[1:]:
                del working[i]
            added = added[:1]
            continue
        dx, nu = sol[:n], sol[n:]
        # H dx + q + Aw' nu = 0: a row held at its lower bound needs nu <= 0 (the objective
        # wants to go below it), one at its upper bound nu >= 0.
        sides = np.array([working[int(i)] for i in idx])
        wrong = np.where(sides > 0, nu, np.where(sides < 0, -nu, -np.inf))
        if len(nu) and np.abs(nu).max() > max_multiplier:
            return None
        v = rows @ dx
        below, above = rlo - v, v - rhi
        excess = np.maximum(below, above)
        excess[idx] = -np.inf
        bad = np.flatnonzero(excess > tol)
        drop = len(wrong) and wrong.max() > 1e-12 * max(1.0, np.abs(nu).max())
        if not len(bad) and not drop:
            return dx  # feasible, and every multiplier has the right sign: the KKT point
        if drop:  # release the row that pulls the wrong way first (keeps W small)
            del working[int(idx[int(np.argmax(wrong))])]
        added = [int(i) for i in bad[np.argsort(-excess[bad])][:add_per_pass]]
        for i in added:
            working[i] = 1 if below[i] > above[i] else -1
    return None
