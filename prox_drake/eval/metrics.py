"""Evaluation metrics (pure numpy).

Inputs are world-frame points in metres (W is z-up, as PROX scenes).  Errors are
reported in **mm**, accelerations in m/s^2, speeds in m/s.  Scene-dependent metrics take
``sdf``: a callable mapping (N, 3) world points to (N,) signed distances in metres
(negative inside the scene geometry), so this module does not depend on the scene code.

* PJE / V2V: mean Euclidean distance between corresponding joints / vertices (Table 1 of
  PROX).  p.PJE / p.V2V: the same after aligning the prediction to the ground truth with
  the best similarity transform (rotation, translation and scale; Umeyama 1991), fitted
  separately for joints and for vertices of each frame.
* Penetration: depth = -sdf of vertices with sdf < 0.
* Contact: a vertex is "at the scene" if sdf < 2 cm (inside counts as touching).
* Jitter: mean over joints and interior frames of ``|J[t-1] - 2 J[t] + J[t+1]| / h^2``.
* Foot skating: mean horizontal (xy) speed of foot points over frame pairs where the
  point is in contact at both ends.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

SDF = Callable[[np.ndarray], np.ndarray]
CONTACT_THRESHOLD = 0.02  # m
DEEP_PENETRATION = 0.01  # m


def sdf_values(sdf: SDF, points: np.ndarray) -> np.ndarray:
    """(N,) signed distances of (N, 3) points; accepts an sdf returning (values, gradients) too."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    values = sdf(points)
    if isinstance(values, tuple):  # e.g. an SDF that also returns its gradient
        values = values[0]
    values = np.asarray(values, dtype=float).ravel()
    if values.shape != (len(points),):
        raise ValueError(f"sdf returned {values.shape} values for {len(points)} points")
    return values


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising sum |dst_i - (s R src_i + t)|^2.

    Args:
        src, dst: (N, 3) corresponding points, N >= 3 not all collinear for a unique R.
        with_scale: fit s (else s = 1).

    Returns:
        s (float), R (3, 3) proper rotation, t (3,).
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, S, Vt = np.linalg.svd(cov)
    # Force det(R) = +1: a reflection is never a valid body alignment.
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R = U @ D @ Vt
    var_s = np.mean(np.sum(xs**2, axis=1))
    s = float(np.trace(np.diag(S) @ D) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def procrustes_align(pred: np.ndarray, gt: np.ndarray, with_scale: bool = True) -> np.ndarray:
    """``pred`` (N, 3) moved by the similarity that best fits it onto ``gt`` (N, 3)."""
    s, R, t = umeyama(pred, gt, with_scale)
    return s * np.asarray(pred, dtype=float) @ R.T + t


def _check_pair(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=float)
    gt = np.asarray(gt, dtype=float)
    if pred.shape != gt.shape or pred.ndim != 2 or pred.shape[1] != 3:
        raise ValueError(f"point sets must both be (N, 3) and equal in shape, got {pred.shape} and {gt.shape}")
    return pred, gt


def mean_point_error_mm(pred: np.ndarray, gt: np.ndarray, procrustes: bool = False) -> float:
    """Mean distance (mm) between corresponding points (N, 3) in metres, optionally after Procrustes."""
    pred, gt = _check_pair(pred, gt)
    if procrustes:
        pred = procrustes_align(pred, gt)
    return float(np.mean(np.linalg.norm(pred - gt, axis=1)) * 1000.0)


def pje(pred_joints, gt_joints) -> float:
    """Mean per-joint position error, mm."""
    return mean_point_error_mm(pred_joints, gt_joints)


def v2v(pred_vertices, gt_vertices) -> float:
    """Mean vertex-to-vertex error, mm (same body model: vertices correspond 1:1)."""
    return mean_point_error_mm(pred_vertices, gt_vertices)


def p_pje(pred_joints, gt_joints) -> float:
    """PJE after similarity (Procrustes with scale) alignment, mm."""
    return mean_point_error_mm(pred_joints, gt_joints, procrustes=True)


def p_v2v(pred_vertices, gt_vertices) -> float:
    """V2V after similarity (Procrustes with scale) alignment, mm."""
    return mean_point_error_mm(pred_vertices, gt_vertices, procrustes=True)


def penetration(vertices_W: np.ndarray, sdf: SDF, deep: float = DEEP_PENETRATION) -> dict:
    """Scene penetration of one body.

    Returns:
        ``mean_depth_mm`` (mean -sdf over penetrating vertices, 0 if none), ``max_depth_mm``,
        ``share_vertices`` (fraction with sdf < 0), ``deep`` (bool: any vertex deeper than ``deep`` m).
    """
    d = sdf_values(sdf, vertices_W)
    inside = d < 0
    depth = -d[inside]
    max_depth = float(depth.max()) if depth.size else 0.0
    return {
        "mean_depth_mm": float(depth.mean() * 1000.0) if depth.size else 0.0,
        "max_depth_mm": max_depth * 1000.0,
        "share_vertices": float(inside.mean()) if d.size else 0.0,
        "deep": bool(max_depth > deep),
    }


def contact_scores(pred_vertices_W: np.ndarray, gt_contact: np.ndarray, sdf: SDF,
                   threshold: float = CONTACT_THRESHOLD) -> dict:
    """Contact agreement of one predicted body with ground-truth contact labels.

    Args:
        pred_vertices_W: (V, 3) predicted vertices (world, m).
        gt_contact: (V,) bool, ground-truth vertex is in contact (same vertex order).
        threshold: a predicted vertex is in contact if sdf < threshold (m).

    Returns:
        ``contact_recall``: share of GT contact vertices whose prediction is in contact
        (None if the GT has none); ``false_contact``: share of predicted contact vertices
        whose GT counterpart is not in contact (None if nothing is predicted in contact).
    """
    gt_contact = np.asarray(gt_contact, dtype=bool).ravel()
    d = sdf_values(sdf, pred_vertices_W)
    if d.shape != gt_contact.shape:
        raise ValueError(f"{d.size} predicted vertices but {gt_contact.size} contact labels")
    pred_contact = d < threshold
    recall = float(pred_contact[gt_contact].mean()) if gt_contact.any() else None
    false = float((~gt_contact[pred_contact]).mean()) if pred_contact.any() else None
    return {"contact_recall": recall, "false_contact": false}


def jitter(joints: np.ndarray, fps: float = 30.0) -> float | None:
    """Mean joint acceleration magnitude, m/s^2.

    Args:
        joints: (T, J, 3) positions (m) at consecutive frames, h = 1 / fps.

    Returns:
        mean over t = 1..T-2 and joints of |J[t-1] - 2 J[t] + J[t+1]| * fps^2; None if T < 3.
    """
    joints = np.asarray(joints, dtype=float)
    if joints.ndim != 3 or joints.shape[0] < 3:
        return None
    acc = (joints[:-2] - 2.0 * joints[1:-1] + joints[2:]) * fps**2
    return float(np.mean(np.linalg.norm(acc, axis=-1)))


def contact_from_sdf(points: np.ndarray, sdf: SDF, threshold: float = CONTACT_THRESHOLD) -> np.ndarray:
    """(T, F) bool: point is within ``threshold`` of the scene below it (sdf < threshold)."""
    points = np.asarray(points, dtype=float)
    return (sdf_values(sdf, points) < threshold).reshape(points.shape[:2])


def foot_skating(points: np.ndarray, fps: float = 30.0, contact: np.ndarray | None = None,
                 sdf: SDF | None = None, threshold: float = CONTACT_THRESHOLD) -> float | None:
    """Mean horizontal speed (m/s) of foot points while in contact.

    Args:
        points: (T, F, 3) foot joints/vertices in W (z up), consecutive frames.
        contact: (T, F) bool labels; if None they come from ``sdf`` (sdf < threshold).

    Returns:
        mean over (t, f) with contact[t, f] and contact[t+1, f] of
        |xy[t+1, f] - xy[t, f]| * fps; None if there is no such pair.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 3 or points.shape[0] < 2:
        return None
    if contact is None:
        if sdf is None:
            raise ValueError("foot_skating needs contact labels or an sdf")
        contact = contact_from_sdf(points, sdf, threshold)
    contact = np.asarray(contact, dtype=bool)
    if contact.shape != points.shape[:2]:
        raise ValueError(f"contact has shape {contact.shape}, expected {points.shape[:2]}")
    both = contact[:-1] & contact[1:]
    if not both.any():
        return None
    speed = np.linalg.norm(points[1:, :, :2] - points[:-1, :, :2], axis=-1) * fps
    return float(speed[both].mean())
