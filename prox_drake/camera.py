"""Pinhole camera with a world pose, and projection with its analytic Jacobian.

Frames (Drake notation): ``W`` is the scene/world frame (PROX scans are z-up, metres);
``C`` is the colour camera in the OpenCV convention (x right, y down, z forward).
``X_WC`` is the 4x4 pose of C in W, i.e. PROX's ``cam2world``: ``p_W = X_WC @ [p_C; 1]``.
Lens distortion is ignored, as in PROX's fitting (projection uses fx, fy, cx, cy only).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Camera:
    """Intrinsics (pixels) plus the camera pose ``X_WC`` (4x4, metres).

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels.
        width, height: image size in pixels.
        X_WC: (4, 4) homogeneous transform camera -> world.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 1920
    height: int = 1080
    X_WC: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        self.X_WC = np.asarray(self.X_WC, dtype=float).reshape(4, 4)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def R_WC(self) -> np.ndarray:
        return self.X_WC[:3, :3]

    @property
    def p_WC(self) -> np.ndarray:
        """Camera centre in world coordinates, (3,)."""
        return self.X_WC[:3, 3]

    @property
    def X_CW(self) -> np.ndarray:
        """(4, 4) world -> camera."""
        X = np.eye(4)
        X[:3, :3] = self.R_WC.T
        X[:3, 3] = -self.R_WC.T @ self.p_WC
        return X

    def to_camera(self, p_W: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> camera-frame points (N, 3)."""
        p_W = np.asarray(p_W, dtype=float)
        return (p_W - self.p_WC) @ self.R_WC

    def to_world(self, p_C: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> world points (N, 3)."""
        return np.asarray(p_C, dtype=float) @ self.R_WC.T + self.p_WC

    def project(self, p_W: np.ndarray, with_jacobian: bool = False):
        """Project world points to pixels.

        Args:
            p_W: (N, 3) world points.
            with_jacobian: also return d(uv)/d(p_W).

        Returns:
            uv: (N, 2) pixel coordinates; depth: (N,) camera z (metres).
            If ``with_jacobian``: also J (N, 2, 3), the derivative of uv w.r.t. p_W.
        """
        p_C = self.to_camera(p_W)
        z = p_C[:, 2]
        # Guard the division; callers must keep bodies in front of the camera (depth bound).
        zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
        uv = np.stack([self.fx * p_C[:, 0] / zs + self.cx, self.fy * p_C[:, 1] / zs + self.cy], axis=1)
        if not with_jacobian:
            return uv, z
        J_C = np.zeros((len(z), 2, 3))
        J_C[:, 0, 0] = self.fx / zs
        J_C[:, 0, 2] = -self.fx * p_C[:, 0] / zs**2
        J_C[:, 1, 1] = self.fy / zs
        J_C[:, 1, 2] = -self.fy * p_C[:, 1] / zs**2
        # p_C = R_CW (p_W - p_WC)  =>  d p_C / d p_W = R_WC^T
        return uv, z, J_C @ self.R_WC.T

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit viewing-ray directions in world coordinates for pixels (N, 2) -> (N, 3)."""
        uv = np.asarray(uv, dtype=float)
        d_C = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))], axis=1)
        d_C /= np.linalg.norm(d_C, axis=1, keepdims=True)
        return d_C @ self.R_WC.T

    def look_at(self, eye_W: np.ndarray, target_W: np.ndarray, up_W=(0.0, 0.0, 1.0)) -> "Camera":
        """Set ``X_WC`` so the camera sits at ``eye_W`` looking at ``target_W`` (world up ``up_W``)."""
        eye_W, target_W, up_W = (np.asarray(a, dtype=float) for a in (eye_W, target_W, up_W))
        z = target_W - eye_W
        z /= np.linalg.norm(z)
        x = np.cross(z, up_W)  # OpenCV: x right, y down => x = z cross up
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        X = np.eye(4)
        X[:3, :3] = np.stack([x, y, z], axis=1)
        X[:3, 3] = eye_W
        self.X_WC = X
        return self
