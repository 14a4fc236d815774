"""Sequence fitting: one program over a window of T frames with one shape (imports pydrake via gn).

Decision vector of a window: ``[shape (S) | frame 0 | frame 1 | ...]`` where each frame holds
its translation (m, W), global rotation and body-joint pose (axis-angle, rad): the frame
layout without shape (81 values for ANNY).  Every per-frame term of the frame program's last
stage (keypoints, priors, joint-limit bounds, non-penetration rows, contact, depth, the
in-front-of-camera row) is bound to its own frame's variables plus the shared shape
(``blocks.FrameBlock``); temporal terms bind neighbouring frames:

* ``smooth keypoints``: acceleration of the 3D BODY_25 keypoints, ``sqrt(w) a_t`` (m/s^2,
  world frame; ``acceleration_coefficients``);
* ``smooth pose``: ``sqrt(w)`` times the acceleration of every frame variable (m/s^2, rad/s^2);
* ``contact static``: body vertices (feet, gluteus) in contact with the scene (scene SDF
  below 2 cm at both frames, decided at each evaluation as PROX decides contact) should not
  move between frames: ``sqrt(w) (v_t - v_{t-1}) / h`` (m/s) -- LEMO's friction idea, with
  contact from the scene SDF rather than a floor plane.

Time is in seconds: frame t of a window at ``times[t]``, from the frame names' PROX
timestamps or frame number / ``SequenceConfig.fps`` (``io.dataset.frame_times``), so the steps
``h`` between frames may differ (a dropped frame is a longer step, not a pretended neighbour).
Accelerations are the non-uniform second difference ``a_t = 2 / (h1 + h2) ((x_{t+1} - x_t) / h2
- (x_t - x_{t-1}) / h1)`` (``h1 = t_t - t_{t-1}``, ``h2 = t_{t+1} - t_t``), exact for constant
acceleration; velocities ``(x_t - x_{t-1}) / h``.  Each term is one residual per frame (or frame
pair), weighted per (m/s^2)^2 and per (m/s)^2, so the same motion costs the same per frame at
10 and at 30 fps, as every per-frame data term does.  The default weights are the former
per-frame ones mapped at 30 fps (``w * (1/30)^4`` for accelerations, ``w * (1/30)^2`` for the
velocity), so a 30 fps fit is unchanged.  Window length and overlap stay in frames (they are
memory and compute units).

A window is one ``FitProblem`` built by the same code as a frame's stage (``core.build_problem``:
a frame is a window of one frame) and solved by the same active-set loop
(``core.solve_rounds``) with any solver (``cfg.frame.solver.name``: the Gauss-Newton SQP by
default, SNOPT or IPOPT on the same program).

Long sequences run in overlapping windows (``window_plan``; default 30 frames, 10
overlapping: measured better than LEMO's 100/30 here, see ``SequenceConfig``).  Each window
starts from per-frame results (``init``) or from tracking (a full fit of the first frame,
then short warm-started fits), takes the frames it shares
with the previous window from that window, and pins the first half of the overlap (pose,
translation) and the shape to the previous window's result, so the join is continuous in
position, velocity and acceleration: the frames after the join are fitted with the
acceleration terms reaching into the pinned ones.  A window keeps (outputs) its frames from
the middle of the overlap with the previous window to the middle of the next overlap.
Windows are independent programs, so their memory is bounded by one window (the body
model's PointSet cache is bounded too: ``body.model.POINT_SET_CACHE``).

Between active-set rounds every frame's L2 pose prior is re-centred on the mode nearest its
current pose (``core.recentre_pose_priors``).

Seeds are candidates (``fit_window_candidates``): a window started from per-frame
fits is also seeded by tracking (``SequenceConfig.track_candidates``: forward from its last
pinned frame, backward from the end of the recording, ``tracked_seeds``); each seed is solved
(optionally screened by a short solve first) and the solution of lowest ``window_cost`` (pose
priors at each frame's nearest mode) is kept (measured, see ``SequenceConfig``).  The window program's E_C uses a narrower band than the
per-frame fit (``SequenceConfig.contact_max_distance``): in motion, a body approaching a
surface should not be charged for it.

Frames without a usable detection (``None``) get no keypoint term but keep the priors and the
scene terms (non-penetration, contact); the temporal terms bridge them, starting from an
interpolation of their neighbours (in time).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from prox_drake.body import BodyModel, BodyParams
from prox_drake.body.contact import contact_union
from prox_drake.fit.config import FitConfig, Stage
from prox_drake.fit.context import FrameData, body_samples
from prox_drake.fit.core import build_problem, solve_rounds
from prox_drake.fit.frame import fit_frame
from prox_drake.fit.problem import FitProblem
from prox_drake.fit.solve import POLISH
from prox_drake.fit.temporal import (  # noqa: F401  (re-exported: the window's temporal terms)
    ContactStatic,
    KeypointAcceleration,
    PoseAcceleration,
    acceleration_coefficients,
)
from prox_drake.fit.temporal import frame_times_or_uniform as _times


@dataclass(frozen=True)
class SequenceConfig:
    """Settings of a sequence fit (saved with the results).

    Attributes:
        frame: the per-frame configuration (mode, term settings; its last stage's weights are
            the sequence program's per-frame weights; ``frame.stages`` also drive tracking).
        window, overlap: window length and overlap in frames.  LEMO uses 100 and 30; measured
            here on the 60-frame synthetic walk, one 60-frame window stopped at PJE 101 mm
            (Gauss-Newton's single damping factor stalls when a few frames are hard) against
            69 mm with windows of 30 overlapping by 10, at about the same time per frame.
        pinned: frames at the start of a window fixed to the previous window's result
            (None: every frame the previous windows output, i.e. about half the overlap).
            Both are frame counts (memory and compute units), not times.
        fps: frame rate (Hz) of recordings whose frame names carry no timestamps (frame
            number / fps; with timestamps, the nominal rate their period snaps to:
            ``io.dataset.frame_times``).  ``programs/fit.py --fps``.
        keypoint_accel: weight of ``smooth keypoints`` per frame, per (m/s^2)^2 (default 3e5 / 30^4:
            the former 3e5 per (m/frame^2)^2 at 30 fps).
        pose_accel: weight of ``smooth pose`` per frame, per (rad/s^2)^2 / (m/s^2)^2 (default
            30 / 30^4: the former 30 per frame^-4 at 30 fps).
        contact_static: weight of ``contact static`` per frame pair, per (m/s)^2 of sliding
            (default 3e3 / 30^2: the former 3e3 per (m/frame)^2 at 30 fps).
        contact_threshold: SDF value (m) below which a vertex counts as in contact.
        iterations: Gauss-Newton iterations per window and active-set round; rounds: at most
            this many active-set rounds (vertices found penetrating are added as rows).
        ftol: relative cost decrease at which a window's Gauss-Newton solve stops.
        track_iterations: Gauss-Newton iterations per tracked frame.
        init_jump, init_min_run: per-frame starts in runs shorter than ``init_min_run`` frames
            between jumps faster than ``init_jump`` m/s (mean keypoint displacement between
            successive known frames over their time apart; default 4.5 m/s, the former 0.15 m
            per frame at 30 fps) are dropped (``consistent_init``; 0: off).
        init_sigma: the per-frame starts (and tracked seeds) are then Gaussian-filtered over
            time with this standard deviation in seconds (``smooth_params``; default 2/30 s, the
            former 2 frames at 30 fps; 0: off).
        contact_parts: parts for the contact-static term (LEMO: feet and gluteus);
            contact_vertices: their farthest-point sample size.
        track_candidates: tracked seeds each window is also solved from, when it starts from
            per-frame fits: "forward" (each frame warm-started from the previous one, from the
            window's last pinned frame or its first per-frame fit) and "backward" (one pass
            over the whole sequence from its last frame to its first, sliced per window).
            Tracking carries a pose the per-frame fit finds only at some frames (a seat reached
            at the end of a sit-down) through the frames where it does not (the descent, whose
            half-seated poses are far from both pose-prior modes); the window keeps the
            feasible solution of lowest ``window_cost``.  Both by default, with full solves
            (``candidate_iterations`` 0) and the window's contact band at
            ``contact_max_distance``: measured on the synthetic sit-down (benchmarks/RESULTS.md),
            the window 20:50 then keeps the backward seed (cost 30.9k vs 34.2k from the
            per-frame seed) and the recording's PJE falls from 134 to 68 mm; with a 5-iteration
            screen or the frame's 10 cm band the wrong seed won.  About 2.8x the time of the
            per-frame seed alone (3.1 -> 8.6 s per frame there; ``()``: that seed alone).
        candidate_gap: a candidate seed whose 3D BODY_25 keypoints are within this mean
            distance (m, over the window's free frames) of a seed already listed is not solved.
        candidate_iterations: when several seeds remain, each is first solved for this many
            Gauss-Newton iterations in one active-set round and scored by ``window_cost``; only
            the best goes on to the full solve (0, the default: every seed gets the full solve;
            the 5-iteration screen measured picks the wrong seed on the sit-down).
        contact_max_distance: E_C's band (m) in the window program (None: the frame's
            ``FitConfig.contact_max_distance``, 10 cm).  E_C is PROX's mean over the valid
            vertices, so a vertex entering the band is charged while one outside it is not:
            a body lowering onto a seat, its gluteus hovering 3-12 cm above the cushion for a
            second, pays, and the fit escapes by keeping the body standing in front of the
            chair.  At 3 cm that barrier shrinks to the last centimetres while soles and seats
            in contact still count (window 20:50 of the synthetic sit-down: the truth-like
            solution's cost lead over the standing one grows from 4.4k to 7.0k).
            Tracking keeps the frame's band (it is per-frame fitting).
        time_limit: seconds one window's solve may take (all its active-set rounds; None: no
            limit); the solver then returns its best feasible point with the status "time limit".
    """

    frame: FitConfig = field(default_factory=FitConfig)
    window: int = 30
    overlap: int = 10
    pinned: int | None = None
    fps: float = 30.0
    keypoint_accel: float = 3e5 / 30.0**4
    pose_accel: float = 30.0 / 30.0**4
    contact_static: float = 3e3 / 30.0**2
    contact_threshold: float = 0.02
    iterations: int = 15
    rounds: int = 3
    ftol: float = 1e-3
    track_iterations: int = 12
    init_jump: float = 0.15 * 30.0
    init_min_run: int = 5
    init_sigma: float = 2.0 / 30.0
    contact_parts: tuple[str, ...] = ("L_Leg", "R_Leg", "gluteus")
    contact_vertices: int = 200
    track_candidates: tuple[str, ...] = ("forward", "backward")
    candidate_gap: float = 0.03
    candidate_iterations: int = 0
    contact_max_distance: float | None = 0.03
    time_limit: float | None = 120.0

    def __post_init__(self):
        unknown = set(self.track_candidates) - {"forward", "backward"}
        if unknown:
            raise ValueError(f"track_candidates must be 'forward' and/or 'backward', got {sorted(unknown)}")
        if self.window < 3:
            raise ValueError(f"window must be at least 3 frames, got {self.window}")
        if self.overlap < 0:
            raise ValueError(f"overlap must be >= 0, got {self.overlap}")
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")

    def to_dict(self) -> dict:
        return asdict(self)

    def with_(self, **changes) -> "SequenceConfig":
        return replace(self, **changes)


@dataclass
class SequenceFit:
    """Result of ``fit_sequence``.

    Attributes:
        params: (T,) BodyParams, one per frame (missing frames bridged, never None).
        reports: ((start, end), SolveReport) per window.
        time: wall seconds in total; missing: indices of frames without a detection.
        window_of: (T,) index into ``reports`` of the window each frame was taken from.
    """

    params: list[BodyParams]
    reports: list = field(default_factory=list)
    time: float = 0.0
    missing: list[int] = field(default_factory=list)
    window_of: list[int] = field(default_factory=list)


def window_plan(n: int, window: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """Overlapping windows over ``n`` frames: (start, end, keep_start, keep_end) each.

    Windows are ``window`` frames long (the last one is moved back to end at ``n``, so it
    overlaps its predecessor by at least ``overlap``); each frame is kept (output) by exactly
    one window, the boundary lying in the middle of each overlap.
    """
    if n <= window:
        return [(0, n, 0, n)]
    stride = max(window - min(overlap, window - 1), 1)
    starts = [0]
    while starts[-1] + window < n:
        starts.append(min(starts[-1] + stride, n - window))
    ends = [s + window for s in starts]
    # At least one frame of the overlap is kept by the earlier window (the later one pins it).
    bounds = [0] + [max((starts[k] + ends[k - 1]) // 2, starts[k] + 1) for k in range(1, len(starts))] + [n]
    return [(s, e, bounds[k], bounds[k + 1]) for k, (s, e) in enumerate(zip(starts, ends))]


def interpolate_missing(params: list[BodyParams | None], times=None) -> tuple[list[BodyParams], list[int]]:
    """Fill None entries by linear interpolation in time (``times``: (T,) seconds, default
    uniform) of the nearest known neighbours (ends: the nearest known frame).  Returns (filled
    list, indices that were None)."""
    t_ = _times(len(params), times=times)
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
        a = (t_[i] - t_[lo]) / (t_[hi] - t_[lo])
        p = params[lo].copy()
        p.pose = (1 - a) * params[lo].pose + a * params[hi].pose
        p.global_rotation = (1 - a) * params[lo].global_rotation + a * params[hi].global_rotation
        p.translation = (1 - a) * params[lo].translation + a * params[hi].translation
        out[i] = p
    return out, missing


def _keypoints_3d(model: BodyModel, params: list[BodyParams], frames: list[int]) -> np.ndarray:
    """(len(frames), 25, 3) 3D BODY_25 keypoints of ``params[t]`` for t in ``frames`` (m, W)."""
    if not frames:
        return np.zeros((0, 25, 3))
    return np.stack([model.forward(params[t], vertex_ids=[0]).keypoints for t in frames])


def consistent_init(model: BodyModel, params: list[BodyParams | None], jump: float = 4.5,
                    min_run: int = 5, times=None) -> list[BodyParams | None]:
    """Drop per-frame starts that are inconsistent in time (orientation flips, depth jumps).

    The sequence is cut wherever the mean 3D BODY_25 keypoint displacement between successive
    known frames, over their time apart (``times``: (T,) seconds, default 30 fps), exceeds
    ``jump`` (m/s; people's keypoints move about 1 m/s, a few cm per frame at 30 fps, while a
    left-right flip moves them by tens of cm from one frame to the next: 4.5 m/s is 15 cm per
    frame at 30 fps, 45 cm at 10 fps); frames in runs shorter than ``min_run`` frames become
    None (bridged by interpolation, then fitted from there).  When no run is that long, the
    longest run is kept.
    """
    t_ = _times(len(params), times=times)
    have = [i for i, p in enumerate(params) if p is not None]
    if len(have) < 2:
        return list(params)
    K = _keypoints_3d(model, params, have)
    speed = np.linalg.norm(K[1:] - K[:-1], axis=-1).mean(axis=1) / np.diff(t_[have])
    runs, cur = [], [have[0]]
    for k in range(1, len(have)):
        if speed[k - 1] > jump:
            runs.append(cur)
            cur = []
        cur.append(have[k])
    runs.append(cur)
    keep = [r for r in runs if len(r) >= min_run] or [max(runs, key=len)]
    kept = {i for r in keep for i in r}
    return [p if i in kept else None for i, p in enumerate(params)]


def smooth_params(params: list[BodyParams], sigma: float, fixed: set[int] = frozenset(),
                  times=None) -> list[BodyParams]:
    """Gaussian-filter translation, global rotation and pose over time (``sigma`` in seconds;
    ``times``: (T,) frame times in seconds, default 30 fps), over the frames within 2.5
    ``sigma``, leaving the ``fixed`` frames as they are; the ends use the available neighbours
    only.  Meant for per-frame starts after ``consistent_init`` (no flips left, so axis-angle
    values of neighbouring frames are close and can be averaged per component)."""
    if sigma <= 0 or len(params) < 3:
        return list(params)
    t_ = _times(len(params), times=times)
    reach = 2.5 * sigma * (1 + 1e-9)  # the frames at exactly 2.5 sigma count (rounding)
    stack = {k: np.stack([np.asarray(getattr(p, k), float) for p in params]) for k in
             ("translation", "global_rotation", "pose")}
    out = []
    for t, p in enumerate(params):
        if t in fixed:
            out.append(p)
            continue
        near = np.flatnonzero(np.abs(t_ - t_[t]) <= reach)
        wt = np.exp(-0.5 * ((t_[near] - t_[t]) / sigma) ** 2)
        q = p.copy()
        for k, v in stack.items():
            setattr(q, k, np.tensordot(wt, v[near], axes=1) / wt.sum())
        out.append(q)
    return out


def track(model: BodyModel, frames: list[FrameData | None], config: FitConfig, start: BodyParams | None = None,
          iterations: int = 12) -> list[BodyParams | None]:
    """Per-frame initialisation: a full fit of the first frame with a detection (unless
    ``start``, the previous frame's params), then each frame warm-started from the previous
    one with a short last-stage solve (shape fixed).  None where ``frames`` has None."""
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


def window_config(cfg: SequenceConfig) -> tuple[FitConfig, Stage]:
    """The frame configuration and the stage a window's program is built with: the frame
    config with the window's E_C band, and its last stage with every variable free (a window
    fits translation, rotations, pose and the shared shape)."""
    fc = cfg.frame
    if cfg.contact_max_distance is not None:  # the window's E_C band (tracking keeps the frame's)
        fc = fc.with_(contact_max_distance=cfg.contact_max_distance)
    stage = replace(fc.stages[-1], name="window", free_translation=True, free_global=True, free_body=True,
                    free_shape=True)
    return fc, stage


def window_terms(cfg: SequenceConfig):
    """A callable(problem) adding the window's temporal terms (``temporal.py``), with the time
    steps of ``problem.times`` in seconds; ``contact static`` wherever the frames have a scene."""

    def add(problem: FitProblem):
        model, T_ = problem.model, problem.T
        h = np.diff(problem.times)
        st, idx, fv = problem.states, problem.index, problem.frame_vars
        for t in range(1, T_ - 1):
            steps = (h[t - 1], h[t])
            if cfg.keypoint_accel > 0:
                problem.add_cost(KeypointAcceleration(st[t - 1:t + 2], idx[t - 1:t + 2], cfg.keypoint_accel, steps), t - 1)
            if cfg.pose_accel > 0:
                problem.add_cost(PoseAcceleration(fv[t - 1:t + 2], cfg.pose_accel, steps), t - 1)
        scene = next((f.scene for f in problem.data if f is not None and f.scene is not None), None)
        if scene is not None and cfg.contact_static > 0:
            parts = [p for p in cfg.contact_parts if p in model.contact_sets]
            ids = body_samples(model, "static", contact_union(model.contact_sets, parts), cfg.contact_vertices)
            pts = model.vertex_points(ids)
            for t in range(1, T_):
                problem.add_cost(ContactStatic(st[t - 1:t + 1], idx[t - 1:t + 1], pts, scene.sdf, cfg.contact_static,
                                               cfg.contact_threshold, h[t - 1]), t - 1)

    return add


def window_problem(model: BodyModel, frames: list[FrameData | None], init: list[BodyParams], cfg: SequenceConfig,
                   pinned: dict[int, BodyParams] | None = None, shape: np.ndarray | None = None,
                   times=None) -> FitProblem:
    """One window's ``FitProblem`` (``core.build_problem`` with the window's stage and temporal
    terms; its non-penetration rows are placed by ``core.solve_rounds``).

    Args:
        frames: (T,) FrameData, None where the frame has no detection.
        init: (T,) starting BodyParams (no None: interpolate first).
        pinned: frame index -> BodyParams whose pose and translation are fixed.
        shape: (S,) fixed shape for the window (None: free, with the shape prior).
        times: (T,) frame times in seconds, strictly increasing (default: ``cfg.fps`` apart).
    """
    fc, stage = window_config(cfg)
    t_ = _times(len(frames), cfg.fps, times)
    return build_problem(model, frames, list(init), stage, fc, times=t_, pinned=pinned, shape=shape,
                         window_terms=window_terms(cfg), name="window")


def fit_window(model: BodyModel, frames: list[FrameData | None], init: list[BodyParams], cfg: SequenceConfig,
               pinned: dict[int, BodyParams] | None = None, shape: np.ndarray | None = None, times=None,
               customize=None):
    """Solve one window's program from ``init`` (T BodyParams, no None) with the frame
    config's solver (``cfg.frame.solver.name``; "gn" by default), through the same active-set
    loop as a frame's stage (``core.solve_rounds``: ``cfg.rounds`` grid rounds plus the exact
    rounds on the scan), within ``cfg.time_limit`` seconds.

    ``pinned`` frames keep their pose and translation; ``shape`` (S,) fixes the shape;
    ``times``: (T,) frame times in seconds (default: ``cfg.fps`` apart); ``customize``:
    optional callable(problem, stage) called on the window's program before it is solved.
    Returns ((T,) fitted BodyParams, SolveReport with ``rounds``, ``scan`` (frame index ->
    ``ScanCheck`` of the free frames) and, when a free frame ends deeper than ``exact_limit``
    inside the scan, success False and the frames named in its status).
    """
    fc, stage = window_config(cfg)
    problem = window_problem(model, frames, init, cfg, pinned, shape, times)
    if customize is not None:
        customize(problem, stage)
    name = fc.solver.name
    iterations = cfg.iterations if name == "gn" or name in POLISH else stage.max_iterations
    return solve_rounds(problem, name, iterations, max_rounds=max(cfg.rounds, 1), time_limit=cfg.time_limit,
                        feasibility=fc.solver.feasibility, options=dict(fc.solver.options),
                        polish_iterations=fc.solver.polish_iterations, ftol=cfg.ftol)


def window_cost(model: BodyModel, frames: list[FrameData | None], params: list[BodyParams], cfg: SequenceConfig,
                pinned: dict[int, BodyParams] | None = None, shape: np.ndarray | None = None, times=None) -> float:
    """Total cost of a window's solution (T BodyParams; ``times``: (T,) seconds), every frame's
    pose prior centred on the mode nearest its own pose (a max-mixture prior, as per frame), so
    solutions reached from different seeds are compared on the same cost."""
    problem = window_problem(model, frames, params, cfg, pinned, shape, times=times)
    return float(sum(problem.cost_terms(problem.x0).values()))


def _seed_gap(ka: np.ndarray, kb: np.ndarray) -> float:
    """Mean distance (m) between two seeds' keypoints (``_keypoints_3d``); 0 without free frames."""
    return float(np.linalg.norm(ka - kb, axis=-1).mean()) if len(ka) else 0.0


def fit_window_candidates(model: BodyModel, frames: list[FrameData | None], seed: list[BodyParams],
                          cfg: SequenceConfig, pinned: dict[int, BodyParams] | None = None,
                          shape: np.ndarray | None = None, tracked: dict[str, list[BodyParams]] | None = None,
                          times=None):
    """Solve a window from ``seed``, from each ``tracked`` seed (label -> (T,) BodyParams, see
    ``tracked_seeds``; ``times``: (T,) frame times in seconds, default ``cfg.fps`` apart); keep the feasible
    solution of lowest ``window_cost`` (the least violating when none is).  A seed within
    ``cfg.candidate_gap`` of one listed before it is not solved; with
    ``cfg.candidate_iterations`` the seeds are compared after a short solve and only the
    best is solved in full (``candidates`` then holds the short solves' costs).

    Returns ((T,) BodyParams, SolveReport of the kept solve with ``time`` over all candidates,
    ``candidate`` (its label: "seed", "forward", "backward" or the mode), ``candidates`` (label
    -> window cost; empty when only the seed was solved, where nothing is compared) and
    ``skipped`` (labels of seeds too close to an earlier one)).  The label is "seed",
    "forward" or "backward".
    """
    t0 = time.perf_counter()
    fixed = set(pinned or {})
    free = [t for t in range(len(frames)) if t not in fixed]
    seeds = [("seed", seed)] + list((tracked or {}).items())
    kept, skipped, kept_kp = [], [], []  # a seed's keypoints are computed once, compared with each kept one
    for label, s in seeds:
        kp = _keypoints_3d(model, s, free)
        if any(_seed_gap(kp, k) < cfg.candidate_gap for k in kept_kp):
            skipped.append(label)
        else:
            kept.append((label, s))
            kept_kp.append(kp)
    best, costs = None, {}
    tol = 10 * cfg.frame.solver.feasibility
    if len(kept) == 1:  # nothing to compare, so no window cost to evaluate
        params, report = fit_window(model, frames, seed, cfg, pinned, shape, times)
        report.candidate, report.candidates, report.skipped = "seed", {}, skipped
        return params, report
    screen = cfg.with_(iterations=cfg.candidate_iterations, rounds=1) if cfg.candidate_iterations > 0 else cfg
    for label, s in kept:
        params, report = fit_window(model, frames, s, screen, pinned, shape, times)
        costs[label] = window_cost(model, frames, params, cfg, pinned, shape, times)
        key = (max(report.max_violation - tol, 0.0), costs[label])
        if best is None or key < best[0]:
            best = (key, label, params, report)
    _, label, params, report = best
    if screen is not cfg:  # the screened winner goes on from where its short solve stopped
        params, report = fit_window(model, frames, params, cfg, pinned, shape, times)
    report.time = time.perf_counter() - t0
    report.candidate, report.candidates, report.skipped = label, costs, skipped
    return params, report


def track_backward(model: BodyModel, frames: list[FrameData | None], cfg: SequenceConfig,
                   init: list[BodyParams | None] | None = None) -> list[BodyParams | None]:
    """Tracking (``track``) from the last frame to the first, started from the last ``init``
    entry that is not None (else a full fit of the last frame with a detection).  (T,)
    BodyParams, None where ``frames`` has None."""
    start = next((p for p in reversed(init) if p is not None), None) if init is not None else None
    return track(model, frames[::-1], cfg.frame, start=start, iterations=cfg.track_iterations)[::-1]


def tracked_seeds(model: BodyModel, frames: list[FrameData | None], cfg: SequenceConfig,
                  init: list[BodyParams | None] | None, pinned: dict[int, BodyParams],
                  backward: list[BodyParams | None] | None = None, times=None) -> dict[str, list[BodyParams]]:
    """The tracked candidate seeds of one window (``cfg.track_candidates``; only when the
    window starts from per-frame fits ``init``, since its seed is tracking otherwise).

    "forward": tracked from the last ``pinned`` frame (else from the first frame's ``init``)
    through the rest of the window; "backward": the window's slice of ``track_backward`` over
    the whole sequence (``backward``, (T,) for this window).  Pinned frames keep their values;
    None entries are interpolated (in time); the rest is Gaussian-smoothed in time
    (``cfg.init_sigma`` s; ``times``: (T,) frame times in seconds, default ``cfg.fps`` apart) as
    the per-frame seed is: tracked frames jitter too (measured on the synthetic sit-down's
    first window, smoothing lowers the backward seed's window cost from 1.46M, almost all
    ``smooth keypoints``, to 19k, below the per-frame seed's 56k).
    """
    out: dict[str, list[BodyParams]] = {}
    if init is None:
        return out
    t_ = _times(len(frames), cfg.fps, times)
    n_pin = max(pinned) + 1 if pinned else 0
    if "forward" in cfg.track_candidates:
        start = pinned[n_pin - 1] if pinned else next((p for p in init if p is not None), None)
        if start is not None:
            fwd = track(model, frames[n_pin:], cfg.frame, start=start, iterations=cfg.track_iterations)
            if any(p is not None for p in fwd):
                out["forward"] = interpolate_missing([pinned.get(t) for t in range(n_pin)] + fwd, t_)[0]
    if "backward" in cfg.track_candidates and backward is not None and any(p is not None for p in backward):
        seq = [pinned.get(t, p) for t, p in enumerate(backward)]
        out["backward"] = interpolate_missing(seq, t_)[0]
    return {k: smooth_params(v, cfg.init_sigma, fixed=set(pinned), times=t_) for k, v in out.items()}


def seed_window(model: BodyModel, frames: list[FrameData | None], cfg: SequenceConfig,
                init: list[BodyParams | None] | None, previous: dict[int, BodyParams],
                times=None) -> list[BodyParams]:
    """Starting params of one window: the previous window's result where it has one
    (``previous``: window frame index -> params), else ``init`` (per-frame fits, checked by
    ``consistent_init`` and smoothed by ``smooth_params``), else tracking from the last frame
    the previous window gave; None entries interpolated in time (``times``: (T,) seconds,
    default ``cfg.fps`` apart)."""
    T_ = len(frames)
    t_ = _times(T_, cfg.fps, times)
    seed: list[BodyParams | None] = [previous.get(k) for k in range(T_)]
    if init is not None:
        init = consistent_init(model, init, cfg.init_jump, cfg.init_min_run, t_) if cfg.init_jump > 0 else init
        seed = [seed[k] if seed[k] is not None else init[k] for k in range(T_)]
    else:
        first = max(previous) + 1 if previous else 0
        start = previous[first - 1] if previous else None
        seed[first:] = track(model, frames[first:], cfg.frame, start=start, iterations=cfg.track_iterations)
    filled, _ = interpolate_missing(seed, t_)
    if init is not None:  # per-frame fits jitter: start the window from a smoothed trajectory
        filled = smooth_params(filled, cfg.init_sigma, fixed=set(previous), times=t_)
    return filled


def fit_sequence(model: BodyModel, frames: list[FrameData | None], cfg: SequenceConfig | None = None,
                 init: list[BodyParams | None] | None = None, progress=None, times=None) -> SequenceFit:
    """Fit a whole sequence in overlapping windows (see the module docstring), in memory.

    Args:
        frames: one FrameData per frame, None where the frame has no usable detection.
        init: per-frame starting params (e.g. per-frame fits; None entries bridged); default:
            tracking.
        progress: optional callable(done_frames, total_frames).
        times: (n,) frame times in seconds, strictly increasing (``io.dataset.frame_times``
            of the frame names; default ``cfg.fps`` apart).
    """
    cfg = cfg or SequenceConfig()
    t0 = time.perf_counter()
    n = len(frames)
    times = _times(n, cfg.fps, times)
    result: list[BodyParams | None] = [None] * n
    reports, window_of = [], [0] * n
    shape = None
    backward = None
    if init is not None and "backward" in cfg.track_candidates:
        backward = track_backward(model, frames, cfg, init)
    for k, (s, e, keep_s, keep_e) in enumerate(window_plan(n, cfg.window, cfg.overlap)):
        previous = {i - s: result[i] for i in range(s, e) if result[i] is not None}
        n_pin = keep_s - s if cfg.pinned is None else min(cfg.pinned, keep_s - s)
        pinned = {i: previous[i] for i in range(n_pin) if i in previous}
        seed = seed_window(model, frames[s:e], cfg, None if init is None else init[s:e], previous, times[s:e])
        tracked = tracked_seeds(model, frames[s:e], cfg, None if init is None else init[s:e], pinned,
                                None if backward is None else backward[s:e], times[s:e])
        params, report = fit_window_candidates(model, frames[s:e], seed, cfg, pinned, shape, tracked, times[s:e])
        reports.append(((s, e), report))
        shape = params[0].shape.copy()  # one shape for the sequence: the first window's
        for i in range(keep_s, keep_e):
            result[i] = params[i - s]
            window_of[i] = k
        # The next window takes its overlap frames from this one (pins and seeds).
        for i in range(keep_e, e):
            result[i] = params[i - s]
        if progress is not None:
            progress(keep_e, n)
    missing = [i for i, f in enumerate(frames) if f is None]
    return SequenceFit(params=result, reports=reports, time=time.perf_counter() - t0, missing=missing,
                       window_of=window_of)
