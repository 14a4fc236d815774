"""Fit whole recordings as sequences (``programs/fit.py --sequence``), window by window, resumably.

Same outputs as the per-frame driver (``run.py``): one result per frame in PROX's layout
(``<out>/<rec>/results/<frame>/000.npz`` + mesh, written atomically through
``io.write_frame_result``) and the run's configuration (``config.json``, the
``SequenceConfig``; ``config_io.run_config``: a rerun into a folder of a differently configured
run is refused unless ``overwrite``).  Every selected frame gets a result, frames without a
usable detection included: they are bridged by the temporal terms and flagged ``meta_bridged``
(with the reason in ``meta_bridge_reason``).

Windows follow ``sequence.window_plan``; each frame is written by exactly one window.  Frame
times (seconds) come from the selected frames' names (``io.dataset.frame_times``: PROX
timestamps, else frame number / ``SequenceConfig.fps``), so a frame selection with a step or a
dropped frame is fitted at its real time steps.  Resume:
a window whose kept frames all have results is skipped; the next window then reads its pinned
frames and the sequence's shape back from those results, so a resumed run continues the
same trajectory (its free overlap frames start from ``init``/tracking instead of the
skipped window's unsaved values).  Only one window's frames are held in memory; the backward
tracking seed (``SequenceConfig.track_candidates``) is computed first, one frame at a time,
from the recording's last frame back to the first window still to fit, and kept as params only.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prox_drake.body import BodyModel, BodyParams
from prox_drake.config_io import claim_run_config, run_config
from prox_drake.errors import InputError
from prox_drake.fit.frame import FrameData
from prox_drake.fit.run import RecordingSummary, frame_data, load_scene_for, prox_params_of, select_frames
from prox_drake.fit.sequence import (
    SequenceConfig,
    fit_window_candidates,
    seed_window,
    track,
    tracked_seeds,
    window_plan,
)
from prox_drake.io import FrameResult, ProxDataset, read_frame_result, result_done, write_frame_result
from prox_drake.io.dataset import frame_times


@dataclass
class SequenceSummary(RecordingSummary):
    """``RecordingSummary`` plus the bridged frames (no usable detection) with reasons and
    the windows fitted / skipped as done."""

    bridged: list[tuple[str, str]] = field(default_factory=list)
    windows: list[tuple[int, int]] = field(default_factory=list)
    windows_skipped: int = 0

    def line(self) -> str:
        return (super().line() + f", {len(self.bridged)} bridged (no detection); windows: {len(self.windows)} "
                f"fitted, {self.windows_skipped} already done")


def params_from_result(model: BodyModel, result: FrameResult) -> BodyParams:
    """BodyParams back from a written result's ``param_*`` arrays."""
    p = model.rest_params()
    p.shape = np.asarray(result.params["shape"], float)
    p.pose = np.asarray(result.params["pose"], float)
    p.global_rotation = np.asarray(result.params["global_rotation"], float)
    p.translation = np.asarray(result.params["translation"], float)
    return p


def _read_params(model: BodyModel, out, rec: str, frame: str) -> BodyParams | None:
    try:
        return params_from_result(model, read_frame_result(out, rec, frame, with_pkl=False))
    except (InputError, KeyError):
        return None


def _load(dataset: ProxDataset, rec: str, frame: str, camera, scene, config: SequenceConfig):
    """(FrameData or None, reason): None when the keypoints are unreadable or nobody was seen."""
    try:
        data = frame_data(dataset, rec, frame, camera, scene, config.frame)
    except InputError as exc:
        return None, str(exc)
    if not np.any(np.asarray(data.keypoints)[:, 2] > 0):
        return None, f"{data.name}: no keypoint has positive confidence"
    return data, ""


def _to_result(model: BodyModel, params: BodyParams, report, window: tuple[int, int], bridged: str,
               seconds: float, camera=None) -> FrameResult:
    out = model.forward(params)
    stage = {"stage": f"sequence window {window[0]}:{window[1]}", "solver": report.solver, "status": report.status,
             "success": bool(report.success), "iterations": report.iterations, "time": report.time,
             "cost_terms": report.cost_terms, "max_violation": report.max_violation, "violated": report.violated,
             "rounds": getattr(report, "rounds", 1), "candidate": getattr(report, "candidate", "seed"),
             "candidate_costs": getattr(report, "candidates", {}),
             "candidates_skipped": getattr(report, "skipped", [])}  # fmt: skip
    return FrameResult(
        vertices=out.vertices.astype(np.float32), joints=out.joints.astype(np.float32),
        keypoints=out.keypoints.astype(np.float32), params=params.as_dict(), model=model.name,
        status=f"{stage['stage']}: {report.status}", iterations=report.iterations, time=seconds, faces=model.faces,
        prox_params=prox_params_of(model, params, camera),
        metadata={"success": bool(report.success), "max_violation": float(report.max_violation),
                  "orientation": "sequence", "solver": report.solver, "sequence": True,
                  "window": f"{window[0]}:{window[1]}", "bridged": bool(bridged), "bridge_reason": bridged,
                  "stages_json": json.dumps([stage], default=float)},
    )  # fmt: skip


def _track_backward(dataset: ProxDataset, rec: str, names: list[str], first: int, model: BodyModel,
                    config: SequenceConfig, camera, scene, init_results, progress: bool) -> list[BodyParams | None]:
    """``sequence.track_backward`` over frames ``first..`` of the recording, streamed one frame
    at a time (memory: one frame's data); (len(names),) BodyParams or None."""
    from tqdm import tqdm

    out: list[BodyParams | None] = [None] * len(names)
    prev = next((p for p in (_read_params(model, init_results, rec, f) for f in reversed(names[first:]))
                 if p is not None), None)
    for i in tqdm(range(len(names) - 1, first - 1, -1), desc=f"{rec} backward tracking", unit="frame",
                  disable=not progress, leave=False):
        data, _ = _load(dataset, rec, names[i], camera, scene, config)
        if data is not None:
            prev = track(model, [data], config.frame, start=prev, iterations=config.track_iterations)[0]
            out[i] = prev
    return out


def fit_recording_sequence(dataset: ProxDataset, rec: str, model: BodyModel, config: SequenceConfig,
                           out: str | Path, frames: str | None = None, overwrite: bool = False,
                           progress: bool = True, init_results: str | Path | None = None,
                           on_window=None) -> SequenceSummary:
    """Fit the selected frames of one recording as one sequence (see the module docstring).

    Args:
        frames: frame selection as ``run.select_frames`` (the selection is the sequence).
        init_results: a per-frame results folder to start from (its ``param_*``); frames
            without a result there start from interpolation.  Default: tracking.
        on_window: optional callable(start, end, keep_start, keep_end, report, seconds) called
            after each fitted window has been written (``seconds``: the window's wall time,
            loading and writing included); the benchmark records time and memory per window.
    """
    from tqdm import tqdm

    summary = SequenceSummary(rec)
    names = select_frames(dataset.frames(rec), frames)
    times = frame_times(names, config.fps)  # seconds: the names' timestamps, else number / fps
    record = run_config(dataset, rec, model.name, config.frame, model_path=getattr(model, "path", None),
                        frames=frames, sequence=config, init_results=init_results,
                        keypoint_format=getattr(dataset, "keypoint_format", None))
    claim_run_config(out, rec, record, overwrite, free=())  # the frame selection is the sequence: part of the run
    plan = window_plan(len(names), config.window, config.overlap)
    todo = []
    for s, e, ks, ke in plan:
        kept = names[ks:ke]
        if not overwrite and all(result_done(out, rec, f) for f in kept):
            summary.done_before += kept
            summary.windows_skipped += 1
        else:
            todo.append((s, e, ks, ke))
    if not todo:
        return summary
    scene_name = dataset.scene_of(rec)
    camera = dataset.camera(scene_name)
    scene = load_scene_for(dataset, scene_name, progress) if config.frame.uses_scene else None
    backward = None
    if init_results is not None and "backward" in config.track_candidates:
        backward = _track_backward(dataset, rec, names, todo[0][0], model, config, camera, scene, init_results,
                                   progress)
    memory: dict[int, BodyParams] = {}  # results of the last fitted window (also its unsaved overlap frames)
    shape = None
    bar = tqdm(total=len(names), desc=rec, unit="frame", disable=not progress, initial=len(summary.done_before))
    for k, (s, e, ks, ke) in enumerate(plan):
        if (s, e, ks, ke) not in todo:
            memory = {}
            continue
        t0 = time.perf_counter()
        loaded = [_load(dataset, rec, f, camera, scene, config) for f in names[s:e]]
        data: list[FrameData | None] = [d for d, _ in loaded]
        previous: dict[int, BodyParams] = {}
        for i in range(s, e):  # frames earlier windows output (on disk) or computed (memory)
            p = None
            if i < ks:
                p = memory.get(i) if i in memory else _read_params(model, out, rec, names[i])
            elif i in memory:
                p = memory[i]
            if p is not None:
                previous[i - s] = p
        if k > 0 and shape is None:
            shape = next((p.shape.copy() for i, p in sorted(previous.items()) if i < ks - s), None)
        n_pin = ks - s if config.pinned is None else min(config.pinned, ks - s)
        pinned = {i: previous[i] for i in range(n_pin) if i in previous}
        if all(d is None for d in data):
            for f, (_, why) in zip(names[ks:ke], loaded[ks - s:ke - s]):
                summary.failed.append((f, f"no frame of window {s}:{e} has a detection ({why})"))
            memory = {}
            continue
        init = None
        if init_results is not None:
            init = [_read_params(model, init_results, rec, f) for f in names[s:e]]
        seed = seed_window(model, data, config, init, previous, times[s:e])
        tracked = tracked_seeds(model, data, config, init, pinned, None if backward is None else backward[s:e],
                                times[s:e])
        params, report = fit_window_candidates(model, data, seed, config, pinned, shape, tracked, times[s:e])
        if shape is None:
            shape = params[0].shape.copy()
        seconds = (time.perf_counter() - t0) / max(ke - ks, 1)
        for i in range(ks, ke):
            _, why = loaded[i - s]
            write_frame_result(out, rec, names[i], _to_result(model, params[i - s], report, (s, e), why, seconds,
                                                                 camera),
                               overwrite=True)
            summary.fitted.append(names[i])
            summary.times.append(seconds)
            if why:
                summary.bridged.append((names[i], why))
        summary.windows.append((s, e))
        memory = {i: params[i - s] for i in range(s, e)}
        if on_window is not None:
            on_window(s, e, ks, ke, report, time.perf_counter() - t0)
        bar.update(ke - ks)
        bar.set_postfix(s_per_frame=f"{seconds:.2f}", ok=f"{report.success}")
    bar.close()
    return summary
