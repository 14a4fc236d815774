"""The evaluator: library on a tiny hand-made dataset, and programs/evaluate.py end to end."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from prox_drake.eval.evaluation import (
    NOT_CONSECUTIVE,
    consecutive_runs,
    evaluate_method,
    markdown_table,
    sequence_runs,
)
from prox_drake.io.ground_truth import write_ground_truth
from prox_drake.io.results import FrameResult, result_path, write_frame_result

REPO = Path(__file__).resolve().parent.parent
PYTHON = REPO / ".venv" / "bin" / "python"
REC = "Lab_00001_01"
FRAMES = [f"s001_frame_{i:05d}__00.00.00.{33 * i:03d}" for i in range(1, 6)]
FEET = [19, 20, 21, 22, 23, 24]
FLOOR = lambda p: np.asarray(p)[:, 2]  # noqa: E731


def _gt_keypoints() -> np.ndarray:
    kp = np.zeros((25, 3))
    kp[:, 0] = np.linspace(-0.2, 0.2, 25)
    kp[:, 2] = np.linspace(1.7, 0.3, 25)
    kp[FEET, 2] = 0.0  # feet on the floor
    return kp


def make_dataset(root: Path) -> None:
    """5 GT frames of a person standing still; vertices = keypoints; feet labelled in contact."""
    kp = _gt_keypoints()
    contact = np.zeros(25, bool)
    contact[FEET] = True
    for frame in FRAMES:
        write_ground_truth(root / "ground_truth" / REC / f"{frame}.npz", kp, kp[:5], kp, contact, model="toy")


def make_results(out: Path, slide: float = 0.0, offset=(0.01, 0.0, 0.0), skip_last: bool = True) -> None:
    """Prediction = GT + offset + slide * t (x); the last frame left out (a missing result)."""
    kp = _gt_keypoints()
    frames = FRAMES[:-1] if skip_last else FRAMES
    for t, frame in enumerate(frames):
        moved = kp + offset + [slide * t, 0.0, 0.0]
        write_frame_result(out, REC, frame, FrameResult(vertices=moved, joints=moved[:5], keypoints=moved, model="toy"))


def test_consecutive_runs():
    frames = ["s001_frame_00002__a", "s001_frame_00004__b", "s001_frame_00006__c", "s001_frame_00010__d"]
    assert consecutive_runs(frames) == ([[0, 1, 2], [3]], 2)


def test_sequence_runs_by_number_and_timestamp():
    # Frames 1-4 at 30 fps, then frame 5 stamped 0.5 s later (a dropped stretch): two runs.
    stamps = ["00.00.00.033", "00.00.00.067", "00.00.00.100", "00.00.00.133", "00.00.00.633"]
    frames = [f"s001_frame_{i:05d}__{t}" for i, t in enumerate(stamps, start=1)]
    runs = sequence_runs(frames, fps=30.0)
    assert runs.runs == [[0, 1, 2, 3], [4]] and runs.timestamps
    assert runs.dt[0] == pytest.approx(1 / 30)  # within 10 % of the nominal step: the nominal step
    # Every 6th frame stamped 0.2 s apart (a subsampled recording): the timestamps give h.
    sub = [f"s001_frame_{1 + 6 * i:05d}__00.00.00.{200 * i:03d}" for i in range(4)]
    assert sequence_runs(sub, fps=30.0).runs == [[0, 1, 2, 3]] and sequence_runs(sub, 30.0).dt[0] == pytest.approx(0.2)
    # A still recording: unrelated poses, no run longer than one frame.
    assert sequence_runs(frames, still=True).runs == [[0], [1], [2], [3], [4]]


def test_still_recording_gets_no_jitter(tmp_path):
    make_dataset(tmp_path / "data")
    make_results(tmp_path / "out", slide=0.01)
    (tmp_path / "data" / "ground_truth" / REC / "meta.json").write_text(json.dumps({"action": "still"}))
    report = evaluate_method(tmp_path / "data", tmp_path / "out", sdf_for_scene=lambda scene: FLOOR)
    s = report["summary"]
    assert s["jitter"] is None and s["skating"] is None and s["jitter_note"] == NOT_CONSECUTIVE
    assert s["pje"] == pytest.approx(25.0)  # the per-frame metrics are unaffected
    assert NOT_CONSECUTIVE in markdown_table({"methods": {"still": report}})


def test_physical_metrics_without_ground_truth(tmp_path):
    make_results(tmp_path / "out", slide=0.01, offset=(0.0, 0.0, -0.02))  # sunk 2 cm, feet sliding 1 cm/frame
    report = evaluate_method(tmp_path / "nothing", tmp_path / "out", sdf_for_scene=lambda scene: FLOOR)
    s = report["summary"]
    assert not report["ground_truth"] and s["n_frames"] == 4 and s["pje"] is None
    assert s["pen_max_mm"] == pytest.approx(20.0) and s["pen_deep_share"] == 1.0 and s["contact_frames"] == 1.0
    assert s["contact_share"] == pytest.approx(6 / 25)  # the six foot points of 25 touch (sunk)
    assert s["jitter"] == pytest.approx(0.0, abs=1e-9)
    assert s["skating"] == pytest.approx(0.01 * 30)  # foot keypoints in contact from the predicted vertices
    table = markdown_table({"methods": {"sunk": report}})
    assert table.splitlines()[0].startswith("| method | frames | pen. mean mm | pen. deepest mm")


def test_library_with_a_fake_floor_sdf(tmp_path):
    make_dataset(tmp_path / "data")
    make_results(tmp_path / "sliding", slide=0.01)
    make_results(tmp_path / "sunk", offset=(0.0, 0.0, -0.02))
    report = evaluate_method(tmp_path / "data", tmp_path / "sliding", sdf_for_scene=lambda scene: FLOOR)
    s = report["summary"]
    assert s["n_frames"] == 4 and s["n_missing"] == 1 and report["missing"] == [f"{REC}/{FRAMES[-1]}"]
    assert s["pje"] == pytest.approx(np.mean([10, 20, 30, 40]))  # 10 mm + 10 mm per frame
    assert s["v2v"] == pytest.approx(s["pje"])
    assert s["p_pje"] == pytest.approx(0.0, abs=1e-6) and s["p_v2v"] == pytest.approx(0.0, abs=1e-6)
    assert s["jitter"] == pytest.approx(0.0, abs=1e-9)  # constant velocity
    assert s["gt_jitter"] == pytest.approx(0.0, abs=1e-9)  # standing still
    assert s["skating"] == pytest.approx(0.01 * 30)  # feet slide 1 cm per frame at 30 fps
    assert s["pen_max_mm"] == 0.0 and s["pen_deep_share"] == 0.0
    assert s["contact_recall"] == 1.0 and s["false_contact"] == 0.0
    sunk = evaluate_method(tmp_path / "data", tmp_path / "sunk", sdf_for_scene=lambda scene: FLOOR)["summary"]
    assert sunk["pen_max_mm"] == pytest.approx(20.0) and sunk["pen_deep_share"] == 1.0
    assert sunk["pen_mean_mm"] == pytest.approx(20.0) and sunk["skating"] == pytest.approx(0.0)
    table = markdown_table({"methods": {"sliding": report}})
    assert table.splitlines()[2].startswith("| sliding | 4 | 25.0 |")


def test_bad_result_is_reported_and_skipped(tmp_path):
    make_dataset(tmp_path / "data")
    make_results(tmp_path / "out")
    bad = result_path(tmp_path / "out", REC, FRAMES[1])
    bad.write_bytes(b"broken")
    report = evaluate_method(tmp_path / "data", tmp_path / "out")
    assert report["summary"]["n_frames"] == 3 and len(report["errors"]) == 1
    assert str(bad) in report["errors"][0]
    # The gap splits the sequence into runs [0] and [2, 3]: skating from one pair only.
    assert report["sequences"][REC]["runs"] == 2


def _run(*args):
    return subprocess.run([str(PYTHON), str(REPO / "programs" / "evaluate.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def test_program_end_to_end(tmp_path):
    make_dataset(tmp_path / "data")
    make_results(tmp_path / "a")
    make_results(tmp_path / "b", slide=0.01, skip_last=False)
    out = tmp_path / "report" / "eval.json"
    proc = _run("--dataset", tmp_path / "data", "--results", tmp_path / "a", "--method", "offset",
                "--results", tmp_path / "b", "--method", "sliding", "--json", out, "--no-scene")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    a, b = report["methods"]["offset"]["summary"], report["methods"]["sliding"]["summary"]
    assert a["pje"] == pytest.approx(10.0) and a["v2v"] == pytest.approx(10.0)
    assert a["n_missing"] == 1 and b["n_missing"] == 0 and b["n_frames"] == 5
    assert b["pje"] == pytest.approx(30.0) and b["skating"] == pytest.approx(0.3)
    assert a["pen_max_mm"] is None and a["contact_recall"] is None  # --no-scene
    assert set(report["methods"]["offset"]["per_frame"][REC]) == set(FRAMES[:-1])
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith("| method | frames | PJE mm")
    assert lines[2].startswith("| offset | 4 | 10.0 | 10.0 |") and lines[3].startswith("| sliding | 5 | 30.0 |")
    # Several folders after one flag, default names = folder names.
    proc = _run("--dataset", tmp_path / "data", "--results", tmp_path / "a", tmp_path / "b", "--json", out, "--no-scene")
    assert proc.returncode == 0, proc.stderr
    assert list(json.loads(out.read_text())["methods"]) == ["a", "b"]


@pytest.mark.parametrize("case", ["no_dataset", "no_results", "name_count", "scene_missing"])
def test_program_errors_are_one_line(tmp_path, case):
    make_dataset(tmp_path / "data")
    make_results(tmp_path / "a")
    args = ["--dataset", tmp_path / "data", "--results", tmp_path / "a", "--json", tmp_path / "r.json"]
    if case == "no_dataset":  # no --dataset and no config.json naming one: the scene needs it
        args = args[2:]
    elif case == "no_results":  # a dataset without ground truth and a results folder without results
        args[1] = tmp_path / "empty"
        args[3] = tmp_path / "empty"
        (tmp_path / "empty").mkdir()
        args.append("--no-scene")
    elif case == "name_count":
        args += ["--method", "x", "--method", "y", "--no-scene"]
    proc = _run(*args)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "r.json").exists()
    if case == "no_dataset":
        assert "--dataset" in proc.stderr
    if case == "no_results":
        assert "no <rec>/results/" in proc.stderr


def test_with_the_scene_modules_sdf_grid(tmp_path):
    """Integration with prox_drake.scene.SDFGrid.load_prox (skipped while that module is absent)."""
    scene = pytest.importorskip("prox_drake.scene")
    if not hasattr(scene, "SDFGrid"):
        pytest.skip("prox_drake.scene.SDFGrid not available yet")
    from prox_drake.eval.evaluation import evaluate

    make_dataset(tmp_path / "data")
    make_results(tmp_path / "sunk", offset=(0.0, 0.0, -0.02))
    # A floor z = 0 as a PROX SDF: values[i, j, k] = z_k on 4 corner samples per axis (exact for a plane).
    sdf_dir = tmp_path / "data" / "sdf"
    sdf_dir.mkdir()
    z = np.linspace(-0.5, 2.5, 4)
    np.save(sdf_dir / "Lab_sdf.npy", np.broadcast_to(z, (4, 4, 4)).astype(np.float32).ravel())
    (sdf_dir / "Lab.json").write_text(json.dumps({"min": [-1, -1, -0.5], "max": [1, 1, 2.5], "dim": 4}))
    report = evaluate(tmp_path / "data", {"sunk": tmp_path / "sunk"}, use_scene=True)
    s = report["methods"]["sunk"]["summary"]
    assert s["pen_max_mm"] == pytest.approx(20.0, abs=1e-4) and s["pen_deep_share"] == 1.0
