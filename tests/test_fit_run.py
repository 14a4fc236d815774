"""Fitting recordings of a PROX-layout dataset: bad frames skipped and reported, resume, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from prox_drake.body import load_body_model
from prox_drake.fit.config import FitConfig, SolverConfig, Stage
from prox_drake.fit.run import fit_recording
from prox_drake.io import ProxDataset, read_frame_result, result_done

REPO = Path(__file__).resolve().parent.parent
QUICK_STAGES = (
    Stage("camera", free_body=False, keypoints="torso", pose_prior=0.0, depth_anchor=1e2, gn_iterations=10),
    Stage("body", pose_prior=100.0, gn_iterations=10),
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("syn")
    subprocess.run([sys.executable, str(REPO / "programs" / "make_synthetic.py"), "--out", str(root), "--seed", "11",
                    "--quick", "--frames", "3", "--no-progress"], check=True, stdout=subprocess.DEVNULL)
    ds = ProxDataset(root)
    rec = ds.recordings()[0]
    frames = ds.frames(rec)
    # Frame 2 has no person: every keypoint at zero confidence, as a detector that found nobody.
    path = ds.keypoints_path(rec, frames[1])
    data = json.loads(path.read_text())
    for person in data["people"]:
        person["pose_keypoints_2d"] = [0.0] * 75
    path.write_text(json.dumps(data))
    return ds, rec, frames


def test_bad_frame_is_reported_and_skipped_then_resume(dataset, tmp_path):
    ds, rec, frames = dataset
    model = load_body_model("anny")
    config = FitConfig(mode="rgb", stages=QUICK_STAGES, solver=SolverConfig(name="gn"))
    summary = fit_recording(ds, rec, model, config, tmp_path, progress=False)
    assert [f for f, _ in summary.failed] == [frames[1]]
    assert frames[1] in summary.failed[0][1] and "keypoints.json" in summary.failed[0][1]
    assert sorted(summary.fitted) == sorted([frames[0], frames[2]])
    assert not result_done(tmp_path, rec, frames[1])
    first = read_frame_result(tmp_path, rec, frames[0])
    assert first.model == "anny" and first.vertices.shape == (model.n_vertices, 3)
    stages = json.loads(first.metadata["stages_json"])  # per-stage report travels with the result
    assert [s["stage"] for s in stages] == ["camera", "body"]
    assert "E_J keypoints" in stages[-1]["cost_terms"] and stages[-1]["iterations"] > 0
    assert all(s["max_violation"] >= 0 and s["time"] > 0 for s in stages)
    # Gauss-Newton's per-iteration history: the start and every accepted step, ending at the stage's cost.
    assert all(len(s["history"]["cost"]) == s["iterations"] + 1 for s in stages)
    assert stages[-1]["history"]["cost"][-1] == pytest.approx(sum(stages[-1]["cost_terms"].values()), rel=1e-3)
    assert (tmp_path / rec / "config.json").is_file()
    again = fit_recording(ds, rec, model, config, tmp_path, progress=False)  # resume: nothing redone
    assert sorted(again.done_before) == sorted([frames[0], frames[2]]) and again.fitted == []
    assert read_frame_result(tmp_path, rec, frames[0]).time == first.time


def test_fit_program_runs_and_reports_errors(dataset, tmp_path):
    ds, rec, frames = dataset
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, str(REPO / "programs" / "fit.py"), "--dataset", str(ds.root), "--recording",
                          rec, "--mode", "rgb", "--solver", "gn", "--frames", "0:1", "--out", str(out), "--quiet"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert result_done(out, rec, frames[0])
    bad = subprocess.run([sys.executable, str(REPO / "programs" / "fit.py"), "--dataset", str(tmp_path / "nope"),
                          "--out", str(out)], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error:") and "nope" in bad.stderr
    assert "Traceback" not in bad.stderr
