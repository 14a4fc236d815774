"""PROX's quantitative ground truth (MoSh++ SMPL-X fits) -> ``ground_truth/<rec>/<frame>.npz``.

PROX's quantitative release holds, per frame, the SMPL-X fit of MoSh++ to the Vicon markers::

    <prox>/fittings/mosh/<rec>/results/<frame>/000.pkl   betas, global_orient, transl, body_pose (63),
                                                         left/right_hand_pose (PCA or 45), jaw/eye
                                                         poses, expression; each (1, n)
    <prox>/vicon2scene.json                              4x4: Vicon frame -> scene (world W)

These parameters are in the Vicon frame (PROX's ``viz_mosh``-style viewers transform the mesh
by ``vicon2scene``), whereas PROX's own result pkls are in the (flipped) colour camera frame
(``cam2world/<scene>.json`` takes them to W).  ``convert_prox_ground_truth`` runs each pkl
through our ``SmplxModel`` (the user's SMPL-X file; 12 hand PCA components and
``flat_hand_mean=False`` as in PROX and smplx's defaults), moves vertices, joints and BODY_25
keypoints to W and writes them with ``write_ground_truth`` (model ``"smplx"``; no contact
labels: the evaluator then labels GT vertices within 2 cm of the scene).  Frames with NaN
parameters (HuMoR notes some PROX fits have them) or unreadable pkls are reported and skipped.

The pkl dict -> ``BodyParams`` mapping and its checks are ``io.prox_params.pkl_body_params``,
beside the reverse mapping (our parameters -> a PROX pkl).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prox_drake.errors import InputError
from prox_drake.io.calibration import read_cam2world
from prox_drake.io.dataset import scene_of
from prox_drake.io.ground_truth import ground_truth_dir, write_ground_truth
from prox_drake.io.prox_params import pkl_body_params
from prox_drake.io.results import read_prox_pkl
from prox_drake.paths import atomic_write_json

MOSH_DIR = Path("fittings") / "mosh"
FRAMES = ("auto", "vicon", "camera", "world")


def params_from_prox_pkl(model, pkl: dict, path: str | os.PathLike | None = None):
    """Our SMPL-X ``BodyParams`` from a PROX-style pkl dict (MoSh++ fits), in the pkl's own frame.

    ``io.prox_params.pkl_body_params`` (shared with ``convert_results``): keys as
    ``SmplxModel.params_from_prox`` (missing keys are zero); InputError naming ``path`` on
    non-finite values or sizes the model does not take.
    """
    return pkl_body_params(model, pkl, path)


def read_transform(path: str | os.PathLike) -> np.ndarray:
    """A 4x4 rigid transform from a JSON nested list (``vicon2scene.json``, ``cam2world``)."""
    return read_cam2world(path)  # the same format and checks


def body_in_world(model, params, X_WF: np.ndarray) -> dict[str, np.ndarray]:
    """``vertices`` (V, 3), ``joints`` (55, 3), ``keypoints`` (25, 3 BODY_25) of ``params``
    moved from the parameters' frame F to W by ``X_WF`` (4x4), metres."""
    out = model.forward(params)
    R, t = np.asarray(X_WF[:3, :3], float), np.asarray(X_WF[:3, 3], float)
    return {key: np.asarray(getattr(out, key), float) @ R.T + t for key in ("vertices", "joints", "keypoints")}


@dataclass
class ConversionSummary:
    """What ``convert_prox_ground_truth`` wrote: frames per recording, skipped frames (reasons)."""

    written: dict[str, list[str]] = field(default_factory=dict)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    frame: str = ""

    def lines(self) -> list[str]:
        out = [f"{rec}: {len(frames)} frames" for rec, frames in self.written.items()]
        return out + [f"  skipped {name}: {why}" for name, why in self.skipped]


def _frame_transform(prox_root: Path, rec: str, frame: str) -> tuple[np.ndarray, str]:
    if frame == "auto":
        frame = "vicon" if (prox_root / "vicon2scene.json").is_file() else "camera"
    if frame == "vicon":
        return read_transform(prox_root / "vicon2scene.json"), frame
    if frame == "camera":
        return read_cam2world(prox_root / "cam2world" / f"{scene_of(rec)}.json"), frame
    if frame == "world":
        return np.eye(4), frame
    raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")


def convert_prox_ground_truth(prox_root: str | os.PathLike, model, out: str | os.PathLike | None = None,
                              recordings: list[str] | None = None, fittings: str | os.PathLike = MOSH_DIR,
                              frame: str = "auto", overwrite: bool = False) -> ConversionSummary:
    """Write ``<out>/ground_truth/<rec>/<frame>.npz`` from ``<prox_root>/<fittings>/<rec>/results/<frame>/000.pkl``.

    Args:
        prox_root: PROX's quantitative folder; out: the dataset to write into (default: prox_root).
        model: ``SmplxModel`` of the subject's SMPL-X file (PROX's quantitative subject is male).
        recordings: names under ``fittings`` (default: all).
        frame: the pkls' frame: "vicon" (``vicon2scene.json``), "camera" (``cam2world/<scene>.json``),
            "world" (none), or "auto" (vicon when ``vicon2scene.json`` exists, else camera).
        overwrite: rewrite frames already converted.

    Raises:
        InputError naming the folder when it holds no fits, or a transform file is bad.
    """
    prox_root = Path(prox_root)
    out = prox_root if out is None else Path(out)
    base = prox_root / fittings
    if not base.is_dir():
        raise InputError(base, "no ground-truth fits folder (PROX quantitative: fittings/mosh/<rec>/results/)")
    recs = recordings or sorted(p.name for p in base.iterdir() if (p / "results").is_dir())
    if not recs:
        raise InputError(base, "no <rec>/results/ folders")
    summary = ConversionSummary()
    for rec in recs:
        pkls = sorted((base / rec / "results").glob("*/000.pkl"))
        if not pkls:
            raise InputError(base / rec / "results", "no <frame>/000.pkl files")
        X_WF, summary.frame = _frame_transform(prox_root, rec, frame)
        done = summary.written.setdefault(rec, [])
        for pkl_path in pkls:
            name = pkl_path.parent.name
            target = ground_truth_dir(out, rec) / f"{name}.npz"
            if target.is_file() and not overwrite:
                done.append(name)
                continue
            try:
                params = params_from_prox_pkl(model, read_prox_pkl(pkl_path), pkl_path)
            except InputError as exc:
                summary.skipped.append((f"{rec}/{name}", str(exc)))
                continue
            body = body_in_world(model, params, X_WF)
            write_ground_truth(target, body["vertices"], body["joints"], body["keypoints"], model=model.name)
            done.append(name)
        meta = {"recording": rec, "source": str(base / rec), "frame": summary.frame, "model": model.name,
                "model_path": str(getattr(model, "path", "")), "X_WF": np.asarray(X_WF).tolist(),
                "action": "sequence", "note": "converted by prox_drake.io.prox_gt"}
        atomic_write_json(ground_truth_dir(out, rec) / "meta.json", meta)
    return summary
