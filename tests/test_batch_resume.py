"""Kill a batch run mid-way (SIGKILL to the driver, as a crash would; its workers follow) and
rerun it: every frame ends with exactly one complete result, nothing temporary is
left behind, and work finished before the kill is not recomputed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from prox_drake.io import ProxDataset, read_frame_result
from prox_drake.io.results import result_path
from prox_drake.paths import REPO_ROOT

FIT_BATCH = REPO_ROOT / "programs" / "fit_batch.py"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from prox_drake.synth.generate import SynthConfig, generate

    root = tmp_path_factory.mktemp("batch_resume_syn")
    generate(SynthConfig.quick(root, seed=9, frames=6, depth=False, progress=False))
    return root


def _cmd(dataset: Path, out: Path) -> list[str]:
    return [sys.executable, str(FIT_BATCH), "--dataset", str(dataset), "--out", str(out), "--mode", "rgb",
            "--solver", "gn", "--chunk-size", "2", "--workers", "1", "--executor", "local", "--quiet"]


def _manifest(out: Path) -> dict:
    try:
        return json.loads((out / "batch_manifest.json").read_text())
    except (OSError, ValueError):
        return {}


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")  # a zombie has exited


def _stamp(path: Path) -> tuple[int, float]:
    return path.stat().st_mtime_ns, read_frame_result(path).time


def test_kill_mid_batch_then_resume(dataset, tmp_path):
    ds = ProxDataset(dataset)
    (rec,) = ds.recordings()
    frames = ds.frames(rec)
    out = tmp_path / "out"
    proc = subprocess.Popen(_cmd(dataset, out), start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while _manifest(out).get("counts", {}).get("done", 0) < 1:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "no task finished in time"
            time.sleep(0.1)
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # the driver only, as a crash would
        proc.wait()
    before = _manifest(out)
    # Its orphaned worker notices and exits instead of fitting on next to the rerun.
    worker_pid = int(next(r for r in before["tasks"].values() if r["status"] == "done")["worker"].split(":")[1])
    deadline = time.monotonic() + 10
    while _alive(worker_pid):
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("the worker outlived the killed driver")
        time.sleep(0.1)
    finished = [tid for tid, r in before["tasks"].items() if r["status"] == "done"]
    assert 1 <= len(finished) < len(before["tasks"])  # killed mid-batch
    # Frames with results at the kill (finished tasks, maybe a frame of the running one).
    stamps = {f: _stamp(result_path(out, rec, f)) for f in frames if result_path(out, rec, f).is_file()}
    assert 2 <= len(stamps) < len(frames)
    # What a kill during a write leaves: a temporary file next to where the npz would go.
    todo = [f for f in frames if f not in stamps]
    stale = result_path(out, rec, todo[0]).parent / ".000.npz.killed.tmp"
    stale.parent.mkdir(parents=True, exist_ok=True)
    stale.write_bytes(b"PK\x03\x04 truncated")

    rerun = subprocess.run(_cmd(dataset, out), capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr

    assert not list(out.rglob("*.tmp"))
    for f in frames:  # exactly one complete result per frame
        folder = result_path(out, rec, f).parent
        assert sorted(p.name for p in folder.iterdir()) == ["000.npz"]
        r = read_frame_result(folder / "000.npz")
        assert r.vertices.shape[1] == 3 and np.isfinite(r.vertices).all()
    for f, stamp in stamps.items():  # done before the kill: not recomputed
        assert _stamp(result_path(out, rec, f)) == stamp
    after = _manifest(out)
    assert all(after["tasks"][tid]["status"] == "skipped" for tid in finished)
    assert all(r["status"] in ("done", "skipped") for r in after["tasks"].values())
    assert sum(len(r.get("fitted", [])) for r in after["tasks"].values() if r["status"] == "done") == len(todo)
    assert len(after["runs"]) == 2 and after["runs"][0]["finished"] is None  # the killed run never finished
