"""Batch layer without fitting: task splitting, resumability checks, stale-file cleaning, the
manifest, and the local executor's retries (exceptions and dead workers, via the fault-injecting
task functions in ``prox_drake.batch.faults``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prox_drake.batch import BatchSpec, LocalExecutor, Task, make_frame_tasks, read_manifest, run_batch
from prox_drake.batch import faults
from prox_drake.batch.tasks import safe_name
from prox_drake.batch.worker import clean_stale_tmp
from prox_drake.fit.config import FitConfig, SolverConfig
from prox_drake.io import FrameResult, write_frame_result
from prox_drake.io.results import result_path

FRAMES = [f"f{i:03d}" for i in range(5)]


def _spec(tmp_path) -> BatchSpec:
    (tmp_path / "data").mkdir(exist_ok=True)
    config = FitConfig(mode="rgb", solver=SolverConfig(name="gn"))
    return BatchSpec(str(tmp_path / "data"), str(tmp_path / "out"), config)


def _placeholder(out, rec, frame):
    z = np.zeros((3, 3), np.float32)
    write_frame_result(out, rec, frame, FrameResult(z, z, z))


def test_chunking_covers_frames_in_order_with_stable_ids():
    tasks = make_frame_tasks("Rec_00001_01", FRAMES, 2)
    assert [t.frames for t in tasks] == [("f000", "f001"), ("f002", "f003"), ("f004",)]
    assert [t.task_id for t in tasks] == [t.task_id for t in make_frame_tasks("Rec_00001_01", FRAMES, 2)]
    assert len({t.task_id for t in tasks}) == 3 and all(t.kind == "frames" for t in tasks)
    with pytest.raises(ValueError):
        make_frame_tasks("R", FRAMES, 0)
    with pytest.raises(ValueError):
        Task("x", "R", ("a",), kind="bogus")
    # A sequence window is a task too: frames it writes plus read-only context.
    window = Task("R/w0", "R", ("f001", "f002"), kind="window", context=("f000", "f003"))
    assert window.frames == ("f001", "f002")


def test_task_done_and_stale_tmp_cleaning(tmp_path):
    out = tmp_path / "out"
    task = Task("R/0", "R_0_0", ("a", "b"))
    assert not task.done(out) and task.todo(out) == ["a", "b"]
    _placeholder(out, "R_0_0", "a")
    assert task.todo(out) == ["b"]
    stale = result_path(out, "R_0_0", "b").parent / ".000.npz.abc123.tmp"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"half a file")
    assert clean_stale_tmp(out, "R_0_0", task.frames) == 1
    assert not stale.exists() and result_path(out, "R_0_0", "a").is_file()


def test_local_retries_an_exception_and_a_dead_worker(tmp_path):
    spec = _spec(tmp_path)
    ex = LocalExecutor(2)
    tasks = make_frame_tasks("R_0_0", FRAMES[:4], 2)
    summary = run_batch(spec, tasks, ex, retries=1, progress=False, task_fn=faults.raise_first)
    assert summary.failed == [] and len(summary.done) == 2 and summary.frames_fitted == 4
    m = read_manifest(spec.out)
    assert all(r["status"] == "done" and r["attempts"] == 2 for r in m["tasks"].values())

    tasks = make_frame_tasks("S_0_0", FRAMES[:2], 1)
    summary = run_batch(spec, tasks, ex, retries=1, progress=False, task_fn=faults.die_first)
    assert summary.failed == [] and summary.frames_fitted == 2
    for t in tasks:  # the task ran twice, in two different processes (the first one died)
        lines = (tmp_path / "out" / ".faults" / safe_name(t.task_id)).read_text().split()
        assert len(lines) == 2 and lines[0] != lines[1]


def test_permanent_failure_is_bounded_and_reported_then_rerun_skips_done(tmp_path):
    spec = _spec(tmp_path)
    tasks = make_frame_tasks("R_0_0", FRAMES, 2)
    _placeholder(spec.out, "R_0_0", "f000")
    _placeholder(spec.out, "R_0_0", "f001")  # the first task is complete before the run
    summary = run_batch(spec, tasks, LocalExecutor(1), retries=2, progress=False, task_fn=faults.always_raise)
    assert summary.skipped == [tasks[0].task_id] and len(summary.failed) == 2
    m = json.loads((tmp_path / "out" / "batch_manifest.json").read_text())
    assert m["counts"] == {"pending": 0, "done": 0, "failed": 2, "skipped": 1, "total": 3}
    for t in tasks[1:]:
        rec = m["tasks"][t.task_id]
        assert rec["attempts"] == 3 and "injected permanent failure" in rec["error"]
    # Rerun with a working function: only the failed tasks run; the run history grows.
    summary = run_batch(spec, tasks, LocalExecutor(1), retries=0, progress=False, task_fn=faults.placeholder_task)
    assert summary.skipped == [tasks[0].task_id] and sorted(summary.done) == sorted(t.task_id for t in tasks[1:])
    m = read_manifest(spec.out)
    assert len(m["runs"]) == 2 and m["runs"][-1]["finished"] and m["counts"]["done"] == 2
