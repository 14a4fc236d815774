"""Time in physical units for sequence fits (issue #17 item 5): frame times from PROX names,
the non-uniform acceleration / velocity of the temporal terms (known answers, Jacobians with
uneven steps, invariance between 10 and 30 fps), the 30 fps weight mapping, the flip test and
the seed smoothing in seconds."""

from __future__ import annotations

import numpy as np
import pytest

from prox_drake.body import load_body_model
from prox_drake.fit import sequence as S
from prox_drake.fit.state import FitState
from prox_drake.io.dataset import frame_numbers, frame_timestamps, frame_times

H30 = 1.0 / 30.0



def _win(model, n_frames):
    """A window's variable bookkeeping: the FitProblem of n frames with every variable free."""
    from prox_drake.fit.context import stage_layout
    from prox_drake.fit.problem import FitProblem

    _, stage = S.window_config(S.SequenceConfig())
    return FitProblem(model, stage_layout(model, stage), [model.rest_params()] * n_frames)

@pytest.fixture(scope="module")
def model():
    return load_body_model("anny")


def _name(number: int, seconds: float) -> str:
    """A PROX frame name with the millisecond stamp ``seconds`` rounded as PROX writes it."""
    ms = int(round(seconds * 1000))
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    s, ms = divmod(rem, 1000)
    return f"s001_frame_{number:05d}__{h:02d}.{m:02d}.{s:02d}.{ms:03d}"


# ----------------------------------------------------------------------------- frame times
def test_timestamps_are_parsed_from_prox_names():
    names = ["s001_frame_00001__00.00.00.029", "s001_frame_00002__00.00.00.062", "s001_frame_00900__01.02.03.456"]
    assert frame_numbers(names) == [1, 2, 900]
    np.testing.assert_allclose(frame_timestamps(names), [0.029, 0.062, 3600 + 120 + 3.456])
    assert frame_timestamps(names + ["s001_frame_00901"]) is None  # every name or none


def test_frame_times_from_timestamps_remove_the_millisecond_rounding():
    # A 30 fps recording: stamps 33 or 34 ms apart; the times are exactly 1/30 s apart.
    names = [_name(k, 0.011 + (k - 1) / 30) for k in range(1, 121)]
    assert set(np.round(np.diff(frame_timestamps(names)) * 1000).astype(int)) == {33, 34}
    t = frame_times(names, fps=30.0)
    np.testing.assert_allclose(np.diff(t), H30, rtol=0, atol=1e-15)
    # Every third frame (a 10 fps selection): 0.1 s.
    np.testing.assert_allclose(np.diff(frame_times(names[::3])), 0.1, atol=1e-12)
    # A dropped frame the numbers do not show (consecutive numbers, a 67 ms gap in the stamps).
    dropped = [_name(k, 0.011 + (k - 1 + (k > 10)) / 30) for k in range(1, 41)]
    steps = np.diff(frame_times(dropped)) * 30
    np.testing.assert_allclose(steps, [1.0] * 9 + [2.0] + [1.0] * 29, atol=1e-9)
    # A 10 fps recording numbered consecutively: its stamps say 0.1 s, whatever --fps says.
    ten = [_name(k, 0.05 + (k - 1) / 10) for k in range(1, 31)]
    np.testing.assert_allclose(np.diff(frame_times(ten, fps=30.0)), 0.1, atol=1e-12)
    np.testing.assert_allclose(np.diff(frame_times(ten, fps=10.0)), 0.1, atol=1e-15)


def test_frame_times_without_timestamps_are_frame_number_over_fps():
    names = [f"frame_{k:05d}" for k in (1, 2, 3, 5, 6)]  # frame 4 dropped
    np.testing.assert_allclose(frame_times(names, fps=10.0), [0.1, 0.2, 0.3, 0.5, 0.6])
    np.testing.assert_allclose(frame_times(["a", "b", "c"], fps=15.0), [0.0, 1 / 15, 2 / 15])
    irregular = [_name(1, 0.0), _name(2, 0.033), _name(3, 0.05), _name(4, 0.1)]  # off any grid: as stamped
    np.testing.assert_allclose(frame_times(irregular), [0.0, 0.033, 0.05, 0.1])
    with pytest.raises(ValueError):
        frame_times(names, fps=0.0)


# ----------------------------------------------------------------------------- the terms
def _window(model, rng, n_frames):
    win = _win(model, n_frames)
    states = [FitState(model, win.layout, model.rest_params()) for _ in range(n_frames)]
    x = np.zeros(win.size)
    x[: model.n_shape] = model.default_shape
    for t in range(n_frames):
        fv = win.frame_vars[t]
        x[fv] = 0.15 * rng.standard_normal(len(fv))
        x[fv[:3]] = [0.1 * t, 2.0, 0.9]
    return win, states, x


def _check_jacobian(block, x, fd, rtol=2e-4):
    r, J = block.residuals(x)
    assert J.shape == (len(r), len(block.vars))

    def f(v):
        xx = x.copy()
        xx[block.vars] = v
        return block.residuals(xx, with_jacobian=False)[0]

    num = fd(f, x[block.vars].copy(), np.full(len(block.vars), 1e-6))
    assert np.abs(J - num).max() <= rtol * max(np.abs(num).max(), 1e-9)


def test_constant_acceleration_gives_that_acceleration_with_uneven_steps():
    a, v, x0 = np.array([0.3, -9.81, 2.0]), np.array([1.0, 0.5, -0.2]), np.array([0.1, 0.2, 0.3])
    for t in [(0.0, 0.033, 0.1), (0.2, 0.3, 0.3333), (1.0, 1.0 + H30, 1.0 + 2 * H30)]:
        X = [x0 + v * s + 0.5 * a * s**2 for s in t]
        c = S.acceleration_coefficients(t[1] - t[0], t[2] - t[1])
        np.testing.assert_allclose(c @ np.stack(X), a, rtol=1e-9, atol=1e-9 * np.abs(a).max())
        assert abs(c.sum()) < 1e-6 * np.abs(c).max() and abs(c @ np.array(t)) < 1e-9 * np.abs(c).max()
    np.testing.assert_allclose(S.acceleration_coefficients(H30, H30), np.array([1, -2, 1]) / H30**2)
    with pytest.raises(ValueError):
        S.acceleration_coefficients(0.0, H30)


def test_keypoint_and_pose_acceleration_known_answer(model):
    # The root translating with constant acceleration, the pose fixed: every keypoint
    # accelerates by exactly that (m/s^2), whatever the (uneven) steps.
    rng = np.random.default_rng(0)
    win, states, x = _window(model, rng, 3)
    a, v = np.array([2.0, -1.0, 0.5]), np.array([1.2, 0.0, -0.3])
    times = np.array([0.0, 0.04, 0.13])
    for t, fv in enumerate(win.frame_vars):
        x[fv] = x[win.frame_vars[0]]
        x[fv[:3]] = np.array([0.0, 2.0, 0.9]) + v * times[t] + 0.5 * a * times[t] ** 2
    steps = tuple(np.diff(times))
    r, _ = S.KeypointAcceleration(states, win.index, weight=4.0, steps=steps).residuals(x)
    np.testing.assert_allclose(r.reshape(25, 3), np.tile(2.0 * a, (25, 1)), atol=1e-7)
    rp, _ = S.PoseAcceleration(win.frame_vars, weight=9.0, steps=steps).residuals(x)
    np.testing.assert_allclose(rp[:3], 3.0 * a, atol=1e-9)  # translation
    np.testing.assert_allclose(rp[3:], 0.0, atol=1e-9)  # rotations at rest


class _PlaneSDF:
    def __init__(self, h):
        self.h = h

    def query(self, p, with_gradient=False):
        d = np.asarray(p)[:, 2] - self.h
        return (d, np.tile([0.0, 0.0, 1.0], (len(d), 1))) if with_gradient else d


def test_contact_static_is_a_velocity(model):
    # The body slides 2 cm along x in 0.05 s: every vertex in contact moves at 0.4 m/s.
    rng = np.random.default_rng(1)
    win, states, x = _window(model, rng, 2)
    x[win.frame_vars[1]] = x[win.frame_vars[0]]
    x[win.frame_vars[1][0]] += 0.02
    ids = model.contact_sets["L_Leg"][:40]
    v0 = model.forward(win.layout.unpack(x[win.index[0]], model.rest_params()), vertex_ids=ids).vertices
    term = S.ContactStatic(states, win.index, model.vertex_points(ids), _PlaneSDF(v0[:, 2].min() - 0.005),
                           weight=25.0, step=0.05)
    r = term.residuals(x)[0].reshape(-1, 3)
    on = np.abs(r).sum(axis=1) > 0
    assert on.any()
    np.testing.assert_allclose(r[on], np.tile([5.0 * 0.4, 0.0, 0.0], (on.sum(), 1)), atol=1e-9)


def test_temporal_jacobians_with_uneven_steps(model, fd):
    rng = np.random.default_rng(2)
    win, states, x = _window(model, rng, 3)
    _check_jacobian(S.KeypointAcceleration(states, win.index, weight=0.4, steps=(0.02, 0.07)), x, fd)
    _check_jacobian(S.PoseAcceleration(win.frame_vars, weight=4e-5, steps=(0.1, H30)), x, fd)
    win2, states2, x2 = _window(model, rng, 2)
    x2[win2.frame_vars[1]] = x2[win2.frame_vars[0]] + 0.01 * rng.standard_normal(win2.frame_size)
    ids = model.contact_sets["L_Leg"][:40]
    v0 = model.forward(win2.layout.unpack(x2[win2.index[0]], model.rest_params()), vertex_ids=ids).vertices
    term = S.ContactStatic(states2, win2.index, model.vertex_points(ids), _PlaneSDF(v0[:, 2].min() - 0.005),
                           weight=3.3, step=0.1)
    _check_jacobian(term, x2, fd)


def test_thirty_fps_defaults_equal_the_former_per_frame_costs(model):
    # New term at h = 1/30 s with the default weights == the former per-frame formula
    # sqrt(w_old) * (second difference, displacement) with the former weights, on random inputs.
    rng = np.random.default_rng(3)
    cfg = S.SequenceConfig()
    assert cfg.keypoint_accel == pytest.approx(3e5 * H30**4, rel=1e-15)
    assert cfg.pose_accel == pytest.approx(30.0 * H30**4, rel=1e-15)
    assert cfg.contact_static == pytest.approx(3e3 * H30**2, rel=1e-15)
    assert cfg.init_jump == pytest.approx(0.15 * 30) and cfg.init_sigma == pytest.approx(2 * H30)
    win, states, x = _window(model, rng, 3)
    new = S.KeypointAcceleration(states, win.index, cfg.keypoint_accel, steps=(H30, H30)).residuals(x)
    k = [model.forward(win.layout.unpack(x[i], model.rest_params())).keypoints for i in win.index]
    old = np.sqrt(3e5) * (k[0] - 2 * k[1] + k[2]).reshape(-1)
    np.testing.assert_allclose(new[0], old, rtol=1e-9, atol=1e-9 * np.abs(old).max())
    old_J = S.KeypointAcceleration(states, win.index, 3e5).residuals(x)[1]  # 1 s steps: the plain difference
    np.testing.assert_allclose(new[1], old_J, rtol=1e-9, atol=1e-9 * np.abs(old_J).max())
    new_p = S.PoseAcceleration(win.frame_vars, cfg.pose_accel, steps=(H30, H30)).residuals(x)[0]
    a, b, c = (x[v] for v in win.frame_vars)
    np.testing.assert_allclose(new_p, np.sqrt(30.0) * (a - 2 * b + c), rtol=1e-9, atol=1e-12)
    win2, states2, x2 = _window(model, rng, 2)
    ids = model.contact_sets["L_Leg"][:40]
    plane = _PlaneSDF(-10.0)
    plane.query = lambda p, with_gradient=False: np.full(len(p), -1.0)  # every vertex in contact
    new_c = S.ContactStatic(states2, win2.index, model.vertex_points(ids), plane, cfg.contact_static, step=H30)
    v = [model.forward(win2.layout.unpack(x2[i], model.rest_params()), vertex_ids=ids).vertices for i in win2.index]
    np.testing.assert_allclose(new_c.residuals(x2)[0], np.sqrt(3e3) * (v[1] - v[0]).reshape(-1), rtol=1e-9,
                               atol=1e-12)


def _trajectory(win, x0, base, t, amplitude, freq):
    """Frame variables moving smoothly in time: base + amplitude * sin(2 pi freq t + phase)."""
    x = x0.copy()
    phase = np.linspace(0, 2 * np.pi, win.frame_size, endpoint=False)
    for k, fv in enumerate(win.frame_vars):
        x[fv] = base + amplitude * np.sin(2 * np.pi * freq * t[k] + phase)
        x[fv[:3]] += np.array([1.0, 0.0, 0.0]) * t[k]  # walking along x at 1 m/s
    return x


@pytest.mark.parametrize("term", ["smooth keypoints", "smooth pose", "contact static"])
def test_the_same_motion_costs_the_same_at_10_and_30_fps(model, term):
    # One second of motion sampled at 30 and at 10 fps: the per-frame costs at the common
    # frames agree within a few % (the second difference's discretisation error at 10 fps);
    # in per-frame units they differed 81x (accelerations) / 9x (velocity).
    rng = np.random.default_rng(4)
    cfg = S.SequenceConfig()
    costs = {}
    win1, _, x1 = _window(model, rng, 1)
    base = x1[win1.frame_vars[0]]  # the same motion at both rates
    for fps in (30, 10):
        t = np.arange(0, 1.0 + 1e-9, 1.0 / fps)
        win, states, x0 = _window(model, rng, len(t))
        x = _trajectory(win, x0, base, t, 0.1, 0.5)
        per_frame = {}
        for k in range(1, len(t) - 1):
            steps = (t[k] - t[k - 1], t[k + 1] - t[k])
            if term == "smooth keypoints":
                block = S.KeypointAcceleration(states[k - 1:k + 2], win.index[k - 1:k + 2], cfg.keypoint_accel, steps)
            elif term == "smooth pose":
                block = S.PoseAcceleration(win.frame_vars[k - 1:k + 2], cfg.pose_accel, steps)
            else:
                ids = model.contact_sets["L_Leg"][:40]
                sdf = _PlaneSDF(0.0)
                sdf.query = lambda p, with_gradient=False: np.full(len(p), -1.0)
                block = S.ContactStatic(states[k - 1:k + 1], win.index[k - 1:k + 1], model.vertex_points(ids), sdf,
                                        cfg.contact_static, step=steps[0])
            r = block.residuals(x, with_jacobian=False)[0]
            per_frame[round(t[k] * 30)] = float(r @ r)
        costs[fps] = per_frame
    common = sorted(set(costs[10]) & set(costs[30]))
    c10, c30 = (np.array([costs[f][k] for k in common]) for f in (10, 30))
    ratio = c10.sum() / c30.sum()
    if term == "contact static":  # a backward difference: the velocity over the 0.1 s before vs 1/30 s
        assert 0.85 < ratio < 1.15, ratio
    else:
        assert 0.95 < ratio < 1.05, ratio


# ----------------------------------------------------------------------------- flip test, smoothing
def _walk_params(model, times, speed=1.0):
    out = []
    for s in times:
        p = model.rest_params()
        p.translation = np.array([speed * s, 2.0, 0.9])
        out.append(p)
    return out


def test_flip_test_is_a_speed(model):
    # Walking at 1.6 m/s is 16 cm per frame at 10 fps: consistent in m/s; the former 0.15 m/frame
    # cut it into runs of one frame and kept one of them.
    t10 = np.arange(12) * 0.1
    fast = _walk_params(model, t10, speed=1.6)
    assert all(p is not None for p in S.consistent_init(model, fast, S.SequenceConfig().init_jump, times=t10))
    assert sum(p is None for p in S.consistent_init(model, fast, jump=0.15, times=np.arange(12.0))) == 11
    # A flip (180 deg about z) for two frames is cut at both rates.
    for times in (np.arange(14) * H30, np.arange(14) * 0.1):
        params = _walk_params(model, times)
        for i in (5, 6):
            params[i].global_rotation = np.array([0.0, 0.0, np.pi])
        out = S.consistent_init(model, params, times=times)
        assert [i for i, p in enumerate(out) if p is None] == [5, 6]
    # A dropped stretch: 0.5 s between two known frames of a 1 m/s walk is 0.5 m but 1 m/s: kept.
    times = np.concatenate([np.arange(6) * H30, 0.5 + 5 * H30 + np.arange(6) * H30])
    assert all(p is not None for p in S.consistent_init(model, _walk_params(model, times), times=times))


def test_seed_smoothing_is_in_seconds(model):
    rng = np.random.default_rng(5)
    t30 = np.arange(31) * H30
    params = _walk_params(model, t30)
    for p in params:
        p.pose = p.pose + 0.05 * rng.standard_normal(p.pose.shape)
    cfg = S.SequenceConfig()
    sm30 = S.smooth_params(params, cfg.init_sigma, times=t30)
    # The former filter: sigma 2 frames, weights exp(-(k / 2)^2 / 2) over |k| <= 5 frames.
    w = np.exp(-0.5 * (np.arange(-5, 6) / 2.0) ** 2)
    for t in (0, 3, 15, 30):
        lo, hi = max(t - 5, 0), min(t + 6, 31)
        wt = w[lo - t + 5:hi - t + 5]
        expect = np.tensordot(wt, np.stack([p.pose for p in params[lo:hi]]), axes=1) / wt.sum()
        np.testing.assert_allclose(sm30[t].pose, expect, atol=1e-12)
    # At 10 fps the same sigma in seconds reaches 0.67 frames, not 2: the filter spans the same time.
    t10 = t30[::3]
    sm10 = S.smooth_params(params[::3], cfg.init_sigma, times=t10)
    w10 = np.exp(-0.5 * (np.array([-1, 0, 1]) * 0.1 / cfg.init_sigma) ** 2)
    expect = np.tensordot(w10, np.stack([p.pose for p in params[::3][4:7]]), axes=1) / w10.sum()
    np.testing.assert_allclose(sm10[5].pose, expect, atol=1e-12)
    uneven = np.cumsum(rng.uniform(0.02, 0.1, 31))
    lin = _walk_params(model, uneven)
    # Interpolation of a missing frame is linear in time, not in index.
    miss = list(lin[:3]) + [None] + list(lin[4:6])
    filled, idx = S.interpolate_missing(miss, uneven[:6])
    assert idx == [3] and filled[3].translation[0] == pytest.approx(uneven[3])
