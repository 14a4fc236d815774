"""The worker side of a batch: run one task, reusing what the process has already loaded.

``run_task`` is a plain function of picklable arguments, so the local process pool and Ray call
the same code.  Expensive things are cached per worker process at module level, so a worker that
runs many tasks pays for them once: the body model (~4 s to load ANNY, ~240 MB, far too big to
ship with every task), the datasets, and the scenes (mesh + AABB tree + SDF; LRU-bounded because
a long-lived worker may see every scene of a dataset).

Fault tolerance lives here too: a task first finishes or discards interrupted writes a killed
predecessor left in its frames (``io.results.recover_frames``: staged results, stale ``.tmp``
files), then skips frames that already have a result (or failed before, unless
``BatchSpec.retry_failed``), so a retried or resumed task only fits what is missing.  Every
exception of one frame (bad input, a ``RecursionError`` in a parser, a bug in the fit; not
KeyboardInterrupt/SystemExit) and every implausible result (``fit.checks``) fails only that
frame: it gets a failure record, is listed in the task's ``frame_errors`` (so the manifest names
it) and the task's other frames are fitted and kept.  Only what is not one frame's fault -- an
``OSError`` while writing (disk full), a failure to load the model or the scene -- propagates,
and the executor retries the whole task (frames written so far stay done).
"""

from __future__ import annotations

import os
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prox_drake.batch.tasks import BatchSpec, Task
from prox_drake.io.results import frame_status, read_frame_failure, recover_frames

MAX_CACHED_SCENES = 4

_MODELS: dict[tuple, object] = {}
_DATASETS: dict[str, object] = {}
_SCENES: "OrderedDict[tuple, object]" = OrderedDict()


@dataclass
class ScenePayload:
    """A scene's SDF grid as plain arrays (what the Ray driver puts into the object store).

    The mesh itself is not shipped: workers read it from the dataset (they need read access to it
    anyway) and build the exact-surface AABB tree locally, which cannot be pickled.

    Attributes:
        name: scene name; key: identifies the grid (its source file), for the worker's cache.
        values: (D, D, D) float32 SDF samples; bbox_min, bbox_max: (3,) box corners (W, metres).
    """

    name: str
    key: str
    values: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray


def body_model(name: str, model_path: str | None):
    """The process's body model, loaded on first use."""
    key = (name, model_path)
    if key not in _MODELS:
        from prox_drake.body import load_body_model

        _MODELS[key] = load_body_model(name, model_path=model_path)
    return _MODELS[key]


def dataset(root: str):
    """The process's ``ProxDataset`` for ``root`` (globbing recordings and frames is not free)."""
    if root not in _DATASETS:
        from prox_drake.io import ProxDataset

        _DATASETS[root] = ProxDataset(root)
    return _DATASETS[root]


def scene(ds, scene_name: str, payload: ScenePayload | None):
    """The scene bundle, from the shipped SDF arrays (Ray) or from the on-disk SDF/cache (local)."""
    key = (str(ds.root), scene_name, payload.key if payload is not None else "disk")
    if key in _SCENES:
        _SCENES.move_to_end(key)
        return _SCENES[key]
    from prox_drake.scene import Scene, SceneSurface, SDFGrid, load_scene_mesh

    if payload is not None:
        mesh = load_scene_mesh(ds.scene_mesh_path(scene_name))
        grid = SDFGrid(payload.values, payload.bbox_min, payload.bbox_max, source=payload.key)
        bundle = Scene(scene_name, mesh, grid, SceneSurface(mesh))
    else:
        from prox_drake.fit.run import load_scene_for

        # The driver built/cached the grid before dispatch, so this only reads files.
        bundle = load_scene_for(ds, scene_name, progress=False)
    _SCENES[key] = bundle
    while len(_SCENES) > MAX_CACHED_SCENES:
        _SCENES.popitem(last=False)
    return bundle


def clean_stale_tmp(out: str | Path, rec: str, frames) -> int:
    """Remove what killed writers left in the frames: ``.*.tmp`` files (from
    ``paths.atomic_open``) and uncommitted staging folders (committed ones are rolled forward).

    Nothing else writes into a task's frames while the task runs (the driver holds the
    recording's lock, tasks own disjoint frames), so this is safe.  Returns how many stale
    temporaries were removed.
    """
    counts = recover_frames(out, rec, frames)
    return counts["tmp_removed"] + counts["discarded"]


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_task(spec: BatchSpec, task: Task, scene_payload: ScenePayload | None = None) -> dict:
    """Run one task: fit and write every frame of it that needs it (``Task.todo``).

    Returns a JSON-able record: ``fitted``, ``already_done`` and ``unsuccessful`` (fitted, solver
    without success) frame lists, ``frame_errors`` (frame -> reason: failed in this run),
    ``failed_before`` (frame -> reason: failed in an earlier run, skipped), ``frame_seconds``,
    ``seconds``, ``stale_tmp_removed`` and ``worker`` (host:pid).  Raises only on what is not one
    frame's fault (see the module docstring), so the executor retries.
    """
    t_start = time.perf_counter()
    if task.kind != "frames":
        raise NotImplementedError(f"task kind {task.kind!r} has no runner yet (task {task.task_id})")
    from prox_drake.fit.run import attempt_frame
    from prox_drake.io import write_frame_result

    config = spec.config
    rec = task.recording
    record = {"task_id": task.task_id, "fitted": [], "already_done": [], "unsuccessful": [], "frame_errors": {},
              "failed_before": {}, "frame_seconds": {}, "worker": worker_id()}
    record["stale_tmp_removed"] = clean_stale_tmp(spec.out, rec, task.frames)
    todo = []
    for frame in task.frames:
        status = frame_status(spec.out, rec, frame, check_success=spec.retry_failed)
        if status == "todo" or (spec.retry_failed and status in ("failed", "unsuccessful")):
            todo.append((frame, status))
        elif status == "failed":
            record["failed_before"][frame] = (read_frame_failure(spec.out, rec, frame) or {}).get("reason", "failed")
        else:
            record["already_done"].append(frame)
    if todo:
        ds = dataset(spec.dataset)
        model = body_model(spec.body, spec.model_path)
        scene_name = ds.scene_of(rec)
        camera = ds.camera(scene_name)
        bundle = scene(ds, scene_name, scene_payload) if config.uses_scene else None
        for frame, status in todo:
            t0 = time.perf_counter()
            fit, result, _, why = attempt_frame(ds, rec, frame, model, config, camera, bundle, spec.out,
                                                worker=record["worker"])
            if result is None:
                record["frame_errors"][frame] = why
                continue
            # overwrite=False for a new frame: if another writer finished it meanwhile, keep its
            # result; a retried unsuccessful result is replaced.
            write_frame_result(spec.out, rec, frame, result, overwrite=status == "unsuccessful")
            record["fitted"].append(frame)
            if not fit.success:
                record["unsuccessful"].append(frame)
            record["frame_seconds"][frame] = round(time.perf_counter() - t0, 3)
    record["seconds"] = round(time.perf_counter() - t_start, 3)
    return record
