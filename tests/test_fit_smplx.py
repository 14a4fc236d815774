"""Per-frame fitting with the SMPL-X backend, on a generated file with the real shapes.

The file is random data with SMPL-X's array shapes around a designed humanoid
(``smplx_synthetic.py``), never a licensed model.  Covers the fit-facing model facts
(body joints, body-frame directions, the root offset), ``fit_frame`` in rgb and prox modes
with Gauss-Newton and SNOPT, and ``programs/fit.py --body smplx`` on a tiny synthetic
dataset.  Run with ``-s`` to see the measured errors.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from prox_drake.body import BODY25_NAMES, FitLayout, default_layout_spec, load_body_model
from prox_drake.body.smplx import BODY_JOINT_NAMES, SmplxModel
from prox_drake.body.smplx_synthetic import fake_smplx_arrays, write_fake_smplx
from prox_drake.camera import Camera
from prox_drake.fit.config import FitConfig, SolverConfig, Stage
from prox_drake.fit.frame import FrameData, _sample_set, fit_frame, initial_params
from prox_drake.io import ProxDataset, read_frame_result, result_done
from prox_drake.rotations import log, rodrigues
from prox_drake.scene import Scene, SceneSurface, SDFGrid

REPO = Path(__file__).resolve().parent.parent
_K = {n: i for i, n in enumerate(BODY25_NAMES)}


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    return write_fake_smplx(tmp_path_factory.mktemp("smplx_fit") / "SMPLX_FAKE.npz", 400, seed=1)


@pytest.fixture(scope="module")
def model(model_file) -> SmplxModel:
    return SmplxModel(model_file)


@pytest.fixture(scope="module")
def camera():
    return Camera(1060.53, 1060.39, 951.30, 536.77).look_at([0.7, -3.0, 1.6], [0, 0, 0.9])


@pytest.fixture(scope="module")
def floor():
    mesh = trimesh.creation.box([4, 4, 0.4])  # thick, so a sunk body is well inside it
    mesh.apply_translation([0, 0, -0.2])
    sdf = SDFGrid.from_mesh(mesh, dim=64, padding=0.4, progress=False, cache=False)
    return Scene("floor", mesh, sdf, SceneSurface(mesh))


def _standing(model: SmplxModel):
    """A standing body facing the camera (world -y), feet 2 mm above the floor z = 0: arms
    lowered and bent, the left leg lifted a little, a slight forward lean."""
    p = model.rest_params()
    J = model.joint_index
    p.pose[J("L_Shoulder"), 2], p.pose[J("R_Shoulder"), 2] = -1.0, 1.0  # arms down from the T-pose
    p.pose[J("L_Elbow"), 1], p.pose[J("R_Elbow"), 1] = -0.6, 0.6  # elbows flexed (forward)
    p.pose[J("L_Hip"), 0], p.pose[J("L_Knee"), 0] = -0.4, 0.6  # left hip and knee flexed
    p.pose[J("Spine2"), 0] = p.pose[J("Neck"), 0] = 0.1
    # body left +x -> world +x, body up +y -> world +z, body forward +z -> world -y
    p.global_rotation = log(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]))
    p.translation = np.array([0.1, 0.2, 1.0])
    p.translation[2] -= model.forward(p).vertices[:, 2].min() - 0.002
    return p


def model_faces(path) -> np.ndarray:
    with np.load(path) as data:
        return data["f"]


def _observe(model, params, camera):
    uv, _ = camera.project(model.forward(params).keypoints)
    return np.concatenate([uv, np.full((25, 1), 0.9)], axis=1)


def _errors(model, fit_params, gt, camera, kp):
    """Mean 2D reprojection error (px) over the keypoints the fit uses, and mean / max 3D
    keypoint error (mm)."""
    out, ref = model.forward(fit_params), model.forward(gt)
    uv, _ = camera.project(out.keypoints)
    used = [i for i, n in enumerate(BODY25_NAMES) if n not in FitConfig().ignored_keypoints]
    e2 = np.linalg.norm(uv - kp[:, :2], axis=1)[used]
    e3 = 1e3 * np.linalg.norm(out.keypoints - ref.keypoints, axis=1)
    return float(e2.mean()), float(e3.mean()), float(e3.max())


# ----------------------------------------------------------------------------- model facts
def test_fit_facing_attributes(model):
    assert model.body_joints == BODY_JOINT_NAMES and len(model.body_joints) == 21
    assert model.body_joints[0] == "L_Hip" and "Pelvis" not in model.body_joints
    assert model.twist_segments == () and model.contact_sets == {} and model.spheres is None
    # The documented directions, checked on the generated humanoid's rest pose.
    kp = model.forward(model.rest_params()).keypoints
    np.testing.assert_allclose(np.cross(model.body_left, model.body_up), model.body_forward, atol=1e-12)
    assert (kp[_K["LShoulder"]] - kp[_K["RShoulder"]]) @ model.body_left > 0.3
    assert (kp[_K["LHip"]] - kp[_K["RHip"]]) @ model.body_left > 0.1
    assert (kp[_K["Nose"]] - kp[_K["Neck"]]) @ model.body_forward > 0.1
    assert (kp[_K["LBigToe"]] - kp[_K["LHeel"]]) @ model.body_forward > 0.2
    assert (kp[_K["Neck"]] - kp[_K["MidHip"]]) @ model.body_up > 0.4
    layout = FitLayout(model, default_layout_spec(model, free_shape=True, twist_segments=True))
    assert layout.size == 3 + 3 + 63 + model.n_betas
    # The pose prior's stiff components: collars (all axes), elbows x/z, knees y/z (14).
    from prox_drake.fit.config import STIFF_JOINTS
    from prox_drake.fit.terms import pose_axis_weights

    names = [layout.names[i] for i in layout.variables_of("pose.")]
    stiff = {n for n, w in zip(names, pose_axis_weights(layout, STIFF_JOINTS)) if w > 1}
    assert len(stiff) == 14 and "pose.L_Elbow.y" not in stiff and "pose.R_Knee.x" not in stiff
    # ... and the free elbow axis y is the hinge: it swings the wrist forward/back, not up/down.
    p = model.rest_params()
    p.pose[model.joint_index("L_Elbow")] = [0.0, 0.5, 0.0]
    d = model.forward(p).keypoints[_K["LWrist"]] - kp[_K["LWrist"]]
    assert abs(d @ model.body_forward) > 5 * abs(d @ model.body_up)


def test_root_offset_is_the_centre_of_the_global_rotation(model):
    rng = np.random.default_rng(0)
    for _ in range(3):
        p = model.rest_params(rng.normal(size=model.n_betas))
        p.extra["expression"] = rng.normal(size=model.n_expression)
        rest = model.forward(p)
        off = model.root_offset(p)
        np.testing.assert_allclose(off, rest.joints[0], atol=1e-12)  # the pelvis at zero translation
        p.global_rotation, p.translation = rng.normal(size=3), rng.normal(size=3)
        posed = model.forward(p)
        np.testing.assert_allclose(posed.joints[0], p.translation + off, atol=1e-12)
        R = rodrigues(p.global_rotation)  # world = R (y - off) + off + t for the rest output y
        np.testing.assert_allclose(posed.keypoints, (rest.keypoints - off) @ R.T + off + p.translation, atol=1e-12)
    np.testing.assert_allclose(model.root_offset(np.zeros(model.n_betas)), model.identity(np.zeros(10)).rest.h[0])
    anny = load_body_model("anny")
    np.testing.assert_array_equal(anny.root_offset(anny.default_shape), np.zeros(3))  # root joint = origin


def test_cache_token_is_unique_per_instance(model, model_file):
    other = SmplxModel(model_file)
    assert other.name == model.name and other.cache_token != model.cache_token
    assert load_body_model("anny").cache_token == load_body_model("anny").cache_token  # one process-wide ANNY


@pytest.fixture(scope="module")
def offset_model(tmp_path_factory) -> SmplxModel:
    """The generated body with its template moved 35 cm down, so the pelvis (the centre of the
    global rotation) is far from the body origin, as in real SMPL-X files."""
    arrays = fake_smplx_arrays(400, seed=1)
    arrays["v_template"] = arrays["v_template"] + [0.0, -0.35, 0.0]
    path = tmp_path_factory.mktemp("smplx_offset") / "SMPLX_FAKE_OFFSET.npz"
    np.savez(path, **arrays)
    return SmplxModel(path)




def test_initial_params_place_the_torso_with_a_root_offset(offset_model, camera):
    """``initial_params`` puts the rest torso centre where the 2D torso is; with SMPL-X the
    global rotation turns about the pelvis, so the translation must account for J_0 (measured
    without it: the start is 52 cm off and the camera stage's cost is 100x higher)."""
    model = offset_model
    assert np.linalg.norm(model.root_offset(model.default_shape)) > 0.3
    gt = _standing(model)
    kp = _observe(model, gt, camera)
    start = initial_params(model, FrameData(kp, camera), FitConfig(mode="rgb"))[0][1]
    torso = [_K[n] for n in ("LShoulder", "RShoulder", "LHip", "RHip")]
    uv, _ = camera.project(model.forward(start).keypoints[torso])
    assert np.linalg.norm(uv.mean(axis=0) - kp[torso, :2].mean(axis=0)) < 20.0  # px


def test_fit_samples_are_per_model(model, offset_model):
    """Two SMPL-X models in one process (PROX fits male and female files) share the name
    "smplx": the fit's cached vertex samples must still be each model's own."""
    a, _ = _sample_set(model, "depth", model.surface_ids, 500)
    b, _ = _sample_set(offset_model, "depth", offset_model.surface_ids, 500)
    rest = offset_model.rest_params()
    np.testing.assert_allclose(offset_model.evaluate(b, rest),
                               offset_model.forward(rest, vertex_ids=b.ids).vertices, atol=1e-9)


# ----------------------------------------------------------------------------- fit_frame
def test_rgb_gn_default_schedule_from_the_default_start(model, camera):
    """The whole default schedule from ``initial_params`` (no warm start).

    Measured on this generated model: 0.4 px mean reprojection error (keypoints the fit uses);
    3D keypoints 146 mm off on average (max 451 mm), ~100 mm after removing the mean offset.  The 3D error is what a
    single view leaves open, not a failure: the root depth comes from torso-edge ratios
    (13 cm off along the camera axis here) and the pose priors pull the bent left leg and the
    arms back towards the rest pose along directions the image does not see (26-32 deg at
    the left hip, knee and shoulder).  The bounds leave ~1.7x margin on those numbers.
    """
    gt = _standing(model)
    kp = _observe(model, gt, camera)
    fit = fit_frame(model, FrameData(kp, camera), FitConfig(mode="rgb", solver=SolverConfig(name="gn")))
    e2, e3, e3max = _errors(model, fit.params, gt, camera, kp)
    print(f"\nSMPL-X rgb/gn default schedule: 2D {e2:.2f} px, 3D mean {e3:.0f} mm (max {e3max:.0f}), {fit.time:.2f} s")
    assert [n for n, _ in fit.stages] == ["camera", "body coarse", "body fine", "scene"]
    assert fit.success and fit.orientation == "front"
    assert e2 < 2.0
    assert e3 < 250.0 and e3max < 700.0
    up = rodrigues(fit.params.global_rotation) @ model.body_up
    assert up[2] > np.cos(np.radians(15))  # upright
    facing = rodrigues(fit.params.global_rotation) @ model.body_forward
    assert facing @ (camera.p_WC - fit.params.translation) > 0  # facing the camera


@pytest.mark.parametrize("solver, tol_mm", [("gn", 20.0), ("snopt", 15.0)])
def test_rgb_known_answer_from_a_perturbed_start(model, camera, solver, tol_mm):
    """Noise-free keypoints, warm start 5 deg per body-joint component and 5 cm off, one body
    stage with a tiny pose prior: the fit comes back to the ground truth.

    Measured: from 58 mm (gn) / 82 mm (snopt) mean 3D keypoint error at the start to 8.5 mm
    (gn, 60 iterations; max 16 mm) / 3.4 mm (snopt, 300; max 7 mm); 2D < 0.01 px.  What remains is the part of the
    pose a single view barely constrains (depth of the limbs), so the bound is ~2x that.
    """
    gt = _standing(model)
    kp = _observe(model, gt, camera)
    rng = np.random.default_rng(1 if solver == "gn" else 2)
    start = gt.copy()
    body = (np.arange(model.n_joints) > 0) & (np.arange(model.n_joints) < 22)
    start.pose = gt.pose + rng.normal(size=gt.pose.shape) * 0.05 * body[:, None]
    start.translation = gt.translation + [0.03, -0.03, 0.02]
    stage = Stage("refine", pose_prior=1e-3, upright_prior=0.0, gn_iterations=60, max_iterations=300)
    config = FitConfig(mode="rgb", stages=(stage,), solver=SolverConfig(name=solver))
    fit = fit_frame(model, FrameData(kp, camera), config, init=start)
    e2, e3, e3max = _errors(model, fit.params, gt, camera, kp)
    _, e3_start, _ = _errors(model, start, gt, camera, kp)
    print(f"\nSMPL-X rgb/{solver} known answer: 3D {e3_start:.0f} -> {e3:.1f} mm (max {e3max:.1f}), 2D {e2:.3f} px")
    assert fit.stages[0][1].solver == solver
    assert e2 < 0.5
    assert e3 < tol_mm and e3 < 0.35 * e3_start


@pytest.mark.parametrize("solver", ["gn", "snopt"])
def test_prox_scene_stage_pulls_a_sunk_body_out_of_the_floor(model, camera, floor, solver):
    """prox mode, scene stage only, warm started 6 cm down into the floor: the hard
    non-penetration rows (SMPL-X vertex Jacobians with pose correctives) bring every skin
    vertex back above the floor within the tolerance while keeping the image fit."""
    gt = _standing(model)
    kp = _observe(model, gt, camera)
    start = gt.copy()
    start.translation = gt.translation + [0.0, 0.0, -0.06]
    assert floor.sdf.query(model.forward(start).vertices).min() < -0.05
    stage = Stage("scene", pose_prior=10.0, scene=True, gn_iterations=40, max_iterations=100)
    config = FitConfig(mode="prox", stages=(stage,), solver=SolverConfig(name=solver))
    fit = fit_frame(model, FrameData(kp, camera, scene=floor), config, init=start)
    depth = floor.sdf.query(model.forward(fit.params).vertices).min()
    e2, e3, _ = _errors(model, fit.params, gt, camera, kp)
    print(f"\nSMPL-X prox/{solver} scene stage: min sdf {1e3 * depth:.1f} mm, 2D {e2:.2f} px, 3D {e3:.0f} mm")
    assert fit.stages[-1][1].max_violation <= config.penetration_tolerance
    assert depth >= -(config.penetration_tolerance + 0.002)
    assert e2 < 5.0


def test_prox_gn_default_schedule(model, camera, floor):
    """The whole prox schedule from the default start (contact sets are empty without
    PROX's body_segments, so E_C has nothing to pull): it runs, stays out of the floor and
    keeps the image fit (measured 0.4 px, like rgb mode)."""
    gt = _standing(model)
    kp = _observe(model, gt, camera)
    fit = fit_frame(model, FrameData(kp, camera, scene=floor), FitConfig(mode="prox", solver=SolverConfig(name="gn")))
    e2, e3, _ = _errors(model, fit.params, gt, camera, kp)
    assert fit.success and e2 < 2.0 and e3 < 250.0
    assert floor.sdf.query(model.forward(fit.params).vertices).min() >= -(FitConfig().penetration_tolerance + 0.002)


# ----------------------------------------------------------------------------- the program
def test_fit_program_with_smplx_on_a_synthetic_dataset(model_file, tmp_path):
    """``programs/fit.py --body smplx --model-path F`` on a one-frame synthetic recording (its
    ground truth is ANNY, but the fit only reads the 2D keypoints, camera and scene)."""
    root = tmp_path / "syn"
    subprocess.run([sys.executable, str(REPO / "programs" / "make_synthetic.py"), "--out", str(root), "--seed", "11",
                    "--quick", "--frames", "1", "--no-depth", "--sdf-dim", "32", "--no-progress"],
                   check=True, stdout=subprocess.DEVNULL)
    ds = ProxDataset(root)
    rec = ds.recordings()[0]
    frame = ds.frames(rec)[0]
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, str(REPO / "programs" / "fit.py"), "--dataset", str(root), "--recording", rec,
                          "--mode", "prox", "--solver", "gn", "--frames", "0:1", "--body", "smplx", "--model-path",
                          str(model_file), "--out", str(out), "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "1 fitted" in run.stdout and "0 failed" in run.stdout, run.stdout
    assert result_done(out, rec, frame)
    res = read_frame_result(out, rec, frame)
    assert res.model == "smplx" and res.vertices.shape == (10475, 3) and res.keypoints.shape == (25, 3)
    assert np.all(np.isfinite(res.vertices))
    # The written keypoints reproject onto the detections (synthetic noise and swaps included).
    kp = ds.keypoints(rec, frame).body
    uv, _ = ds.camera(ds.scene_of(rec)).project(res.keypoints.astype(float))
    seen = kp[:, 2] > 0.3
    print(f"\nprogram fit: median reprojection {np.median(np.linalg.norm(uv - kp[:, :2], axis=1)[seen]):.2f} px")
    assert np.median(np.linalg.norm(uv - kp[:, :2], axis=1)[seen]) < 15.0
    # The review loads SMPL-X results without the model file (faces come with the result) and
    # draws the ANNY ground truth with its own faces.
    from prox_drake.viz.meshcat_view import static_html
    from prox_drake.viz.review import load_review

    review = load_review(out / rec, gt=True)
    assert review.faces.shape == model_faces(model_file).shape and review.gt_faces is not None
    assert len(review.frames[0].gt_vertices) != len(review.frames[0].vertices)
    html, stats = static_html(review, scene_faces=2000)
    assert stats.n_frames == 1 and len(html) > 1000
