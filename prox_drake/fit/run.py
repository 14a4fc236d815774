"""Fit whole recordings of a PROX-layout dataset, frame by frame, resumably.

Reads each frame through ``prox_drake.io.ProxDataset``, fits it with ``fit_frame``, and writes
PROX's result layout atomically (``<out>/<rec>/results/<frame>/000.npz`` + mesh).  Frames
already written are skipped (unless ``overwrite``); a bad frame (missing or broken file, no
person) is reported and skipped, never fatal, and never touches results already written.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prox_drake.body import BodyModel
from prox_drake.config_io import claim_run_config, run_config
from prox_drake.errors import InputError
from prox_drake.fit.config import FitConfig
from prox_drake.fit.frame import FrameData, FrameFit, fit_frame
from prox_drake.io import FrameResult, ProxDataset, result_done, write_frame_result


@dataclass
class RecordingSummary:
    """What ``fit_recording`` did: frames fitted, skipped as done, failed (with reasons)."""

    recording: str
    fitted: list[str] = field(default_factory=list)
    done_before: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    times: list[float] = field(default_factory=list)

    def line(self) -> str:
        med = f", median {np.median(self.times):.2f} s/frame" if self.times else ""
        return (f"{self.recording}: {len(self.fitted)} fitted, {len(self.done_before)} already done, "
                f"{len(self.failed)} failed{med}")


def select_frames(frames: list[str], spec: str | None) -> list[str]:
    """Frames by a spec: None (all), "a:b" or "a:b:step" (0-based slice), or "name1,name2"."""
    if not spec:
        return frames
    if ":" in spec:
        parts = [int(p) if p else None for p in spec.split(":")]
        return frames[slice(*parts)]
    wanted = [s.strip() for s in spec.split(",") if s.strip()]
    missing = [w for w in wanted if w not in frames]
    if missing:
        raise InputError(None, f"frames not in the recording: {', '.join(missing)}")
    return wanted


def load_scene_for(dataset: ProxDataset, scene_name: str, progress: bool = True):
    """The recording's scene mesh and SDF (PROX's sdf/ files when present, else built and cached)."""
    from prox_drake.scene import Scene

    return Scene.load(dataset.scene_mesh_path(scene_name), sdf_dir=dataset.sdf_dir, scene_name=scene_name,
                      progress=progress)


def frame_data(dataset: ProxDataset, rec: str, frame: str, camera, scene, config: FitConfig) -> FrameData:
    """Read one frame's inputs (keypoints; depth points in world for depth modes)."""
    kp = dataset.keypoints(rec, frame)
    depth = None
    if config.uses_depth:
        depth = dataset.depth_points_world(rec, frame)
    return FrameData(keypoints=kp.body, camera=camera, scene=scene if config.uses_scene else None,
                     depth_points_W=depth, name=str(kp.path), landmarks=dict(kp.landmarks))


def prox_params_of(model: BodyModel, params, camera=None) -> dict | None:
    """PROX's ``000.pkl`` dict for SMPL-X bodies (C frame if ``camera``), None for other models."""
    if model.name != "smplx":
        return None
    from prox_drake.io.prox_params import smplx_prox_params

    return smplx_prox_params(model, params, None if camera is None else camera.X_WC)


def to_result(model: BodyModel, fit: FrameFit, camera=None) -> FrameResult:
    """The FrameResult of a fit; SMPL-X bodies also get PROX's pkl parameters (in the colour
    camera frame when ``camera`` is given, as PROX writes them: ``io.prox_params``)."""
    out = model.forward(fit.params)
    summary = fit.summary()
    return FrameResult(
        vertices=out.vertices.astype(np.float32), joints=out.joints.astype(np.float32),
        keypoints=out.keypoints.astype(np.float32), params=fit.params.as_dict(), model=model.name,
        status="; ".join(f"{s['stage']}: {s['status']}" for s in summary["stages"]),
        iterations=fit.iterations, time=fit.time, faces=model.faces,
        prox_params=prox_params_of(model, fit.params, camera),
        # Per stage: solver, status, iterations, time, cost per term, largest violation, violated
        # bindings by name, and the per-iteration total cost and largest violation (4 significant
        # digits; Gauss-Newton only) (JSON, since result metadata holds scalars and strings only).
        metadata={"success": bool(fit.success), "max_violation": float(fit.max_violation),
                  "orientation": fit.orientation, "limb_trials": "; ".join(summary["limb_trials"]),
                  "solver": fit.stages[-1][1].solver if fit.stages else "",
                  "stages_json": json.dumps([dict(s, history=r.compact_history()) for s, (_, r)
                                             in zip(summary["stages"], fit.stages)], default=float)},
    )  # fmt: skip


def fit_recording(dataset: ProxDataset, rec: str, model: BodyModel, config: FitConfig, out: str | Path,
                  frames: str | None = None, overwrite: bool = False, progress: bool = True) -> RecordingSummary:
    """Fit the frames of one recording and write the results (see module docstring).

    The run record ``<out>/<rec>/config.json`` (``config_io.run_config``) is written first; a
    folder holding results of a differently configured run is refused (``InputError``) unless
    ``overwrite``.
    """
    from tqdm import tqdm

    summary = RecordingSummary(rec)
    all_frames = select_frames(dataset.frames(rec), frames)
    record = run_config(dataset, rec, model.name, config, model_path=getattr(model, "path", None), frames=frames,
                        keypoint_format=getattr(dataset, "keypoint_format", None))
    claim_run_config(out, rec, record, overwrite, selected=all_frames)  # refuses another configuration's folder
    todo = []
    for f in all_frames:
        (summary.done_before if (not overwrite and result_done(out, rec, f)) else todo).append(f)
    if not todo:
        return summary
    scene_name = dataset.scene_of(rec)
    camera = dataset.camera(scene_name)
    scene = load_scene_for(dataset, scene_name, progress) if config.uses_scene else None
    bar = tqdm(todo, desc=rec, unit="frame", disable=not progress)
    for frame in bar:
        t0 = time.perf_counter()
        try:
            data = frame_data(dataset, rec, frame, camera, scene, config)
            fit = fit_frame(model, data, config)
        except InputError as exc:  # bad input: report, skip, keep going
            summary.failed.append((frame, str(exc)))
            bar.write(f"skipped {frame}: {exc}")
            continue
        write_frame_result(out, rec, frame, to_result(model, fit, camera), overwrite=True)
        summary.fitted.append(frame)
        summary.times.append(time.perf_counter() - t0)
        bar.set_postfix(s_per_frame=f"{np.median(summary.times):.2f}", ok=f"{fit.success}")
    return summary
