"""2D overlays: the fitted body and keypoints drawn over the camera image (OpenCV).

Pixel coordinates are those of the colour image as ``ProxDataset.read_color`` returns it
(already un-mirrored, the frame the OpenPose keypoints and ``Camera.project`` use): x right,
y down, origin at the top-left pixel's centre.  The body is drawn as projected triangles,
filled and semi-transparent, in painter's order (far faces first) with a simple Lambert
shade so the shape reads; the keypoints as detected (yellow) vs reprojected fit (magenta)
markers joined by a line (the reprojection residual the fit minimised).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from prox_drake.viz.review import COLORS, Review

MIN_CONF = 0.1  # detections below this confidence are not drawn (as the fit ignores them)


def _bgr(rgb) -> tuple[int, int, int]:
    return int(round(rgb[2] * 255)), int(round(rgb[1] * 255)), int(round(rgb[0] * 255))


BODY_BGR = _bgr(COLORS["fit"])
DETECTED_BGR = _bgr(COLORS["ray_detected"])
FITTED_BGR = _bgr(COLORS["ray_fitted"])
LINE_BGR = (255, 255, 255)


@dataclass
class Overlay:
    """A drawn overlay.

    Attributes:
        image: (H, W, 3) uint8 BGR.
        detected_uv: (25, 2) detected keypoints in image pixels (NaN where confidence < min_conf).
        fitted_uv: (25, 2) fitted 3D keypoints reprojected with the camera, pixels (scaled like image).
        marker_px: (25, 2) int pixel at the centre of each fitted marker (row = y, col = x order is
            (x, y)); -1 where not drawn (behind the camera or off the image).
    """

    image: np.ndarray
    detected_uv: np.ndarray
    fitted_uv: np.ndarray
    marker_px: np.ndarray


def project_keypoints(camera, keypoints3d: np.ndarray) -> np.ndarray:
    """(25, 3) world keypoints (m) -> (25, 2) pixels (NaN behind the camera)."""
    uv, z = camera.project(np.asarray(keypoints3d, dtype=float))
    uv = uv.copy()
    uv[z <= 1e-6] = np.nan
    return uv


def draw_mesh(image: np.ndarray, camera, vertices: np.ndarray, faces: np.ndarray,
              color_bgr=BODY_BGR, alpha: float = 0.45, scale: float = 1.0) -> np.ndarray:
    """Blend the projected triangles of a mesh (vertices (V, 3) W, m; faces (F, 3)) into ``image``.

    Faces are filled far-to-near (painter's order by mean camera depth) on a separate layer, shaded
    by |cos| of the angle between the face normal and the viewing ray, then alpha-blended where
    covered.  Faces with a vertex behind the camera are skipped.  ``scale`` maps full-resolution
    pixels to the image's (for downscaled output).  Returns a new image.
    """
    p_C = camera.to_camera(np.asarray(vertices, dtype=float))
    z = p_C[:, 2]
    uv, _ = camera.project(vertices)
    uv = uv * scale
    f = np.asarray(faces)
    ok = np.all(z[f] > 1e-3, axis=1)
    f = f[ok]
    tri_C = p_C[f]
    n = np.cross(tri_C[:, 1] - tri_C[:, 0], tri_C[:, 2] - tri_C[:, 0])
    centre = tri_C.mean(axis=1)
    shade = np.abs(np.sum(n * centre, axis=1)) / (np.linalg.norm(n, axis=1) * np.linalg.norm(centre, axis=1) + 1e-12)
    order = np.argsort(-centre[:, 2])  # far first
    layer = image.copy()
    mask = np.zeros(image.shape[:2], dtype=np.uint8)
    # Fixed-point coordinates (4 fractional bits) keep sub-pixel accuracy for small triangles.
    pts = np.round(uv[f] * 16).astype(np.int32)
    base = np.asarray(color_bgr, dtype=float)
    for k in order:
        c = base * (0.35 + 0.65 * shade[k])
        cv2.fillConvexPoly(layer, pts[k], (float(c[0]), float(c[1]), float(c[2])), lineType=cv2.LINE_AA, shift=4)
        cv2.fillConvexPoly(mask, pts[k], 255, shift=4)
    out = image.copy()
    m = mask > 0
    out[m] = (alpha * layer[m] + (1 - alpha) * image[m]).astype(np.uint8)
    return out


def draw_overlay(image: np.ndarray, camera, vertices: np.ndarray | None = None, faces: np.ndarray | None = None,
                 keypoints2d: np.ndarray | None = None, keypoints3d: np.ndarray | None = None,
                 scale: float = 1.0, alpha: float = 0.45, min_conf: float = MIN_CONF,
                 radius: int = 4) -> Overlay:
    """Draw the body and keypoints over ``image``.

    Args:
        image: (H, W, 3) uint8 BGR, already at ``scale`` times the camera's resolution.
        camera: :class:`prox_drake.camera.Camera` (intrinsics in full-resolution pixels).
        vertices, faces: the body (W, metres), or None for keypoints only.
        keypoints2d: (25, 3) detected (x px, y px, confidence) at full resolution, or None.
        keypoints3d: (25, 3) fitted keypoints, W, metres, or None.
        scale: output pixels per camera pixel.

    Returns:
        An :class:`Overlay` with the image and the pixel positions drawn.  The fitted markers are
        drawn last, so the pixel at ``marker_px`` has exactly the fitted colour.
    """
    out = image.copy()
    if vertices is not None and faces is not None:
        out = draw_mesh(out, camera, vertices, faces, alpha=alpha, scale=scale)
    det = np.full((25, 2), np.nan)
    fit = np.full((25, 2), np.nan)
    if keypoints2d is not None:
        kp = np.asarray(keypoints2d, dtype=float)
        good = kp[:, 2] >= min_conf
        det[good] = kp[good, :2] * scale
    if keypoints3d is not None:
        fit = project_keypoints(camera, keypoints3d) * scale
    h, w = out.shape[:2]

    def px(p):
        return int(round(p[0])), int(round(p[1]))

    def inside(p):
        return np.all(np.isfinite(p)) and -radius <= p[0] < w + radius and -radius <= p[1] < h + radius

    for j in range(25):  # residual lines first, then markers on top
        if inside(det[j]) and inside(fit[j]):
            cv2.line(out, px(det[j]), px(fit[j]), LINE_BGR, 1, cv2.LINE_AA)
    for j in range(25):
        if inside(det[j]):
            cv2.circle(out, px(det[j]), radius, DETECTED_BGR, 1, cv2.LINE_AA)
    marker = np.full((25, 2), -1, dtype=int)
    for j in range(25):
        if inside(fit[j]):
            # Filled, without anti-aliasing: the centre pixel is exactly FITTED_BGR (testable).
            cv2.circle(out, px(fit[j]), max(radius - 2, 1), FITTED_BGR, -1, cv2.LINE_8)
            if 0 <= px(fit[j])[0] < w and 0 <= px(fit[j])[1] < h:
                marker[j] = px(fit[j])
    return Overlay(image=out, detected_uv=det, fitted_uv=fit, marker_px=marker)


def _legend(image: np.ndarray, text: str) -> None:
    # A dark box behind the text (an outline drawn thicker would advance glyphs differently).
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    cv2.rectangle(image, (4, 4), (14 + tw, 14 + th + base), (0, 0, 0), -1)
    cv2.putText(image, text, (9, 9 + th), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)


def write_overlays(review: Review, out_dir: str | os.PathLike, scale: float = 0.5, video: bool = True,
                   fps: float = 10.0) -> dict:
    """Overlays of every review frame as ``<out_dir>/<frame>.png`` and a video ``overlay.mp4``.

    Images are written at ``scale`` times the camera resolution.  The video is H.264 (yuv420p) in
    .mp4, which browsers play (see :func:`write_video`).  Returns ``{"png": [paths], "video": path|None}``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cam = review.camera
    pngs: list[Path] = []
    frames: list[np.ndarray] = []
    for fr in review.frames:
        try:
            img = review.dataset.read_color(review.recording, fr.name)
        except Exception:  # no colour image (e.g. a dataset without recordings): a grey canvas
            img = np.full((cam.height, cam.width, 3), 96, dtype=np.uint8)
        img = cv2.resize(img, (int(round(cam.width * scale)), int(round(cam.height * scale))),
                         interpolation=cv2.INTER_AREA)
        ov = draw_overlay(img, cam, fr.vertices, review.faces, fr.keypoints2d, fr.keypoints3d, scale=scale)
        _legend(ov.image, f"{review.recording} {fr.name}  yellow: detected  magenta: fit")
        path = out_dir / f"{fr.name}.png"
        cv2.imwrite(str(path), ov.image)
        pngs.append(path)
        frames.append(ov.image)
    video_path = write_video(out_dir / "overlay.mp4", frames, fps) if video and frames else None
    return {"png": pngs, "video": video_path}


def write_video(path: str | os.PathLike, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    """Write (H, W, 3) uint8 BGR frames as an H.264 / yuv420p .mp4 with imageio-ffmpeg's ffmpeg.

    Browsers play H.264 in .mp4 (OpenCV's mp4v they do not).  yuv420p needs even dimensions, so
    frames are padded by one black row/column where odd (padding, not scaling, keeps pixels).
    """
    import imageio_ffmpeg

    path = Path(path)
    h, w = frames[0].shape[:2]
    h2, w2 = h + h % 2, w + w % 2
    tmp = path.with_name(path.name + ".tmp.mp4")
    gen = imageio_ffmpeg.write_frames(str(tmp), (w2, h2), pix_fmt_in="rgb24", pix_fmt_out="yuv420p", fps=fps,
                                      codec="libx264", macro_block_size=1, ffmpeg_log_level="error",
                                      output_params=["-movflags", "+faststart"])
    gen.send(None)
    try:
        for f in frames:
            rgb = np.zeros((h2, w2, 3), dtype=np.uint8)
            rgb[:h, :w] = np.asarray(f)[:h, :w, ::-1]
            gen.send(np.ascontiguousarray(rgb))
    finally:
        gen.close()
    os.replace(tmp, path)
    return path


def video_codec(path: str | os.PathLike) -> str | None:
    """The first video stream's codec name as ffmpeg reports it (``'h264'``, ``'mpeg4'``...), or None."""
    import re
    import subprocess

    import imageio_ffmpeg

    r = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True,
                       text=True, timeout=60)
    m = re.search(r"Stream #\S+.*?Video: (\w+)", r.stderr)
    return m.group(1) if m else None
