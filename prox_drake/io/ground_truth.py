"""Ground-truth bodies: ``<dataset>/ground_truth/<rec>/<frame>.npz``.

Keys: ``vertices`` (V, 3), ``joints`` (J, 3) and ``keypoints`` (25, 3 BODY_25), all world
frame W in metres; optional ``contact`` (V,) bool (vertex touches the scene); ``model``
(0-d str).  Written by the synthetic-data generator, read by the evaluator.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prox_drake.errors import InputError
from prox_drake.paths import atomic_save_npz


@dataclass
class GroundTruth:
    """One ground-truth body (world frame, metres); ``contact`` is (V,) bool or None."""

    vertices: np.ndarray
    joints: np.ndarray
    keypoints: np.ndarray | None = None
    contact: np.ndarray | None = None
    model: str = ""
    path: str | None = None


def ground_truth_dir(dataset: str | os.PathLike, rec: str | None = None) -> Path:
    base = Path(dataset) / "ground_truth"
    return base if rec is None else base / rec


def ground_truth_frames(dataset: str | os.PathLike, rec: str) -> list[str]:
    """Sorted frame names with a ground-truth npz."""
    folder = ground_truth_dir(dataset, rec)
    return sorted(p.stem for p in folder.glob("*.npz")) if folder.is_dir() else []


def write_ground_truth(path: str | os.PathLike, vertices, joints, keypoints=None, contact=None, model: str = "") -> None:
    """Write a ground-truth npz (atomically)."""
    arrays = {"vertices": np.asarray(vertices, dtype=float), "joints": np.asarray(joints, dtype=float),
              "model": np.asarray(str(model))}
    if keypoints is not None:
        arrays["keypoints"] = np.asarray(keypoints, dtype=float)
    if contact is not None:
        arrays["contact"] = np.asarray(contact, dtype=bool)
    atomic_save_npz(path, **arrays)


def read_ground_truth(path: str | os.PathLike) -> GroundTruth:
    """Read and validate a ground-truth npz.

    Raises:
        InputError naming ``path`` if missing, larger than 1 GiB, unreadable (any decoder
        exception), missing keys, non-numeric or wrongly shaped arrays, or NaN.
    """
    from prox_drake.io.jsonio import check_file_size

    path = Path(path)
    check_file_size(path, 1024 * 1024 * 1024, "ground-truth file")  # a real one is ~0.3 MB
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as exc:
        raise InputError(path, f"cannot read ground-truth npz ({exc})") from None
    for key in ("vertices", "joints"):
        if key not in arrays:
            raise InputError(path, f"missing array {key!r}")
    for key in ("vertices", "joints", "keypoints"):
        if key in arrays:
            arr = arrays[key]
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise InputError(path, f"{key!r} has shape {arr.shape}, expected (n, 3)")
            if arr.dtype.kind not in "iuf":
                raise InputError(path, f"{key!r} has non-numeric dtype {arr.dtype}")
            if not np.all(np.isfinite(arr)):
                raise InputError(path, f"{key!r} holds NaN or infinite values")
    contact = arrays.get("contact")
    if contact is not None:
        if contact.dtype.kind not in "biu":
            raise InputError(path, f"'contact' has dtype {contact.dtype}, expected bool")
        contact = contact.astype(bool).ravel()
        if len(contact) != len(arrays["vertices"]):
            raise InputError(path, f"'contact' has {len(contact)} entries for {len(arrays['vertices'])} vertices")
    return GroundTruth(
        vertices=arrays["vertices"].astype(float),
        joints=arrays["joints"].astype(float),
        keypoints=arrays["keypoints"].astype(float) if "keypoints" in arrays else None,
        contact=contact,
        model=str(arrays["model"]) if "model" in arrays and arrays["model"].size == 1 else "",
        path=str(path),
    )
