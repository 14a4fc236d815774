"""Depth image -> body point cloud in the colour-camera frame C (PROX's ``create_scan``).

Frames: I = IR/depth camera, D = Kinect device frame, C = colour camera, W = world.
With ``view_mtx`` of camera X defined as p_X = view_mtx[:, :3] @ p_D + view_mtx[:, 3]
(see :mod:`prox_drake.io.calibration`):

1. every depth pixel (u, v) with depth d > 0 is undistorted with the IR ``camera_mtx``/``k``
   (``cv2.undistortPoints``) to (x, y) and lifted to p_I = d * (x, y, 1);
2. p_D = R_ID^T (p_I - p_ID) -- PROX's "subtract IR view_mtx[:,3], right-multiply by
   view_mtx[:,:3]";
3. with a colour mask, p_D is projected into Color with ``cv2.projectPoints(R, T,
   camera_mtx, k)`` of Color.json; points landing outside the mask image or on a mask
   value != 0 are dropped (BodyIndexColor: 0 = body);
   with a depth-sized Kinect BodyIndex mask, pixels whose value is > 254 are dropped;
4. p_C = R_CD p_D + p_CD (Color ``view_mtx``);
5. points with z_C <= ``min_z`` (0.01 m) are dropped.

So the returned points are **p_C, metres**, the frame the body is fitted in; move them to
the world with :func:`points_to_world` (``Camera.X_WC``).  Deviation from PROX: pixels
with no depth (d = 0) are dropped explicitly instead of relying on the z threshold.
Image flipping is the caller's business (the images are flipped when read, as PROX does,
and back-projected with the unmodified intrinsics).
"""

from __future__ import annotations

import cv2
import numpy as np

from prox_drake.camera import Camera
from prox_drake.io.calibration import CameraCalibration


def backproject_depth(depth_m: np.ndarray, ir: CameraCalibration, keep: np.ndarray | None = None) -> np.ndarray:
    """Lift depth pixels to the device frame D.

    Args:
        depth_m: (H, W) depth in metres along the IR optical axis; 0 = no data.
        ir: the IR camera calibration.
        keep: optional (H, W) bool, pixels to use (in addition to depth > 0).

    Returns:
        (N, 3) points p_D in metres, row-major pixel order.
    """
    depth_m = np.asarray(depth_m, dtype=float)
    valid = depth_m > 0
    if keep is not None:
        valid &= keep
    v, u = np.nonzero(valid)
    d = depth_m[v, u]
    if len(d) == 0:
        return np.zeros((0, 3))
    uv = np.stack([u, v], axis=1).astype(np.float64).reshape(1, -1, 2)
    xy = cv2.undistortPoints(uv, ir.K, np.asarray(ir.k, dtype=float)).reshape(-1, 2)
    p_I = np.column_stack([xy * d[:, None], d])
    return ir.camera_to_device(p_I)


def depth_points(
    depth_m: np.ndarray,
    ir: CameraCalibration,
    color: CameraCalibration,
    mask: np.ndarray | None = None,
    mask_on_color: bool = True,
    min_z: float = 0.01,
) -> np.ndarray:
    """Masked depth point cloud in the colour camera frame C (see module docstring).

    Args:
        depth_m: (H_d, W_d) metres (already flipped if the dataset is).
        ir, color: IR.json and Color.json calibrations.
        mask: None (keep every valid pixel), a colour-sized BodyIndexColor image
            (``mask_on_color=True``, 0 = body) or a depth-sized BodyIndex image
            (``mask_on_color=False``, > 254 = background).
        min_z: drop points with z_C <= min_z (metres).

    Returns:
        (N, 3) float64 points p_C in metres.
    """
    keep = None
    if mask is not None and not mask_on_color:
        if mask.shape != depth_m.shape:
            raise ValueError(f"depth-sized mask has shape {mask.shape}, depth has {depth_m.shape}")
        keep = mask <= 254
    p_D = backproject_depth(depth_m, ir, keep)
    if mask is not None and mask_on_color and len(p_D):
        uv = cv2.projectPoints(p_D.reshape(-1, 1, 3), color.rvec, color.p_XD.astype(float), color.K, np.asarray(color.k, float))[0]
        uv = np.round(uv.reshape(-1, 2)).astype(np.int64)
        h, w = mask.shape[:2]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        on_body = np.zeros(len(uv), dtype=bool)
        on_body[inside] = mask[uv[inside, 1], uv[inside, 0]] == 0
        p_D = p_D[on_body]
    p_C = color.device_to_camera(p_D)
    return p_C[p_C[:, 2] > min_z]


def points_to_world(p_C: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, 3) colour-camera points -> (N, 3) world points, p_W = X_WC p_C."""
    return camera.to_world(np.asarray(p_C, dtype=float).reshape(-1, 3))
