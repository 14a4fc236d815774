"""Sequence fitting: one program over a window of T frames with one shape (imports pydrake via gn).

Decision vector of a window: ``[shape (S) | frame 0 | frame 1 | ...]`` where each frame holds
its translation, global rotation and body-joint pose (the frame layout without shape).  Every
per-frame term of the frame program (keypoints, priors, non-penetration rows, contact, depth) is
bound to its own frame's variables plus the shared shape; temporal terms bind neighbouring
frames:

* ``smooth keypoints``: acceleration of the 3D BODY_25 keypoints,
  ``w (k_{t-1} - 2 k_t + k_{t+1})`` (m/frame^2);
* ``smooth pose``: second difference of every pose and translation variable;
* ``contact static``: body vertices in contact with the scene (scene SDF below 2 cm at both
  frames, decided at each evaluation, as PROX decides contact) should not move between frames,
  LEMO's friction idea with contact from the SDF, not a floor plane.

Long sequences run in overlapping windows (default 60 frames, 20 overlapping): each window
starts from per-frame tracking (a full fit of the first frame, then short warm-started fits)
or from the previous window, its first frames are pinned to the previous window's result
(so the join is continuous in position and velocity), and frames are taken from a window up
to the middle of the next overlap.  Frames without a usable detection get no keypoint term and
are bridged by the temporal terms (initialised by interpolation).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from prox_drake.body import BodyModel, BodyParams, FitLayout, LayoutSpec
from prox_drake.body.contact import contact_union
from prox_drake.fit import terms as T
from prox_drake.fit.blocks import FrameBlock, LinearBlock
from prox_drake.fit.config import FitConfig, Stage
from prox_drake.fit.frame import (
    FrameData,
    _screened_penetration_points,
    _stage_terms,
    body_samples,
    depth_context,
    fit_frame,
    scene_context,
)
from prox_drake.fit.gn import solve_blocks
from prox_drake.fit.state import FitState


@dataclass(frozen=True)
class SequenceConfig:
    """Settings of a sequence fit (saved with the results).

    Attributes:
        frame: the per-frame configuration (mode, term settings; its last stage's weights are
            the sequence program's per-frame weights).
        window, overlap: window length and overlap in frames.
        pinned: frames at the start of a window fixed to the previous window's result.
        keypoint_accel, pose_accel, contact_static: temporal weights.
        iterations: Gauss-Newton iterations per window; track_iterations: per tracked frame.
        contact_parts: parts for the contact-static term (LEMO: feet and gluteus).
    """

    frame: FitConfig = field(default_factory=FitConfig)
    window: int = 60
    overlap: int = 20
    pinned: int = 2
    keypoint_accel: float = 3e4
    pose_accel: float = 30.0
    contact_static: float = 3e3
    iterations: int = 25
    track_iterations: int = 12
    contact_parts: tuple[str, ...] = ("L_Leg", "R_Leg", "gluteus")


@dataclass
class SequenceFit:
    """Result: per-frame params (None never: missing frames are bridged), reports, timing."""

    params: list[BodyParams]
    reports: list = field(default_factory=list)
    time: float = 0.0
    missing: list[int] = field(default_factory=list)


class _Window:
    """Index bookkeeping of one window's global vector."""

    def __init__(self, model: BodyModel, T_: int, n_shape: int):
        joints = tuple((n, "xyz") for n in model.body_joints)
        self.layout = FitLayout(model, LayoutSpec(joints=joints, free_shape=tuple(range(n_shape))))
        self.frame_size = self.layout.size - n_shape  # translation + rotations
        self.n_shape = n_shape
        self.T = T_
        self.size = n_shape + T_ * self.frame_size
        shape_idx = np.arange(n_shape)
        self.index = [np.concatenate([n_shape + t * self.frame_size + np.arange(self.frame_size), shape_idx])
                      for t in range(T_)]

    def pack(self, params: list[BodyParams]) -> np.ndarray:
        x = np.zeros(self.size)
        for t, p in enumerate(params):
            x[self.index[t]] = self.layout.pack(p)
        x[: self.n_shape] = params[0].shape  # one shape: the first frame's (they agree)
        return x

    def unpack(self, x: np.ndarray, bases: list[BodyParams]) -> list[BodyParams]:
        return [self.layout.unpack(x[self.index[t]], bases[t]) for t in range(self.T)]


def _merge(vars_list, J_list):
    """Sum Jacobian columns of repeated variables (the shared shape appears in every frame)."""
    allv = np.concatenate(vars_list)
    uniq, inv = np.unique(allv, return_inverse=True)
    J = np.zeros((J_list[0].shape[0], len(uniq)))
    np.add.at(J.T, inv, np.concatenate(J_list, axis=1).T)
    return uniq, J


class KeypointAcceleration:
    """``smooth keypoints``: w (k_{t-1} - 2 k_t + k_{t+1}), over 3 frames' variables."""

    name = "smooth keypoints"

    def __init__(self, states, index, weight):
        self.states, self.index, self.weight = states, index, weight
        self.vars, _ = _merge(index, [np.zeros((1, len(i))) for i in index])

    def residuals(self, x, with_jacobian=True):
        ks, Js = [], []
        for st, idx, c in zip(self.states, self.index, (1.0, -2.0, 1.0)):
            st.at(x[idx])
            st.want_jacobian = with_jacobian
            k, J = st.keypoints()
            st.want_jacobian = True
            ks.append(c * k)
            Js.append(c * np.asarray(J).reshape(-1, len(idx)))
        w = np.sqrt(self.weight)
        _, J = _merge(self.index, Js)
        return w * sum(ks).reshape(-1), w * J


class PoseAcceleration:
    """``smooth pose``: w (q_{t-1} - 2 q_t + q_{t+1}) for every frame variable (linear)."""

    name = "smooth pose"

    def __init__(self, frame_vars, weight):
        self.frame_vars = frame_vars  # three (n,) index arrays of the frame variables
        self.weight = weight
        self.vars = np.concatenate(frame_vars)
        n = len(frame_vars[0])
        self._J = np.sqrt(weight) * np.hstack([np.eye(n), -2 * np.eye(n), np.eye(n)])

    def residuals(self, x, with_jacobian=True):
        a, b, c = (x[v] for v in self.frame_vars)
        return np.sqrt(self.weight) * (a - 2 * b + c), self._J


class ContactStatic:
    """``contact static``: w (v_t - v_{t-1}) for vertices within 2 cm of the scene at both frames."""

    name = "contact static"

    def __init__(self, states, index, points, sdf, weight, threshold=0.02):
        self.states, self.index, self.points, self.sdf = states, index, points, sdf
        self.weight, self.threshold = weight, threshold
        self.vars, _ = _merge(index, [np.zeros((1, len(i))) for i in index])

    def residuals(self, x, with_jacobian=True):
        vs, Js = [], []
        for st, idx in zip(self.states, self.index):
            st.at(x[idx])
            st.want_jacobian = with_jacobian
            v, J = st.points(self.points)
            st.want_jacobian = True
            vs.append(v)
            Js.append(np.asarray(J))
        on = (self.sdf.query(vs[0]) < self.threshold) & (self.sdf.query(vs[1]) < self.threshold)
        w = np.sqrt(self.weight) * on.astype(float)
        r = (w[:, None] * (vs[1] - vs[0])).reshape(-1)
        J0 = (w[:, None, None] * -Js[0]).reshape(-1, len(self.index[0]))
        J1 = (w[:, None, None] * Js[1]).reshape(-1, len(self.index[1]))
        _, J = _merge(self.index, [J0, J1])
        return r, J


def _interpolate_missing(params: list[BodyParams | None]) -> tuple[list[BodyParams], list[int]]:
    """Fill None entries by linear interpolation of neighbours (ends: nearest)."""
    have = [i for i, p in enumerate(params) if p is not None]
    if not have:
        raise ValueError("no frame of the window has a usable detection")
    out, missing = list(params), [i for i, p in enumerate(params) if p is None]
    for i in missing:
        lo = max([h for h in have if h < i], default=None)
        hi = min([h for h in have if h > i], default=None)
        if lo is None or hi is None:
            out[i] = params[hi if lo is None else lo].copy()
            continue
        a = (i - lo) / (hi - lo)
        p = params[lo].copy()
        p.pose = (1 - a) * params[lo].pose + a * params[hi].pose
        p.global_rotation = (1 - a) * params[lo].global_rotation + a * params[hi].global_rotation
        p.translation = (1 - a) * params[lo].translation + a * params[hi].translation
        out[i] = p
    return out, missing


def track(model: BodyModel, frames: list[FrameData | None], config: FitConfig, start: BodyParams | None = None,
          iterations: int = 12) -> list[BodyParams | None]:
    """Per-frame initialisation: a full fit of the first good frame (unless ``start``), then
    each frame warm-started from the previous one with a short last-stage solve."""
    out: list[BodyParams | None] = []
    prev = start
    last = config.stages[-1]
    short = (Stage("track", pose_prior=last.pose_prior, free_shape=False, scene=last.scene,
                   contact_weight=last.contact_weight, depth_weight=last.depth_weight, gn_iterations=iterations,
                   max_iterations=iterations * 4),)  # fmt: skip
    for data in frames:
        if data is None:
            out.append(None)
            continue
        if prev is None:
            prev = fit_frame(model, data, config).params
        else:
            prev = fit_frame(model, data, config.with_(stages=short), init=prev).params
        out.append(prev)
    return out


def fit_window(model: BodyModel, frames: list[FrameData | None], init: list[BodyParams], cfg: SequenceConfig,
               pinned: dict[int, BodyParams] | None = None):
    """Solve one window's sequence program from ``init`` (len T); ``pinned`` frames are fixed."""
    fc = cfg.frame
    T_ = len(frames)
    win = _Window(model, T_, model.n_shape)
    stage = fc.stages[-1]
    states = [FitState(model, win.layout, init[t]) for t in range(T_)]
    x0 = win.pack(init)
    lb, ub = np.full(win.size, -np.inf), np.full(win.size, np.inf)
    flb, fub = win.layout.bounds()
    for t in range(T_):
        lb[win.index[t]], ub[win.index[t]] = flb, fub
    for t, p in (pinned or {}).items():
        xi = win.layout.pack(p)[: win.frame_size]
        lb[win.index[t][: win.frame_size]] = ub[win.index[t][: win.frame_size]] = xi
        x0[win.index[t][: win.frame_size]] = xi
    x0 = np.clip(x0, lb, ub)
    scene = next((f.scene for f in frames if f is not None and f.scene is not None), None)
    ctx_base: dict = {"upright": True, "depth": None}
    surface = model.surface_ids
    if fc.uses_scene and scene is not None:
        ctx_base.update(scene_context(model, fc))
    static_ids = None
    if scene is not None and cfg.contact_static > 0:
        static_ids = body_samples(model, "static", contact_union(model.contact_sets, list(cfg.contact_parts)), 200)
    shape_prior = T.ShapePrior(win.layout, mean=model.default_shape, std=np.full(model.n_shape, 0.15),
                               weight=stage.shape_prior)
    t_start = time.perf_counter()
    extra: dict[int, np.ndarray] = {}
    report = None
    for _round in range(2):  # active-set rounds over the whole window
        cost_blocks, con_blocks = [FrameBlock(shape_prior, states[0], win.index[0])], []
        for t, data in enumerate(frames):
            if data is None:
                continue
            ctx = dict(ctx_base)
            if fc.uses_scene and scene is not None and fc.penetration != "off":
                p_t = win.layout.unpack(x0[win.index[t]], init[t])
                ctx["pen_points"] = _screened_penetration_points(model, p_t, scene.sdf, ctx["pen_candidates"], fc,
                                                                 extra.get(t, ()))
            if fc.uses_depth and data.depth_points_W is not None:
                ctx.update(depth_context(model, fc, data.depth_points_W))
            costs, constraints, linear = _stage_terms(model, states[t], win.layout, stage, data, fc, ctx)
            costs = [c for c in costs if not isinstance(c, T.ShapePrior)]  # one shape prior per window
            cost_blocks += [FrameBlock(c, states[t], win.index[t]) for c in costs]
            con_blocks += [FrameBlock(c, states[t], win.index[t]) for c in constraints]
            for term in linear:
                A, lo, hi = term.linear()
                con_blocks.append(LinearBlock(term.name, A, lo, hi, win.index[t][term.variables(win.layout)]))
        for t in range(1, T_ - 1):
            tri = [states[t - 1], states[t], states[t + 1]]
            idx = [win.index[t - 1], win.index[t], win.index[t + 1]]
            cost_blocks.append(KeypointAcceleration(tri, idx, cfg.keypoint_accel))
            cost_blocks.append(PoseAcceleration([i[: win.frame_size] for i in idx], cfg.pose_accel))
        if static_ids is not None:
            pts = model.vertex_points(static_ids)
            for t in range(1, T_):
                cost_blocks.append(ContactStatic([states[t - 1], states[t]], [win.index[t - 1], win.index[t]], pts,
                                                 scene.sdf, cfg.contact_static))
        groups = [win.index[t] for t in range(T_)]
        report = solve_blocks(cost_blocks, con_blocks, lb, ub, x0, damping_groups=groups,
                              max_iterations=cfg.iterations, feasibility=fc.solver.feasibility)
        x0 = report.x
        if not (fc.uses_scene and scene is not None and fc.penetration == "constraint"):
            break
        added = False
        for t in range(T_):
            p_t = win.layout.unpack(x0[win.index[t]], init[t])
            d = scene.sdf.query(model.forward(p_t, vertex_ids=surface).vertices)
            bad = surface[d < -fc.penetration_tolerance - 1e-3]
            if len(bad):
                extra[t] = np.union1d(extra.get(t, np.zeros(0, int)), bad)
                added = True
        if not added:
            break
    report.time = time.perf_counter() - t_start
    return win.unpack(report.x, init), report


def fit_sequence(model: BodyModel, frames: list[FrameData | None], cfg: SequenceConfig | None = None,
                 init: list[BodyParams | None] | None = None, progress=None) -> SequenceFit:
    """Fit a whole sequence in overlapping windows (see module docstring).

    Args:
        frames: one FrameData per frame, None where the frame has no usable detection.
        init: per-frame starting params (e.g. per-frame fits); default: tracking.
        progress: optional callable(done_frames, total_frames).
    """
    cfg = cfg or SequenceConfig()
    t0 = time.perf_counter()
    n = len(frames)
    result: list[BodyParams | None] = [None] * n
    reports = []
    stride = max(cfg.window - cfg.overlap, 1)
    start = 0
    prev_params: list[BodyParams] | None = None
    prev_start = 0
    while start < n:
        end = min(start + cfg.window, n)
        if end - start < 3 and start > 0:  # too short to stand alone: extend the previous window
            start = max(end - 3, 0)
        window_frames = frames[start:end]
        if init is not None:
            seed = list(init[start:end])
        else:
            first = None
            if prev_params is not None:
                first = prev_params[start - prev_start]
            seed = track(model, window_frames, cfg.frame, start=first, iterations=cfg.track_iterations)
        pinned = {}
        if prev_params is not None:
            for k in range(min(cfg.pinned, end - start)):
                seed[k] = prev_params[start - prev_start + k]
                pinned[k] = prev_params[start - prev_start + k]
            for k in range(end - start):  # overlap frames start from the previous window
                if start + k < prev_start + len(prev_params):
                    seed[k] = prev_params[start - prev_start + k]
        seed, _ = _interpolate_missing(seed)
        params, report = fit_window(model, window_frames, seed, cfg, pinned)
        reports.append(((start, end), report))
        keep_from = 0 if prev_params is None else (cfg.overlap // 2)
        for k in range(keep_from, end - start):
            result[start + k] = params[k]
        if progress is not None:
            progress(end, n)
        if end >= n:
            break
        prev_params, prev_start = params, start
        start += stride
    missing = [i for i, f in enumerate(frames) if f is None]
    return SequenceFit(params=result, reports=reports, time=time.perf_counter() - t0, missing=missing)
