"""Run integrity (issue #20): a failing frame fails alone, with its reason; implausible results
are failures, not finished frames; a frame's files become visible together, even under kill -9;
one run per output; the same exit codes and one-line errors in every program."""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from prox_drake.body import load_body_model
from prox_drake.errors import InputError, LockedError
from prox_drake.fit import checks
from prox_drake.fit import run as run_mod
from prox_drake.fit.frame import FrameFit
from prox_drake.fit.run import fit_recording, recording_lock, select_frames
from prox_drake.io import ProxDataset, read_frame_result, read_ground_truth, result_done
from prox_drake.io.results import (
    check_frame_name,
    failure_path,
    frame_dir,
    frame_status,
    mesh_path,
    read_frame_failure,
    recover_frames,
    result_path,
    staging_dir,
)
from prox_drake.paths import REPO_ROOT

FIT = REPO_ROOT / "programs" / "fit.py"
DEEP = 100_000


def _program(name: str):
    spec = importlib.util.spec_from_file_location(f"prog_{name}", REPO_ROOT / "programs" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    from prox_drake.synth.generate import SynthConfig, generate

    root = tmp_path_factory.mktemp("integrity_syn")
    generate(SynthConfig.quick(root, seed=3, frames=4, depth=False, progress=False))
    return root


@pytest.fixture
def ds(base, tmp_path):
    """A private copy of the 4-frame dataset (tests break its files)."""
    root = tmp_path / "ds"
    shutil.copytree(base, root)
    d = ProxDataset(root)
    (rec,) = d.recordings()
    return SimpleNamespace(ds=d, root=root, rec=rec, frames=d.frames(rec), base=base)


@pytest.fixture(scope="module")
def model():
    return load_body_model("anny")


def _gt_params(model, ds, frame, dz=0.0):
    gt = np.load(ds.root / "ground_truth" / ds.rec / f"{frame}.npz")
    p = model.rest_params(gt["param_shape"])
    p.pose, p.global_rotation = gt["param_pose"].copy(), gt["param_global_rotation"].copy()
    p.translation = gt["param_translation"] + np.array([0.0, 0.0, dz])
    return p


def fake_fit(model, ds, raise_on=(), nan_on=(), dz=0.0, success=True):
    """A ``fit_frame`` stand-in answering the ground truth (plausible by construction), so the
    run's bookkeeping is tested in milliseconds; ``raise_on``/``nan_on``: frames that fail."""

    def fit_frame(model_, data, config=None):
        frame = next(f for f in ds.frames if f in data.name)
        if frame in raise_on:
            raise RuntimeError(f"injected failure in {frame}")
        p = _gt_params(model, ds, frame, dz)
        if frame in nan_on:
            p.translation = p.translation * np.nan
        return FrameFit(params=p, success=success)

    return fit_frame


def _no_traceback(text: str):
    assert "Traceback" not in text, text


# ------------------------------------------------------------------ checks (plain numpy)
def test_checks_bounds():
    up = np.array([0.0, 0.0, 1.0])
    rest = np.array([[0, 0, 0.0], [0, 0, 1.75], [0.2, 0.1, 0.9]])
    uv = np.array([[100.0 + 10 * i, 200.0 + 20 * i] for i in range(25)])
    det = np.c_[uv + 3.0, np.ones(25)]
    ok = dict(arrays={"vertices": rest}, rest_vertices=rest, body_up=up, R_WB=np.eye(3), uv=uv, depth=np.full(25, 3.0),
              detected=det, image_size=(1920, 1080))
    assert checks.check_fit(**ok) == []
    assert checks.extent_along(rest, up) == pytest.approx(1.75)
    inf = rest + np.array([np.inf, 0.0, 0.0])
    assert "non-finite values in vertices" in checks.check_fit(**{**ok, "arrays": {"vertices": inf}})[0]
    assert "stature 0.48 m" in checks.check_fit(**{**ok, "rest_vertices": rest * 0.48 / 1.75})[0]
    assert "stature" in checks.check_fit(**{**ok, "rest_vertices": rest * 1.4})[0]
    flip = np.diag([1.0, -1.0, -1.0])  # 180 deg about x: upside down
    assert checks.tilt_deg(flip, up) == pytest.approx(180.0)
    assert "upside down" in checks.check_fit(**{**ok, "R_WB": flip})[0]
    lying = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # 90 deg: lying is plausible
    assert checks.check_fit(**{**ok, "R_WB": lying}) == []
    box = (np.zeros(3), np.full(3, 3.0))
    inside = dict(ok, scene_box=box, vertices_W=rest + 1.0)
    assert checks.check_fit(**inside) == []
    far = dict(ok, scene_box=box, vertices_W=rest + np.array([0, 4.2, 0]))
    assert "outside the scene's bounding box" in checks.check_fit(**far)[0]
    assert "reprojection" in checks.check_fit(**{**ok, "detected": np.c_[uv + 150, np.ones(25)]})[0]
    # All detections on one pixel: any error exceeds 30 % of a zero-size person.
    one = np.c_[np.full((25, 2), 500.0), np.ones(25)]
    assert "reprojection" in checks.check_fit(**{**ok, "detected": one})[0]
    assert checks.reprojection_error(uv, np.full(25, -1.0), det)[0] == np.inf  # behind the camera
    # Detections and body 5,000 px off the image: consistent with each other, not in the picture.
    off = {**ok, "uv": uv + 5000, "detected": np.c_[uv + 5003, np.ones(25)]}
    assert checks.check_fit(**off) == ["the fitted body projects outside the image (0% of its 25 confident keypoints "
                                       "inside, at least 50% needed)"]
    assert checks.inside_image_fraction(uv, np.full(25, 3.0), np.ones(25, bool), (1920, 1080)) == 1.0
    low = det.copy()
    low[:, 2] = 0.1  # nothing confident: no reprojection verdict
    assert checks.check_fit(**{**ok, "detected": low}) == []


# ------------------------------------------------------------------ names and selections
def test_frame_selection_and_names(ds, tmp_path):
    frames = ds.frames
    assert select_frames(frames, "1:3") == frames[1:3]
    for spec, text in (("1:2:3:4", "expected 'a:b'"), ("a:b", "integers"), ("10:20", "selects no frame"),
                       ("0:4:0", "step"), (",", "names no frame"), ("nope", "not in the recording")):
        with pytest.raises(InputError, match=text):
            select_frames(frames, spec)
    for bad in ("..", ".", "", "a/b", "a\\b"):
        with pytest.raises(InputError, match="invalid frame name"):
            frame_dir(tmp_path, "rec", bad)
    assert check_frame_name("s001_frame_00001__00.00.00.033") == "s001_frame_00001__00.00.00.033"
    with pytest.raises(InputError, match="invalid recording name"):
        result_path(tmp_path, "..", "f")
    (ds.root / "keypoints" / ds.rec / ".._keypoints.json").write_text("{}")
    with pytest.raises(InputError, match=r"\.\._keypoints\.json.*invalid frame name"):
        ds.ds.frames(ds.rec)


def _main(capsys, argv, program="fit"):
    code = _program(program).main([str(a) for a in argv])
    captured = capsys.readouterr()
    _no_traceback(captured.err)
    return code, captured.out, captured.err


def test_usage_errors_exit_2_one_line(ds, tmp_path, capsys):
    base = ["--dataset", ds.root, "--mode", "rgb", "--quiet"]
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [(["--frames", "1:2:3:4", "--out", tmp_path / "o"], "1:2:3:4"),
             (["--frames", "x:y", "--out", tmp_path / "o"], "integers"),
             (["--frames", "10:20", "--out", tmp_path / "o"], "selects no frame of the 4"),
             (["--out", a_file], "a_file: --out is not a folder")]
    for extra, text in cases:
        code, _, err = _main(capsys, base + extra)
        assert code == 2 and err.startswith("error:") and text in err and err.count("\n") == 1, err
    (ds.root / "keypoints" / ds.rec / ".._keypoints.json").write_text("{}")
    code, _, err = _main(capsys, base + ["--out", tmp_path / "o"])
    assert code == 2 and ".._keypoints.json" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_out_under_a_file_is_one_line_exit_2(ds, tmp_path, capsys, monkeypatch, model):
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds))
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    code, _, err = _main(capsys, ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", a_file / "sub"])
    assert code == 2 and err.startswith("error:") and "a_file" in err and err.count("\n") == 1, err
    # Unwritable (a permission error: root ignores chmod, so the OS call is made to refuse).
    real_open = os.open

    def refuse(path, *a, **k):
        if str(path).startswith(str(tmp_path / "ro")):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", refuse)
    code, _, err = _main(capsys, ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", tmp_path / "ro"])
    assert code == 2 and "Permission denied" in err and err.count("\n") == 1, err


# ------------------------------------------------------------------ per-frame failures
def _deep_json(path: Path):
    path.write_text("[" * DEEP + "]" * DEEP)


def test_deep_json_fails_its_frame_only_real_fit(ds, tmp_path):
    """End to end (subprocess, real optimiser): the other frames are fitted, the bad one is
    failed with its file and reason, exit 1, no traceback."""
    bad = ds.frames[1]
    _deep_json(ds.ds.keypoints_path(ds.rec, bad))
    out = tmp_path / "out"
    cmd = [sys.executable, str(FIT), "--dataset", str(ds.root), "--mode", "rgb", "--out", str(out), "--quiet"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    _no_traceback(run.stderr + run.stdout)
    assert run.returncode == 1, run.stdout + run.stderr
    assert f"failed {bad}: " in run.stdout and f"{bad}_keypoints.json" in run.stdout
    for f in ds.frames:
        assert result_done(out, ds.rec, f) == (f != bad)
    record = read_frame_failure(out, ds.rec, bad)
    assert f"{bad}_keypoints.json" in record["reason"] and record["stage"] == "input"
    manifest = json.loads((out / ds.rec / "run_manifest.json").read_text())
    assert manifest["frames"][bad]["status"] == "failed" and manifest["frames"][bad]["reason"] == record["reason"]
    assert manifest["counts"]["failed"] == 1 and manifest["counts"].get("done", 0) + manifest["counts"].get(
        "unsuccessful", 0) == 3
    # A rerun skips the failed frame (and still says so: exit 1); nothing is refitted.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 1 and "0 fitted" in again.stdout and "+1 failed before" in again.stdout, again.stdout


def test_any_exception_fails_its_frame_then_retry_failed(ds, tmp_path, capsys, monkeypatch, model):
    out = tmp_path / "out"
    bad = ds.frames[2]
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds, raise_on={bad}))
    argv = ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", out]
    code, stdout, _ = _main(capsys, argv)
    assert code == 1 and "RuntimeError: injected failure" in stdout
    assert [f for f in ds.frames if result_done(out, ds.rec, f)] == [f for f in ds.frames if f != bad]
    assert frame_status(out, ds.rec, bad) == "failed" and not result_path(out, ds.rec, bad).exists()
    reason = read_frame_failure(out, ds.rec, bad)["reason"]
    assert reason.startswith(str(ds.ds.keypoints_path(ds.rec, bad))) and "RuntimeError" in reason
    stamps = {f: result_path(out, ds.rec, f).stat().st_mtime_ns for f in ds.frames if f != bad}

    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds))  # the cause is gone
    code, stdout, _ = _main(capsys, argv)  # without --retry-failed: skipped, still reported
    assert code == 1 and "0 fitted" in stdout and frame_status(out, ds.rec, bad) == "failed"
    code, stdout, _ = _main(capsys, argv + ["--retry-failed"])
    assert code == 0 and "1 fitted" in stdout, stdout
    assert frame_status(out, ds.rec, bad) == "done" and not failure_path(out, ds.rec, bad).exists()
    assert all(result_path(out, ds.rec, f).stat().st_mtime_ns == t for f, t in stamps.items())  # not redone
    manifest = json.loads((out / ds.rec / "run_manifest.json").read_text())
    assert {r["status"] for r in manifest["frames"].values()} == {"done"} and len(manifest["runs"]) == 3


def test_drake_assertion_fails_the_frame_but_ctrl_c_stops_the_run(ds, tmp_path, monkeypatch, model):
    """pydrake turns a failed DRAKE_DEMAND into SystemExit("Failure at ..."): the frame's failure.
    KeyboardInterrupt stops the run, leaving no attempt count behind."""
    out = tmp_path / "out"
    safe = fake_fit(model, ds)
    f0, f1, f2 = ds.frames[:3]

    def demand(model_, data, config=None):
        if f1 in data.name:
            raise SystemExit("Failure at constraint.h:72 in Constraint(): condition '!lower_bound_.isNaN()' failed.")
        if f2 in data.name:
            raise KeyboardInterrupt
        return safe(model_, data, config)

    monkeypatch.setattr(run_mod, "fit_frame", demand)
    with pytest.raises(KeyboardInterrupt):
        fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, progress=False)
    assert result_done(out, ds.rec, f0) and frame_status(out, ds.rec, f2) == "todo"
    assert "SystemExit: Failure at constraint.h:72" in read_frame_failure(out, ds.rec, f1)["reason"]
    assert not list(out.rglob("*.attempts"))
    manifest = json.loads((out / ds.rec / "run_manifest.json").read_text())
    assert manifest["frames"][f2]["status"] == "pending" and manifest["runs"][-1]["finished"] is None


def test_nonfinite_and_unsuccessful_results(ds, tmp_path, monkeypatch, model):
    out = tmp_path / "out"
    bad = ds.frames[0]
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds, nan_on={bad}, success=False))
    summary = fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, progress=False)
    assert [f for f, _ in summary.failed] == [bad] and "non-finite values in vertices" in summary.failed[0][1]
    assert read_frame_failure(out, ds.rec, bad)["stage"] == "check" and not result_path(out, ds.rec, bad).exists()
    # Solver without success, plausible result: written, done for a plain rerun, refitted by --retry-failed.
    assert sorted(summary.unsuccessful) == sorted(ds.frames[1:])
    assert frame_status(out, ds.rec, ds.frames[1]) == "unsuccessful"
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds, success=True))
    again = fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, progress=False)
    assert again.fitted == [] and len(again.failed_before) == 1
    retry = fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, progress=False, retry_failed=True)
    assert sorted(retry.fitted) == sorted(ds.frames) and retry.all_done
    assert all(frame_status(out, ds.rec, f) == "done" for f in ds.frames)


def test_implausible_real_inputs_fail(ds, tmp_path, monkeypatch, model):
    """A person 2 % of its size (a detection the readers may accept) and a focal length of 1e300
    (the camera is monkeypatched, as the readers refuse such a file): failed with a reason (before
    or after the fit), never stored as done."""
    out = tmp_path / "out"
    f0, f1 = ds.frames[:2]
    path = ds.ds.keypoints_path(ds.rec, f0)
    data = json.loads(path.read_text())
    for person in data["people"]:
        kp = np.asarray(person["pose_keypoints_2d"], float).reshape(25, 3)
        kp[:, :2] = (kp[:, :2] - kp[:, :2].mean(0)) * 0.02 + 500.0
        person["pose_keypoints_2d"] = kp.ravel().tolist()
    path.write_text(json.dumps(data))
    summary = fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, frames=f"{f0},{f1}",
                            progress=False)
    assert [f for f, _ in summary.failed] == [f0] and str(path) in summary.failed[0][1], summary.failed
    assert f1 in summary.fitted and not result_done(out, ds.rec, f0)
    camera = ds.ds.camera(ds.ds.scene_of(ds.rec))
    camera.fx = camera.fy = 1e300
    monkeypatch.setattr(ProxDataset, "camera", lambda self, scene: camera)
    summary = fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, frames=f1, overwrite=True,
                            progress=False)
    assert [f for f, _ in summary.failed] == [f1], summary
    assert read_frame_result(out, ds.rec, f1).vertices.shape[1] == 3  # the earlier good result is kept


# ------------------------------------------------------------------ OS errors
def test_disk_full_stops_with_one_line_and_keeps_results(ds, tmp_path, capsys, monkeypatch, model):
    import prox_drake.paths as paths

    out = tmp_path / "out"
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds))
    real = paths.atomic_open
    calls = {"n": 0}

    def full(path, mode="wb"):
        if Path(path).name == "COMMIT":
            calls["n"] += 1
            if calls["n"] > 2:  # two frames fit on the disk, then it is full
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, mode)

    monkeypatch.setattr(paths, "atomic_open", full)
    code, _, err = _main(capsys, ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", out])
    assert code == 2 and err.startswith("error:") and "No space left on device" in err and err.count("\n") == 1
    done = [f for f in ds.frames if result_done(out, ds.rec, f)]
    assert done == ds.frames[:2]
    for f in done:
        r = read_frame_result(out, ds.rec, f)
        assert np.isfinite(r.vertices).all() and mesh_path(out, ds.rec, f).is_file()
    assert not list(out.rglob("*.tmp")) and not (out / ds.rec / ".staging").exists()
    monkeypatch.setattr(paths, "atomic_open", real)  # space freed: the rerun finishes
    code, stdout, _ = _main(capsys, ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", out])
    assert code == 0 and "2 fitted, 2 already done" in stdout


# ------------------------------------------------------------------ lock
def test_second_run_on_the_same_output_is_refused(ds, tmp_path, capsys, monkeypatch, model):
    out = tmp_path / "out"
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds))
    with recording_lock(out, ds.rec):
        code, _, err = _main(capsys, ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", out])
        assert code == 2 and "in use by another run" in err and f"pid {os.getpid()}" in err and err.count("\n") == 1
        with pytest.raises(LockedError):
            fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, progress=False)
    assert not any(result_done(out, ds.rec, f) for f in ds.frames)
    code, _, _ = _main(capsys, ["--dataset", ds.root, "--mode", "rgb", "--quiet", "--out", out])
    assert code == 0  # released with the holder


def test_lock_across_processes(tmp_path):
    """flock between processes: a child holding the lock makes this process refuse."""
    ready = tmp_path / "ready"
    code = ("import sys, time; from prox_drake.fit.run import recording_lock\n"
            f"with recording_lock({str(tmp_path)!r}, 'rec'):\n"
            f"    open({str(ready)!r}, 'w').close(); time.sleep(30)\n")
    child = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 30
        while not ready.exists():
            assert child.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        with pytest.raises(LockedError, match=f"pid {child.pid}"):
            with recording_lock(tmp_path, "rec"):
                pass
    finally:
        child.kill()
        child.wait()
    with recording_lock(tmp_path, "rec"):  # a killed holder leaves no stale lock
        pass


# ------------------------------------------------------------------ kill -9 during --overwrite
_MUTATIONS = ("replace", "rename", "unlink", "rmdir", "mkdir")


def _run_killed_at(k: int, fn) -> int:
    """Run ``fn`` in a forked child that dies (``os._exit(137)``, as kill -9) just before its
    k-th file-system mutation; returns the number of mutations when it was not killed."""
    counter = Path(os.environ.get("TMPDIR", "/tmp")) / f"mutations.{os.getpid()}.{k}"
    pid = os.fork()
    if pid == 0:  # child
        try:
            n = [0]
            for name in _MUTATIONS:
                real = getattr(os, name)

                def wrapped(*a, _real=real, **kw):
                    n[0] += 1
                    if n[0] == k:
                        os._exit(137)
                    return _real(*a, **kw)

                setattr(os, name, wrapped)
            fn()
            counter.write_text(str(n[0]))
            os._exit(0)
        except BaseException:  # noqa: BLE001 - anything else is a test failure, reported by the code
            os._exit(3)
    deadline = time.monotonic() + 60
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            pytest.fail(f"child killed at step {k} hung")
        time.sleep(0.01)
    code = os.waitstatus_to_exitcode(status)
    assert code in (0, 134, 137), f"child failed (exit {code}) at step {k}"
    if code == 0:
        n = int(counter.read_text())
        counter.unlink()
        return n
    return -1


def _frame_state(out, rec, frame, old, new):
    """'old' / 'new': the npz, the ply and the pkl all of the same write."""
    import trimesh

    r = read_frame_result(out, rec, frame)
    ply = trimesh.load(mesh_path(out, rec, frame), process=False)
    assert np.allclose(ply.vertices, r.vertices, atol=1e-6), f"{frame}: mesh and npz of different writes"
    tz = float(r.params["translation"][2])
    state = "old" if abs(tz - old[frame]) < 1e-9 else "new" if abs(tz - new[frame]) < 1e-9 else "?"
    assert state != "?"
    return state


def test_kill_at_every_write_step_of_overwrite(ds, tmp_path, monkeypatch, model):
    frames = ds.frames[:2]
    spec = ",".join(frames)
    cfg = run_mod.FitConfig(mode="rgb")
    template = tmp_path / "template"
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds))
    fit_recording(ds.ds, ds.rec, model, cfg, template, frames=spec, progress=False)
    old = {f: float(read_frame_result(template, ds.rec, f).params["translation"][2]) for f in frames}
    new = {f: old[f] + 0.05 for f in frames}
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds, dz=0.05))
    monkeypatch.setattr(np, "savez_compressed", np.savez)  # speed only: zlib took half of each write

    def overwrite(out):
        return lambda: fit_recording(ds.ds, ds.rec, model, cfg, out, frames=spec, overwrite=True, progress=False)

    probe = tmp_path / "probe"
    shutil.copytree(template, probe)
    steps = _run_killed_at(0, overwrite(probe))
    assert steps > 10, steps
    seen = set()
    for k in range(1, steps + 1):
        out = tmp_path / f"k{k}"
        shutil.copytree(template, out)
        assert _run_killed_at(k, overwrite(out)) == -1
        # Before any recovery: every frame a reader calls done is a complete old or new result.
        for f in frames:
            if result_done(out, ds.rec, f):
                _frame_state(out, ds.rec, f, old, new)
        recover_frames(out, ds.rec)
        states = tuple(_frame_state(out, ds.rec, f, old, new) for f in frames)  # all complete after recovery
        assert all(result_done(out, ds.rec, f) for f in frames)
        assert not list(out.rglob("*.tmp")) and not (out / ds.rec / ".staging").exists()
        seen.add(states)
        # The rerun completes: nothing left to do, every frame done.
        summary = fit_recording(ds.ds, ds.rec, model, cfg, out, frames=spec, progress=False)
        assert summary.fitted == [] and summary.all_done
        shutil.rmtree(out)
    assert seen == {("old", "old"), ("new", "old"), ("new", "new")}, seen  # every boundary was crossed


def test_stale_temporaries_removed_at_start(ds, tmp_path, monkeypatch, model):
    out = tmp_path / "out"
    monkeypatch.setattr(run_mod, "fit_frame", fake_fit(model, ds))
    f0, f1 = ds.frames[:2]
    fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, frames=f0, progress=False)
    stale = [frame_dir(out, ds.rec, f0) / ".000.npz.abc.tmp", mesh_path(out, ds.rec, f0).parent / ".000.ply.x.tmp",
             out / ds.rec / ".config.json.y.tmp"]
    for p in stale:
        p.write_bytes(b"partial")
    uncommitted = staging_dir(out, ds.rec, f1)
    uncommitted.mkdir(parents=True)
    (uncommitted / "000.npz").write_bytes(b"partial")
    counts = recover_frames(out, ds.rec)
    assert counts == {"rolled_forward": 0, "discarded": 1, "tmp_removed": 3, "crashed": 0}
    for p in stale:
        p.write_bytes(b"partial")
    summary = fit_recording(ds.ds, ds.rec, model, run_mod.FitConfig(mode="rgb"), out, progress=False)
    assert summary.recovered["tmp_removed"] == 3 and not list(out.rglob("*.tmp"))
    assert sorted(p.name for p in frame_dir(out, ds.rec, f0).iterdir()) == ["000.npz"]


def test_a_frame_that_kills_the_process_twice_is_failed_then_skipped(ds, tmp_path, monkeypatch, model):
    """A crash Python cannot catch (a Drake assertion aborts; the OOM killer) would stop every
    rerun at the same frame: after two deaths on it the frame is failed and the run goes on."""
    out = tmp_path / "out"
    cfg = run_mod.FitConfig(mode="rgb")
    bad = ds.frames[1]
    safe = fake_fit(model, ds)

    def aborting(model_, data, config=None):
        if bad in data.name:
            os._exit(134)  # as abort() after "Failure at ... condition ... failed"
        return safe(model_, data, config)

    monkeypatch.setattr(run_mod, "fit_frame", aborting)
    run_all = lambda: fit_recording(ds.ds, ds.rec, model, cfg, out, progress=False)  # noqa: E731
    assert _run_killed_at(0, run_all) == -1  # died at the bad frame
    assert result_done(out, ds.rec, ds.frames[0]) and frame_status(out, ds.rec, bad) == "todo"  # one death: retried
    assert _run_killed_at(0, run_all) == -1  # died again
    summary = run_all()
    assert [f for f, _ in summary.failed_before] == [bad] and "died 2 times" in summary.failed_before[0][1]
    assert summary.recovered["crashed"] == 1 and read_frame_failure(out, ds.rec, bad)["stage"] == "crash"
    assert sorted(summary.fitted) == sorted(ds.frames[2:])
    monkeypatch.setattr(run_mod, "fit_frame", safe)  # fixed: --retry-failed fits it
    retry = fit_recording(ds.ds, ds.rec, model, cfg, out, progress=False, retry_failed=True)
    assert retry.fitted == [bad] and retry.all_done
    assert sorted(p.name for p in frame_dir(out, ds.rec, bad).iterdir()) == ["000.npz"]


# ------------------------------------------------------------------ sequences
def test_sequence_window_exception_fails_its_frames_only(ds, tmp_path, monkeypatch, model):
    from prox_drake.fit import run_sequence as rs
    from prox_drake.fit.sequence import SequenceConfig

    def seed(model_, data, cfg, init, previous, times=None):
        return [_gt_params(model, ds, next(f for f in ds.frames if d is not None and f in d.name)) if d is not None
                else model.rest_params() for d in data]

    def fit_window(model_, data, seed_, cfg, pinned=None, shape=None, tracked=None, times=None):
        if any(d is not None and ds.frames[0] in d.name for d in data):
            raise np.linalg.LinAlgError("injected singular matrix")
        report = SimpleNamespace(solver="gn", status="converged", success=True, iterations=3, time=0.1, cost_terms={},
                                 max_violation=0.0, violated=[])
        return seed_, report

    monkeypatch.setattr(rs, "seed_window", seed)
    monkeypatch.setattr(rs, "tracked_seeds", lambda *a, **k: {})
    monkeypatch.setattr(rs, "fit_window_candidates", fit_window)
    cfg = SequenceConfig(frame=run_mod.FitConfig(mode="rgb"), window=3, overlap=1)
    out = tmp_path / "out"
    summary = rs.fit_recording_sequence(ds.ds, ds.rec, model, cfg, out, progress=False)
    first = rs.window_plan(len(ds.frames), 3, 1)[0]
    failed_frames = ds.frames[first[2]:first[3]]
    assert sorted(f for f, _ in summary.failed) == sorted(failed_frames)
    assert all("LinAlgError: injected singular matrix" in why for _, why in summary.failed)
    assert sorted(summary.fitted) == sorted(set(ds.frames) - set(failed_frames))
    assert all(frame_status(out, ds.rec, f) == ("failed" if f in failed_frames else "done") for f in ds.frames)
    again = rs.fit_recording_sequence(ds.ds, ds.rec, model, cfg, out, progress=False)
    assert again.fitted == [] and len(again.failed_before) == len(failed_frames)


# ------------------------------------------------------------------ batch
class InlineExecutor:
    """Runs tasks in this process, as the local pool would (no retries needed here)."""

    name = "inline"

    def share(self, payload):
        return payload

    def run(self, fn, jobs, retries=2):
        from prox_drake.batch.executors import Outcome

        for key, args in jobs:
            try:
                yield Outcome(key, fn(*args))
            except Exception as exc:
                yield Outcome(key, error=f"{type(exc).__name__}: {exc}")

    def close(self):
        pass


def test_batch_chunk_keeps_good_frames_and_names_the_bad_one(ds, tmp_path):
    """Real fits in a batch task: the 100,000-deep keypoint file fails its frame only; the
    manifest names it; a rerun skips it and still reports it; the exit code is 1."""
    from prox_drake.batch.driver import plan_tasks, run_batch
    from prox_drake.batch.tasks import BatchSpec

    bad = ds.frames[1]
    _deep_json(ds.ds.keypoints_path(ds.rec, bad))
    out = tmp_path / "out"
    spec = BatchSpec(dataset=str(ds.root), out=str(out), config=run_mod.FitConfig(mode="rgb"))
    tasks = plan_tasks(ds.ds, [ds.rec], "0:3", chunk_size=3)
    summary = run_batch(spec, tasks, InlineExecutor(), progress=False)
    (task,) = tasks
    assert summary.failed == [task.task_id] and summary.frames_failed == 1 and summary.frames_fitted == 2
    manifest = json.loads((out / "batch_manifest.json").read_text())
    record = manifest["tasks"][task.task_id]
    assert list(record["frame_errors"]) == [bad] and f"{bad}_keypoints.json" in record["frame_errors"][bad]
    assert bad in record["error"] and sorted(record["fitted"]) == sorted({ds.frames[0], ds.frames[2]})
    assert [result_done(out, ds.rec, f) for f in ds.frames[:3]] == [True, False, True]
    assert frame_status(out, ds.rec, bad) == "failed"
    again = run_batch(spec, tasks, InlineExecutor(), progress=False)
    assert again.failed == [task.task_id] and again.frames_fitted == 0
    assert "earlier run" in json.loads((out / "batch_manifest.json").read_text())["tasks"][task.task_id]["error"]
    shutil.copy(ProxDataset(ds.base).keypoints_path(ds.rec, bad), ds.ds.keypoints_path(ds.rec, bad))  # repaired
    retry_spec = BatchSpec(dataset=str(ds.root), out=str(out), config=run_mod.FitConfig(mode="rgb"), retry_failed=True)
    retried = run_batch(retry_spec, tasks, InlineExecutor(), progress=False)
    assert retried.done == [task.task_id] and retried.frames_fitted == 1 and frame_status(out, ds.rec, bad) == "done"


def test_fit_batch_exit_codes(ds, tmp_path, capsys):
    from prox_drake.batch.cli import main

    out = tmp_path / "out"
    with recording_lock(out, ds.rec):
        code = main(["--dataset", str(ds.root), "--out", str(out), "--mode", "rgb", "--quiet", "--executor", "local",
                     "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "in use by another run" in err and err.count("\n") == 1
    for extra, text in ((["--frames", "1:2:3:4"], "1:2:3:4"), (["--frames", "10:20"], "selects no frame")):
        code = main(["--dataset", str(ds.root), "--out", str(out), "--quiet", *extra])
        err = capsys.readouterr().err
        assert code == 2 and text in err and err.count("\n") == 1
    a_file = tmp_path / "f"
    a_file.write_text("")
    code = main(["--dataset", str(ds.root), "--out", str(a_file), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "--out is not a folder" in err


# ------------------------------------------------------------------ the other programs
@pytest.mark.parametrize("program", ["fit", "fit_batch", "evaluate", "make_sdf", "make_synthetic", "demo"])
def test_help_documents_the_exit_status(program, capsys):
    with pytest.raises(SystemExit) as exit_:
        _program(program).main(["--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "Exit status: 0 all" in text and "1 some frames" in text and "2 bad usage or input" in text


def test_os_errors_of_the_other_programs_are_one_line(ds, tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    (tmp_path / "a_dir").mkdir()
    mesh = ds.ds.scene_mesh_path(ds.ds.scene_of(ds.rec))
    cases = [("evaluate", ["--dataset", ds.root, "--results", ds.root, "--json", tmp_path / "a_dir", "--no-scene"],
              f"{tmp_path / 'a_dir'}: Is a directory"),
             ("make_sdf", [mesh, "--dim", "8", "--out", a_file / "sdf", "--no-cache", "--quiet"], "Not a directory"),
             ("make_synthetic", ["--out", a_file / "syn", "--quick", "--no-progress"], "Not a directory")]
    for program, argv, text in cases:
        code, _, err = _main(capsys, argv, program)
        assert code == 2 and err.startswith("error:") and text in err and err.count("\n") == 1, (program, err)
