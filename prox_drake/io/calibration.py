"""PROX calibration files (``calibration/{Color,IR}.json``) and ``cam2world/<Scene>.json``.

Frames.  Besides W (world/scene, z-up, metres) and C (colour camera, OpenCV axes) the
Kinect calibration uses a *device reference frame* D, in which the two cameras are posed.
Each camera file X in {Color, IR} holds:

* ``f`` = [fx, fy], ``c`` = [cx, cy] (pixels), ``camera_mtx`` = the 3x3 K built from them;
* ``k``: OpenCV distortion coefficients (4, 5, 8, 12 or 14 numbers);
* ``view_mtx`` (3x4) = ``[R_XD | p_XD]``, the pose of D seen from camera X, so that
  **p_X = view_mtx[:, :3] @ p_D + view_mtx[:, 3]**; going back (PROX's "subtract
  ``view_mtx[:,3]``, right-multiply by ``view_mtx[:,:3]``") is p_D = R_XD^T (p_X - p_XD);
* ``R`` (Rodrigues 3-vector) and ``T`` (3,): the same transform in ``cv2.projectPoints``
  form, so ``R = Rodrigues(view_mtx[:, :3])`` and ``T = view_mtx[:, 3]``.

In a real PROX calibration the IR camera is (close to) D itself and Color's view_mtx is
the depth-to-colour extrinsic.  ``cam2world/<Scene>.json`` is a row-major 4x4 nested list,
PROX's cam2world = our ``X_WC`` (p_W = X_WC @ [p_C; 1]).

Both files are read with the bounded reader :func:`prox_drake.io.jsonio.load_json`; the
plausibility bounds (focal lengths, principal point, extrinsic and cam2world translations,
distortion) are in :mod:`prox_drake.io.validate`, which states why each is what it is.
Checks that need the image size or the scene run in :meth:`prox_drake.io.ProxDataset.camera`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from prox_drake.errors import InputError
from prox_drake.io import validate
from prox_drake.io.jsonio import load_json
from prox_drake.paths import atomic_write_json

# Calibration and cam2world files are < 2 KB; 1 MiB is generous.
MAX_CALIBRATION_BYTES = 1024 * 1024

_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)
# Tolerances for the consistency checks; loose enough for values printed with ~6 digits.
_INTRINSICS_TOL = 1e-6  # relative, camera_mtx vs f/c
_ROTATION_TOL = 1e-4  # |R_view - Rodrigues(R)| entries
_TRANSLATION_TOL = 1e-5  # metres, view_mtx[:, 3] vs T
_RIGID_TOL = validate.RIGID_TOL  # |R^T R - I| for view_mtx and cam2world


@dataclass
class CameraCalibration:
    """One PROX camera file (Color.json or IR.json); see the module docstring for frames.

    Attributes:
        fx, fy, cx, cy: pinhole intrinsics in pixels.
        k: (n,) OpenCV distortion coefficients.
        view_mtx: (3, 4) ``[R_XD | p_XD]``: p_X = view_mtx[:, :3] @ p_D + view_mtx[:, 3] (metres).
        path: the file it was read from (None if built in memory).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    k: np.ndarray = field(default_factory=lambda: np.zeros(5))
    view_mtx: np.ndarray = field(default_factory=lambda: np.hstack([np.eye(3), np.zeros((3, 1))]))
    path: str | None = None

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix (``camera_mtx``)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def R_XD(self) -> np.ndarray:
        """(3, 3) rotation of the device frame D seen from this camera."""
        return np.asarray(self.view_mtx)[:, :3]

    @property
    def p_XD(self) -> np.ndarray:
        """(3,) origin of D in this camera's frame, metres."""
        return np.asarray(self.view_mtx)[:, 3]

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues vector of ``R_XD`` (the file's ``R``)."""
        return cv2.Rodrigues(np.ascontiguousarray(self.R_XD, dtype=float))[0].ravel()

    def device_to_camera(self, p_D: np.ndarray) -> np.ndarray:
        """(N, 3) points in D -> (N, 3) points in this camera's frame."""
        return np.asarray(p_D, dtype=float) @ self.R_XD.T + self.p_XD

    def camera_to_device(self, p_X: np.ndarray) -> np.ndarray:
        """(N, 3) points in this camera's frame -> (N, 3) points in D (PROX's unproject step)."""
        return (np.asarray(p_X, dtype=float) - self.p_XD) @ self.R_XD


def _array(path, data: dict, key: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    if key not in data:
        raise InputError(path, f"missing key {key!r}")
    try:
        arr = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError, OverflowError):  # ragged lists, strings, dicts
        raise InputError(path, f"key {key!r} is not a numeric array") from None
    if shape is not None and arr.shape != shape:
        raise InputError(path, f"key {key!r} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(path, f"key {key!r} holds NaN or infinite values")
    return arr


def _load_json(path: str | os.PathLike, what: str):
    # what = "file" keeps the historical message "<path>: file not found".
    return load_json(Path(path), what, max_bytes=MAX_CALIBRATION_BYTES)


def read_calibration(path: str | os.PathLike, strict: bool = True) -> CameraCalibration:
    """Read a PROX ``Color.json`` / ``IR.json``.

    Checks that ``camera_mtx`` matches ``f``/``c`` and (if ``strict``) that ``R``/``T``
    match ``view_mtx``: PROX uses R/T to project into the colour image and view_mtx to
    move points into the colour frame, so a mismatch silently misplaces the depth mask.

    Raises:
        InputError naming ``path`` for a missing file, broken JSON, missing keys, wrong
        shapes, NaNs, non-matching fields, or values beyond the bounds of
        :mod:`prox_drake.io.validate` (f not in (0, 4e5] px, |c| > 2e4 px, a view_mtx
        translation > 10 m, a distortion coefficient > 1e4).
    """
    data = _load_json(path, "file")
    if not isinstance(data, dict):
        raise InputError(path, "expected a JSON object with keys c, f, k, camera_mtx, view_mtx, R, T")
    f = _array(path, data, "f", (2,))
    c = _array(path, data, "c", (2,))
    if f[0] <= 0 or f[1] <= 0:
        raise InputError(path, f"focal lengths must be positive, got f={f.tolist()}")
    validate.check_focal_absolute(float(f[0]), float(f[1]), float(c[0]), float(c[1]), path)
    K_file = _array(path, data, "camera_mtx", (3, 3))
    calib = CameraCalibration(float(f[0]), float(f[1]), float(c[0]), float(c[1]), path=str(path))
    scale = max(abs(f).max(), abs(c).max(), 1.0)
    if np.abs(K_file - calib.K).max() > _INTRINSICS_TOL * scale:
        raise InputError(path, f"non-matching calibration: camera_mtx {K_file.tolist()} disagrees with f={f.tolist()}, c={c.tolist()}")
    k = _array(path, data, "k") if "k" in data else np.zeros(5)
    k = k.ravel()
    if len(k) not in _DISTORTION_LENGTHS:
        raise InputError(path, f"key 'k' has {len(k)} coefficients, expected one of {_DISTORTION_LENGTHS}")
    if np.abs(k).max() > validate.MAX_DISTORTION:
        raise InputError(path, f"distortion coefficient of magnitude {np.abs(k).max():g} in 'k' (> {validate.MAX_DISTORTION:g})")
    calib.k = k
    view = _array(path, data, "view_mtx")
    if view.shape == (4, 4):  # tolerate a homogeneous 4x4 with a [0 0 0 1] last row
        view = view[:3]
    if view.shape != (3, 4):
        raise InputError(path, f"key 'view_mtx' has shape {view.shape}, expected (3, 4)")
    R_view = view[:, :3]
    if np.abs(R_view.T @ R_view - np.eye(3)).max() > _RIGID_TOL or np.linalg.det(R_view) <= 0:
        raise InputError(path, "view_mtx[:, :3] is not a rotation matrix")
    if np.linalg.norm(view[:, 3]) > validate.MAX_EXTRINSIC_TRANSLATION_M:
        raise InputError(
            path, f"view_mtx translation {view[:, 3].tolist()} is {np.linalg.norm(view[:, 3]):.3g} m "
            f"(> {validate.MAX_EXTRINSIC_TRANSLATION_M:g} m between cameras of one device; units must be metres)"
        )
    calib.view_mtx = view
    if strict and ("R" in data or "T" in data):
        R = _array(path, data, "R")
        T = _array(path, data, "T").ravel()
        if R.size == 3:
            R_rod = cv2.Rodrigues(R.reshape(3, 1))[0]
        elif R.shape == (3, 3):  # cv2.projectPoints also takes a rotation matrix
            R_rod = R
        else:
            raise InputError(path, f"key 'R' has shape {R.shape}, expected a Rodrigues 3-vector or 3x3")
        if T.shape != (3,):
            raise InputError(path, f"key 'T' has shape {T.shape}, expected (3,)")
        if np.abs(R_rod - R_view).max() > _ROTATION_TOL or np.abs(T - view[:, 3]).max() > _TRANSLATION_TOL:
            raise InputError(
                path,
                "non-matching calibration: R/T disagree with view_mtx "
                f"(R={R.tolist()}, T={T.tolist()}); pass strict=False to accept",
            )
    return calib


def write_calibration(
    path: str | os.PathLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    k=None,
    view_mtx=None,
    R=None,
    T=None,
) -> None:
    """Write a PROX camera file that :func:`read_calibration` accepts (atomically).

    Args:
        fx, fy, cx, cy: intrinsics in pixels.
        k: distortion coefficients (default five zeros).
        view_mtx: (3, 4) ``[R_XD | p_XD]`` (p_X = R_XD p_D + p_XD).  If omitted it is built
            from ``R`` (Rodrigues) and ``T``; if those are omitted too, identity.
        R, T: Rodrigues vector and translation; derived from ``view_mtx`` if omitted.

    Raises:
        ValueError if both ``view_mtx`` and ``R``/``T`` are given and disagree.
    """
    k = np.zeros(5) if k is None else np.asarray(k, dtype=float).ravel()
    if view_mtx is None:
        R_mat = np.eye(3) if R is None else cv2.Rodrigues(np.asarray(R, dtype=float).reshape(3, 1))[0]
        t = np.zeros(3) if T is None else np.asarray(T, dtype=float).reshape(3)
        view_mtx = np.hstack([R_mat, t[:, None]])
    view_mtx = np.asarray(view_mtx, dtype=float).reshape(3, 4)
    rvec = cv2.Rodrigues(np.ascontiguousarray(view_mtx[:, :3]))[0].ravel()
    if R is not None and np.abs(cv2.Rodrigues(np.asarray(R, float).reshape(3, 1))[0] - view_mtx[:, :3]).max() > _ROTATION_TOL:
        raise ValueError("R disagrees with view_mtx")
    if T is not None and np.abs(np.asarray(T, float).reshape(3) - view_mtx[:, 3]).max() > _TRANSLATION_TOL:
        raise ValueError("T disagrees with view_mtx")
    rvec = rvec if R is None else np.asarray(R, dtype=float).reshape(3)
    K = CameraCalibration(fx, fy, cx, cy).K
    atomic_write_json(
        path,
        {
            "c": [float(cx), float(cy)],
            "f": [float(fx), float(fy)],
            "k": k.tolist(),
            "camera_mtx": K.tolist(),
            "view_mtx": view_mtx.tolist(),
            "R": rvec.tolist(),
            "T": view_mtx[:, 3].tolist(),
        },
    )


def read_cam2world(path: str | os.PathLike) -> np.ndarray:
    """Read ``cam2world/<Scene>.json`` and return ``X_WC`` (4, 4), metres.

    Raises:
        InputError naming ``path`` if missing, not JSON, not 4x4, not finite, not rigid, or
        translated more than 1 km (:func:`prox_drake.io.validate.check_cam2world`).  Whether
        the camera is near its scene is checked by :meth:`prox_drake.io.ProxDataset.camera`.
    """
    data = _load_json(path, "file")
    try:
        X = np.asarray(data, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(path, "expected a 4x4 nested list of numbers") from None
    return validate.check_cam2world(X, path)


def write_cam2world(path: str | os.PathLike, X_WC: np.ndarray) -> None:
    """Write ``X_WC`` (4, 4) as PROX's row-major cam2world JSON (atomically)."""
    X = np.asarray(X_WC, dtype=float)
    if X.shape != (4, 4):
        raise ValueError(f"X_WC must be 4x4, got {X.shape}")
    atomic_write_json(path, X.tolist())
