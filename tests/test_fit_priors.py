"""Anatomical pose prior and ANNY shape prior: Jacobians against central differences, and
known answers (neutral, chains, symmetry, adult optimum, known height, calibration)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator
from scipy.optimize import least_squares

from prox_drake.body import FitLayout, LayoutSpec, default_layout_spec, load_body_model
from prox_drake.body.shape_calibration import (
    PHENOTYPES, ShapeCalibration, _rest_stature, beta_moments, hermite, load_shape_calibration, pchip_slopes,
    read_wheel_tables,
)  # fmt: skip
from prox_drake.body.smplx import BODY_JOINT_NAMES, SmplxModel
from prox_drake.body.smplx_synthetic import write_fake_smplx
from prox_drake.fit.priors import (
    MIRROR, AnatomicalPosePrior, AnnyShapePrior, PosePriorConfig, neutral_pose, pose_structure,
)  # fmt: skip
from prox_drake.fit.blocks import frame_blocks
from prox_drake.fit.state import FitState
from tests.conftest import central_differences


@pytest.fixture(scope="module")
def anny():
    model = load_body_model("anny")
    layout = FitLayout(model, default_layout_spec(model, free_shape=True, twist_segments=True))
    return model, layout


@pytest.fixture(scope="module")
def smplx(tmp_path_factory):
    path = write_fake_smplx(tmp_path_factory.mktemp("smplx") / "SMPLX_FAKE.npz", 400, seed=1)
    model = SmplxModel(path)
    layout = FitLayout(model, LayoutSpec(joints=tuple((n, "xyz") for n in BODY_JOINT_NAMES), free_shape=(0, 1)))
    return model, layout


@pytest.fixture(scope="module")
def cal():
    return load_shape_calibration()


def _state(model, layout, x):
    return FitState(model, layout, model.rest_params()).at(x)


def _check_jacobian(term, model, layout, x0, eps=1e-6, rtol=1e-6):
    vars_ = term.variables(layout)

    def residual(xv):
        x = x0.copy()
        x[vars_] = xv
        return term.residuals(_state(model, layout, x))[0]

    s, J = term.residuals(_state(model, layout, x0))
    assert J.shape == (len(s), len(vars_))
    fd = central_differences(residual, x0[vars_], np.full(len(vars_), eps))
    assert np.abs(J - fd).max() / max(np.abs(fd).max(), 1e-8) < rtol


def _pose_x(layout, pose, x=None):
    """x with the pose variables taken from a (J, 3) pose array."""
    x = np.zeros(layout.size) if x is None else x.copy()
    for i in layout.variables_of("pose."):
        name = layout.names[i]
        x[i] = pose[layout.model.joint_index(name[5:-2]), "xyz".index(name[-1])]
    return x


# ----------------------------------------------------------------------------- pose prior
@pytest.mark.parametrize("which", ["anny", "smplx"])
def test_pose_prior_jacobian(which, anny, smplx, rng):
    model, layout = anny if which == "anny" else smplx
    term = AnatomicalPosePrior(layout, PosePriorConfig(symmetry=0.1, function_scale=(1.0, 2.0, 1.5)), weight=3.0)
    x0 = layout.pack(model.rest_params()) + rng.normal(size=layout.size) * 0.2
    _check_jacobian(term, model, layout, x0)
    (block,), _ = frame_blocks(FitState(model, layout, model.rest_params()), [term], [], [])
    assert np.allclose(block.residuals(x0)[0], np.sqrt(3.0) * term.residuals(_state(model, layout, x0))[0])
    assert len(term.row_labels) == len(term.residuals(_state(model, layout, x0))[0])


@pytest.mark.parametrize("which", ["anny", "smplx"])
@pytest.mark.parametrize("neutral", ["relaxed", "rest"])
def test_pose_prior_zero_at_neutral(which, neutral, anny, smplx):
    model, layout = anny if which == "anny" else smplx
    cfg = PosePriorConfig(neutral=neutral, symmetry=1.0)
    term = AnatomicalPosePrior(layout, cfg)
    x = _pose_x(layout, neutral_pose(model, cfg))
    s, _ = term.residuals(_state(model, layout, x))
    assert np.abs(s).max() < 1e-12
    assert (np.abs(term.residuals(_state(model, layout, x + 0.01))[0]).max() > 0)


@pytest.mark.parametrize("which", ["anny", "smplx"])
def test_relaxed_neutral_lowers_the_arms(which, anny, smplx):
    """The relaxed neutral puts the upper arms ~14 deg from the vertical (rest: 42 / 90 deg)."""
    model, _ = anny if which == "anny" else smplx
    params = model.rest_params()
    params.pose = neutral_pose(model)
    joints = model.forward(params, vertex_ids=[0]).joints
    up = model.body_up if which == "anny" else np.array([0.0, 1.0, 0.0])
    names = ("upperarm01", "lowerarm01") if which == "anny" else ("Shoulder", "Elbow")
    for side in "LR":
        a, b = ((f"{n}.{side}" for n in names) if which == "anny" else (f"{side}_{n}" for n in names))
        d = joints[model.joint_index(b)] - joints[model.joint_index(a)]
        angle = np.degrees(np.arccos(-d @ up / np.linalg.norm(d)))
        assert abs(angle - 14.0) < (1.5 if which == "anny" else 4.0), angle


def test_pose_prior_stiffness_follows_range_of_motion(anny, smplx):
    """Small ranges are stiff: knee ab/adduction and hip twist over hip / knee flexion."""
    for model, layout, knee, hip in ((*anny, "lowerleg01.L", "upperleg01.L"), (*smplx, "L_Knee", "L_Hip")):
        term = AnatomicalPosePrior(layout, PosePriorConfig(chain=0.0))
        coef = {layout.names[i][5:]: term._A[k, k] for k, i in enumerate(term.variables(layout))}
        assert coef[f"{knee}.z"] > 5 * coef[f"{knee}.x"]
        assert coef[f"{hip}.y"] > 1.5 * coef[f"{hip}.x"]
        # rho_ref: mean(rho_ref^2 / rho^2) = 1 over the body joints.
        body = [k for k, i in enumerate(term.variables(layout)) if layout.names[i][5:-2] in pose_structure(model).body]
        assert np.isclose(np.mean(term._A[body, body] ** 2), 1.0)
    # SMPL-X takes ANNY's literature ranges through the axis map: shoulder flexion is SMPL-X y.
    st_a, st_s = pose_structure(anny[0]), pose_structure(smplx[0])
    assert np.isclose(st_s.rom["L_Shoulder"][1], st_a.rom["upperarm01.L"][0])
    assert np.isclose(st_s.rom["L_Wrist"][2], st_a.rom["wrist.L"][0])
    assert np.isclose(3 * st_s.rom["Spine2"].sum(), 5 * st_a.rom["spine03"].sum())


@pytest.mark.parametrize("which", ["anny", "smplx"])
def test_chain_rows_vanish_for_equal_joints(which, anny, smplx, rng):
    model, layout = anny if which == "anny" else smplx
    term = AnatomicalPosePrior(layout, PosePriorConfig(deviation=0.0, chain=1.0, neutral="rest"))
    st = pose_structure(model)
    pose = np.zeros((model.n_joints, 3))
    for chain in st.chains:
        aa = rng.normal(size=3) * 0.2
        for name in chain:
            pose[model.joint_index(name)] = aa
    x = _pose_x(layout, pose)
    assert np.abs(term.residuals(_state(model, layout, x))[0]).max() < 1e-12
    pose[model.joint_index(st.chains[0][1])] += [0.1, 0.0, 0.0]  # one middle bone bends more
    s = term.residuals(_state(model, layout, _pose_x(layout, pose)))[0]
    assert np.count_nonzero(np.abs(s) > 1e-9) == 2  # its two neighbours' differences
    # Spreading a bend over the chain is cheaper than concentrating it (default config).
    full = AnatomicalPosePrior(layout, PosePriorConfig(neutral="rest"))
    spine = st.chains[0]
    spread, one = np.zeros((model.n_joints, 3)), np.zeros((model.n_joints, 3))
    for name in spine:
        spread[model.joint_index(name), 0] = 0.5 / len(spine)
    one[model.joint_index(spine[1]), 0] = 0.5

    def cost(p):
        return float(np.sum(full.residuals(_state(model, layout, _pose_x(layout, p)))[0] ** 2))

    assert cost(one) > 5 * cost(spread)


@pytest.mark.parametrize("which", ["anny", "smplx"])
def test_symmetry_rows_vanish_for_mirrored_poses(which, anny, smplx, rng):
    model, layout = anny if which == "anny" else smplx
    term = AnatomicalPosePrior(layout, PosePriorConfig(deviation=0.0, chain=0.0, symmetry=1.0))
    pose = np.zeros((model.n_joints, 3))
    pairs = pose_structure(model).pairs
    for left, right in pairs:
        aa = rng.normal(size=3) * 0.3
        pose[model.joint_index(left)], pose[model.joint_index(right)] = aa, aa * MIRROR
    x = _pose_x(layout, pose)
    assert np.abs(term.residuals(_state(model, layout, x))[0]).max() < 1e-12
    pose[model.joint_index(pairs[0][1]), 2] += 0.2
    assert np.abs(term.residuals(_state(model, layout, _pose_x(layout, pose)))[0]).max() > 0.02
    assert not any(lbl.startswith("symmetry") for lbl in AnatomicalPosePrior(layout).row_labels)  # off by default


def test_anny_mirror_convention_on_the_mesh(anny, rng):
    """Left axis-angle aa and right aa * (1, -1, -1) give a mesh mirrored through x = 0."""
    model, _ = anny
    pose = np.zeros((model.n_joints, 3))
    for left, right in pose_structure(model).pairs:
        aa = rng.normal(size=3) * 0.3
        pose[model.joint_index(left)], pose[model.joint_index(right)] = aa, aa * MIRROR
    params = model.rest_params()
    params.pose = pose
    v = model.forward(params).vertices
    from scipy.spatial import cKDTree

    d, _ = cKDTree(v * np.array([-1.0, 1.0, 1.0])).query(v)
    assert d.max() < 1e-4


# ----------------------------------------------------------------------------- shape calibration
def test_wheel_tables(cal):
    ages, years, tables = read_wheel_tables()
    assert np.allclose(ages, [0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0])
    assert np.allclose(years, [0, 1, 4, 11, 16, 18, 64, 110])
    assert tables["boys_height_age"][-1] == pytest.approx(0.67)
    assert np.allclose(tables["girls_proportions_alpha"], 1.0, atol=1e-5)  # uniform (1.0000005)
    # Moment-matched means at the anchors equal the Beta means.
    for a, al, be in zip(tables["boys_weight_age"], tables["boys_weight_alpha"], tables["boys_weight_beta"]):
        assert cal.mean("weight", 0.0, a)[0] == pytest.approx(beta_moments(al, be)[0])


def test_pchip_matches_scipy(cal):
    x, y = cal.age_anchors, cal.year_anchors
    d = pchip_slopes(x, y)
    ref = PchipInterpolator(x, y)
    for t in np.linspace(0.0, 1.0, 57):
        v, dv = hermite(x, y, d, t)
        assert v == pytest.approx(float(ref(t)), abs=1e-9)
        if 0 < t < 1:
            assert dv == pytest.approx(float(ref(t, 1)), rel=1e-9, abs=1e-9)
    assert cal.anny_age(40.0) == pytest.approx(0.80, abs=0.005)


def test_stature_table_against_the_mesh(anny, cal, rng):
    model, _ = anny
    for _ in range(4):
        s = np.array([rng.uniform(), rng.uniform(0.67, 1), rng.uniform(), rng.uniform(), rng.uniform(0.2, 0.8),
                      rng.uniform()])
        assert abs(cal.stature(s)[0] - _rest_stature(model, s)) < 0.003
    s = np.array([0.3, 0.8, 0.4, 0.6, 0.45, 0.4])
    h = cal.height_for_stature(1.80, s)
    s[4] = h
    assert cal.stature(s)[0] == pytest.approx(1.80, abs=1e-9)


def test_calibration_cache_roundtrip(tmp_path, anny, cal):
    path = tmp_path / "cal.npz"
    built = load_shape_calibration(anny[0], path=path)
    again = load_shape_calibration(path=path)
    assert isinstance(again, ShapeCalibration) and path.exists()
    assert np.array_equal(built.stature_corners, cal.stature_corners)
    assert again.std("weight") == cal.std("weight")


# ----------------------------------------------------------------------------- shape prior
_SHAPES = [np.array([0.3, 0.78, 0.4, 0.6, 0.45, 0.4]), np.array([0.8, 0.9, 0.7, 0.2, 0.6, 0.7]),
           np.array([0.5, 0.3, 0.3, 0.3, 0.3, 0.3])]


@pytest.mark.parametrize("kwargs", [{}, {"stature": 1.75, "gender": 1.0}, {"age_years": (30.0, 10.0)}])
def test_shape_prior_jacobian(kwargs, anny, cal):
    model, layout = anny
    term = AnnyShapePrior(layout, calibration=cal, **kwargs)
    for shape in _SHAPES:
        params = model.rest_params(shape)
        _check_jacobian(term, model, layout, layout.pack(params), eps=1e-6, rtol=1e-5)
    # A layout with only some shape values free takes the others from ``base_shape``; the
    # term works through a solver's FrameBlock (which hands it the bare vector).
    part = FitLayout(model, LayoutSpec(joints=(("spine05", "xyz"),), free_shape=(1, 4)))
    t2 = AnnyShapePrior(part, calibration=cal, base_shape=_SHAPES[0], **kwargs)
    base = model.rest_params(_SHAPES[0])
    state = FitState(model, part, base)
    (block,), _ = frame_blocks(state, [t2], [], [])
    r, J = block.residuals(part.pack(base))
    r_full, J_full = t2.shape_residuals(_SHAPES[0])
    assert np.allclose(r, r_full) and np.allclose(J, J_full[:, [1, 4]])


def _optimum(term, x0=None, fixed_gender=None):
    lo = np.array([0, 0.67, 0, 0, 0, 0.0])
    hi = np.ones(6)
    x0 = np.array([0.5, 0.85, 0.5, 0.55, 0.5, 0.5]) if x0 is None else x0
    free = np.arange(6) if fixed_gender is None else np.arange(1, 6)

    def full(z):
        s = x0.copy()
        s[free] = z
        if fixed_gender is not None:
            s[0] = fixed_gender
        return s

    res = least_squares(lambda z: term.shape_residuals(full(z))[0], x0[free],
                        jac=lambda z: term.shape_residuals(full(z))[1][:, free], bounds=(lo[free], hi[free]))
    return full(res.x)


def test_shape_prior_prefers_adults(anny, cal):
    _, layout = anny
    term = AnnyShapePrior(layout, calibration=cal)
    best = _optimum(term)
    years = cal.years(best[1])[0]
    assert 18.0 <= years <= 65.0 and years == pytest.approx(40.0, abs=1.0)
    adult, child = np.array([0.5, 0.8, 0.4, 0.45, 0.37, 0.5]), np.array([0.5, 0.3, 0.4, 0.45, 0.37, 0.5])
    assert term.cost(child) > term.cost(adult) + 2.0
    assert term.cost(adult) < 1.0
    # Residuals are finite on the whole box.
    for corner in np.stack(np.meshgrid(*[[0.0, 1.0]] * 6, indexing="ij"), -1).reshape(-1, 6):
        r, J = term.shape_residuals(corner)
        assert np.all(np.isfinite(r)) and np.all(np.isfinite(J))


def test_known_height_moves_the_optimum(anny, cal):
    _, layout = anny
    free = _optimum(AnnyShapePrior(layout, calibration=cal, gender=0.0), fixed_gender=0.0)
    s_free = cal.stature(free)[0]
    assert 1.70 < s_free < 1.85  # the calibrated adult male (height value ~0.39)
    for target in (1.62, 1.95):
        known = _optimum(AnnyShapePrior(layout, calibration=cal, gender=0.0, stature=target), fixed_gender=0.0)
        assert abs(cal.stature(known)[0] - target) < 0.25 * abs(s_free - target)
        assert np.sign(known[4] - free[4]) == np.sign(target - s_free)


def test_known_gender(anny, cal):
    _, layout = anny
    woman = AnnyShapePrior(layout, calibration=cal, gender=1.0)
    best = _optimum(woman)
    assert best[0] > 0.9
    # Women's mean height value is lower, and the prior knows it.
    assert cal.mean("height", 1.0, 0.8)[0] < cal.mean("height", 0.0, 0.8)[0]
    assert all(cal.std(p) > 0 for p in PHENOTYPES)
