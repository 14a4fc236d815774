"""ANNY backend: parity with body-models, analytic Jacobians vs finite differences, data facts."""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

from prox_drake.body import BODY25_NAMES, FitLayout, default_layout_spec
from prox_drake.body import anny as anny_mod
from prox_drake.body.anny import load_anny, phenotype_coefficients
from prox_drake.errors import ModelFileError
from prox_drake.paths import cache_dir


@pytest.fixture(scope="module")
def model():
    return load_anny()


@pytest.fixture(scope="module")
def reference():
    """body-models' own numpy ANNY (the parity oracle), from the project-local XDG cache."""
    os.environ.setdefault("XDG_CACHE_HOME", str(cache_dir("xdg")))
    from body_models.anny.numpy import ANNY

    return ANNY(model_path=os.path.dirname(importlib.util.find_spec("anny").origin))


def _random_params(model, rng, pose_std=0.4):
    shape = rng.uniform(0, 1, 6)
    p = model.rest_params(shape)
    p.pose = rng.normal(size=(model.n_joints, 3)) * pose_std
    p.pose[0] = 0
    p.global_rotation = rng.normal(size=3)
    p.translation = rng.normal(size=3)
    return p


def _to_body_models(p):
    pose = p.pose.astype(np.float32)
    body = np.concatenate([pose[1:55], pose[74:81], pose[100:103]])
    hand = np.concatenate([pose[55:74], pose[81:100]])
    return dict(body_pose=body, head_pose=pose[103:163], hand_pose=hand, shape=p.shape.astype(np.float32),
                global_rotation=p.global_rotation.astype(np.float32),
                global_translation=p.translation.astype(np.float32))


def test_forward_matches_body_models(model, reference):
    rng = np.random.default_rng(0)
    for _ in range(6):
        p = _random_params(model, rng)
        out = model.forward(p)
        args = _to_body_models(p)
        ref_v = reference.forward_vertices(**args)
        ref_j = reference.forward_skeleton(**args)[:, :3, 3]
        assert np.abs(out.vertices - ref_v).max() < 1e-5
        assert np.abs(out.joints - ref_j).max() < 1e-5


def test_phenotype_coefficients_match_body_models(model, reference):
    from body_models.anny._core import _phenotype_to_coeffs

    rng = np.random.default_rng(1)
    a = reference._assets
    for shape in [rng.uniform(0, 1, 6) for _ in range(4)] + [np.full(6, 0.5), np.array([0, 1, 0, 1, 0, 1.0])]:
        ref = _phenotype_to_coeffs(np, a.phenotype_mask, a.anchors, False, *[np.float32(s) for s in shape])
        ours, _ = phenotype_coefficients(shape, model._a["phenotype_mask"])
        assert np.abs(ours - ref).max() < 1e-6


def _check(J, fd, tol=1e-5):
    err = np.abs(J - fd).max(axis=tuple(range(J.ndim - 1)))
    scale = np.maximum(np.abs(fd).max(axis=tuple(range(J.ndim - 1))), 1e-3)
    assert (err / scale).max() < tol, f"max relative error {(err / scale).max():.2e}"


@pytest.fixture(scope="module")
def full_layout(model):
    spec = default_layout_spec(model, free_shape=True, twist_segments=True)
    return FitLayout(model, spec)


@pytest.fixture(scope="module")
def fd_point(model, full_layout):
    rng = np.random.default_rng(2)
    base = model.rest_params(np.array([0.3, 0.8, 0.3, 0.7, 0.45, 0.3]))  # off every anchor
    x0 = full_layout.pack(base)
    x0[full_layout.pose_slice] += rng.normal(size=full_layout.pose_slice.stop - full_layout.pose_slice.start) * 0.3
    x0[full_layout.translation_slice] = [0.3, -0.2, 1.0]
    # Shape perturbations need a larger step: the blend bases are float32.
    eps = np.full(full_layout.size, 1e-6)
    eps[full_layout.shape_slice] = 1e-4
    return base, x0, eps


@pytest.mark.parametrize("which", ["vertices", "keypoints"])
def test_point_jacobians_match_finite_differences(model, full_layout, fd_point, which, fd):
    base, x0, eps = fd_point
    rng = np.random.default_rng(3)
    pts = model.vertex_points(rng.choice(model.n_vertices, 200, replace=False)) if which == "vertices" \
        else model.keypoint_points()
    _, J = model.evaluate(pts, full_layout.unpack(x0, base), full_layout, with_jacobian=True)
    _check(J, fd(lambda x: model.evaluate(pts, full_layout.unpack(x, base)), x0, eps))


def test_joint_jacobians_match_finite_differences(model, full_layout, fd_point, fd):
    base, x0, eps = fd_point
    _, J = model.joints_jacobian(full_layout.unpack(x0, base), full_layout)
    _check(J, fd(lambda x: model.forward(full_layout.unpack(x, base), vertex_ids=[0]).joints, x0, eps))


def test_shape_derivative_at_kink_is_right_derivative(model):
    # muscle = 0.5 is an interior anchor: the analytic derivative is the one-sided one from the right.
    shape = np.array([0.3, 0.8, 0.5, 0.7, 0.45, 0.3])
    C, dC = phenotype_coefficients(shape, model._a["phenotype_mask"])
    h = 1e-6
    up = shape.copy()
    up[2] += h
    right = (phenotype_coefficients(up, model._a["phenotype_mask"], False)[0] - C) / h
    down = shape.copy()
    down[2] -= h
    left = (C - phenotype_coefficients(down, model._a["phenotype_mask"], False)[0]) / h
    assert np.abs(dC[:, 2] - right).max() < 1e-6
    assert np.abs(right - left).max() > 1e-3  # it really is a kink


def test_keypoints_are_the_regressor_applied_to_vertices(model):
    rng = np.random.default_rng(4)
    p = _random_params(model, rng)
    out = model.forward(p)
    np.testing.assert_allclose(out.keypoints, model.regressor @ out.vertices, atol=1e-9)
    np.testing.assert_allclose(model.regressor.sum(axis=1), 1.0, atol=1e-6)


def test_hand_presets_match_body_models(model, reference):
    for preset in ("flat", "rest"):
        p = model.rest_params(hand_preset=preset)
        ref = reference.get_rest_pose(hands=preset)
        args = _to_body_models(p)
        np.testing.assert_allclose(args["hand_pose"], ref["hand_pose"], atol=1e-6)
        assert np.abs(model.forward(p).vertices - reference.forward_vertices(**args)).max() < 1e-5
    with pytest.raises(ValueError, match="unknown hand preset"):
        model.rest_params(hand_preset="fist")


def test_rest_keypoints_are_plausible(model):
    kp = model.forward(model.rest_params()).keypoints
    k = {n: kp[i] for i, n in enumerate(BODY25_NAMES)}
    assert k["LShoulder"][0] > 0.1 and k["RShoulder"][0] < -0.1  # subject's left is +X
    assert k["Nose"][1] < k["Neck"][1]  # faces -Y
    assert k["Nose"][2] > k["Neck"][2] > k["MidHip"][2] > k["LKnee"][2] > k["LAnkle"][2]  # +Z up
    assert k["LBigToe"][1] < k["LAnkle"][1] < k["LHeel"][1]
    np.testing.assert_allclose(k["Neck"], 0.5 * (k["LShoulder"] + k["RShoulder"]), atol=1e-9)
    height = np.ptp(model.forward(model.rest_params()).vertices[:, 2])
    assert 1.6 < height < 2.0  # an adult


def test_contact_sets(model):
    sets = model.contact_sets
    assert set(sets) == {"L_Hand", "R_Hand", "L_Leg", "R_Leg", "gluteus", "back", "thighs"}
    v = model.forward(model.rest_params()).vertices
    for name, ids in sets.items():
        assert len(ids) > 30, name
        assert ids.max() < anny_mod.FIRST_NON_BODY_VERTEX  # no eyes or tongue
    for left, right in (("L_Hand", "R_Hand"), ("L_Leg", "R_Leg")):
        assert abs(len(sets[left]) - len(sets[right])) <= 2
        mirrored = v[sets[left]] * [-1, 1, 1]
        d = np.linalg.norm(mirrored[:, None] - v[sets[right]][None], axis=2).min(axis=1)
        assert np.median(d) < 0.005
    assert v[sets["L_Leg"], 2].max() < v[:, 2].min() + 0.03  # soles at the bottom
    neck_y = model.forward(model.rest_params()).keypoints[BODY25_NAMES.index("Neck"), 1]
    assert v[sets["back"], 1].mean() > neck_y + 0.05  # the back is behind (+Y) the shoulders' line
    assert v[sets["gluteus"], 1].mean() > neck_y + 0.05


def test_layout_round_trip_and_bounds(model):
    spec = default_layout_spec(model, free_shape=True)
    layout = FitLayout(model, spec)
    assert layout.size == 3 + 3 + 25 * 3 + 6
    rng = np.random.default_rng(5)
    base = model.rest_params()
    x = rng.normal(size=layout.size)
    p = layout.unpack(x, base)
    np.testing.assert_array_equal(layout.pack(p), x)
    lb, ub = layout.bounds()
    k = layout.names.index("pose.lowerleg01.L.x")
    assert lb[k] == 0.0 and ub[k] > 2.0  # knees bend one way only
    assert np.all(lb[layout.shape_slice] >= 0) and np.all(ub[layout.shape_slice] <= 1)


@pytest.mark.parametrize(
    "joint, axis, child, direction",
    [
        ("lowerleg01.L", 0, "foot.L", [0, 1, 0]),  # knee +X flexes: ankle goes backward
        ("lowerleg01.R", 0, "foot.R", [0, 1, 0]),
        ("upperleg01.L", 0, "lowerleg01.L", [0, 1, 0]),  # hip +X extends: knee goes backward
        ("upperarm01.L", 0, "lowerarm01.L", [0, -1, 0]),  # shoulder +X flexes: elbow forward
        ("spine03", 0, "neck01", [0, -1, 0]),  # spine +X bends forward
        ("upperleg01.L", 2, "lowerleg01.L", [-1, 0, 0]),  # +Z towards -X on both legs
        ("upperleg01.R", 2, "lowerleg01.R", [-1, 0, 0]),
    ],
)
def test_joint_limit_axes(model, joint, axis, child, direction):
    """The sign facts that limits.py's ranges rely on."""
    p0 = model.forward(model.rest_params()).joints
    p = model.rest_params()
    p.pose[model.joint_index(joint), axis] = 0.4
    d = model.forward(p).joints[model.joint_index(child)] - p0[model.joint_index(child)]
    assert d @ np.asarray(direction, float) > 0.7 * np.linalg.norm(d)


def test_missing_truncated_and_wrong_shaped_asset_files(tmp_path):
    missing = tmp_path / "nope.npz"
    with pytest.raises(ModelFileError, match="nope.npz"):
        anny_mod.load_assets(missing, build=False)
    good = anny_mod.cache_path()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ModelFileError, match="truncated.npz"):
        anny_mod.load_assets(truncated, build=False)
    arrays = anny_mod.load_assets(good)
    arrays["template_vertices"] = arrays["template_vertices"][:, :2]
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, **arrays)
    with pytest.raises(ModelFileError, match=r"wrong.npz.*template_vertices"):
        anny_mod.load_assets(wrong, build=False)
    del arrays["template_vertices"]
    np.savez(tmp_path / "lacking.npz", **arrays)
    with pytest.raises(ModelFileError, match=r"lacking.npz.*missing array"):
        anny_mod.load_assets(tmp_path / "lacking.npz", build=False)
