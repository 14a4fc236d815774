"""A detector-like 2D keypoint model: GT BODY_25 projected, then corrupted as OpenPose would be.

Pixels are in the pinhole image frame of the colour camera (``Camera.project``), which is
PROX's keypoint frame (the stored images are mirrored, the keypoints are not).

Per recording (fixed): a systematic offset per keypoint (N(0, ``offset_px``) per axis) and a
base confidence per keypoint.  Per frame: Gaussian pixel noise N(0, ``sigma_px``); visible
keypoints get confidence in [0.3, 0.95]; keypoints hidden by the scene (ray from the camera to
the keypoint blocked by the scene mesh) are dropped (x = y = c = 0) with probability
``p_drop_occluded`` and otherwise kept with 3x the noise and confidence in [0.05, 0.25];
keypoints outside the image are dropped; with probability ``p_swap`` a frame swaps one
left/right limb (a classic OpenPose failure).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from prox_drake.camera import Camera

# BODY_25 left/right limb groups (OpenPose indices).
SWAPS = {
    "arm": ([5, 6, 7], [2, 3, 4]),
    "leg": ([12, 13, 14, 19, 20, 21], [9, 10, 11, 22, 23, 24]),
}
OCCLUSION_MARGIN = 0.03  # metres: a hit closer than this to the keypoint does not occlude


@dataclass
class NoiseConfig:
    """Keypoint noise parameters (pixels / probabilities); saved in meta.json."""

    sigma_px: float = 3.0
    offset_px: float = 2.0
    p_drop_occluded: float = 0.6
    p_swap: float = 0.03

    def as_dict(self) -> dict:
        return asdict(self)


class KeypointModel:
    """Detector model for one recording (fixed offsets and base confidences)."""

    def __init__(self, rng: np.random.Generator, config: NoiseConfig | None = None):
        self.config = config or NoiseConfig()
        self.offsets = rng.normal(0.0, self.config.offset_px, (25, 2))
        self.base_conf = rng.uniform(0.6, 0.95, 25)

    def occluded(self, camera: Camera, keypoints_W: np.ndarray, rays) -> np.ndarray:
        """(25,) bool: the segment camera -> keypoint crosses the scene mesh (``rays``: embree)."""
        origin = camera.p_WC
        d = keypoints_W - origin
        dist = np.linalg.norm(d, axis=1)
        dirs = d / dist[:, None]
        loc, idx, _ = rays.intersects_location(np.tile(origin, (len(d), 1)), dirs, multiple_hits=False)
        t = np.full(len(d), np.inf)
        t[idx] = np.einsum("ij,ij->i", loc - origin, dirs[idx])
        return t < dist - OCCLUSION_MARGIN

    def detect(self, camera: Camera, keypoints_W: np.ndarray, rays, rng: np.random.Generator):
        """Noisy detections for one frame.

        Returns:
            kp (25, 3) [x px, y px, confidence]; clean (25, 2) exact projections;
            occluded (25,) bool; swapped: name of the swapped limb or "".
        """
        c = self.config
        clean, depth = camera.project(keypoints_W)
        occ = self.occluded(camera, keypoints_W, rays)
        noise = rng.normal(0.0, c.sigma_px, (25, 2))
        uv = clean + self.offsets + np.where(occ[:, None], 3.0, 1.0) * noise
        conf = np.clip(self.base_conf - np.abs(rng.normal(0.0, 0.08, 25)), 0.3, 0.95)
        low = rng.uniform(0.05, 0.25, 25)
        drop_u = rng.random(25)
        conf = np.where(occ, low, conf)
        dropped = (occ & (drop_u < c.p_drop_occluded)) | (depth <= 0)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
        dropped |= ~inside
        kp = np.column_stack([uv, conf])
        kp[dropped] = 0.0
        swapped = ""
        if rng.random() < c.p_swap:
            swapped = "arm" if rng.random() < 0.5 else "leg"
            a, b = SWAPS[swapped]
            kp[a + b] = kp[b + a]
        return kp, clean, occ, swapped
