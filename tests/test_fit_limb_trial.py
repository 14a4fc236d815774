"""Limb depth trial and left/right cues: geometry, inverse kinematics, known-answer recovery."""

from __future__ import annotations

import numpy as np
import pytest

from prox_drake.body import BODY25_NAMES, load_body_model
from prox_drake.camera import Camera
from prox_drake.fit.frame import FrameData, arm_swap_repaired, facing_votes
from prox_drake.fit.limb_trial import arm_ik, arm_targets, limb_depth_trial, mirror_in_depth

_IDX = {n: i for i, n in enumerate(BODY25_NAMES)}


@pytest.fixture(scope="module")
def model():
    return load_body_model("anny")


@pytest.fixture(scope="module")
def camera():
    return Camera(1060.53, 1060.39, 951.30, 536.77).look_at([0.4, -3.0, 1.4], [0, 0, 1.0])


def _reaching(model):
    """A standing body (facing the camera, which looks along +y) with the left arm reaching forward."""
    p = model.rest_params()
    p.global_rotation = np.zeros(3)
    p.pose[model.joint_index("upperarm01.L")] = [1.0, 0.0, -0.3]
    p.pose[model.joint_index("lowerarm01.L")] = [0.8, 0.0, 0.0]
    return p


def test_mirror_in_depth_keeps_length_and_the_lateral_part():
    rng = np.random.default_rng(0)
    cam = rng.normal(size=3)
    a, b = rng.normal(size=3) + [0, 0, 4], rng.normal(size=3) + [0, 0, 4]
    m = mirror_in_depth(a, b, cam)
    ray = (a - cam) / np.linalg.norm(a - cam)
    assert np.isclose(np.linalg.norm(m - a), np.linalg.norm(b - a))
    assert np.isclose((m - a) @ ray, -((b - a) @ ray))
    lateral = lambda v: v - (v @ ray) * ray  # noqa: E731
    assert np.allclose(lateral(m - a), lateral(b - a))


def test_targets_stay_on_the_image_rays(model, camera):
    kp = model.forward(_reaching(model)).keypoints
    for flip in ("upper arm", "forearm", "both"):
        t = arm_targets(kp, "L", flip, camera.p_WC)
        uv_t, _ = camera.project(t)
        uv, _ = camera.project(kp[[_IDX["LElbow"], _IDX["LWrist"]]])
        assert np.allclose(uv_t, uv, atol=1e-6)
        assert not np.allclose(t, kp[[_IDX["LElbow"], _IDX["LWrist"]]], atol=0.02)  # depth did change


def test_arm_ik_reaches_its_own_keypoints(model):
    """IK from the rest arm to the reaching arm's elbow and wrist lands on them (< 1 cm)."""
    gt = _reaching(model)
    kp = model.forward(gt).keypoints
    start = model.rest_params()
    out, err = arm_ik(model, start, "L", kp[[_IDX["LElbow"], _IDX["LWrist"]]])
    got = model.forward(out).keypoints
    assert err < 0.01
    assert np.linalg.norm(got[_IDX["LWrist"]] - kp[_IDX["LWrist"]]) < 0.01
    assert np.array_equal(out.pose[model.joint_index("upperarm01.R")], start.pose[model.joint_index("upperarm01.R")])


def test_trial_recovers_a_depth_mirrored_arm(model, camera):
    """Start from the reaching arm mirrored in depth (same image); with a score that knows the
    truth the trial returns the true arm, and it leaves an arm alone that is already right."""
    gt = _reaching(model)
    kp_gt = model.forward(gt).keypoints
    wrong, _ = arm_ik(model, gt, "L", arm_targets(kp_gt, "L", "upper arm", camera.p_WC))
    assert np.linalg.norm(model.forward(wrong).keypoints[_IDX["LWrist"]] - kp_gt[_IDX["LWrist"]]) > 0.2
    observed = np.concatenate([camera.project(kp_gt)[0], np.ones((25, 1))], axis=1)
    score = lambda p: float(np.sum((model.forward(p).keypoints - kp_gt) ** 2))  # noqa: E731
    out, trials = limb_depth_trial(model, wrong, observed, camera, score)
    assert np.linalg.norm(model.forward(out).keypoints[_IDX["LWrist"]] - kp_gt[_IDX["LWrist"]]) < 0.03
    assert any(t.kept and t.side == "L" for t in trials)
    same, trials = limb_depth_trial(model, gt, observed, camera, score)
    assert not any(t.kept for t in trials) and same is gt


def test_facing_votes_and_the_arm_swap_repair(model, camera):
    p = model.rest_params()
    p.global_rotation = np.zeros(3)  # ANNY faces -y: toward the camera
    uv, _ = camera.project(model.forward(p).keypoints)
    kp = np.concatenate([uv, np.ones((25, 1))], axis=1)
    votes = facing_votes(kp)
    assert votes == {"Shoulder": 1, "Hip": 1, "Eye": 1, "Ear": 1}  # facing: the left side on the image's right
    data = FrameData(kp, camera)
    assert arm_swap_repaired(data) is None
    swapped = kp.copy()
    for part in ("Shoulder", "Elbow", "Wrist"):
        swapped[[_IDX["L" + part], _IDX["R" + part]]] = kp[[_IDX["R" + part], _IDX["L" + part]]]
    repaired = arm_swap_repaired(FrameData(swapped, camera))
    assert repaired is not None and np.array_equal(repaired.keypoints, kp)
