"""Reading (and, for synthetic data, writing) PROX images.

PROX's recordings are horizontally mirrored relative to the scene/cam2world and the
keypoints.  With ``flip=True`` (the default, as PROX's ``flip: True``) every image read
here is ``cv2.flip(img, 1)`` right after reading, so callers always see images in the
frame the keypoints and camera live in.  The writers apply the same flip (it is its own
inverse), so an image rendered in that frame and written with ``flip=True`` reads back
unchanged.

Units: Depth png is uint16 millimetres x 8 (PROX), returned as float metres, 0 = no data.
Masks: ``BodyIndexColor`` (colour-sized, 0 = body, 255 = background) or the Kinect
``BodyIndex`` (depth-sized, values <= 254 = body, 255 = background).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from prox_drake.errors import InputError
from prox_drake.io.jsonio import check_file_size
from prox_drake.io.validate import MAX_IMAGE_SIDE
from prox_drake.paths import atomic_open

DEPTH_PNG_PER_METRE = 8.0 * 1000.0  # png value = depth[m] * 1000 [mm] * 8
# A 1920x1080 PROX jpg is < 1 MB and a 512x424 depth png < 0.5 MB; an uncompressed
# 20000 x 20000 x 3 image would be 1.2 GB, so 256 MiB only stops absurd files.
MAX_IMAGE_BYTES = 256 * 1024 * 1024


def _imread(path: str | os.PathLike, flags: int, what: str) -> np.ndarray:
    path = Path(path)
    check_file_size(path, MAX_IMAGE_BYTES, f"{what} image")
    try:
        img = cv2.imread(str(path), flags)
    except Exception as exc:  # cv2.error (e.g. over OpenCV's pixel limit), MemoryError
        raise InputError(path, f"cannot decode {what} image ({type(exc).__name__}: {exc})") from None
    if img is None or img.size == 0:
        raise InputError(path, f"cannot decode {what} image")
    if max(img.shape[:2]) > MAX_IMAGE_SIDE:
        raise InputError(path, f"{what} image is {img.shape[1]} x {img.shape[0]} px (limit {MAX_IMAGE_SIDE} px a side)")
    return img


def _maybe_flip(img: np.ndarray, flip: bool) -> np.ndarray:
    return cv2.flip(img, 1) if flip else img


def read_color(path: str | os.PathLike, flip: bool = True) -> np.ndarray:
    """Colour image as (H, W, 3) uint8 **BGR** (OpenCV order)."""
    return _maybe_flip(_imread(path, cv2.IMREAD_COLOR, "colour"), flip)


def read_depth(path: str | os.PathLike, flip: bool = True) -> np.ndarray:
    """Depth image as (H, W) float64 metres (png / 8 * 1e-3); 0 means no measurement."""
    raw = _imread(path, cv2.IMREAD_UNCHANGED, "depth")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(path, f"depth png must be single-channel uint16, got {raw.dtype} with shape {raw.shape}")
    return _maybe_flip(raw, flip).astype(float) / DEPTH_PNG_PER_METRE


def read_mask(path: str | os.PathLike, flip: bool = True) -> np.ndarray:
    """Body mask png as (H, W) uint8, values as stored (0 = body in BodyIndexColor)."""
    return _maybe_flip(_imread(path, cv2.IMREAD_GRAYSCALE, "mask"), flip)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image file."""
    img = _imread(path, cv2.IMREAD_UNCHANGED, "image")
    return int(img.shape[1]), int(img.shape[0])


def _imwrite(path: str | os.PathLike, img: np.ndarray, ext: str) -> None:
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise ValueError(f"cannot encode image for {path}")
    with atomic_open(path, "wb") as handle:
        handle.write(buf.tobytes())


def write_depth_png(path: str | os.PathLike, depth_m: np.ndarray, flip: bool = True) -> None:
    """Write (H, W) metres as PROX's uint16 png (mm x 8; ~0.125 mm steps, max ~8.19 m)."""
    depth_m = np.asarray(depth_m, dtype=float)
    raw = np.clip(np.round(np.nan_to_num(depth_m) * DEPTH_PNG_PER_METRE), 0, 65535).astype(np.uint16)
    _imwrite(path, _maybe_flip(raw, flip), ".png")


def write_mask_png(path: str | os.PathLike, body: np.ndarray, flip: bool = True) -> None:
    """Write a boolean (H, W) body mask as a BodyIndexColor png (0 = body, 255 = background)."""
    img = np.where(np.asarray(body, dtype=bool), 0, 255).astype(np.uint8)
    _imwrite(path, _maybe_flip(img, flip), ".png")


def write_color(path: str | os.PathLike, bgr: np.ndarray, flip: bool = True) -> None:
    """Write an (H, W, 3) uint8 BGR image (jpg or png by suffix)."""
    ext = Path(path).suffix or ".jpg"
    _imwrite(path, _maybe_flip(np.asarray(bgr, dtype=np.uint8), flip), ext)
