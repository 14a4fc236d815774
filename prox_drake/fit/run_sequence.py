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
skipped window's unsaved values).  Integrity as in ``run.py``: the recording folder's lock,
recovery of interrupted writes at the start, ``run_manifest.json``; a window whose fit raises
(anything but KeyboardInterrupt/SystemExit) fails its frames with the reason and the next
window goes on; a frame whose result fails the plausibility checks (``fit.checks``) is
recorded as failed instead of written; failed frames are skipped by reruns unless
``retry_failed``.  Only one window's frames are held in memory; the backward
tracking seed (``SequenceConfig.track_candidates``) is computed first, one frame at a time,
from the recording's last frame back to the first window still to fit, and kept as params only.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prox_drake.body import BodyModel, BodyParams
from prox_drake.config_io import claim_run_config, run_config
from prox_drake.errors import InputError
from prox_drake.fit.frame import FrameData
from prox_drake.fit.checks import PlausibilityLimits
from prox_drake.fit.run import (
    ImplausibleResult,
    RecordingSummary,
    RunManifest,
    _now,
    failure_reason,
    frame_data,
    frame_fault,
    plausibility_problems,
    prox_params_of,
    recording_inputs,
    recording_lock,
    select_frames,
)
from prox_drake.fit.sequence import (
    SequenceConfig,
    fit_window_candidates,
    seed_window,
    track,
    tracked_seeds,
    window_plan,
)
from prox_drake.io import FrameResult, ProxDataset, read_frame_result, write_frame_result
from prox_drake.io.dataset import frame_times
from prox_drake.io.results import (
    begin_attempt,
    end_attempt,
    frame_status,
    read_frame_failure,
    recover_frames,
    write_frame_failure,
)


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
    except Exception as exc:  # any unreadable frame (a RecursionError too) is bridged like a missing detection
        return None, failure_reason(exc, dataset.keypoints_path(rec, frame))
    if not np.any(np.asarray(data.keypoints)[:, 2] > 0):
        return None, f"{data.name}: no keypoint has positive confidence"
    return data, ""


def _to_result(model: BodyModel, params: BodyParams, report, window: tuple[int, int], bridged: str,
               seconds: float, camera=None, frame: int | None = None) -> FrameResult:
    """One frame's result of a window (``frame``: its index in the window, for the exact check
    on the scan, ``report.scan``)."""
    check = (getattr(report, "scan", None) or {}).get(frame)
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
                  "stages_json": json.dumps([stage], default=float),
                  **({} if check is None else {"exact_max_penetration": float(check.depth)})},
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
                           on_window=None, retry_failed: bool = False,
                           limits: PlausibilityLimits | None = PlausibilityLimits(),
                           header: dict | None = None) -> SequenceSummary:
    """Fit the selected frames of one recording as one sequence (see the module docstring).

    Args:
        frames: frame selection as ``run.select_frames`` (the selection is the sequence).
        init_results: a per-frame results folder to start from (its ``param_*``); frames
            without a result there start from interpolation.  Default: tracking.
        on_window: optional callable(start, end, keep_start, keep_end, report, seconds) called
            after each fitted window has been written (``seconds``: the window's wall time,
            loading and writing included); the benchmark records time and memory per window.
        retry_failed: refit windows holding frames that failed or are unsuccessful.
        limits: plausibility bounds of each frame's result (None: no checks).
        header: extra fields for this run's line in ``run_manifest.json``.
    """
    summary = SequenceSummary(rec)
    names = select_frames(dataset.frames(rec), frames)
    record = run_config(dataset, rec, model.name, config.frame, model_path=getattr(model, "path", None),
                        frames=frames, sequence=config, init_results=init_results,
                        keypoint_format=getattr(dataset, "keypoint_format", None))
    with recording_lock(out, rec):
        summary.recovered = recover_frames(out, rec)
        claim_run_config(out, rec, record, overwrite, free=())  # the frame selection is the sequence: part of the run
        manifest = RunManifest(out, rec, header)
        _fit_sequence(dataset, rec, model, config, out, names, overwrite, progress, init_results, on_window,
                      retry_failed, limits, summary, manifest)
        manifest.write(finished=True)
    return summary


def _fit_sequence(dataset, rec, model, config, out, names, overwrite, progress, init_results, on_window,
                  retry_failed, limits, summary, manifest) -> None:
    from tqdm import tqdm

    plan = window_plan(len(names), config.window, config.overlap)
    todo = []
    status = {f: ("todo" if overwrite else frame_status(out, rec, f, check_success=retry_failed)) for f in names}
    redo = ("todo", "failed", "unsuccessful") if retry_failed else ("todo",)
    for s, e, ks, ke in plan:
        kept = names[ks:ke]
        if not any(status[f] in redo for f in kept):
            for f in kept:
                if status[f] == "failed":
                    why = (read_frame_failure(out, rec, f) or {}).get("reason", "failed")
                    summary.failed_before.append((f, why))
                    manifest.set(f, "failed", reason=why)
                else:
                    summary.done_before.append(f)
                    manifest.set(f, status[f])
            summary.windows_skipped += 1
        else:
            todo.append((s, e, ks, ke))
            for f in kept:
                manifest.set(f, "pending")
    manifest.write()
    if not todo:
        return
    camera, scene = recording_inputs(dataset, rec, config.frame, progress)
    backward = None
    if init_results is not None and "backward" in config.track_candidates:
        try:  # a seed only: if it cannot be computed the windows go on without it
            backward = _track_backward(dataset, rec, names, todo[0][0], model, config, camera, scene, init_results,
                                       progress)
        except BaseException as exc:
            if not frame_fault(exc):
                raise
            print(f"warning: {rec}: backward tracking failed, windows use their other seeds: "
                  f"{failure_reason(exc, None)}", file=sys.stderr)
    memory: dict[int, BodyParams] = {}  # results of the last fitted window (also its unsaved overlap frames)
    shape = None
    bar = tqdm(total=len(names), desc=rec, unit="frame", disable=not progress, file=sys.stderr,
               initial=len(summary.done_before) + len(summary.failed_before))
    for k, (s, e, ks, ke) in enumerate(plan):
        if (s, e, ks, ke) not in todo:
            memory = {}
            continue
        t0 = time.perf_counter()
        for f in names[ks:ke]:  # a crash that kills the process is counted (io.results)
            begin_attempt(out, rec, f)
        try:  # everything but writing: a failure here fails this window's frames, never the run
            fitted = _fit_window(dataset, rec, model, config, out, names, (s, e, ks, ke), k, camera, scene, backward,
                                 init_results, memory, shape)
        except BaseException as exc:
            if not frame_fault(exc):
                for f in names[ks:ke]:
                    end_attempt(out, rec, f)
                raise
            fitted = None
            why = f"window {s}:{e} ({names[s]} .. {names[e - 1]}): {failure_reason(exc, None)}"
            failures = [(f, why, "fit", type(exc).__name__) for f in names[ks:ke]]
        else:
            if fitted[0] is None:  # nobody detected in the whole window: nothing to fit
                failures = [(f, f"no frame of window {s}:{e} has a detection ({why})", "input", "")
                            for f, (_, why) in zip(names[ks:ke], fitted[2][ks - s:ke - s])]
                fitted = None
        if fitted is None:
            for f, why, stage, exc_name in failures:
                write_frame_failure(out, rec, f, why, stage=stage, exception=exc_name)
                summary.failed.append((f, why))
                manifest.set(f, "failed", reason=why, stage=stage, finished=_now())
            manifest.write()
            if progress:
                bar.write(f"failed window {s}:{e}: {failures[0][1]}", file=sys.stderr)
            memory = {}
            bar.update(ke - ks)
            continue
        params, report, loaded, shape = fitted
        seconds = (time.perf_counter() - t0) / max(ke - ks, 1)
        for i in range(ks, ke):
            frame, (data_i, why) = names[i], loaded[i - s]
            result = _to_result(model, params[i - s], report, (s, e), why, seconds, camera, frame=i - s)
            problems = []
            if limits is not None:
                check_data = data_i if data_i is not None else FrameData(
                    keypoints=np.zeros((25, 3)), camera=camera, scene=scene if config.frame.uses_scene else None)
                try:
                    problems = plausibility_problems(model, params[i - s], result, check_data, limits)
                except Exception as exc:
                    problems = [f"plausibility check raised {type(exc).__name__}: {exc}"]
            if problems:
                why_bad = f"{dataset.keypoints_path(rec, frame)}: implausible result: {'; '.join(problems)}"
                write_frame_failure(out, rec, frame, why_bad, stage="check", exception=ImplausibleResult.__name__)
                summary.failed.append((frame, why_bad))
                manifest.set(frame, "failed", reason=why_bad, stage="check", finished=_now())
                continue
            write_frame_result(out, rec, frame, result, overwrite=True)
            summary.fitted.append(frame)
            summary.times.append(seconds)
            if not report.success:
                summary.unsuccessful.append(frame)
            manifest.set(frame, "done" if report.success else "unsuccessful", seconds=round(seconds, 3),
                         finished=_now(), **({"bridged": why} if why else {}))
            if why:
                summary.bridged.append((frame, why))
        manifest.write()
        summary.windows.append((s, e))
        memory = {i: params[i - s] for i in range(s, e)}
        if on_window is not None:
            on_window(s, e, ks, ke, report, time.perf_counter() - t0)
        bar.update(ke - ks)
        bar.set_postfix(s_per_frame=f"{seconds:.2f}", ok=f"{report.success}")
    bar.close()


def _fit_window(dataset, rec, model, config, out, names, window, k, camera, scene, backward, init_results,
                memory, shape):
    """Fit one window (nothing written): (params per window frame, report, loaded, shape), or
    (None, None, loaded, shape) when no frame of the window has a detection."""
    s, e, ks, ke = window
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
        return None, None, loaded, shape
    init = None
    if init_results is not None:
        init = [_read_params(model, init_results, rec, f) for f in names[s:e]]
    times = frame_times(names, config.fps)[s:e]  # seconds: the names' timestamps, else number / fps
    seed = seed_window(model, data, config, init, previous, times=times)
    tracked = tracked_seeds(model, data, config, init, pinned, None if backward is None else backward[s:e],
                            times=times)
    params, report = fit_window_candidates(model, data, seed, config, pinned, shape, tracked, times=times)
    if shape is None:
        shape = params[0].shape.copy()
    return params, report, loaded, shape
