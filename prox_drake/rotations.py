"""SO(3) helpers in numpy: axis-angle <-> rotation matrix and the Jacobians of exp.

Conventions: an axis-angle vector ``theta`` (radians) maps to ``R = exp([theta]x)``.
For a perturbation ``delta`` of ``theta``:
``R(theta + delta) ~= R(theta) exp([Jr(theta) delta]x) = exp([Jl(theta) delta]x) R(theta)``.
All functions are vectorised over leading dimensions.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-8


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices: (..., 3) -> (..., 3, 3) with ``hat(a) @ b == cross(a, b)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _coefficients(theta: np.ndarray):
    """Return angle and the series-safe coefficients A=sin/t, B=(1-cos)/t^2, C=(t-sin)/t^3."""
    t2 = np.sum(theta * theta, axis=-1)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(ts)) / ts**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - np.sin(ts)) / ts**3)
    return a, b, c


def rodrigues(theta: np.ndarray) -> np.ndarray:
    """Axis-angle (..., 3) -> rotation matrices (..., 3, 3)."""
    theta = np.asarray(theta, dtype=float)
    a, b, _ = _coefficients(theta)
    K = hat(theta)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def right_jacobian(theta: np.ndarray) -> np.ndarray:
    """Right Jacobian of exp: (..., 3) -> (..., 3, 3), ``Jr = I - B K + C K^2``."""
    theta = np.asarray(theta, dtype=float)
    _, b, c = _coefficients(theta)
    K = hat(theta)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye - b[..., None, None] * K + c[..., None, None] * (K @ K)


def left_jacobian(theta: np.ndarray) -> np.ndarray:
    """Left Jacobian of exp: ``Jl(theta) = Jr(-theta) = R(theta) Jr(theta)``."""
    return right_jacobian(-np.asarray(theta, dtype=float))


def log(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi]."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    out = np.empty(R.shape[:-2] + (3,))
    general = sin > 1e-6
    scale = np.where(general, angle / (2.0 * np.where(general, sin, 1.0)), 0.5)
    out[...] = w * scale[..., None]
    # Near pi the antisymmetric part vanishes: recover the axis from the symmetric part.
    near_pi = (~general) & (cos < 0)
    if np.any(near_pi):
        Rp = R[near_pi]
        diag = np.clip((np.diagonal(Rp, axis1=-2, axis2=-1) + 1.0) / 2.0, 0.0, None)
        axis = np.sqrt(diag)
        k = np.argmax(diag, axis=-1)
        rows = Rp[np.arange(len(k)), k]  # row k of R ~ 2 a_k a - ... ; use (R + I)/2 column
        col = (rows + np.eye(3)[k]) / 2.0
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        out[near_pi] = axis * angle[near_pi][..., None]
    return out


def min_rotation_to(b: np.ndarray, a: np.ndarray = np.array([0.0, 1.0, 0.0])):
    """Minimal rotation taking unit ``a`` onto unit ``b`` (..., 3), and its pieces.

    ``R = I + [v]x + [v]x^2 / (1 + c)`` with ``v = a x b`` and ``c = a . b``.
    Undefined for ``b = -a`` (callers substitute a fixed rotation there).
    Returns (R (..., 3, 3), v (..., 3), c (...)).
    """
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    V = hat(v)
    denom = np.where(np.abs(1.0 + c) < _SMALL, _SMALL, 1.0 + c)
    R = np.eye(3) + V + (V @ V) / denom[..., None, None]
    return R, v, c
