"""The batch driver: plan tasks, prepare shared inputs once, dispatch, track, report.

``run_batch`` is what ``programs/fit_batch.py`` runs:

0. the driver takes every recording's output lock (``fit.run.recording_lock``; a second run on
   the same output is refused, ``LockedError``) and finishes or discards interrupted writes;
1. tasks whose frames all have results are recorded as ``skipped`` and never dispatched (frames
   that failed before count as finished unless ``BatchSpec.retry_failed``, but such a task is
   recorded ``failed`` with them in ``frame_errors``, so the manifest keeps naming them);
2. each needed scene's SDF is loaded -- or built and cached, keyed on the mesh hash -- once, here,
   before any task starts, so workers never build one (a 256^3 build takes ~20 s, and many
   workers building the same grid at once would all pay for it); the executor then shares it
   (Ray: ``ray.put`` of the arrays; local: the on-disk cache is already shared);
3. the tasks run on the executor; after every completion the manifest is rewritten atomically
   and the progress bar (frames, frames/s, ETA) advances;
4. a summary comes back (and the manifest records the run's end).

The driver only reads and writes files and moves small records around; the fitting (and
pydrake) happens in the workers.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from prox_drake.batch.manifest import Manifest, now
from prox_drake.batch.tasks import BatchSpec, Task, make_frame_tasks
from prox_drake.batch.worker import ScenePayload, run_task
from prox_drake.errors import InputError
from prox_drake.io.results import read_frame_failure, recover_frames


@dataclass
class BatchSummary:
    """What a batch run did.

    Attributes:
        tasks: tasks in the batch; done / failed / skipped: task ids by outcome in this run.
        frames_fitted: frames fitted in this run; frames_failed: frames with bad input.
        seconds: wall time of the dispatch phase; errors: task id -> error line.
    """

    tasks: int = 0
    done: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    frames_fitted: int = 0
    frames_failed: int = 0
    seconds: float = 0.0
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames_fitted / self.seconds if self.seconds > 0 else 0.0

    def lines(self) -> list[str]:
        out = [f"tasks: {len(self.done)} done, {len(self.failed)} failed, {len(self.skipped)} skipped "
               f"(already done) of {self.tasks}",
               f"frames: {self.frames_fitted} fitted in {self.seconds:.1f} s ({self.fps:.2f} frames/s), "
               f"{self.frames_failed} failed (bad input, an error in the fit or an implausible result)"]
        out += [f"  failed {tid}: {why}" for tid, why in self.errors.items()]
        return out


def plan_tasks(dataset, recordings: list[str], frames: str | None, chunk_size: int) -> list[Task]:
    """Per-frame tasks: each recording's selected frames (``fit.run.select_frames`` spec) in chunks."""
    from prox_drake.fit.run import select_frames

    known = dataset.recordings()
    unknown = [r for r in recordings if r not in known]
    if unknown:
        raise InputError(dataset.root, f"no recording named {', '.join(unknown)}")
    tasks = []
    for rec in recordings:
        tasks += make_frame_tasks(rec, select_frames(dataset.frames(rec), frames), chunk_size)
    return tasks


def prepare_scene(dataset, scene_name: str, progress: bool = True) -> ScenePayload:
    """Load a scene's SDF: PROX's ``sdf/`` files if present, else build it (cached on mesh hash).

    Same choice and defaults as ``Scene.load``, so workers that later call ``Scene.load`` find
    exactly this grid in ``sdf/`` or in the cache.
    """
    from prox_drake.scene import SDFGrid, load_scene_mesh

    if (Path(dataset.sdf_dir) / f"{scene_name}.json").is_file():
        grid = SDFGrid.load_prox(dataset.sdf_dir, scene_name)
    else:
        grid = SDFGrid.from_mesh(load_scene_mesh(dataset.scene_mesh_path(scene_name)), progress=progress, cache=True)
    return ScenePayload(scene_name, f"{grid.source}:{grid.dim}", grid.values, grid.bbox_min, grid.bbox_max)


def _clean_driver_tmp(out: Path, recordings) -> None:
    # Temporary files of the driver's own atomic writes (manifest, config.json), if it was killed.
    for folder in [out] + [out / r for r in recordings]:
        if folder.is_dir():
            for tmp in list(folder.glob(".batch_manifest.json.*.tmp")) + list(folder.glob(".config.json.*.tmp")):
                tmp.unlink(missing_ok=True)


def run_batch(spec: BatchSpec, tasks: list[Task], executor, retries: int = 2, progress: bool = True,
              header: dict | None = None, task_fn: Callable = run_task) -> BatchSummary:
    """Run ``tasks`` on ``executor``; see the module docstring.

    Args:
        spec: what the tasks share.
        tasks: the work (e.g. from :func:`plan_tasks`).
        executor: a :mod:`prox_drake.batch.executors` executor.
        retries: retries per task after a failed attempt (exception or dead worker).
        progress: show the tqdm bar.
        header: extra fields for the manifest's ``batch`` record (e.g. the command line).
        task_fn: the worker function, ``task_fn(spec, task, scene_or_None) -> record dict``
            (``worker.run_task``; tests substitute fault-injecting ones).
    """
    from prox_drake.config_io import claim_run_config, run_config
    from prox_drake.fit.run import recording_lock
    from prox_drake.io import ProxDataset

    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    recordings = sorted({t.recording for t in tasks})
    ids = [t.task_id for t in tasks]
    if len(set(ids)) != len(ids):
        raise ValueError("task ids must be unique")
    with contextlib.ExitStack() as locks:
        for rec in recordings:  # held for the whole run; workers never take them (tasks own their frames)
            locks.enter_context(recording_lock(out, rec))
        _clean_driver_tmp(out, recordings)
        for rec in recordings:
            recover_frames(out, rec)
        dataset = ProxDataset(spec.dataset)
        for rec in recordings:
            # Same run record as fit_recording writes (replayable by fit.py --config; a folder of a
            # differently configured run is refused: InputError).
            claim_run_config(out, rec, run_config(dataset, rec, spec.body, spec.config, model_path=spec.model_path))
        return _run_locked(spec, tasks, executor, retries, progress, header, task_fn, out, dataset)


def _run_locked(spec, tasks, executor, retries, progress, header, task_fn, out, dataset) -> BatchSummary:
    from tqdm import tqdm

    manifest = Manifest(out, {**spec.to_dict(), "executor": executor.name, "retries": retries, **(header or {})})
    summary = BatchSummary(tasks=len(tasks))

    todo: list[Task] = []
    frames_todo: dict[str, int] = {}
    for task in tasks:
        missing = task.todo(out, retry_failed=spec.retry_failed)
        if missing:
            todo.append(task)
            frames_todo[task.task_id] = len(missing)
            manifest.add(task, "pending", frames_todo=len(missing))
        elif failed := task.failed(out):
            errors = {f: (read_frame_failure(out, task.recording, f) or {}).get("reason", "failed") for f in failed}
            error = f"{len(errors)} frame(s) failed in an earlier run (--retry-failed refits them)"
            manifest.add(task, "failed", error=error, frame_errors=errors)
            summary.failed.append(task.task_id)
            summary.errors[task.task_id] = error
            summary.frames_failed += len(errors)
        else:
            manifest.skip(task)
            summary.skipped.append(task.task_id)
    manifest.write()

    shared = {}
    if spec.config.uses_scene:
        for name in sorted({dataset.scene_of(t.recording) for t in todo}):
            shared[name] = executor.share(prepare_scene(dataset, name, progress))

    jobs = [(t, (spec, t, shared.get(dataset.scene_of(t.recording)))) for t in todo]
    bar = tqdm(total=sum(frames_todo.values()), unit="frame", desc="batch", disable=not progress, smoothing=0.1)
    finished = 0
    t0 = time.perf_counter()
    try:
        for outcome in executor.run(task_fn, jobs, retries=retries):
            task: Task = outcome.key
            finished += 1
            fields = {"attempts": outcome.attempts, "finished": None, "frames_todo": frames_todo[task.task_id]}
            if outcome.ok:
                rec = outcome.result
                fields.update(finished=now(), worker=rec.get("worker"), seconds=rec.get("seconds"),
                              fitted=rec.get("fitted", []), already_done=rec.get("already_done", []),
                              frame_seconds=rec.get("frame_seconds", {}))
                summary.frames_fitted += len(rec.get("fitted", []))
                missing = task.missing(out)
                frame_errors = {**rec.get("failed_before", {}), **rec.get("frame_errors", {})}
                if frame_errors:
                    summary.frames_failed += len(frame_errors)
                    error = (f"{len(frame_errors)} frame(s) failed: "
                             + ", ".join(f"{f} ({why[:200]})" for f, why in list(frame_errors.items())[:3])
                             + (" ..." if len(frame_errors) > 3 else ""))
                    manifest.add(task, "failed", error=error, frame_errors=frame_errors,
                                 unsuccessful=rec.get("unsuccessful", []), **fields)
                elif missing:
                    # The worker says it wrote them, but the driver cannot see them: the output
                    # folder is not the same filesystem on the workers.
                    error = f"worker reported success but {len(missing)} result(s) are missing in {out}"
                    manifest.add(task, "failed", error=error, **fields)
                else:
                    error = None
                    manifest.add(task, "done", **fields)
            else:
                error = outcome.error
                # What the attempts left on disk: their finished frames are kept and named.
                # (each of missing() / failed() checks every frame's files: once per task, not per frame)
                missing, failed = set(task.missing(out)), task.failed(out)
                done_now = [f for f in task.frames if f not in missing and f not in failed]
                manifest.add(task, "failed", error=error, traceback=outcome.traceback, frames_with_result=done_now,
                             frame_errors={f: (read_frame_failure(out, task.recording, f) or {}).get("reason", "")
                                           for f in failed}, **fields)
            if error is None:
                summary.done.append(task.task_id)
            else:
                summary.failed.append(task.task_id)
                summary.errors[task.task_id] = error
            manifest.write()
            bar.update(frames_todo[task.task_id])
            bar.set_postfix(tasks=f"{finished}/{len(todo)}", failed=len(summary.failed))
    finally:
        bar.close()
        summary.seconds = time.perf_counter() - t0
        manifest.write(finished=True)
    return summary
