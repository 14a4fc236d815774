"""Pre-fit plausibility checks of the inputs (plain numpy, no pydrake).

The readers check syntax (shapes, finiteness); these checks catch inputs that parse but
cannot be right, which would otherwise produce a "successful" fit of nonsense (issue #20:
``f = 1e300`` gave all-NaN vertices, keypoints 5,000 px off the image a body 4 m away, a
cam2world translation of 1e9 m a body there).  Each check raises an
:class:`~prox_drake.errors.InputError` (or :class:`~prox_drake.errors.NoPersonError`)
naming the file the bad value came from.  They are called by the readers and by
:class:`~prox_drake.io.dataset.ProxDataset`, so every caller gets them.

Bounds and why:

* image sides 1 .. ``MAX_IMAGE_SIDE`` (20,000) px: larger than any depth or colour sensor
  a body fit would use (8K is 7,680), small enough that a garbage size is caught.
* focal lengths ``F_MIN_RATIO`` (0.1) .. ``F_MAX_RATIO`` (20) x the longer image side:
  f = 0.1 w is a 157 deg field of view (beyond what a pinhole model describes), f = 20 w
  is 2.9 deg (a telephoto lens that cannot see a room).  Without an image size the
  absolute bound ``0 < f <= F_MAX_RATIO * MAX_IMAGE_SIDE`` still stops 1e300.
* principal point inside the image (colour); for the depth camera, within
  ``DEPTH_CENTRE_TOL`` (10 %) of the image centre (see :func:`check_depth_size`).
* confident keypoints within ``KEYPOINT_MARGIN`` (25 %) of the image size outside the
  image: OpenPose itself never leaves the image, but top-down detectors extrapolate joints
  of a body cut by the border a little beyond it; 25 % keeps those and rejects keypoints in
  another image's coordinates (5,000 px off a 1920 px image).
* a detection whose confident body keypoints span less than ``MIN_EXTENT_PX`` (4) px is
  degenerate: an adult 1.7 m tall spans 4 px only ~450 m from a Kinect, and all keypoints on
  one pixel give a scale-free (any-distance) fit.
* keypoint confidences in [0, ``MAX_CONFIDENCE``] (2): detector scores are in [0, 1]
  (heatmap peaks overshoot slightly); they weight the fit, so a negative one would reward
  error and a huge one would drown every other term.
* ``cam2world``: a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1) with
  a translation below ``MAX_TRANSLATION_M`` (1 km, far beyond any scanned room; catches
  millimetre files: a camera 2 m away in mm is 2,000 "m"); and, when the scene's extent is
  known, the camera within ``CAMERA_SCENE_MARGIN_M`` (3 m) of the scan's box: a Kinect
  sees 0.5-4.5 m, so a camera farther outside the scan cannot see a person inside it; and
  not upside down in the scan's z-up frame (:func:`check_camera_upright`).

Not rejected: keypoints "upside down" (head below the ankles in the image).  Handstands,
people lying on a bed with the head towards the camera's bottom edge, or bending down to
the floor are legitimate poses, and rejecting them would drop real PROX frames.
:func:`keypoints_inverted` reports it for callers that want to warn or initialise
differently; whether a fit of such a frame succeeded is for the post-fit checks.
"""

from __future__ import annotations

import os

import numpy as np

from prox_drake.errors import InputError, NoPersonError

MAX_IMAGE_SIDE = 20_000
F_MIN_RATIO = 0.1
F_MAX_RATIO = 20.0
MAX_FOCAL_PX = F_MAX_RATIO * MAX_IMAGE_SIDE
DEPTH_CENTRE_TOL = 0.10
KEYPOINT_MARGIN = 0.25
MIN_EXTENT_PX = 4.0
MAX_CONFIDENCE = 2.0
RIGID_TOL = 1e-3  # |R^T R - I|, loose enough for matrices printed with ~6 digits
MAX_TRANSLATION_M = 1000.0
CAMERA_SCENE_MARGIN_M = 3.0
# sin(30 deg): how far above the horizon a camera's image-down axis may point (check_camera_upright).
CAMERA_ROLL_UP_SIN = 0.5
# A device's colour and depth cameras are centimetres apart; 10 m is generous.
MAX_EXTRINSIC_TRANSLATION_M = 10.0
# Real distortion coefficients are O(0.1-10) (rational models reach tens); 1e4 stops garbage.
MAX_DISTORTION = 1e4

# BODY_25 indices (OpenPose order) used by keypoints_inverted.
_HEAD = (0, 15, 16, 17, 18)  # nose, eyes, ears
_ANKLES = (11, 14)


def check_image_size(width, height, path=None, what: str = "image") -> tuple[int, int]:
    """(width, height) as ints; InputError naming ``path`` unless both are in 1..MAX_IMAGE_SIDE."""
    if not all(isinstance(v, (int, np.integer)) or (np.isfinite(v) and float(v) == int(v)) for v in (width, height)):
        raise InputError(path, f"{what} size {width} x {height} is not a pair of whole numbers")
    w, h = int(width), int(height)
    if not (1 <= w <= MAX_IMAGE_SIDE and 1 <= h <= MAX_IMAGE_SIDE):
        raise InputError(path, f"{what} size {w} x {h} px is outside 1..{MAX_IMAGE_SIDE} px")
    return w, h


def check_focal_absolute(fx: float, fy: float, cx: float, cy: float, path=None) -> None:
    """Checks that need no image size: f in (0, MAX_FOCAL_PX], |c| <= MAX_IMAGE_SIDE (pixels)."""
    values = np.array([fx, fy, cx, cy], dtype=float)
    if not np.isfinite(values).all():
        raise InputError(path, f"intrinsics hold NaN or infinite values: f=[{fx}, {fy}], c=[{cx}, {cy}]")
    if not (0 < fx <= MAX_FOCAL_PX and 0 < fy <= MAX_FOCAL_PX):
        raise InputError(path, f"focal lengths f=[{fx:g}, {fy:g}] px are not in (0, {MAX_FOCAL_PX:g}] px")
    if not (abs(cx) <= MAX_IMAGE_SIDE and abs(cy) <= MAX_IMAGE_SIDE):
        raise InputError(path, f"principal point c=[{cx:g}, {cy:g}] px is beyond any image ({MAX_IMAGE_SIDE} px)")


def check_intrinsics(fx: float, fy: float, cx: float, cy: float, width: int, height: int, path=None,
                     size_source=None) -> None:
    """Intrinsics (pixels) plausible for a ``width`` x ``height`` image.

    Focal lengths within F_MIN_RATIO..F_MAX_RATIO of the longer side, principal point
    inside the image.  ``path`` is the calibration file, ``size_source`` the image the size
    came from (both named in the message).
    """
    check_focal_absolute(fx, fy, cx, cy, path)
    w, h = check_image_size(width, height, size_source or path)
    side = max(w, h)
    of = f" of the {w} x {h} image" + (f" {size_source}" if size_source else "")
    for name, f in (("fx", fx), ("fy", fy)):
        if not F_MIN_RATIO * side <= f <= F_MAX_RATIO * side:
            raise InputError(
                path, f"{name} = {f:g} px is not within {F_MIN_RATIO:g}x..{F_MAX_RATIO:g}x the longer side ({side} px){of}"
            )
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise InputError(path, f"principal point c=[{cx:g}, {cy:g}] px lies outside{of}")


def check_depth_size(depth_shape: tuple[int, ...], cx: float, cy: float, path=None, calibration_path=None) -> None:
    """A depth image's (H, W) must fit the IR calibration's principal point (cx, cy) px.

    IR.json stores no image size, so the size it implies is the one its principal point
    sits in the middle of: calibrated principal points are within a few percent of the
    centre (Kinect v2: (256, 212) on 512 x 424).  A depth image of another size (the colour
    image saved as depth, half resolution, transposed) puts (cx, cy) more than
    DEPTH_CENTRE_TOL of the size from the centre.
    """
    h, w = int(depth_shape[0]), int(depth_shape[1])
    check_image_size(w, h, path, "depth image")
    rx, ry = cx / w, cy / h
    if abs(rx - 0.5) > DEPTH_CENTRE_TOL or abs(ry - 0.5) > DEPTH_CENTRE_TOL:
        src = f" from {calibration_path}" if calibration_path else ""
        raise InputError(
            path,
            f"depth image is {w} x {h} px but the IR principal point ({cx:g}, {cy:g}){src} is not near its centre "
            f"(at {rx:.0%}, {ry:.0%} of the size; a {2 * cx:.0f} x {2 * cy:.0f} image is expected)",
        )


def check_keypoint_values(parts: dict[str, np.ndarray], path=None) -> None:
    """Every part (n, 3) finite, confidences in [0, MAX_CONFIDENCE]."""
    for name, kp in parts.items():
        kp = np.asarray(kp, dtype=float)
        if not np.isfinite(kp).all():
            raise InputError(path, f"{name} keypoints hold NaN or infinite values")
        conf = kp[:, 2]
        if (conf < 0).any() or (conf > MAX_CONFIDENCE).any():
            raise InputError(
                path, f"{name} keypoint confidences must be in [0, 1] (up to {MAX_CONFIDENCE:g} tolerated), "
                f"got {conf.min():g}..{conf.max():g}"
            )


def body_extent(body: np.ndarray) -> float:
    """Longer side (px) of the box around the confident (conf > 0) rows of ``body`` (n, 3); 0 if < 2."""
    body = np.asarray(body, dtype=float)
    pts = body[body[:, 2] > 0, :2]
    if len(pts) < 2:
        return 0.0
    return float((pts.max(axis=0) - pts.min(axis=0)).max())


def degenerate_reason(body: np.ndarray) -> str | None:
    """Why a detection's BODY_25 (25, 3) cannot be fitted, or None if it can (see module docstring)."""
    n = int(np.count_nonzero(np.asarray(body)[:, 2] > 0))
    if n == 0:
        return "all-zero body confidence"
    extent = body_extent(body)
    if extent < MIN_EXTENT_PX:
        return f"degenerate detection: its {n} confident body keypoints span {extent:.2g} px (< {MIN_EXTENT_PX:g} px)"
    return None


def check_keypoints_in_image(parts: dict[str, np.ndarray], width: int, height: int, path=None,
                             size_source=None) -> None:
    """Confident keypoints of every part (n, 3 px) lie within the image grown by KEYPOINT_MARGIN."""
    mx, my = KEYPOINT_MARGIN * width, KEYPOINT_MARGIN * height
    for name, kp in parts.items():
        kp = np.asarray(kp, dtype=float)
        conf = kp[:, 2] > 0
        x, y = kp[conf, 0], kp[conf, 1]
        off = (x < -mx) | (x > width + mx) | (y < -my) | (y > height + my)
        if off.any():
            i = int(np.flatnonzero(conf)[np.argmax(off)])
            src = f" {size_source}" if size_source else ""
            raise InputError(
                path,
                f"{int(off.sum())} confident {name} keypoints lie outside the {width} x {height} image{src} "
                f"(+{KEYPOINT_MARGIN:.0%} margin), e.g. {name}[{i}] at ({kp[i, 0]:g}, {kp[i, 1]:g}) px; "
                "keypoints from another image size or coordinate frame?",
            )


def check_cam2world(X: np.ndarray, path=None) -> np.ndarray:
    """``X_WC`` (4, 4) is rigid and its translation is below MAX_TRANSLATION_M; returns it."""
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4):
        raise InputError(path, f"cam2world has shape {X.shape}, expected (4, 4)")
    if not np.isfinite(X).all():
        raise InputError(path, "cam2world holds NaN or infinite values")
    if np.abs(X[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError(path, f"cam2world last row is {X[3].tolist()}, expected [0, 0, 0, 1]")
    R = X[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > RIGID_TOL or np.linalg.det(R) <= 0:
        raise InputError(
            path, f"cam2world rotation block is not a rotation matrix (|R^T R - I| = {err:.2g}, det = {np.linalg.det(R):.3g})"
        )
    t = X[:3, 3]
    if np.linalg.norm(t) > MAX_TRANSLATION_M:
        raise InputError(
            path, f"cam2world translation {t.tolist()} is {np.linalg.norm(t):.3g} m from the origin "
            f"(> {MAX_TRANSLATION_M:g} m; units must be metres)"
        )
    return X


def check_camera_upright(X_WC: np.ndarray, path=None, up_W=(0.0, 0.0, 1.0)) -> None:
    """The camera's image-down axis (+y of C) must not point up in W (``up_W``, z for PROX).

    A camera on a tripod or a wall mount sees the room upright or rolled to portrait (image
    down horizontal at most); one whose image-down axis points more than
    ``CAMERA_ROLL_UP_SIN`` (30 deg) above the horizon is upside down in the scan's frame,
    which is what a cam2world with a 180 deg roll (a flipped axis convention) gives: the fit
    then explains a standing person as one lying or on their head.  A camera looking
    straight down has image-down horizontal and passes.
    """
    y_W = np.asarray(X_WC, dtype=float)[:3, 1]
    up = np.asarray(up_W, dtype=float) / np.linalg.norm(up_W)
    if float(y_W @ up) > CAMERA_ROLL_UP_SIN:
        deg = float(np.degrees(np.arcsin(np.clip(y_W @ up, -1.0, 1.0))))
        raise InputError(path, f"cam2world holds an upside-down camera: its image-down axis points {deg:.0f} deg "
                               "above the horizon of the scan (z up); a rolled or flipped camera axis convention?")


def check_camera_near_scene(p_WC: np.ndarray, lo: np.ndarray, hi: np.ndarray, path=None, bounds_source=None) -> None:
    """Camera centre p_WC (3,) within CAMERA_SCENE_MARGIN_M of the scene box [lo, hi] (W, metres)."""
    p = np.asarray(p_WC, dtype=float)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    dist = float(np.linalg.norm(gap))
    if dist > CAMERA_SCENE_MARGIN_M:
        src = f" ({bounds_source})" if bounds_source else ""
        raise InputError(
            path,
            f"camera at {np.round(p, 3).tolist()} m is {dist:.3g} m outside the scene box "
            f"{np.round(lo, 2).tolist()}..{np.round(hi, 2).tolist()}{src} (limit {CAMERA_SCENE_MARGIN_M:g} m); "
            "wrong cam2world for this scene?",
        )


def keypoints_inverted(body: np.ndarray, R_WC: np.ndarray | None = None, up_W=(0.0, 0.0, 1.0)) -> bool | None:
    """True if the confident head keypoints are below the confident ankles in the image.

    "Below" is along the image direction of world up (``up_W``, z for PROX) seen by a camera
    with rotation ``R_WC`` (3, 3); without it, the image's -y axis (camera upright).  None if
    head or ankles are not detected.  Informational only: see the module docstring.
    """
    body = np.asarray(body, dtype=float)
    head = body[list(_HEAD)]
    ankles = body[list(_ANKLES)]
    head, ankles = head[head[:, 2] > 0, :2], ankles[ankles[:, 2] > 0, :2]
    if not len(head) or not len(ankles):
        return None
    up_img = np.array([0.0, -1.0])
    if R_WC is not None:
        up_C = np.asarray(R_WC, dtype=float).T @ np.asarray(up_W, dtype=float)
        if np.hypot(up_C[0], up_C[1]) < 1e-6:
            return None  # camera looking straight up/down: no image "up"
        up_img = up_C[:2] / np.hypot(up_C[0], up_C[1])
    return bool((head.mean(axis=0) - ankles.mean(axis=0)) @ up_img < 0)
