"""Plausibility checks of a fitted body, after the fit (plain numpy).

A solver can report success on a body no one would accept: non-finite vertices (a calibration
with ``f = 1e300``), a child-sized body far behind the image plane (keypoints all on one pixel),
a body upside down or outside the room.  These checks turn such results into failed frames with
a reason instead of finished ones.  Input checks (calibration, keypoints inside the image, depth
size, ...) belong to the readers in ``prox_drake.io``; these look only at the fitted result.

Bounds (``PlausibilityLimits``) and why:

* every output finite -- anything else is a numerical failure;
* stature in [1.0, 2.3] m: the body's height in its rest pose (the fitted shape with zero pose,
  extent of the vertices along the model's up axis), so sitting or lying does not change it.
  PROX's subjects are adults; 1.0 m lies below nearly every adult and 2.3 m above the tallest
  0.01 %, while a fit that explains a tiny or distant detection by shrinking the body (ANNY's
  age parameter reaches babies) ends far below 1 m;
* body tilt (its up axis against the world's +Z, PROX scans are z-up) at most 135 deg: lying is
  90 deg, upside down 180 deg; standing on one's head is not in PROX's recordings;
* scene modes: every vertex within 0.5 m of the scene's box (the box raised to 2.2 m above the
  floor, as the fit's root constraint ``frame.scene_box``): the scan bounds the room, and the
  margin allows limbs over an open edge of a partial scan;
* mean reprojection error of the confident keypoints (confidence >= 0.2, the keypoints the fit
  weights) at most 5 % of the image diagonal (about 110 px at 1920x1080; good fits are at
  10-20 px) and at most 30 % of the detected person's own size (the diagonal of the confident
  keypoints' bounding box), so a detection collapsed onto a few pixels cannot be "explained" by
  a body whose image is as small;
* at least half of those keypoints of the fitted body project inside the image (enlarged by 10 %
  of its size on each side): a body consistent with detections far outside the frame (shifted
  5,000 px) is not the person in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlausibilityLimits:
    """Bounds of :func:`check_fit` (see the module docstring for why)."""

    stature_min: float = 1.0  # metres
    stature_max: float = 2.3  # metres
    max_tilt_deg: float = 135.0
    scene_margin: float = 0.5  # metres outside the scene box
    min_confidence: float = 0.2
    max_reprojection_image: float = 0.05  # fraction of the image diagonal
    max_reprojection_person: float = 0.30  # fraction of the detected keypoints' bbox diagonal
    image_margin: float = 0.10  # fraction of the image size around it still counted as inside
    min_inside_fraction: float = 0.5  # of the used keypoints


def nonfinite(arrays: dict[str, np.ndarray]) -> list[str]:
    """Names of the arrays (any shapes) holding a NaN or an infinity."""
    bad = []
    for name, value in arrays.items():
        arr = np.asarray(value)
        if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
            bad.append(name)
    return bad


def extent_along(points: np.ndarray, axis: np.ndarray) -> float:
    """Extent (max - min) of (N, 3) ``points`` along the unit ``axis`` (3,), in their units."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    proj = np.asarray(points, float) @ axis
    return float(proj.max() - proj.min())


def tilt_deg(R_WB: np.ndarray, body_up: np.ndarray, world_up=(0.0, 0.0, 1.0)) -> float:
    """Angle (degrees) between the body's up axis (body frame, (3,)) rotated by ``R_WB`` (3, 3)
    and ``world_up`` (W, (3,))."""
    u = np.asarray(R_WB, float) @ (np.asarray(body_up, float) / np.linalg.norm(body_up))
    w = np.asarray(world_up, float) / np.linalg.norm(world_up)
    return float(np.degrees(np.arccos(np.clip(u @ w, -1.0, 1.0))))


def box_excess(points_W: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest distance (metres, >= 0) by which any of the (N, 3) points lies outside the
    axis-aligned box [lo, hi] (W)."""
    p = np.asarray(points_W, float)
    out = np.maximum(np.asarray(lo, float) - p, 0.0) + np.maximum(p - np.asarray(hi, float), 0.0)
    return float(np.linalg.norm(out, axis=1).max()) if len(p) else 0.0


def reprojection_error(uv: np.ndarray, depth: np.ndarray, detected: np.ndarray, weights: np.ndarray | None = None,
                       min_confidence: float = 0.2) -> tuple[float, float, int]:
    """Mean pixel distance between projected and detected keypoints.

    Args:
        uv: (25, 2) projected fitted keypoints (pixels); depth: (25,) their camera z (metres).
        detected: (25, 3) detections (x px, y px, confidence).
        weights: (25,) keypoint weights of the fit (0: not used, e.g. PROX's Neck/hips), or None.

    Returns:
        (mean error px, diagonal px of the used detections' bounding box, number used).  A used
        keypoint behind the camera counts as an infinite error.
    """
    detected = np.asarray(detected, float)
    used = detected[:, 2] >= min_confidence
    if weights is not None:
        used &= np.asarray(weights) > 0
    n = int(used.sum())
    if n == 0:
        return 0.0, 0.0, 0
    if np.any(np.asarray(depth)[used] <= 0):
        return float("inf"), 0.0, n
    err = np.linalg.norm(np.asarray(uv, float)[used] - detected[used, :2], axis=1)
    xy = detected[used, :2]
    return float(err.mean()), float(np.linalg.norm(xy.max(0) - xy.min(0))), n


def inside_image_fraction(uv: np.ndarray, depth: np.ndarray, used: np.ndarray, image_size: tuple[int, int],
                          margin: float = 0.1) -> float:
    """Fraction of the ``used`` (25,) bool keypoints whose projection ``uv`` (25, 2) px lies in
    front of the camera (``depth`` (25,) m > 0) and inside the image enlarged by ``margin`` times
    its (width, height) on every side; 1.0 when none is used."""
    used = np.asarray(used, bool)
    if not used.any():
        return 1.0
    w, h = image_size
    u, v = np.asarray(uv, float)[used].T
    ok = ((np.asarray(depth)[used] > 0) & (u >= -margin * w) & (u <= (1 + margin) * w)
          & (v >= -margin * h) & (v <= (1 + margin) * h))
    return float(ok.mean())


def check_fit(*, arrays: dict[str, np.ndarray], rest_vertices: np.ndarray, body_up: np.ndarray, R_WB: np.ndarray,
              uv: np.ndarray, depth: np.ndarray, detected: np.ndarray, image_size: tuple[int, int],
              weights: np.ndarray | None = None, scene_box: tuple[np.ndarray, np.ndarray] | None = None,
              vertices_W: np.ndarray | None = None, limits: PlausibilityLimits = PlausibilityLimits()) -> list[str]:
    """Problems of a fitted body, one short sentence each (empty: plausible).

    Args:
        arrays: every output by name (vertices, joints, keypoints, params), any shapes.
        rest_vertices: (V, 3) the fitted shape in its rest pose (body frame, metres).
        body_up: (3,) the model's up axis (body frame); R_WB: (3, 3) the body's global rotation.
        uv, depth: projected fitted BODY_25 keypoints (25, 2) px and their camera z (25,) m.
        detected: (25, 3) detected keypoints (x px, y px, confidence); weights: (25,) or None.
        image_size: (width, height) pixels.
        scene_box: (lo, hi) (3,) each, W metres, in scene modes; vertices_W: (V, 3) then needed.
    """
    bad = nonfinite(arrays)
    if bad:  # nothing else is meaningful then
        return [f"non-finite values in {', '.join(bad)}"]
    problems = []
    stature = extent_along(rest_vertices, body_up)
    if not limits.stature_min <= stature <= limits.stature_max:
        problems.append(f"stature {stature:.2f} m outside [{limits.stature_min}, {limits.stature_max}] m")
    tilt = tilt_deg(R_WB, body_up)
    if tilt > limits.max_tilt_deg:
        problems.append(f"body upside down ({tilt:.0f} deg from upright, limit {limits.max_tilt_deg:.0f})")
    if scene_box is not None and vertices_W is not None:
        excess = box_excess(vertices_W, *scene_box)
        if excess > limits.scene_margin:
            problems.append(f"body {excess:.2f} m outside the scene's bounding box (limit {limits.scene_margin} m)")
    err, person, n = reprojection_error(uv, depth, detected, weights, limits.min_confidence)
    used = np.asarray(detected)[:, 2] >= limits.min_confidence
    if weights is not None:
        used &= np.asarray(weights) > 0
    inside = inside_image_fraction(uv, depth, used, image_size, limits.image_margin)
    if inside < limits.min_inside_fraction:
        problems.append(f"the fitted body projects outside the image ({inside:.0%} of its {n} confident keypoints "
                        f"inside, at least {limits.min_inside_fraction:.0%} needed)")
    if n:
        diag = float(np.hypot(*image_size))
        bound = min(limits.max_reprojection_image * diag, limits.max_reprojection_person * person)
        if not err <= bound:
            problems.append(f"mean reprojection error {err:.1f} px of {n} confident keypoints above {bound:.1f} px "
                            f"(min of {limits.max_reprojection_image:.0%} of the image diagonal and "
                            f"{limits.max_reprojection_person:.0%} of the person's {person:.0f} px size)")
    return problems
