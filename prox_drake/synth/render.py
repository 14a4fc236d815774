"""Ray-cast rendering (embree via trimesh) of scene + body: colour image, body mask, Kinect depth.

Everything is rendered in the *pinhole* image frame (the frame ``Camera.project`` and the
keypoints use); the writers in :mod:`prox_drake.io.images` mirror the images on disk as PROX
stores them, and the reader mirrors them back.

Speed: cameras never move within a scene, so the scene's per-pixel first hits are cast once
per camera and cached; each frame casts only the rays inside the body's projected bounding box
against the body mesh and keeps the nearer hit.

Cameras (PROX / Kinect v2 layout): the device frame D is the IR camera itself (IR.json
``view_mtx`` = identity); Color.json ``view_mtx`` = ``[R_CD | p_CD]`` maps D to the colour
camera C (p_C = R_CD p_D + p_CD).  Depth pixels hold z_D (metres along the IR optical axis).
"""

from __future__ import annotations

import cv2
import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from prox_drake.camera import Camera

# PROX colour intrinsics (HuMoR's DEFAULT_FOCAL_LEN and Color.json's principal point).
COLOR_FX, COLOR_FY = 1060.531764702488, 1060.3856705041237
COLOR_CX, COLOR_CY = 951.2999547224418, 536.7703598373467
COLOR_SIZE = (1920, 1080)
# Kinect-v2-like IR/depth camera.
IR_FX, IR_FY, IR_CX, IR_CY = 365.4, 365.4, 255.9, 211.8
IR_SIZE = (512, 424)
# D (= IR) -> C: ~5 cm baseline plus a fraction of a degree of rotation, like a real calibration.
R_CD = cv2.Rodrigues(np.array([0.002, -0.003, 0.001]))[0]
P_CD = np.array([-0.05265, -1.9e-5, -8.8e-5])

BODY_RGB = np.array([205, 160, 135])


def color_camera(X_WC: np.ndarray) -> Camera:
    """The PROX colour camera at pose X_WC (4, 4)."""
    return Camera(COLOR_FX, COLOR_FY, COLOR_CX, COLOR_CY, COLOR_SIZE[0], COLOR_SIZE[1], X_WC)


def ir_pose(camera: Camera) -> np.ndarray:
    """X_WD (4, 4), the IR/depth camera pose: p_C = R_CD p_D + P_CD gives X_CD = [R_CD | P_CD]."""
    X_CD = np.eye(4)
    X_CD[:3, :3] = R_CD
    X_CD[:3, 3] = P_CD
    return camera.X_WC @ X_CD


class Renderer:
    """Renders one scene (mesh + face colours) with a body mesh.

    Args:
        mesh: scene mesh (W).  face_colors: (F, 3) uint8 RGB.  rays: an existing embree
        intersector for ``mesh`` (shared with placement) or None.
    """

    def __init__(self, mesh: trimesh.Trimesh, face_colors: np.ndarray, rays: RayMeshIntersector | None = None):
        self.mesh = mesh
        self.colors = np.asarray(face_colors, dtype=float)
        self.rays = rays if rays is not None else RayMeshIntersector(mesh)
        self.normals = np.asarray(mesh.face_normals)
        self._cache: dict = {}

    @staticmethod
    def _hits(rays, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance along unit ``dirs`` (N, 3) to the first hit (inf if none) and triangle ids (-1)."""
        loc, idx, tri = rays.intersects_location(np.tile(origin, (len(dirs), 1)), dirs, multiple_hits=False)
        t = np.full(len(dirs), np.inf)
        f = np.full(len(dirs), -1, dtype=np.int64)
        t[idx] = np.einsum("ij,ij->i", loc - origin, dirs[idx])
        f[idx] = tri
        return t, f

    def _scene_layer(self, X_WK: np.ndarray, K: np.ndarray, size: tuple[int, int]):
        """Per-pixel rays and the static scene's first hits for one camera (cached: the
        cameras never move, so only the body is cast per frame)."""
        key = (X_WK.tobytes(), K.tobytes(), tuple(size))
        if key not in self._cache:
            w, h = size
            u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
            d_K = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1], np.ones(u.size)], 1)
            zscale = 1.0 / np.linalg.norm(d_K, axis=1)  # camera z per metre along the unit ray
            dirs = (d_K * zscale[:, None]) @ X_WK[:3, :3].T
            t_s, f_s = self._hits(self.rays, X_WK[:3, 3], dirs)
            self._cache[key] = (dirs, zscale, t_s, f_s)
        return self._cache[key]

    def cast(self, X_WK: np.ndarray, K: np.ndarray, size: tuple[int, int], body: trimesh.Trimesh | None,
             body_rays: RayMeshIntersector | None = None):
        """Cast one ray per pixel centre of a pinhole camera K (3, 3) at pose X_WK.

        Body rays are cast only inside the body's projected bounding box.
        Returns per pixel (H, W): z (camera-frame depth, inf = nothing hit), is_body (bool),
        cos (|cos| between ray and surface normal), rgb (H, W, 3) float albedo.
        """
        w, h = size
        dirs, zscale, t_s, f_s = self._scene_layer(X_WK, K, size)
        origin = X_WK[:3, 3]
        t = t_s.copy()
        is_body = np.zeros(len(dirs), dtype=bool)
        normal = np.zeros_like(dirs)
        rgb = np.zeros_like(dirs)
        hit = f_s >= 0
        normal[hit] = self.normals[f_s[hit]]
        rgb[hit] = self.colors[f_s[hit]]
        if body is not None:
            p_K = (body.vertices - origin) @ X_WK[:3, :3]
            front = p_K[:, 2] > 0.05
            if front.any():
                uv = p_K[front, :2] / p_K[front, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
                lo = np.floor(uv.min(axis=0)).astype(int) - 2
                hi = np.ceil(uv.max(axis=0)).astype(int) + 2
                u0, v0 = max(lo[0], 0), max(lo[1], 0)
                u1, v1 = min(hi[0], w - 1), min(hi[1], h - 1)
                if u1 >= u0 and v1 >= v0:
                    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
                    ids = (vv * w + uu).ravel()
                    rays = body_rays if body_rays is not None else RayMeshIntersector(body)
                    t_b, f_b = self._hits(rays, origin, dirs[ids])
                    closer = t_b < t_s[ids]
                    sel = ids[closer]
                    t[sel] = t_b[closer]
                    is_body[sel] = True
                    normal[sel] = body.face_normals[f_b[closer]]
                    rgb[sel] = BODY_RGB
        cos = np.abs(np.einsum("ij,ij->i", normal, dirs))
        z = t * zscale
        return z.reshape(h, w), is_body.reshape(h, w), cos.reshape(h, w), rgb.reshape(h, w, 3)

    def color_and_mask(self, camera: Camera, body: trimesh.Trimesh, scale: float, body_rays=None) -> tuple[np.ndarray, np.ndarray]:
        """Colour image (1080, 1920, 3) uint8 BGR and body mask (1080, 1920) bool, ray cast at
        ``scale`` x full resolution and upsampled (nearest) to full size."""
        W, H = camera.width, camera.height
        w, h = max(8, int(round(W * scale))), max(8, int(round(H * scale)))
        sx, sy = w / W, h / H
        # A low-res pixel centre (i + 0.5) covers full-res (i + 0.5) / s - 0.5.
        K = np.array([[camera.fx * sx, 0, (camera.cx + 0.5) * sx - 0.5], [0, camera.fy * sy, (camera.cy + 0.5) * sy - 0.5], [0, 0, 1]])
        z, is_body, cos, rgb = self.cast(camera.X_WC, K, (w, h), body, body_rays)
        shade = 0.35 + 0.65 * cos
        img = np.where(np.isfinite(z)[..., None], rgb * shade[..., None], 30.0)
        bgr = np.clip(img[..., ::-1], 0, 255).astype(np.uint8)
        bgr = cv2.resize(bgr, (W, H), interpolation=cv2.INTER_LINEAR)
        mask = cv2.resize(is_body.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool)
        return bgr, mask

    def depth(self, camera: Camera, body: trimesh.Trimesh, rng: np.random.Generator, sigma: float = 0.001,
              body_rays=None) -> np.ndarray:
        """Kinect-like depth (424, 512) in metres (0 = no measurement) from the IR camera.

        Noise: Gaussian with std ``sigma * z^2`` (m, z in m); dropouts at grazing angles
        (|cos| < 0.15 always, < 0.3 with rising probability), at depth edges (half the pixels
        next to a > 5 cm jump), outside 0.5-4.5 m, and 0.3 % at random.
        """
        K = np.array([[IR_FX, 0, IR_CX], [0, IR_FY, IR_CY], [0, 0, 1.0]])
        z, _, cos, _ = self.cast(ir_pose(camera), K, IR_SIZE, body, body_rays)
        z = np.where(np.isfinite(z), z, 0.0)
        noisy = z + rng.normal(0.0, 1.0, z.shape) * sigma * z**2
        u = rng.random(z.shape)
        drop = (z < 0.5) | (z > 4.5) | (cos < 0.15) | ((cos < 0.3) & (u < (0.3 - cos) / 0.15)) | (rng.random(z.shape) < 0.003)
        zp = np.pad(z, 1, mode="edge")
        jump = np.zeros(z.shape, dtype=bool)
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
            jump |= np.abs(zp[dy : dy + z.shape[0], dx : dx + z.shape[1]] - z) > 0.05
        drop |= jump & (rng.random(z.shape) < 0.5)
        return np.where(drop, 0.0, noisy)
