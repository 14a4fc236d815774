"""Robust losses written in residual form, so every cost is a sum of squares.

A loss maps a raw residual ``r`` to a robust residual ``s(r)`` with ``s(r)^2 = rho(r)``; the
cost is ``sum s(r)^2``.  Keeping costs in this form lets the same term feed a Drake cost
(value and gradient ``2 s^T ds/dx``) and a Gauss-Newton / Levenberg-Marquardt solver
(residuals and Jacobian) without change.

* ``squared``: ``s = r``.
* ``gmof`` (Geman-McClure, SMPLify/PROX's GMoF): ``rho(r) = sigma^2 r^2 / (r^2 + sigma^2)``,
  ``s(r) = sigma r / sqrt(r^2 + sigma^2)``.  For vector residuals (points in 3D) the loss is
  applied to the norm: ``s(e) = sigma e / sqrt(|e|^2 + sigma^2)``.
"""

from __future__ import annotations

import numpy as np


def gmof_scalar(r: np.ndarray, sigma: float):
    """Robust residuals s (same shape as r) and ds/dr (elementwise)."""
    q = r * r + sigma * sigma
    sq = np.sqrt(q)
    s = sigma * r / sq
    ds = sigma**3 / (q * sq)
    return s, ds


def gmof_vector(e: np.ndarray, sigma: float):
    """Robust 3D residuals for vectors e (N, D): s (N, D) and ds/de (N, D, D)."""
    d2 = np.sum(e * e, axis=1)
    q = d2 + sigma * sigma
    scale = sigma / np.sqrt(q)  # (N,)
    s = e * scale[:, None]
    # d(scale e)/de = scale I - sigma q^{-3/2} e e^T
    ds = scale[:, None, None] * np.eye(e.shape[1])[None] - (sigma / q**1.5)[:, None, None] * (
        e[:, :, None] * e[:, None, :]
    )
    return s, ds


def apply_scalar_loss(r: np.ndarray, J: np.ndarray, loss: str, sigma: float):
    """Robustify per-component residuals r (m,) with Jacobian J (m, n)."""
    if loss == "squared":
        return r, J
    if loss == "gmof":
        s, ds = gmof_scalar(r, sigma)
        return s, ds[:, None] * J
    raise ValueError(f"unknown loss {loss!r}")
