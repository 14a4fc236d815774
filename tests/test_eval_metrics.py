"""Metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from prox_drake.eval import metrics as M

RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
FLOOR = lambda p: np.asarray(p)[:, 2]  # noqa: E731  signed distance to the floor z = 0


def test_pje_and_v2v_by_hand():
    gt = np.zeros((2, 3))
    pred = np.array([[0.003, 0.004, 0.0], [0.0, 0.0, 0.0]])  # 5 mm and 0 mm
    assert M.pje(pred, gt) == pytest.approx(2.5)
    assert M.v2v(pred + [0.0, 0.0, 0.01], gt) == pytest.approx((np.hypot(5, 10) + 10) / 2)
    with pytest.raises(ValueError):
        M.pje(np.zeros((3, 3)), np.zeros((2, 3)))


def test_umeyama_recovers_a_known_similarity_exactly():
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    s, R, t = 2.0, RZ90, np.array([1.0, 2.0, 3.0])
    dst = s * src @ R.T + t  # by hand: (1,2,3), (1,4,3), (-1,2,3), (1,2,5)
    assert np.allclose(dst, [[1, 2, 3], [1, 4, 3], [-1, 2, 3], [1, 2, 5]])
    s_hat, R_hat, t_hat = M.umeyama(src, dst)
    assert s_hat == pytest.approx(2.0, abs=1e-12)
    assert np.allclose(R_hat, RZ90, atol=1e-12) and np.allclose(t_hat, t, atol=1e-12)
    assert M.p_pje(src, dst) == pytest.approx(0.0, abs=1e-9)
    assert M.p_v2v(src, dst) == pytest.approx(0.0, abs=1e-9)
    # Without scale the best fit is the rotation alone: R recovered, s = 1.
    s1, R1, _ = M.umeyama(src, dst, with_scale=False)
    assert s1 == 1.0 and np.allclose(R1, RZ90, atol=1e-12)


def test_umeyama_never_returns_a_reflection(rng):
    src = rng.normal(size=(10, 3))
    mirrored = src * [-1.0, 1.0, 1.0]
    _, R, _ = M.umeyama(src, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_procrustes_scale_example_by_hand():
    # The prediction is the GT shrunk to half about the origin plus a 1 m shift: PJE is large,
    # p.PJE is zero.  Hand value: gt points (+-0.1, 0, 0); pred (1 +- 0.05, 0, 0): errors 0.95 and 1.05 m.
    gt = np.array([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    pred = gt * 0.5 + [1.0, 0.0, 0.0]
    assert M.pje(pred[:2], gt[:2]) == pytest.approx(1000.0)
    assert M.p_pje(pred, gt) == pytest.approx(0.0, abs=1e-9)


def test_penetration_by_hand():
    vertices = np.array([[0, 0, -0.02], [0, 0, -0.005], [0, 0, 0.1]])
    pen = M.penetration(vertices, FLOOR)
    assert pen["mean_depth_mm"] == pytest.approx(12.5)
    assert pen["max_depth_mm"] == pytest.approx(20.0)
    assert pen["share_vertices"] == pytest.approx(2 / 3)
    assert pen["deep"] is True
    assert M.penetration(vertices[1:], FLOOR)["deep"] is False
    assert M.penetration(vertices[2:], FLOOR)["mean_depth_mm"] == 0.0


def test_contact_by_hand():
    pred = np.array([[0, 0, 0.01], [0, 0, 0.05], [0, 0, 0.0], [0, 0, 0.015]])  # in contact: T F T T
    gt_contact = np.array([True, True, False, False])
    scores = M.contact_scores(pred, gt_contact, FLOOR)
    assert scores["contact_recall"] == pytest.approx(0.5)  # 1 of 2 GT contacts reproduced
    assert scores["false_contact"] == pytest.approx(2 / 3)  # 2 of 3 predicted contacts are false
    none = M.contact_scores(pred + [0, 0, 1], np.zeros(4, bool), FLOOR)
    assert none == {"contact_recall": None, "false_contact": None}


def test_jitter_of_a_quadratic_is_its_acceleration():
    fps = 30.0
    a = np.array([1.0, -2.0, 0.5])  # m/s^2
    t = np.arange(12) / fps
    joints = (0.5 * t[:, None, None] ** 2 * a + np.array([[0.0, 0.0, 1.0], [0.3, 0.1, 1.4]])
              + t[:, None, None] * [0.2, 0.0, 0.0])
    assert M.jitter(joints, fps) == pytest.approx(np.sqrt(1 + 4 + 0.25), rel=1e-9)
    assert M.jitter(joints[:2], fps) is None
    # At 15 fps with every second frame the same trajectory has the same acceleration.
    assert M.jitter(joints[::2], fps / 2) == pytest.approx(np.sqrt(5.25), rel=1e-9)


def test_foot_skating_of_a_sliding_foot():
    fps = 30.0
    T = 10
    t = np.arange(T) / fps
    foot = np.zeros((T, 2, 3))
    foot[:, 0, 0], foot[:, 0, 1] = 0.3 * t, 0.4 * t  # sliding on the floor at 0.5 m/s
    foot[:, 1, 2] = 0.3  # the other foot is in the air, moving fast
    foot[:, 1, 0] = 3.0 * t
    assert M.foot_skating(foot, fps, sdf=FLOOR) == pytest.approx(0.5)
    labels = np.zeros((T, 2), bool)
    labels[:5, 0] = True  # in contact for 5 frames = 4 intervals
    labels[5:, 1] = True  # the airborne foot "labelled" from frame 5: its 4 intervals at 3 m/s
    assert M.foot_skating(foot, fps, contact=labels) == pytest.approx((4 * 0.5 + 4 * 3.0) / 8)
    assert M.foot_skating(foot, fps, contact=np.zeros((T, 2), bool)) is None
    with pytest.raises(ValueError, match="contact labels or an sdf"):
        M.foot_skating(foot, fps)


def test_sdf_returning_values_and_gradients_is_accepted():
    with_grad = lambda p: (np.asarray(p)[:, 2], np.tile([0.0, 0.0, 1.0], (len(p), 1)))  # noqa: E731
    assert M.penetration(np.array([[0, 0, -0.01]]), with_grad)["max_depth_mm"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="sdf returned"):
        M.penetration(np.zeros((3, 3)), lambda p: np.zeros(2))
