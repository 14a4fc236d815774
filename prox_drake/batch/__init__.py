"""Batch fitting of whole datasets on a local process pool or a Ray cluster, resumably.

Modules: ``tasks`` (``BatchSpec``, ``Task``, chunking), ``worker`` (``run_task`` and the
per-process caches), ``executors`` (``LocalExecutor``, ``RayExecutor``), ``manifest``
(``<out>/batch_manifest.json``), ``driver`` (``run_batch``), ``cli`` (``programs/fit_batch.py``).
No pydrake here: the fit code the workers call imports it.
"""

from prox_drake.batch.driver import BatchSummary, plan_tasks, prepare_scene, run_batch
from prox_drake.batch.executors import LocalExecutor, Outcome, RayExecutor, make_executor
from prox_drake.batch.manifest import MANIFEST_NAME, manifest_path, read_manifest
from prox_drake.batch.tasks import BatchSpec, Task, make_frame_tasks
from prox_drake.batch.worker import ScenePayload, run_task

__all__ = [
    "BatchSpec", "BatchSummary", "LocalExecutor", "MANIFEST_NAME", "Outcome", "RayExecutor", "ScenePayload", "Task",
    "make_executor", "make_frame_tasks", "manifest_path", "plan_tasks", "prepare_scene", "read_manifest", "run_batch",
    "run_task",
]  # fmt: skip
