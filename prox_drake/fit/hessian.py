"""The Gauss-Newton Hessian of many cost blocks, accumulated into a few dense blocks (numpy).

A window of a sequence program has thousands of variables, but its Gauss-Newton Hessian
``H = sum_b 2 J_b^T J_b`` is block banded: every term touches one frame (plus the shared
shape), two neighbouring frames (contact static) or three (accelerations).  Handing Drake one
``QuadraticCost`` per term block gives ~7 bindings per frame over 87-261 variables; summing the
blocks first gives one binding per frame over that frame, the frames it couples with later
in the window, and the shared variables (``row_blocks``).  Both make the same QP (same
non-zeros of P); the step QP's time is Clarabel's factorisation of that band, not the
binding count (benchmarks/RESULTS.md, "bench_sequence.py").

Variables are grouped by *owner*: each variable belongs to the one damping group (frame)
that contains it; variables in several groups (the shared shape) form a last, shared group.
"""

from __future__ import annotations

import numpy as np


class OwnerGroups:
    """Ownership of the variables of a vector of size ``n`` by (possibly overlapping) groups.

    Attributes:
        owner: (n,) owner group of each variable; ``n_groups - 1`` is the shared group when
            some variable is in several groups (or in none).
        members: list of (k,) sorted variable indices per owner group.
        position: (n,) index of each variable inside its owner group's ``members``.
    """

    def __init__(self, groups: list[np.ndarray], n: int):
        count = np.zeros(n, int)
        first = np.full(n, -1)
        for k, g in enumerate(groups):
            g = np.asarray(g, int)
            count[g] += 1
            unset = first[g] < 0
            first[g[unset]] = k
        shared = count != 1
        self.owner = np.where(shared, len(groups), first)
        self.n_groups = len(groups) + int(shared.any())
        self.members = [np.flatnonzero(self.owner == k) for k in range(self.n_groups)]
        self.position = np.zeros(n, int)
        for m in self.members:
            self.position[m] = np.arange(len(m))


def row_blocks(costs, groups: list[np.ndarray], n: int, damping: np.ndarray):
    """The quadratic model ``dx^T H dx + q^T dx`` of the Gauss-Newton step as dense row blocks.

    Args:
        costs: (block, r, J) triples: residuals r (m,) and Jacobian J (m, len(block.vars)) of
            each cost block over the global variables ``block.vars``.
        groups: damping groups (index arrays into x, e.g. one per frame; may overlap).
        n: size of x.
        damping: (n,) Marquardt diagonal added to H once per group containing the variable
            (the caller's ``2 lambda max(diag, floor)``).

    Returns:
        list of (Q (k, k), q (k,), vars (k,), owner): ``sum 0.5 dx[vars]^T Q dx[vars] +
        q^T dx[vars]`` over the list equals ``0.5 dx^T H dx + g^T dx`` with ``H = sum 2 J^T J``
        (+ damping) and ``g = sum 2 J^T r``.  One entry per owner group: its own variables
        first, then those of later groups it couples with.  Off-diagonal couplings are put in
        the row of the earlier owner, so each Q alone may be indefinite; the sum is PSD.
    """
    own = OwnerGroups(groups, n)
    G = own.n_groups
    pairs: dict[tuple[int, int], np.ndarray] = {}
    q = np.zeros(n)
    for b, r, J in costs:
        if not len(r):
            continue
        v = np.asarray(b.vars, int)
        Hb = 2.0 * (J.T @ J)
        np.add.at(q, v, 2.0 * (J.T @ r))
        o = own.owner[v]
        present = np.unique(o)
        sel = {a: np.flatnonzero(o == a) for a in present}
        for i, a in enumerate(present):
            ia = sel[a]
            for c in present[i:]:
                ic = sel[c]
                key = (int(a), int(c))
                blk = pairs.get(key)
                if blk is None:
                    blk = pairs[key] = np.zeros((len(own.members[a]), len(own.members[c])))
                blk[np.ix_(own.position[v[ia]], own.position[v[ic]])] += Hb[np.ix_(ia, ic)]
    for g in groups:
        g = np.asarray(g, int)
        for a in np.unique(own.owner[g]):
            m = g[own.owner[g] == a]
            key = (int(a), int(a))
            if key not in pairs:
                pairs[key] = np.zeros((len(own.members[a]),) * 2)
            pos = own.position[m]
            pairs[key][pos, pos] += damping[m]
    out = []
    for a in range(G):
        later = sorted(c for (a_, c) in pairs if a_ == a and c != a)
        if (a, a) not in pairs and not later:
            continue
        cols = [own.members[a]] + [own.members[c] for c in later]
        vars_ = np.concatenate(cols)
        k0 = len(own.members[a])
        Q = np.zeros((len(vars_), len(vars_)))
        if (a, a) in pairs:
            Q[:k0, :k0] = pairs[(a, a)]
        start = k0
        for c in later:
            blk = pairs[(a, c)]
            Q[:k0, start:start + blk.shape[1]] = blk
            Q[start:start + blk.shape[1], :k0] = blk.T
            start += blk.shape[1]
        Q = 0.5 * (Q + Q.T)  # the diagonal block of a shared-variable pair is summed from both halves
        qq = np.zeros(len(vars_))
        qq[:k0] = q[own.members[a]]
        out.append((Q, qq, vars_, a))
    return out
