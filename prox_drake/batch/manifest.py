"""The batch manifest: ``<out>/batch_manifest.json``, one record per task, rewritten atomically.

The driver rewrites the whole file (``paths.atomic_write_json``) after every task completion, so
a reader -- a person, a monitoring script, the test that kills the run -- always sees a complete,
current file, and a driver killed at any moment leaves the previous complete version.

Task statuses: ``pending`` (to run in this run, not finished yet), ``done`` (all its frames have
results), ``failed`` (``error`` says why: an exception after the retries, a dead worker, or bad
input in some frames, listed in ``frame_errors``), ``skipped`` (every frame already had a result
when this run started: nothing was recomputed).  ``runs`` keeps one line per driver run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from prox_drake.paths import atomic_write_json

MANIFEST_NAME = "batch_manifest.json"
STATUSES = ("pending", "done", "failed", "skipped")


def manifest_path(out: str | Path) -> Path:
    return Path(out) / MANIFEST_NAME


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def read_manifest(out: str | Path) -> dict | None:
    """The manifest in ``out``, or None if there is none or it cannot be parsed."""
    try:
        return json.loads(manifest_path(out).read_text())
    except (OSError, ValueError):
        return None


class Manifest:
    """The driver's in-memory manifest; ``write()`` replaces the file atomically.

    Args:
        out: results folder.
        header: batch description (spec, executor, command line) stored under ``batch``.
    """

    def __init__(self, out: str | Path, header: dict):
        self.out = Path(out)
        previous = read_manifest(out) or {}
        self.previous_tasks: dict = previous.get("tasks", {})
        self.data = {"version": 1, "batch": header, "updated": now(), "counts": {},
                     "runs": previous.get("runs", []), "tasks": {}}
        self.run = {"started": now(), "finished": None, "executor": header.get("executor")}
        self.data["runs"].append(self.run)

    @property
    def tasks(self) -> dict:
        return self.data["tasks"]

    def add(self, task, status: str, **fields):
        """Set a task's record (replacing any earlier one of this run)."""
        assert status in STATUSES, status
        record = {"recording": task.recording, "kind": task.kind, "frames": list(task.frames), "status": status}
        record.update(fields)
        self.tasks[task.task_id] = record
        return record

    def skip(self, task):
        """Record a task whose frames were all done before this run; keep when/where it was done."""
        old = self.previous_tasks.get(task.task_id, {})
        kept = {k: old[k] for k in ("finished", "worker", "seconds") if k in old and old.get("status") == "done"}
        return self.add(task, "skipped", reason="all frames already had results", **kept)

    def counts(self) -> dict:
        c = {s: 0 for s in STATUSES}
        for record in self.tasks.values():
            c[record["status"]] += 1
        c["total"] = len(self.tasks)
        return c

    def write(self, finished: bool = False):
        self.data["counts"] = self.counts()
        self.data["updated"] = now()
        self.run["counts"] = self.data["counts"]
        if finished:
            self.run["finished"] = self.data["updated"]
        atomic_write_json(manifest_path(self.out), self.data)
