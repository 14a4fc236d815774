"""The worker side of a batch: run one task, reusing what the process has already loaded.

``run_task`` is a plain function of picklable arguments, so the local process pool and Ray call
the same code.  Expensive things are cached per worker process at module level, so a worker that
runs many tasks pays for them once: the body model (~4 s to load ANNY, ~240 MB, far too big to
ship with every task), the datasets, and the scenes (mesh + AABB tree + SDF; LRU-bounded because
a long-lived worker may see every scene of a dataset).

Fault tolerance lives here too: a task first deletes stale ``.tmp`` files a killed predecessor
left in its frames' folders, then skips frames that already have a result, so a retried or
resumed task only fits what is missing.  Bad input in a frame (``InputError``: missing file, no
person) is deterministic, so it is reported per frame and not retried; any other exception
propagates and the executor retries the whole task.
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
from prox_drake.errors import InputError
from prox_drake.io.results import frame_dir, mesh_path, result_done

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
    """Delete ``.*.tmp`` files (from ``paths.atomic_open``) in the frames' result and mesh folders.

    Only a writer killed mid-write leaves them (``atomic_open`` removes its temporary file on any
    exception), and nothing else writes into a task's frame folders while the task runs, so they
    are safe to remove.  Returns how many were removed.
    """
    removed = 0
    for frame in frames:
        for folder in (frame_dir(out, rec, frame), mesh_path(out, rec, frame).parent):
            if not folder.is_dir():
                continue
            for tmp in folder.glob(".*.tmp"):
                try:
                    tmp.unlink()
                    removed += 1
                except FileNotFoundError:
                    pass
    return removed


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_task(spec: BatchSpec, task: Task, scene_payload: ScenePayload | None = None) -> dict:
    """Run one task: fit and write every frame of it that has no result yet.

    Returns a JSON-able record: ``fitted`` and ``already_done`` frame lists, ``frame_errors``
    (frame -> message, bad input), ``frame_seconds``, ``seconds``, ``stale_tmp_removed`` and
    ``worker`` (host:pid).  Raises on anything but bad frame input, so the executor retries.
    """
    t_start = time.perf_counter()
    if task.kind != "frames":
        raise NotImplementedError(f"task kind {task.kind!r} has no runner yet (task {task.task_id})")
    from prox_drake.fit.frame import fit_frame
    from prox_drake.fit.run import frame_data, to_result
    from prox_drake.io import write_frame_result

    config = spec.config
    record = {"task_id": task.task_id, "fitted": [], "already_done": [], "frame_errors": {}, "frame_seconds": {},
              "worker": worker_id()}
    record["stale_tmp_removed"] = clean_stale_tmp(spec.out, task.recording, task.frames)
    todo = []
    for frame in task.frames:
        (record["already_done"] if result_done(spec.out, task.recording, frame) else todo).append(frame)
    if todo:
        ds = dataset(spec.dataset)
        model = body_model(spec.body, spec.model_path)
        scene_name = ds.scene_of(task.recording)
        camera = ds.camera(scene_name)
        bundle = scene(ds, scene_name, scene_payload) if config.uses_scene else None
        for frame in todo:
            t0 = time.perf_counter()
            try:
                data = frame_data(ds, task.recording, frame, camera, bundle, config)
                fit = fit_frame(model, data, config)
            except InputError as exc:
                record["frame_errors"][frame] = str(exc)
                continue
            # overwrite=False: if another writer finished this frame meanwhile, keep its result.
            write_frame_result(spec.out, task.recording, frame, to_result(model, fit), overwrite=False)
            record["fitted"].append(frame)
            record["frame_seconds"][frame] = round(time.perf_counter() - t0, 3)
    record["seconds"] = round(time.perf_counter() - t_start, 3)
    return record
