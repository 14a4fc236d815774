"""PROX quantitative ground truth (MoSh++ pkls) -> ground_truth/ npz, with a generated SMPL-X file."""

from __future__ import annotations

import pickle
import subprocess
from pathlib import Path

import numpy as np
import pytest

from prox_drake.body.smplx import SmplxModel
from prox_drake.body.smplx_synthetic import write_fake_smplx
from prox_drake.errors import InputError
from prox_drake.io.calibration import write_cam2world
from prox_drake.io.ground_truth import read_ground_truth
from prox_drake.io.prox_gt import convert_prox_ground_truth, params_from_prox_pkl
from prox_drake.rotations import rodrigues

REPO = Path(__file__).resolve().parent.parent
PYTHON = REPO / ".venv" / "bin" / "python"
REC = "vicon_03301_01"
FRAMES = ["s001_frame_00001__00.00.00.029", "s001_frame_00002__00.00.00.062", "s001_frame_00003__00.00.00.096"]


def _pkl(rng) -> dict:
    """A MoSh/PROX-style result: float32 arrays with a batch dimension of 1."""
    return {k: v.astype(np.float32) for k, v in {
        "betas": rng.normal(size=(1, 10)), "global_orient": rng.normal(size=(1, 3)), "transl": rng.normal(size=(1, 3)),
        "body_pose": rng.normal(size=(1, 63)) * 0.3, "left_hand_pose": rng.normal(size=(1, 12)),
        "right_hand_pose": rng.normal(size=(1, 12)), "jaw_pose": rng.normal(size=(1, 3)) * 0.1,
        "leye_pose": np.zeros((1, 3)), "reye_pose": np.zeros((1, 3)), "expression": rng.normal(size=(1, 10)),
    }.items()}


def _expected_vertices(model: SmplxModel, res: dict, X: np.ndarray) -> np.ndarray:
    """Our model's forward at the pkl's parameters, set by hand, moved by X (4x4)."""
    p = model.rest_params(res["betas"][0].astype(float))
    p.global_rotation = res["global_orient"][0].astype(float)
    p.translation = res["transl"][0].astype(float)
    p.pose[1:22] = res["body_pose"][0].reshape(21, 3)
    p.pose[22], p.pose[23], p.pose[24] = res["jaw_pose"][0], res["leye_pose"][0], res["reye_pose"][0]
    p.extra["expression"] = res["expression"][0].astype(float)
    p.extra["left_hand_pca"] = res["left_hand_pose"][0].astype(float)
    p.extra["right_hand_pca"] = res["right_hand_pose"][0].astype(float)
    return model.forward(p).vertices @ X[:3, :3].T + X[:3, 3]


@pytest.fixture(scope="module")
def prox(tmp_path_factory):
    root = tmp_path_factory.mktemp("proxq")
    model_path = write_fake_smplx(root / "SMPLX_MALE.npz", 400, seed=3)
    rng = np.random.default_rng(7)
    X = np.eye(4)
    X[:3, :3] = rodrigues(np.array([0.3, -0.2, 1.1]))
    X[:3, 3] = [1.5, -0.4, 0.9]
    write_cam2world(root / "vicon2scene.json", X)
    pkls = {}
    for f in FRAMES:
        pkls[f] = _pkl(rng)
        folder = root / "fittings" / "mosh" / REC / "results" / f
        folder.mkdir(parents=True)
        with open(folder / "000.pkl", "wb") as fh:
            pickle.dump(pkls[f], fh, protocol=3)  # PROX wrote its pkls from Python 3.6 (protocol 3)
    return {"root": root, "model": SmplxModel(model_path), "model_path": model_path, "X": X, "pkls": pkls}


def test_vertices_equal_our_forward_moved_to_the_scene(prox, tmp_path):
    summary = convert_prox_ground_truth(prox["root"], prox["model"], out=tmp_path)
    assert summary.frame == "vicon" and summary.written == {REC: FRAMES} and not summary.skipped
    for f in FRAMES:
        gt = read_ground_truth(tmp_path / "ground_truth" / REC / f"{f}.npz")
        expected = _expected_vertices(prox["model"], prox["pkls"][f], prox["X"])
        assert gt.vertices.shape == (10475, 3) and gt.model == "smplx"
        assert np.max(np.abs(gt.vertices - expected)) < 1e-6
        assert gt.keypoints.shape == (25, 3) and gt.joints.shape == (55, 3)
    # The world frame: no transform.
    convert_prox_ground_truth(prox["root"], prox["model"], out=tmp_path / "w", frame="world")
    gt = read_ground_truth(tmp_path / "w" / "ground_truth" / REC / f"{FRAMES[0]}.npz")
    assert np.max(np.abs(gt.vertices - _expected_vertices(prox["model"], prox["pkls"][FRAMES[0]], np.eye(4)))) < 1e-6


def test_bad_frames_are_skipped_and_errors_name_the_file(prox, tmp_path):
    res = dict(prox["pkls"][FRAMES[0]], body_pose=np.full((1, 63), np.nan, np.float32))
    path = tmp_path / "000.pkl"
    with pytest.raises(InputError, match="body_pose.*NaN") as err:
        params_from_prox_pkl(prox["model"], res, path)
    assert str(path) in str(err.value)
    with pytest.raises(InputError, match="n_betas"):
        params_from_prox_pkl(prox["model"], dict(res, betas=np.zeros((1, 16)), body_pose=np.zeros((1, 63))), path)
    with pytest.raises(InputError, match="fittings"):
        convert_prox_ground_truth(tmp_path, prox["model"])


def test_program(prox, tmp_path):
    args = [str(PYTHON), str(REPO / "programs" / "convert_prox_gt.py"), "--prox", str(prox["root"]),
            "--model-path", str(prox["model_path"]), "--out", str(tmp_path)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"{REC}: 3 frames" in proc.stdout
    assert len(list((tmp_path / "ground_truth" / REC).glob("*.npz"))) == 3
    proc = subprocess.run(args[:3] + [str(tmp_path / "nowhere")] + args[4:], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and len(proc.stderr.strip().splitlines()) == 1
