"""SMPL-X backend on generated files with the real shapes (never a licensed file).

Covers parity with body-models' numpy SMPLX, both file generations (400 / 20 shape
directions), analytic Jacobians against central finite differences (pose incl. the
pose-corrective term, global rotation, translation, shape), bad and malicious files, hand
PCA, the pickle path and the joint-limit sign conventions.  Run with ``-s`` to see the
measured errors.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from prox_drake.body import FitLayout, LayoutSpec, lbs, load_body_model
from prox_drake.body.model import BODY25_NAMES, CONTACT_PARTS, BodyParams
from prox_drake.body.smplx import (
    BODY25_SOURCES, BODY_JOINT_NAMES, LEFT_HAND_JOINTS, RIGHT_HAND_JOINTS, SMPLX_JOINT_NAMES, SmplxModel,
    load_body_segments,
)  # fmt: skip
from prox_drake.body.smplx_synthetic import fake_smplx_arrays, write_fake_smplx
from prox_drake.errors import ModelFileError


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("smplx")
    return {
        "v11": write_fake_smplx(d / "SMPLX_FAKE_v11.npz", 400, seed=1, with_joint2num=True),
        "v10": write_fake_smplx(d / "SMPLX_FAKE_v10.npz", 20, seed=2),
        "pkl": write_fake_smplx(d / "SMPLX_FAKE_v10.pkl", 20, seed=2, with_joint2num=True, fmt="pkl",
                                chumpy_shapedirs=True),
    }


@pytest.fixture(scope="module")
def model(files) -> SmplxModel:
    return SmplxModel(files["v11"])


def random_params(m: SmplxModel, rng, scale: float = 0.4, pca: bool = True) -> BodyParams:
    p = m.rest_params(rng.normal(size=m.n_betas))
    p.pose = rng.normal(size=(55, 3)) * scale
    p.pose[0] = 0.0
    p.global_rotation = rng.normal(size=3)
    p.translation = rng.normal(size=3)
    p.extra["expression"] = rng.normal(size=m.n_expression)
    if pca:
        p.extra["left_hand_pca"] = rng.normal(size=m.num_pca_comps)
        p.extra["right_hand_pca"] = rng.normal(size=m.num_pca_comps)
    return p


def body_models_args(m: SmplxModel, p: BodyParams, flat_hand_mean: bool) -> dict:
    """Our parameters in body-models' SMPLX argument names."""
    pose = m.effective_pose(p)
    hands = pose[25:].copy()
    if not flat_hand_mean:  # body-models adds its hand mean to hand_pose itself
        hands -= np.concatenate([m.hands_mean["left"], m.hands_mean["right"]]).reshape(30, 3)
    return dict(body_pose=pose[1:22], head_pose=pose[22:25], hand_pose=hands, pelvis_rotation=p.global_rotation,
                shape=p.shape, expression=p.extra["expression"], global_translation=p.translation)


# ----------------------------------------------------------------------------- 1. parity
@pytest.mark.parametrize("flat_hand_mean, n_betas, n_expression", [(False, 10, 10), (True, 10, 10), (False, 40, 60)])
def test_parity_with_body_models(files, model, flat_hand_mean, n_betas, n_expression):
    from body_models.smplx.numpy import SMPLX

    ours = model if (not flat_hand_mean and n_betas == 10) else SmplxModel(
        files["v11"], flat_hand_mean=flat_hand_mean, n_betas=n_betas, n_expression=n_expression)
    bm = SMPLX(model_path=str(files["v11"]), flat_hand_mean=flat_hand_mean)
    rng = np.random.default_rng(7)
    worst_v = worst_j = worst_k = 0.0
    for _ in range(6):
        p = random_params(ours, rng)
        args = body_models_args(ours, p, flat_hand_mean)
        out = ours.forward(p)
        v_ref = np.asarray(bm.forward_vertices(**args), dtype=float)
        j_ref = np.asarray(bm.forward_skeleton(**args), dtype=float)[:, :3, 3]
        k_ref = np.array([j_ref[i] if kind == "j" else v_ref[i] for kind, i in
                          (BODY25_SOURCES[n] for n in BODY25_NAMES)])
        worst_v = max(worst_v, np.abs(out.vertices - v_ref).max())
        worst_j = max(worst_j, np.abs(out.joints - j_ref).max())
        worst_k = max(worst_k, np.abs(out.keypoints - k_ref).max())
    print(f"\nparity vs body-models (flat_hand_mean={flat_hand_mean}, {n_betas} betas, {n_expression} expr): "
          f"vertices {worst_v:.2e} m, joints {worst_j:.2e} m, BODY_25 {worst_k:.2e} m")
    assert worst_v < 1e-5 and worst_j < 1e-5 and worst_k < 1e-5


def test_pose_correctives_flag(files, model):
    rng = np.random.default_rng(3)
    p = random_params(model, rng)
    off = SmplxModel(files["v11"], pose_correctives=False)
    a, b = model.forward(p), off.forward(p)
    assert np.abs(a.vertices - b.vertices).max() > 1e-3  # correctives matter ...
    np.testing.assert_allclose(a.joints, b.joints, atol=1e-12)  # ... but never move the joints
    rest = model.rest_params()  # every local rotation the identity (undo the hand mean): no correctives
    rest.pose[25:] = -np.concatenate([model.hands_mean["left"], model.hands_mean["right"]]).reshape(30, 3)
    np.testing.assert_allclose(model.effective_pose(rest), 0.0, atol=1e-15)
    np.testing.assert_allclose(model.forward(rest).vertices, off.forward(rest).vertices, atol=1e-12)


def test_body25_points_are_vertices_and_joints(model):
    rng = np.random.default_rng(4)
    p = random_params(model, rng)
    out = model.forward(p)
    for k, name in enumerate(BODY25_NAMES):
        kind, i = BODY25_SOURCES[name]
        ref = out.joints[i] if kind == "j" else out.vertices[i]
        np.testing.assert_allclose(out.keypoints[k], ref, atol=1e-12, err_msg=name)
    for side, wrist in (("left", 20), ("right", 21)):
        hk = model.evaluate(model.hand_keypoint_points(side), p)
        assert hk.shape == (21, 3)
        np.testing.assert_allclose(hk[0], out.joints[wrist], atol=1e-12)


# ----------------------------------------------------------------------------- 2. file generations
def test_v10_file_twenty_directions(files):
    m = SmplxModel(files["v10"])
    assert m.shape_dir_width == 20 and m.file_joint_names is None and m.joint_names == list(SMPLX_JOINT_NAMES)
    a = fake_smplx_arrays(20, seed=2)
    rng = np.random.default_rng(5)
    beta, psi = rng.normal(size=10), rng.normal(size=10)
    ref = a["v_template"] + a["shapedirs"][:, :, :10] @ beta + a["shapedirs"][:, :, 10:] @ psi
    np.testing.assert_allclose(m.rest_vertices(beta, psi), ref, atol=1e-9)
    out = m.forward(random_params(m, rng))
    assert np.isfinite(out.vertices).all() and out.vertices.shape == (10475, 3)
    with pytest.raises(ValueError, match="n_betas"):
        SmplxModel(files["v10"], n_betas=11)


def test_npz_without_joint2num_and_loader_entry_point(tmp_path):
    path = write_fake_smplx(tmp_path / "SMPLX_NEUTRAL.npz", 400, seed=3)
    m = load_body_model("smplx", model_path=path, n_betas=16, num_pca_comps=6)
    assert m.n_shape == 16 and m.num_pca_comps == 6 and m.joint_names[22:25] == ["Jaw", "L_Eye", "R_Eye"]
    assert m.contact_sets == {} and len(m.surface_ids) == 10475 and m.faces.shape == (20908, 3)


# ----------------------------------------------------------------------------- 3. Jacobians
def _fd(fn, x0, eps):
    """Central differences of fn at x0; eps a scalar or one step per variable."""
    eps = np.broadcast_to(np.asarray(eps, float), x0.shape)
    cols = []
    for i in range(len(x0)):
        e = np.zeros_like(x0)
        e[i] = eps[i]
        cols.append((fn(x0 + e) - fn(x0 - e)) / (2 * eps[i]))
    return np.stack(cols, axis=-1)


def _rel(Ja, Jf) -> float:
    return float(np.abs(Ja - Jf).max() / max(np.abs(Jf).max(), 1e-12))


@pytest.mark.parametrize("correctives", [True, False])
def test_jacobians_match_finite_differences(files, model, correctives):
    m = model if correctives else SmplxModel(files["v11"], pose_correctives=False)
    joints = [(n, "xyz") for n in BODY_JOINT_NAMES] + [("Jaw", "xyz"), ("L_Index2", "xyz"), ("R_Thumb3", "xz")]
    layout = FitLayout(m, LayoutSpec(joints=tuple(joints), free_shape=tuple(range(m.n_betas))))
    rng = np.random.default_rng(11)
    base = random_params(m, rng)
    x0 = layout.pack(base)
    vids = np.concatenate([rng.choice(10475, 40, replace=False), [9120, 5770, 8635, 4933, 8079]])
    sets = {"vertices": m.vertex_points(vids), "BODY_25": m.keypoint_points(),
            "left hand": m.hand_keypoint_points("left")}
    g = layout.pose_slice.start
    blocks = {"translation": layout.translation_slice, "global": slice(g, g + 3),
              "pose": slice(g + 3, layout.pose_slice.stop), "shape": layout.shape_slice}
    # steps: 1e-6 for pose, global rotation and translation, 1e-5 for shape
    eps = np.where(np.arange(layout.size) >= layout.shape_slice.start, 1e-5, 1e-6)
    report = []
    for name, pts in list(sets.items()) + [("joints", None)]:
        if pts is None:  # joint heads through joints_jacobian
            x, Ja = m.joints_jacobian(base, layout)
            Jf = _fd(lambda z: m.kinematics(layout.unpack(z, base))[1].tF, x0, eps)
        else:
            x, Ja = m.evaluate(pts, base, layout, with_jacobian=True)
            np.testing.assert_allclose(x, m.evaluate(pts, base), atol=0)
            Jf = _fd(lambda z, pts=pts: m.evaluate(pts, layout.unpack(z, base)), x0, eps)
        for bname, sl in blocks.items():
            report.append((name, bname, _rel(Ja[..., sl], Jf[..., sl])))
        if name == "vertices" and correctives:  # without the corrective term the pose block is wrong
            ident, kin = m.kinematics(base)
            _, contrib = lbs.skin(kin, pts, m.rest_positions(pts, ident, kin))
            J_lbs = lbs.pose_jacobian(kin, pts, contrib, m.effective_pose(base), layout.active_joints, m.subtree)
            J_lbs = J_lbs.reshape(pts.n, 3, -1)[:, :, layout.pose_component_index]
            missing = _rel(J_lbs, Jf[..., layout.pose_slice])
            assert missing > 1e-3
            report.append((name, "pose w/o corrective term", missing))
    print(f"\nJacobian relative errors (pose_correctives={correctives}, {layout.size} variables):")
    for name, bname, err in report:
        print(f"  {name:10s} {bname:12s} {err:.2e}")
    assert max(err for _, bname, err in report if "w/o" not in bname) < 1e-5


def test_hand_pca_jacobian(model):
    rng = np.random.default_rng(12)
    p = random_params(model, rng)
    pts = model.hand_keypoint_points("right")
    x, Ja = model.hand_pca_jacobian(pts, p, "right")
    c0 = p.extra["right_hand_pca"].copy()

    def at(c):
        q = p.copy()
        q.extra["right_hand_pca"] = c
        return model.evaluate(pts, q)

    Jf = _fd(at, c0, 1e-6)
    err = _rel(Ja, Jf)
    print(f"\nhand PCA Jacobian relative error: {err:.2e}")
    assert Ja.shape == (21, 3, 12) and err < 1e-5


# ----------------------------------------------------------------------------- 4. bad files
@pytest.fixture(scope="module")
def small_arrays():
    return fake_smplx_arrays(20, seed=4)


def _write(path, arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def _raises(path, *fragments):
    with pytest.raises(ModelFileError) as info:
        SmplxModel(path)
    msg = str(info.value)
    assert Path(path).name in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def test_missing_and_truncated_files(tmp_path, files, small_arrays):
    _raises(tmp_path / "SMPLX_MISSING.npz", "not found")
    data = files["v10"].read_bytes()
    half = tmp_path / "SMPLX_HALF.npz"
    half.write_bytes(data[: len(data) // 2])
    _raises(half, "truncated")
    pkl = files["pkl"].read_bytes()
    half_pkl = tmp_path / "SMPLX_HALF.pkl"
    half_pkl.write_bytes(pkl[: len(pkl) // 2])
    _raises(half_pkl, "truncated")
    a = dict(small_arrays)
    del a["posedirs"]
    _raises(_write(tmp_path / "SMPLX_NOPOSE.npz", a), "missing array 'posedirs'")
    (tmp_path / "SMPLX.txt").write_text("x")
    _raises(tmp_path / "SMPLX.txt", "suffix")


def test_wrong_shapes_nan_and_width(tmp_path, small_arrays):
    a = dict(small_arrays, v_template=small_arrays["v_template"][:, :2])
    _raises(_write(tmp_path / "SMPLX_SHAPE.npz", a), "'v_template'", "(10475, 2)", "expected (10475, 3)")
    a = dict(small_arrays, J_regressor=small_arrays["J_regressor"][:24])
    _raises(_write(tmp_path / "SMPLX_JREG.npz", a), "'J_regressor'", "(24, 10475)", "expected (55, 10475)")
    sd = small_arrays["shapedirs"].copy()
    sd[5, 1, 3] = np.nan
    _raises(_write(tmp_path / "SMPLX_NAN.npz", dict(small_arrays, shapedirs=sd)), "'shapedirs'", "NaN")
    sd = np.concatenate([small_arrays["shapedirs"]] * 15, axis=2)  # 300 directions
    _raises(_write(tmp_path / "SMPLX_W300.npz", dict(small_arrays, shapedirs=sd)), "300 directions", "400", "20")
    bad = small_arrays["kintree_table"].copy()
    bad[0, 30] = 3
    _raises(_write(tmp_path / "SMPLX_TREE.npz", dict(small_arrays, kintree_table=bad)), "joint 30")
    obj = dict(small_arrays, v_template=np.array([{"a": 1}], dtype=object))
    _raises(_write(tmp_path / "SMPLX_OBJ.npz", obj), "'v_template'")


def test_posedirs_alternative_layout(tmp_path, small_arrays):
    pd = small_arrays["posedirs"]
    flat = np.ascontiguousarray(pd.reshape(-1, pd.shape[-1]).T)  # (486, 3V), body-models' internal layout
    m1 = SmplxModel(_write(tmp_path / "SMPLX_A.npz", small_arrays))
    m2 = SmplxModel(_write(tmp_path / "SMPLX_B.npz", dict(small_arrays, posedirs=flat)))
    p = random_params(m1, np.random.default_rng(0))
    np.testing.assert_allclose(m1.forward(p).vertices, m2.forward(p).vertices, atol=1e-12)


class _Evil:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused(tmp_path):
    marker = tmp_path / "PWNED"
    path = tmp_path / "SMPLX_EVIL.pkl"
    with open(path, "wb") as fh:
        pickle.dump({"payload": _Evil(marker), "v_template": np.zeros((3, 3))}, fh, protocol=2)
    msg = _raises(path, "disallowed class", "system")
    assert not marker.exists()
    path2 = tmp_path / "SMPLX_EVAL.pkl"
    with open(path2, "wb") as fh:
        pickle.dump({"x": eval}, fh, protocol=2)  # any other global is refused too
    _raises(path2, "eval")
    print("\nrefused:", msg)


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_restricted_unpickler_rebuilds_arrays_and_sparse(protocol):
    import io

    from scipy import sparse

    from prox_drake.body.smplx import RestrictedUnpickler, _plain

    rng = np.random.default_rng(protocol)
    dense = rng.normal(size=(5, 7)) * (rng.uniform(size=(5, 7)) < 0.4)
    blob = pickle.dumps({"csc": sparse.csc_matrix(dense), "csr": sparse.csr_matrix(dense), "a": np.arange(4.0),
                         "s": np.float32(2.5), "i": np.int64(3), "names": {"Pelvis": 0}}, protocol=protocol)
    out = {k: _plain(v) for k, v in RestrictedUnpickler(io.BytesIO(blob), encoding="latin1").load().items()}
    np.testing.assert_array_equal(out["csc"], dense)
    np.testing.assert_array_equal(out["csr"], dense)
    np.testing.assert_array_equal(out["a"], np.arange(4.0))
    assert out["s"] == np.float32(2.5) and out["i"] == 3 and out["names"] == {"Pelvis": 0}


# ----------------------------------------------------------------------------- 5. hand PCA
def test_hand_pca(files, model):
    rng = np.random.default_rng(8)
    p = model.rest_params()
    for side, rows in (("left", LEFT_HAND_JOINTS), ("right", RIGHT_HAND_JOINTS)):
        p.extra[f"{side}_hand_pca"] = np.zeros(12)
        np.testing.assert_allclose(model.hand_pose(p, side).reshape(-1), model.hands_mean[side])
        c = rng.normal(size=12)
        p.extra[f"{side}_hand_pca"] = c
        expected = model.hands_mean[side] + c @ model.hands_components[side][:12]
        np.testing.assert_allclose(model.hand_pose(p, side).reshape(-1), expected, atol=1e-12)
        np.testing.assert_allclose(model.effective_pose(p)[rows].reshape(-1), expected, atol=1e-12)
    # The same hands given as full axis-angle on a flat-mean model give the same body.
    flat = SmplxModel(files["v11"], flat_hand_mean=True)
    q = model.rest_params()
    q.pose = model.effective_pose(p)
    q.pose[0] = 0.0
    np.testing.assert_allclose(flat.forward(q).vertices, model.forward(p).vertices, atol=1e-12)
    np.testing.assert_allclose(flat.hand_pose(flat.rest_params(), "left"), 0.0)  # flat: no mean
    with pytest.raises(ValueError, match="num_pca_comps"):
        p.extra["left_hand_pca"] = np.zeros(5)
        model.forward(p)


def test_params_from_prox_result(model):
    rng = np.random.default_rng(13)
    res = {"betas": rng.normal(size=(1, 10)), "global_orient": rng.normal(size=(1, 3)),
           "transl": rng.normal(size=(1, 3)), "body_pose": rng.normal(size=(1, 63)) * 0.3,
           "jaw_pose": rng.normal(size=(1, 3)) * 0.1, "leye_pose": np.zeros((1, 3)), "reye_pose": np.zeros((1, 3)),
           "expression": rng.normal(size=(1, 10)), "left_hand_pose": rng.normal(size=(1, 12)),
           "right_hand_pose": rng.normal(size=(1, 45)) * 0.2, "pose_embedding": np.zeros((1, 32))}
    p = model.params_from_prox(res)
    np.testing.assert_allclose(p.shape, res["betas"][0])
    np.testing.assert_allclose(p.pose[1:22].reshape(-1), res["body_pose"][0])
    left = model.hands_mean["left"] + res["left_hand_pose"][0] @ model.hands_components["left"][:12]
    np.testing.assert_allclose(model.hand_pose(p, "left").reshape(-1), left)
    np.testing.assert_allclose(model.hand_pose(p, "right").reshape(-1),
                               model.hands_mean["right"] + res["right_hand_pose"][0])
    with pytest.raises(ValueError, match="body_pose"):
        model.params_from_prox(dict(res, body_pose=np.zeros((1, 69))))


# ----------------------------------------------------------------------------- 6. pickle path
def test_pkl_round_trip_matches_npz(files):
    a, b = SmplxModel(files["v10"]), SmplxModel(files["pkl"])
    assert b.file_joint_names == list(SMPLX_JOINT_NAMES)
    p = random_params(a, np.random.default_rng(9))
    oa, ob = a.forward(p), b.forward(p)
    np.testing.assert_allclose(ob.vertices, oa.vertices, atol=1e-12)
    np.testing.assert_allclose(ob.joints, oa.joints, atol=1e-12)
    np.testing.assert_allclose(ob.keypoints, oa.keypoints, atol=1e-12)


# ----------------------------------------------------------------------------- conventions
def test_joint_limit_sign_conventions(model):
    """The signs documented in ``smplx_joint_limits`` on the (SMPL-X-axes) humanoid."""
    lim = model.joint_limits
    assert set(lim) == set(BODY_JOINT_NAMES)
    for name in BODY_JOINT_NAMES:
        assert lim[name].shape == (3, 2) and (lim[name][:, 0] < lim[name][:, 1]).all()
        if name.startswith("L_"):
            mirrored = lim["R_" + name[2:]]
            np.testing.assert_allclose(mirrored[0], lim[name][0])
            np.testing.assert_allclose(mirrored[1:], -lim[name][1:, ::-1])
    assert lim["L_Knee"][0, 0] == 0.0 and lim["L_Elbow"][1, 1] == 0.0 and lim["R_Elbow"][1, 0] == 0.0
    rest = model.forward(model.rest_params()).joints
    J = model.joint_index

    def moved(joint, axis, angle, child):
        p = model.rest_params()
        p.pose[J(joint), axis] = angle
        return model.forward(p).joints[J(child)] - rest[J(child)]

    assert moved("L_Knee", 0, 1.0, "L_Ankle")[2] < -0.1  # +x flexes the knee: ankle backward
    assert moved("R_Knee", 0, 1.0, "R_Ankle")[2] < -0.1
    assert moved("L_Elbow", 1, -1.0, "L_Wrist")[2] > 0.1  # left elbow flexes with -y
    assert moved("R_Elbow", 1, 1.0, "R_Wrist")[2] > 0.1  # right elbow with +y
    assert moved("L_Hip", 0, -1.0, "L_Knee")[2] > 0.1  # -x flexes the hip
    assert moved("L_Hip", 2, 0.5, "L_Knee")[0] > 0.05  # +z abducts the left leg
    assert moved("Spine1", 0, 0.5, "Neck")[2] > 0.05  # +x bends forward
    # SMPL-X axes: the subject's left is +x, up is +y
    assert rest[J("L_Shoulder"), 0] > 0 > rest[J("R_Shoulder"), 0] and rest[J("Head"), 1] > rest[0, 1]


def test_body_segments(tmp_path, files):
    seg = tmp_path / "body_segments"
    seg.mkdir()
    for k, part in enumerate(CONTACT_PARTS):
        (seg / f"{part}.json").write_text(json.dumps({"verts_ind": [k, k + 10, k, 5], "faces_ind": [1]}))
    m = SmplxModel(files["v10"], body_segments_dir=seg)
    assert set(m.contact_sets) == set(CONTACT_PARTS)
    np.testing.assert_array_equal(m.contact_sets["L_Leg"], np.unique([2, 12, 2, 5]))
    (seg / "thighs.json").unlink()
    with pytest.raises(ModelFileError, match="thighs"):
        load_body_segments(seg)
