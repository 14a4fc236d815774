"""``programs/convert_results.py`` / ``io.convert``: npz -> PROX pkl -> npz round trip (the
vertices come back within 1e-5 m), npz -> ply, the camera from the results' config.json, and
one-line errors with exit status 2.  SMPL-X on a generated file (never a licensed one)."""

from __future__ import annotations

import importlib.util
import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from prox_drake.body.smplx import SmplxModel
from prox_drake.body.smplx_synthetic import write_fake_smplx
from prox_drake.io import FrameResult, read_frame_result, write_frame_result
from prox_drake.io.calibration import write_cam2world
from prox_drake.io.convert import result_camera
from prox_drake.io.prox_params import smplx_prox_params
from prox_drake.io.results import PROX_PKL_KEYS, mesh_path, pkl_path, result_path
from prox_drake.rotations import rodrigues

REPO = Path(__file__).resolve().parent.parent
REC, FRAME = "SynOffice_00001_01", "s001_frame_00001__00.00.00.033"
_spec = importlib.util.spec_from_file_location("convert_results", REPO / "programs" / "convert_results.py")
convert_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(convert_results)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    return write_fake_smplx(tmp_path_factory.mktemp("smplx_conv") / "SMPLX_FAKE.npz", 400, seed=4)


@pytest.fixture(scope="module")
def model(model_file) -> SmplxModel:
    return SmplxModel(model_file)


@pytest.fixture
def fitted(tmp_path, model):
    """A results folder with one SMPL-X npz (no pkl), a dataset with the scene's cam2world,
    and the results' config.json naming that dataset (as fit_recording writes it)."""
    rng = np.random.default_rng(5)
    p = model.rest_params(rng.normal(size=10) * 0.5)
    p.pose[1:22] = rng.normal(size=(21, 3)) * 0.3
    p.global_rotation, p.translation = rng.normal(size=3), rng.normal(size=3)
    p.extra["expression"] = rng.normal(size=10) * 0.3
    X_WC = np.eye(4)
    X_WC[:3, :3], X_WC[:3, 3] = rodrigues(np.array([1.2, -0.3, 0.4])), [1.0, -2.0, 1.5]
    dataset = tmp_path / "dataset"
    write_cam2world(dataset / "cam2world" / "SynOffice.json", X_WC)
    out = tmp_path / "out"
    o = model.forward(p)
    write_frame_result(out, REC, FRAME, FrameResult(vertices=o.vertices.astype(np.float32),
                                                    joints=o.joints.astype(np.float32),
                                                    keypoints=o.keypoints.astype(np.float32), params=p.as_dict(),
                                                    model="smplx", faces=model.faces))
    (out / REC / "config.json").write_text(json.dumps({"dataset": str(dataset), "model": "smplx"}))
    return out, p, X_WC, o.vertices


def test_npz_to_pkl_to_npz_round_trip(fitted, model, model_file, tmp_path, capsys):
    out, p, X_WC, vertices = fitted
    npz = result_path(out, REC, FRAME)
    assert np.allclose(result_camera(npz), X_WC)
    assert convert_results.main([str(out), "--to", "pkl"]) == 0  # the camera from config.json
    with open(pkl_path(out, REC, FRAME), "rb") as fh:
        pkl = pickle.load(fh)
    assert set(pkl) == set(PROX_PKL_KEYS)
    expected = smplx_prox_params(model, p, X_WC)  # what a fit writes
    for key in PROX_PKL_KEYS:
        np.testing.assert_allclose(pkl[key], expected[key], atol=2e-6, err_msg=key)
    # pkl -> npz (as for PROX's own fits, camera from --dataset) into another folder: the
    # same body in W.
    conv = tmp_path / "converted"
    (out / REC / "config.json").unlink()
    assert result_camera(npz) is None
    assert convert_results.main([str(pkl_path(out, REC, FRAME)), "--to", "npz", "--model-path", str(model_file),
                                 "--out", str(conv), "--dataset", str(tmp_path / "dataset")]) == 0
    back = read_frame_result(conv, REC, FRAME)
    err = np.abs(back.vertices.astype(float) - vertices).max()
    with capsys.disabled():
        print(f"\nnpz -> pkl -> npz: vertices {err:.2e} m")
    assert err < 1e-5 and back.model == "smplx"
    assert mesh_path(conv, REC, FRAME).is_file()
    assert convert_results.main([str(pkl_path(out, REC, FRAME)), "--to", "npz", "--model-path", str(model_file),
                                 "--out", str(conv)]) == 0
    printed = capsys.readouterr().out
    assert "skipped" in printed and "no camera" in printed
    # The model-file check: a different file is refused.
    other = write_fake_smplx(tmp_path / "OTHER.npz", 400, seed=9)
    assert convert_results.main([str(out), "--to", "pkl", "--model-path", str(other)]) == 2
    assert "does not match" in capsys.readouterr().err


def test_npz_to_ply(fitted):
    out, _, _, vertices = fitted
    mesh_path(out, REC, FRAME).unlink()
    assert convert_results.main([str(out), "--to", "ply"]) == 0
    mesh = trimesh.load(mesh_path(out, REC, FRAME), process=False)
    np.testing.assert_allclose(mesh.vertices, vertices, atol=1e-6)


def test_errors_are_one_line_with_exit_2(fitted, tmp_path):
    out, *_ = fitted
    anny = tmp_path / "anny"
    write_frame_result(anny, REC, FRAME, FrameResult(vertices=np.zeros((4, 3)), joints=np.zeros((2, 3)),
                                                     keypoints=np.zeros((25, 3)), model="anny",
                                                     params={"shape": np.zeros(6), "pose": np.zeros((2, 3)),
                                                             "global_rotation": np.zeros(3),
                                                             "translation": np.zeros(3)}))
    cases = [([str(anny), "--to", "pkl"], "SMPL-X parameters"),
             ([str(out), "--to", "npz"], "--model-path"),
             ([str(tmp_path / "nothing"), "--to", "ply"], "no such file"),
             ([str(anny), "--to", "ply"], "no faces"),
             ([str(out), "--from", "pkl", "--to", "ply"], "cannot convert")]
    for argv, match in cases:
        run = subprocess.run([sys.executable, str(REPO / "programs" / "convert_results.py"), *argv],
                             capture_output=True, text=True)
        assert run.returncode == 2, (argv, run.stderr)
        assert match in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
