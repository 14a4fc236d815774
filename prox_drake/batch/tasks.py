"""Units of batch work: what a worker is asked to do, and how a dataset is split into them.

A :class:`BatchSpec` is everything every task shares (dataset, output folder, body model, fit
configuration); a :class:`Task` is one independent piece of work on one recording.  Both are
small, picklable, frozen dataclasses, so they travel unchanged to a local process pool or to Ray
workers.  Task ids are derived from the recording, the chunk index and the first frame, so the
same command line gives the same ids on a rerun and the manifest can be matched up.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from prox_drake.fit.config import FitConfig
from prox_drake.io.results import frame_status, needs_fit, result_done

TASK_KINDS = ("frames", "window")


@dataclass(frozen=True)
class BatchSpec:
    """What all tasks of a batch share.

    Attributes:
        dataset: PROX-layout dataset folder (every worker must be able to read it).
        out: results folder (every worker must be able to write it).
        config: the per-frame fit configuration.
        body: body model name ("anny" or "smplx").
        model_path: the SMPL-X file for ``body="smplx"`` (readable by every worker).
        retry_failed: refit frames that failed in an earlier run (failure record) and results
            whose solver did not succeed; otherwise those are skipped like finished frames.
    """

    dataset: str
    out: str
    config: FitConfig = field(default_factory=FitConfig)
    body: str = "anny"
    model_path: str | None = None
    retry_failed: bool = False

    def to_dict(self) -> dict:
        return {"dataset": self.dataset, "out": self.out, "body": self.body, "model_path": self.model_path,
                "retry_failed": self.retry_failed, "fit": self.config.to_dict()}


@dataclass(frozen=True)
class Task:
    """One unit of work: frames of one recording.

    Attributes:
        task_id: stable id (``<recording>/<index>:<first frame>``), the manifest key.
        recording: the recording's name.
        frames: the frames the task writes results for, in order.
        kind: ``"frames"`` (each frame fitted on its own, per-frame modes) or ``"window"`` (a
            sequence window fitted jointly; reserved for the sequence fitter: ``context`` then
            names the extra frames it reads on either side but does not write).
        context: read-only neighbour frames of a window task (empty for ``"frames"``).
    """

    task_id: str
    recording: str
    frames: tuple[str, ...]
    kind: str = "frames"
    context: tuple[str, ...] = ()

    def __post_init__(self):
        if self.kind not in TASK_KINDS:
            raise ValueError(f"task kind must be one of {TASK_KINDS}, got {self.kind!r}")
        if not self.frames:
            raise ValueError(f"task {self.task_id} has no frames")

    def done(self, out: str | Path) -> bool:
        """True if every frame of the task has a complete result (the npz is written last)."""
        return all(result_done(out, self.recording, f) for f in self.frames)

    def todo(self, out: str | Path, retry_failed: bool = False) -> list[str]:
        """The task's frames to fit: no result and no failure record yet, or (``retry_failed``)
        failed or unsuccessful ones (``io.results.needs_fit``)."""
        return [f for f in self.frames if needs_fit(out, self.recording, f, retry_failed=retry_failed)]

    def failed(self, out: str | Path) -> list[str]:
        """The task's frames that have a failure record and no result."""
        return [f for f in self.frames if frame_status(out, self.recording, f, check_success=False) == "failed"]

    def missing(self, out: str | Path) -> list[str]:
        """The task's frames with neither a complete result nor a failure record."""
        return [f for f in self.frames if frame_status(out, self.recording, f, check_success=False) == "todo"]


def make_frame_tasks(recording: str, frames: list[str], chunk_size: int) -> list[Task]:
    """Split one recording's frames into chunks of ``chunk_size`` consecutive frames."""
    if chunk_size < 1:
        raise ValueError(f"chunk size must be >= 1, got {chunk_size}")
    tasks = []
    for index, start in enumerate(range(0, len(frames), chunk_size)):
        chunk = tuple(frames[start:start + chunk_size])
        tasks.append(Task(f"{recording}/{index:05d}:{chunk[0]}", recording, chunk))
    return tasks


def safe_name(task_id: str) -> str:
    """A file-name-safe form of a task id (for logs and per-task files)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", task_id)
