"""Terms bound to slices of a global decision vector (plain numpy).

A single frame's terms see the frame's layout vector; a sequence program stacks T frame
vectors that share one shape.  A *block* is a term bound to its global variable indices:
``residuals(x)`` (costs) or ``values(x)`` (constraints) take the global vector and return the
Jacobian over the block's own variables, so solvers can keep the block sparsity (one Drake
binding, or one QP cost block, per term per frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prox_drake.fit.state import FitState


class _XView:
    """What a term that never poses the body sees: just the vector."""

    def __init__(self, x: np.ndarray):
        self.x = x


@dataclass
class FrameBlock:
    """A frame term bound into a global vector.

    Attributes:
        term: the term (its ``variables(layout)`` are local indices of the frame layout).
        state: the frame's FitState.
        index: (n_local,) global index of every local variable of the frame's layout.
    """

    term: object
    state: FitState
    index: np.ndarray

    def __post_init__(self):
        self.local = np.asarray(self.term.variables(self.state.layout), dtype=int)
        self.vars = self.index[self.local]
        self.uses_body = len(self.local) == self.state.layout.size
        self.name = self.term.name
        self.weight = getattr(self.term, "weight", 1.0)

    def _target(self, x: np.ndarray, with_jacobian: bool):
        xl = x[self.index]
        if self.uses_body:
            self.state.at(xl)
            self.state.want_jacobian = with_jacobian
            return self.state
        return _XView(xl)

    def residuals(self, x: np.ndarray, with_jacobian: bool = True):
        """Weighted residuals ``sqrt(w) s`` (m,) and Jacobian (m, len(vars))."""
        target = self._target(x, with_jacobian)
        try:
            s, J = self.term.residuals(target)
        finally:
            self.state.want_jacobian = True
        w = np.sqrt(self.weight)
        return w * s, w * np.asarray(J)

    def values(self, x: np.ndarray, with_jacobian: bool = True):
        """Constraint values g (m,) and Jacobian (m, len(vars))."""
        target = self._target(x, with_jacobian)
        try:
            g, G = self.term.values(target)
        finally:
            self.state.want_jacobian = True
        return g, np.asarray(G)

    def bounds(self):
        return self.term.bounds()


@dataclass
class LinearBlock:
    """A linear constraint ``lo <= A x[vars] <= hi`` (e.g. the root in front of the camera)."""

    name: str
    A: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    vars: np.ndarray

    def values(self, x: np.ndarray, with_jacobian: bool = True):
        return self.A @ x[self.vars], self.A

    def bounds(self):
        return self.lo, self.hi


def frame_blocks(state: FitState, costs, constraints, linear, index: np.ndarray | None = None):
    """Blocks of one frame's terms; ``index`` maps local to global variables (identity)."""
    index = np.arange(state.layout.size) if index is None else np.asarray(index, int)
    cost_blocks = [FrameBlock(t, state, index) for t in costs]
    con_blocks = [FrameBlock(t, state, index) for t in constraints]
    for term in linear or []:
        A, lo, hi = term.linear()
        con_blocks.append(LinearBlock(term.name, A, lo, hi, index[term.variables(state.layout)]))
    return cost_blocks, con_blocks
