"""What a solve did: the report every solver returns (plain numpy)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
        scan: the last exact check on the scan (``frame.ScanCheck``; windows: frame -> check), or None.
        qp_solves: step QPs solved (Gauss-Newton; 0 for the others).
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
    scan: object = None
    qp_solves: int = 0
    problem: object = None

    def compact_history(self) -> dict | None:
        """``{"cost": [...], "violation": [...]}`` per iteration (4 / 3 significant digits, for
        the results' metadata), or None when the solver kept no history."""
        if not self.history:
            return None
        return {"cost": [float(f"{h['cost']:.4g}") for h in self.history],
                "violation": [float(f"{h['violation']:.3g}") for h in self.history]}
