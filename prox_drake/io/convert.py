"""Conversions between our result npz, PROX's SMPL-X ``000.pkl`` and ``.ply`` meshes
(``programs/convert_results.py`` is the command line).

* npz -> pkl (SMPL-X results): ``io.prox_params.smplx_prox_params``.  No model file is
  needed: the pelvis joint J_0 of the fitted shape is the npz's ``joints[0] - translation``
  (SMPL-X's root joint sits at ``t + J_0``); with a model file the result is checked against
  it.  Hands: the npz's ``param_{left,right}_hand_pca`` when present, else zeros (the mean
  hand; ``num_pca_comps`` coefficients, PROX's 12).
* pkl -> npz: needs the SMPL-X model file (the vertices are rebuilt); works on PROX's own
  fits too (``fittings/``, ``PROXD/``), so they can be evaluated and viewed like ours.
* npz -> ply: the npz vertices (W) and faces (or the model's faces).

Frames: the pkl is in the colour camera frame C (as PROX) when ``X_WC`` (PROX's
``cam2world``) is known, else in the npz's world frame W.  ``result_camera`` finds it from
the results folder's ``config.json`` (the fitted dataset) when not given.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prox_drake.body.model import BodyParams
from prox_drake.errors import InputError
from prox_drake.io.prox_params import params_from_prox_params, smplx_prox_params
from prox_drake.io.results import FrameResult, read_frame_result, read_prox_pkl, write_frame_result, write_mesh_ply


@dataclass
class _ResultGeometry:
    """What ``smplx_prox_params`` needs of a model, taken from a result instead of a file."""

    J0: np.ndarray
    num_pca_comps: int
    n_expression: int
    hands_components: dict | None = None

    def root_offset(self, params) -> np.ndarray:
        return self.J0


def result_params(result: FrameResult, path=None) -> BodyParams:
    """BodyParams from a result's ``param_*`` arrays (shape, pose, global_rotation,
    translation; the rest go to ``extra``)."""
    p = dict(result.params)
    missing = [k for k in ("shape", "pose", "global_rotation", "translation") if k not in p]
    if missing:
        raise InputError(path, f"result lacks param_{', param_'.join(missing)}")
    return BodyParams(shape=np.asarray(p.pop("shape"), float), pose=np.asarray(p.pop("pose"), float),
                      global_rotation=np.asarray(p.pop("global_rotation"), float),
                      translation=np.asarray(p.pop("translation"), float),
                      extra={k: np.asarray(v, float) for k, v in p.items()})


def result_to_prox_params(result: FrameResult, X_WC: np.ndarray | None = None, model=None, path=None,
                          num_pca_comps: int = 12) -> dict[str, np.ndarray]:
    """PROX's pkl dict for an SMPL-X result (module docstring).

    Raises:
        InputError naming ``path``: not an SMPL-X result, missing parameters, or (with
        ``model``) a model file whose pelvis joint disagrees with the result's (> 0.1 mm).
    """
    if result.model != "smplx":
        raise InputError(path, f"PROX pkl files hold SMPL-X parameters; this result is {result.model or 'unknown'!r}")
    params = result_params(result, path)
    if np.shape(params.pose) != (55, 3):
        raise InputError(path, f"param_pose has shape {np.shape(params.pose)}, SMPL-X's is (55, 3)")
    J0 = np.asarray(result.joints[0], float) - params.translation
    if model is not None:
        err = np.abs(model.root_offset(params) - J0).max()
        if err > 1e-4:
            raise InputError(path, f"the SMPL-X model file does not match this result (pelvis joint off by "
                             f"{err * 1000:.1f} mm); pass the file the fit used")
        geom = model
    else:
        pca = params.extra.get("left_hand_pca")
        geom = _ResultGeometry(J0=J0, num_pca_comps=num_pca_comps if pca is None else int(np.size(pca)),
                               n_expression=int(np.size(params.extra.get("expression", np.zeros(10)))))
        if np.any(params.pose[25:]) and pca is not None:
            raise InputError(path, "posed fingers plus hand PCA need the SMPL-X model file (--model-path)")
    return smplx_prox_params(geom, params, X_WC)


def prox_pkl_to_result(pkl_path, model, X_WC: np.ndarray | None = None) -> FrameResult:
    """A FrameResult (world frame W when ``X_WC`` is given) rebuilt from a PROX pkl."""
    prox = read_prox_pkl(pkl_path)
    try:
        params = params_from_prox_params(model, prox, X_WC, pkl_path)
        out = model.forward(params)
    except InputError:
        raise
    except ValueError as exc:
        raise InputError(pkl_path, f"cannot rebuild the body ({exc})") from None
    return FrameResult(vertices=out.vertices.astype(np.float32), joints=out.joints.astype(np.float32),
                       keypoints=out.keypoints.astype(np.float32), params=params.as_dict(), model=model.name,
                       status="converted from PROX pkl", faces=model.faces,
                       metadata={"source": str(pkl_path), "frame": "W" if X_WC is not None else "pkl"})


def result_camera(result_file, cam2world=None, dataset=None) -> np.ndarray | None:
    """``X_WC`` for a result file ``<out>/<rec>/results/<frame>/000.*``: from ``cam2world``
    (a PROX ``cam2world/<Scene>.json``) if given, else ``<dataset>/cam2world/<Scene>.json``
    with ``dataset`` given or taken from ``<out>/<rec>/config.json`` (the fitted dataset);
    None if none of them is available."""
    from prox_drake.io.calibration import read_cam2world
    from prox_drake.io.dataset import scene_of

    if cam2world is not None:
        return read_cam2world(cam2world)
    path = Path(result_file).resolve()
    if len(path.parents) < 4 or path.parents[1].name != "results":
        return None
    rec_dir = path.parents[2]
    if dataset is None:
        config = rec_dir / "config.json"
        if not config.is_file():
            return None
        try:
            dataset = json.loads(config.read_text()).get("dataset")
        except (ValueError, AttributeError):
            return None
        if not dataset:
            return None
    c2w = Path(dataset) / "cam2world" / f"{scene_of(rec_dir.name)}.json"
    return read_cam2world(c2w) if c2w.is_file() else None


def mesh_path_for(result_file) -> Path:
    """``<rec>/results/<frame>/000.npz`` -> ``<rec>/meshes/<frame>/000.ply`` (PROX's layout);
    any other path -> the same name with ``.ply``."""
    path = Path(result_file)
    if len(path.parents) >= 3 and path.parents[1].name == "results":
        return path.parents[2] / "meshes" / path.parent.name / path.with_suffix(".ply").name
    return path.with_suffix(".ply")


def write_result_ply(npz_path, ply_path=None, model=None) -> Path:
    """Re-write a result's mesh (W, metres) from its vertices and faces (or the model's)."""
    result = read_frame_result(npz_path, with_pkl=False)
    faces = result.faces if result.faces is not None else getattr(model, "faces", None)
    if faces is None:
        raise InputError(npz_path, "result has no faces; pass the body model (--body / --model-path)")
    if len(faces) and int(np.max(faces)) >= len(result.vertices):
        raise InputError(npz_path, f"faces index vertex {int(np.max(faces))} of {len(result.vertices)}")
    ply_path = mesh_path_for(npz_path) if ply_path is None else Path(ply_path)
    write_mesh_ply(ply_path, result.vertices, faces)
    return ply_path


def write_result_pkl(npz_path, pkl_path=None, X_WC=None, model=None) -> Path:
    """Write PROX's pkl next to an SMPL-X result npz (``000.npz`` -> ``000.pkl``)."""
    from prox_drake.io.results import write_prox_pkl

    result = read_frame_result(npz_path, with_pkl=False)
    pkl_path = Path(npz_path).with_suffix(".pkl") if pkl_path is None else Path(pkl_path)
    write_prox_pkl(pkl_path, result_to_prox_params(result, X_WC, model, npz_path))
    return pkl_path


def write_pkl_result(pkl_path, model, out: str | os.PathLike | None = None, X_WC=None,
                     overwrite: bool = False) -> Path | None:
    """Write our npz (+ ply) for a PROX pkl ``<out>/<rec>/results/<frame>/000.pkl``: into the
    same results folder, or into ``out`` (``<out>/<rec>/results/<frame>/000.npz``).  Returns
    the npz path, or None when it exists and ``overwrite`` is False (nothing written)."""
    pkl_path = Path(pkl_path)
    result = prox_pkl_to_result(pkl_path, model, X_WC)
    if len(pkl_path.parents) >= 3 and pkl_path.parents[1].name == "results":
        rec, frame = pkl_path.parents[2].name, pkl_path.parent.name
        root = pkl_path.parents[3] if out is None else Path(out)
    else:
        rec, frame = "converted", pkl_path.stem
        root = pkl_path.parent if out is None else Path(out)
    person = int(pkl_path.stem) if pkl_path.stem.isdigit() else 0
    from prox_drake.io.results import result_path

    if not write_frame_result(root, rec, frame, result, overwrite=overwrite, person=person):
        return None
    return result_path(root, rec, frame, person)


def find_results(path, suffix: str) -> list[Path]:
    """Result files (``*/results/*/<person>.<suffix>``) under ``path``, or ``path`` itself."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise InputError(path, "no such file or folder")
    found = sorted(p for p in path.rglob(f"*.{suffix}") if p.parent.parent.name == "results")
    if not found:
        raise InputError(path, f"no results/<frame>/*.{suffix} files found")
    return found


__all__ = ["find_results", "mesh_path_for", "prox_pkl_to_result", "result_camera", "result_params",
           "result_to_prox_params", "write_pkl_result", "write_result_pkl", "write_result_ply"]
