"""PROX's ``000.pkl`` for SMPL-X results: keys, shapes and dtypes as PROX writes them, and the
vertices they rebuild through body-models' numpy SMPL-X (the oracle; no licensed file, no
torch) within 1e-5 m of the saved ones.  Run with ``-s`` to see the measured errors."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prox_drake.body.smplx import SmplxModel
from prox_drake.body.smplx_synthetic import write_fake_smplx
from prox_drake.io import read_frame_result
from prox_drake.io.prox_params import params_from_prox_params, smplx_prox_params
from prox_drake.io.results import PROX_PKL_KEYS, pkl_path
from prox_drake.rotations import rodrigues

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    return write_fake_smplx(tmp_path_factory.mktemp("smplx_pkl") / "SMPLX_FAKE.npz", 400, seed=1, with_joint2num=True)


@pytest.fixture(scope="module")
def model(model_file) -> SmplxModel:
    return SmplxModel(model_file)


def _pose(rng):
    X = np.eye(4)
    X[:3, :3] = rodrigues(rng.normal(size=3))
    X[:3, 3] = rng.normal(size=3) * 2
    return X


def rebuild_with_body_models(model_file, pkl: dict, X_WC: np.ndarray, flat_hand_mean: bool = False,
                             components: dict | None = None) -> np.ndarray:
    """World vertices (V, 3) from a PROX pkl dict, as smplx would build them (use_pca=True),
    through body-models' numpy SMPLX: hand PCA -> axis-angle with the file's components
    (body-models adds the hand mean itself), then ``X_WC`` (PROX's cam2world)."""
    from body_models.smplx.numpy import SMPLX

    bm = SMPLX(model_path=str(model_file), flat_hand_mean=flat_hand_mean)
    hands = []
    for side in ("left", "right"):
        h = pkl[f"{side}_hand_pose"].astype(float).reshape(-1)
        if len(h) != 45:
            h = h @ components[side][: len(h)]
        hands.append(h.reshape(15, 3))
    head = np.concatenate([pkl["jaw_pose"], pkl["leye_pose"], pkl["reye_pose"]]).astype(float)
    v_C = np.asarray(bm.forward_vertices(
        shape=pkl["betas"][0].astype(float), expression=pkl["expression"][0].astype(float),
        body_pose=pkl["body_pose"].astype(float).reshape(21, 3), head_pose=head,
        hand_pose=np.concatenate(hands), pelvis_rotation=pkl["global_orient"][0].astype(float),
        global_translation=pkl["transl"][0].astype(float)), dtype=float)
    R, t = pkl["camera_rotation"][0].astype(float), pkl["camera_translation"][0].astype(float)
    v_C = v_C @ R.T + t  # PROX's camera: identity
    return v_C @ X_WC[:3, :3].T + X_WC[:3, 3]


def _random_params(model, rng, fingers=False):
    p = model.rest_params(rng.normal(size=model.n_betas))
    p.pose = rng.normal(size=(55, 3)) * 0.3
    p.pose[0] = 0.0
    if not fingers:
        p.pose[25:] = 0.0
        p.extra["left_hand_pca"] = rng.normal(size=model.num_pca_comps)
        p.extra["right_hand_pca"] = rng.normal(size=model.num_pca_comps)
    p.global_rotation = rng.normal(size=3)
    p.translation = rng.normal(size=3)
    p.extra["expression"] = rng.normal(size=model.n_expression)
    return p


@pytest.mark.parametrize("fingers", [False, True])
def test_pkl_rebuilds_world_vertices_with_body_models(model, model_file, fingers):
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(3):
        p = _random_params(model, rng, fingers)
        X_WC = _pose(rng)
        pkl = smplx_prox_params(model, p, X_WC)
        assert set(pkl) == set(PROX_PKL_KEYS)
        assert all(v.dtype == np.float32 for v in pkl.values())
        n_hand = 45 if fingers else 12
        shapes = {"betas": (1, 10), "global_orient": (1, 3), "transl": (1, 3), "body_pose": (1, 63),
                  "left_hand_pose": (1, n_hand), "right_hand_pose": (1, n_hand), "jaw_pose": (1, 3),
                  "leye_pose": (1, 3), "reye_pose": (1, 3), "expression": (1, 10), "camera_rotation": (1, 3, 3),
                  "camera_translation": (1, 3)}
        assert {k: v.shape for k, v in pkl.items()} == shapes
        v = rebuild_with_body_models(model_file, pkl, X_WC, components=model.hands_components)
        worst = max(worst, np.abs(v - model.forward(p).vertices).max())
        # and back: the pkl read in W gives the same body
        q = params_from_prox_params(model, pkl, X_WC)
        np.testing.assert_allclose(model.forward(q).vertices, model.forward(p).vertices, atol=2e-5)
    print(f"\npkl rebuild (fingers={fingers}): {worst:.2e} m")
    assert worst < 1e-5


def test_fit_writes_prox_pkl(model_file, tmp_path):
    """A SMPL-X fit (fit_recording, quick rgb stages) writes ``000.pkl``: plain ``pickle`` loads
    PROX's keys, and body-models rebuilds the saved npz vertices from it within 1e-5 m."""
    from prox_drake.body import load_body_model
    from prox_drake.fit.config import FitConfig, SolverConfig, Stage
    from prox_drake.fit.run import fit_recording
    from prox_drake.io import ProxDataset

    root = tmp_path / "syn"
    subprocess.run([sys.executable, str(REPO / "programs" / "make_synthetic.py"), "--out", str(root), "--seed", "11",
                    "--quick", "--frames", "1", "--no-depth", "--sdf-dim", "32", "--no-progress"],
                   check=True, stdout=subprocess.DEVNULL)
    ds = ProxDataset(root)
    rec = ds.recordings()[0]
    model = load_body_model("smplx", model_path=model_file)
    stages = (Stage("camera", free_body=False, keypoints="torso", pose_prior=0.0, depth_anchor=1e2, gn_iterations=5),
              Stage("body", pose_prior=100.0, gn_iterations=5))
    config = FitConfig(mode="rgb", stages=stages, solver=SolverConfig(name="gn"))
    out = tmp_path / "out"
    summary = fit_recording(ds, rec, model, config, out, frames="0:1", progress=False)
    assert len(summary.fitted) == 1, summary.failed
    frame = summary.fitted[0]
    with open(pkl_path(out, rec, frame), "rb") as fh:
        pkl = pickle.load(fh)
    assert set(pkl) == set(PROX_PKL_KEYS) and pkl["left_hand_pose"].shape == (1, 12)
    res = read_frame_result(out, rec, frame)
    X_WC = ds.camera(ds.scene_of(rec)).X_WC
    v = rebuild_with_body_models(model_file, pkl, X_WC, components=model.hands_components)
    err = np.abs(v - res.vertices.astype(float)).max()
    print(f"\nfit pkl rebuild vs saved npz vertices: {err:.2e} m")
    assert err < 1e-5


def test_run_helpers_attach_pkl_params_for_smplx_only(model):
    """``run.prox_params_of`` (used by ``to_result`` and the sequence writer): PROX's dict in C
    for SMPL-X, None for other models."""
    from types import SimpleNamespace

    from prox_drake.fit.run import prox_params_of
    from prox_drake.fit.run_sequence import _to_result

    rng = np.random.default_rng(4)
    p = _random_params(model, rng)
    cam = SimpleNamespace(X_WC=_pose(rng))
    got = prox_params_of(model, p, cam)
    ref = smplx_prox_params(model, p, cam.X_WC)
    assert all(np.array_equal(got[k], ref[k]) for k in ref)
    assert prox_params_of(SimpleNamespace(name="anny"), p, cam) is None
    report = SimpleNamespace(solver="gn", status="ok", success=True, iterations=1, time=0.1, cost_terms={},
                             max_violation=0.0, violated=[])
    res = _to_result(model, p, report, (0, 1), "", 0.1, cam)
    assert set(res.prox_params) == set(PROX_PKL_KEYS)
    np.testing.assert_array_equal(res.prox_params["transl"], ref["transl"])
