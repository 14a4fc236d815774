"""Fault-injecting task functions, for tests and fire drills of the executors' retries.

They have ``run_task``'s signature and write tiny placeholder results instead of fitting, so
retry and manifest behaviour can be checked in seconds.  They live in the package (not in the
tests) because worker processes must be able to import them by name.  Attempts are counted in
``<out>/.faults/<task>`` files, which survive a dead worker.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prox_drake.batch.tasks import BatchSpec, Task, safe_name
from prox_drake.batch.worker import worker_id


def attempt(spec: BatchSpec, task: Task) -> int:
    """Count this attempt of ``task`` (1 for the first) in a file under ``<out>/.faults``."""
    path = Path(spec.out) / ".faults" / safe_name(task.task_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        handle.write(f"{worker_id()}\n")
    return len(path.read_text().splitlines())


def placeholder_task(spec: BatchSpec, task: Task, scene=None) -> dict:
    """Write a 3-vertex placeholder result for every frame of the task that has none."""
    from prox_drake.io import FrameResult, result_done, write_frame_result

    fitted = []
    for frame in task.frames:
        if not result_done(spec.out, task.recording, frame):
            zeros = np.zeros((3, 3), np.float32)
            write_frame_result(spec.out, task.recording, frame, FrameResult(zeros, zeros, zeros, model="placeholder"))
            fitted.append(frame)
    return {"task_id": task.task_id, "fitted": fitted, "already_done": [], "frame_errors": {}, "worker": worker_id(),
            "seconds": 0.0}


def raise_first(spec: BatchSpec, task: Task, scene=None) -> dict:
    """Raise on a task's first attempt, succeed afterwards."""
    if attempt(spec, task) == 1:
        raise RuntimeError(f"injected failure of {task.task_id}")
    return placeholder_task(spec, task, scene)


def die_first(spec: BatchSpec, task: Task, scene=None) -> dict:
    """Kill the worker process on a task's first attempt (as an OOM kill would), succeed afterwards."""
    if attempt(spec, task) == 1:
        os._exit(17)
    return placeholder_task(spec, task, scene)


def always_raise(spec: BatchSpec, task: Task, scene=None) -> dict:
    """Raise on every attempt (the task ends as failed in the manifest)."""
    attempt(spec, task)
    raise ValueError(f"injected permanent failure of {task.task_id}")
