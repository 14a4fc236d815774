"""Shared pytest fixtures."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def central_differences(fn, x0: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """Jacobian of ``fn`` at ``x0`` by central differences; the variable axis is last."""
    cols = []
    for i in range(len(x0)):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += eps[i]
        xm[i] -= eps[i]
        cols.append((fn(xp) - fn(xm)) / (2 * eps[i]))
    return np.stack(cols, axis=-1)


@pytest.fixture
def fd():
    """The central-difference Jacobian helper (shared by the Jacobian tests)."""
    return central_differences
