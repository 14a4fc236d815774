"""Per-frame fitting: initialisation, the staged schedule, and one Drake program per stage.

``fit_frame`` takes one frame's data (OpenPose BODY_25 keypoints, the camera, optionally the
scene and the body-masked depth points) and returns the fitted body with a report per stage.
Stages follow PROX's annealing (``config.default_stages``): a camera stage on the torso
keypoints, body stages with decreasing priors, and the scene stage where non-penetration
enters as hard constraints and contact as a cost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from prox_drake.body import BODY25_NAMES, BodyModel, BodyParams
from prox_drake.body.start_poses import start_pose
from prox_drake.camera import Camera
from prox_drake.errors import NoPersonError
from prox_drake.fit import terms as T
from prox_drake.fit.active_set import ACTIVE_SLACK, ScanCheck, scan_check  # noqa: F401  (ACTIVE_SLACK: re-exported)
from prox_drake.fit.config import FitConfig, Stage
from prox_drake.fit.context import (  # noqa: F401  (the sampling, pose-mode and box helpers: re-exported)
    FrameData,
    _sample_set,
    body_samples,
    nearest_pose_mode,
    scene_box,
    scene_context,
    world_up,
)
from prox_drake.fit.core import build_problem, solve_rounds
from prox_drake.fit.report import SolveReport
from prox_drake.fit.solve import POLISH
from prox_drake.rotations import log, rodrigues

_IDX = {n: i for i, n in enumerate(BODY25_NAMES)}
ARM_CHAIN = ("Shoulder", "Elbow", "Wrist")  # BODY_25 keypoints of an arm, without the side letter


@dataclass
class FrameFit:
    """Result of ``fit_frame``.

    Attributes:
        params: fitted BodyParams; stages: per-stage SolveReports (with ``stage`` names);
        time: total wall seconds; success: every stage's solver reported success, the
        last stage is feasible, and (scene modes with ``exact_check``) no skin vertex is deeper
        than ``exact_limit`` inside the scan; orientation: which initial orientation won;
        exact: the final answer checked on the scan (``ScanCheck``), None without a scene.
        problem: the last stage's ``FitProblem`` (its rows as the last round placed them), to
            re-solve or inspect: ``solve.solve(fit.problem, "snopt", x0=fit.problem.pack([fit.params]))``.
    """

    params: BodyParams
    stages: list[tuple[str, SolveReport]] = field(default_factory=list)
    time: float = 0.0
    success: bool = False
    orientation: str = "front"
    exact: "ScanCheck | None" = None
    problem: object = None

    @property
    def iterations(self) -> int:
        return int(sum(max(r.iterations, 0) for _, r in self.stages))

    @property
    def max_violation(self) -> float:
        return self.stages[-1][1].max_violation if self.stages else 0.0

    def summary(self) -> dict:
        return {
            "success": self.success, "time": self.time, "iterations": self.iterations,
            "orientation": self.orientation, "max_violation": self.max_violation,
            "exact_max_penetration": None if self.exact is None else self.exact.depth,
            "stages": [{"stage": n, "solver": r.solver, "status": r.status, "success": r.success,
                        "iterations": r.iterations, "time": r.time, "cost_terms": r.cost_terms,
                        "max_violation": r.max_violation, "violated": r.violated} for n, r in self.stages],
        }  # fmt: skip



# ----------------------------------------------------------------------------- initialisation
def initial_params(model: BodyModel, data: FrameData, config: FitConfig) -> list[tuple[str, BodyParams, float]]:
    """Candidate starts: (label, params, camera depth of the root).

    Depth by similar triangles on the torso's two shoulder-hip edges (PROX's rule), or the
    depth points' median when given; the body stands upright facing the camera (or away, by the
    majority of the 2D left/right cues, ``facing_votes``); a second, 180 deg turned candidate
    when the shoulders are closer than the threshold (side view, as PROX does) or the cues
    disagree.
    """
    kp = np.asarray(data.keypoints, float)
    cam = data.camera
    have = lambda n: kp[_IDX[n], 2] > 0  # noqa: E731
    torso = [n for n in T.TORSO_KEYPOINTS if have(n)]
    if len(torso) < 2:
        raise NoPersonError(data.name or None, "fewer than two torso keypoints (shoulders, hips) detected")
    base = model.rest_params()
    rest_kp = model.forward(base).keypoints
    # Depth by similar triangles, PROX's rule: the mean over the two shoulder-hip edges (the
    # shoulder and hip widths if neither is seen).
    edges = [("LShoulder", "LHip"), ("RShoulder", "RHip"), ("LShoulder", "RShoulder"), ("LHip", "RHip")]
    image_len = {(a, b): np.linalg.norm(kp[_IDX[a], :2] - kp[_IDX[b], :2]) for a, b in edges if have(a) and have(b)}
    ratio = {e: np.linalg.norm(rest_kp[_IDX[e[0]]] - rest_kp[_IDX[e[1]]]) / n for e, n in image_len.items() if n > 5}
    sides = [ratio[e] for e in edges[:2] if e in ratio] or list(ratio.values())
    depth = cam.fx * float(np.mean(sides)) if sides else 3.0
    centre_2d = np.mean([kp[_IDX[n], :2] for n in torso], axis=0)
    ray = cam.pixel_rays(centre_2d[None])[0]
    axis = cam.R_WC[:, 2]
    centre_W = cam.p_WC + ray * depth / (ray @ axis)
    if data.depth_points_W is not None and len(data.depth_points_W) > 50:
        centre_W = np.median(data.depth_points_W, axis=0)
        depth = float(axis @ (centre_W - cam.p_WC))
    depth = max(depth, config.min_depth + 0.1)

    up = world_up(cam)
    to_cam = cam.p_WC - centre_W
    facing = to_cam - (to_cam @ up) * up
    facing /= np.linalg.norm(facing)
    votes = facing_votes(kp)
    away = sum(votes.values()) < 0 or (sum(votes.values()) == 0 and votes.get("Shoulder", 0) < 0)
    shoulder_px = (np.linalg.norm(kp[_IDX["LShoulder"], :2] - kp[_IDX["RShoulder"], :2])
                   if have("LShoulder") and have("RShoulder") else 0.0)
    R_body = np.stack([model.body_left, model.body_forward, model.body_up], axis=1)
    torso_rest = np.mean([rest_kp[_IDX[n]] for n in torso], axis=0)
    root = model.root_offset(base)  # the centre of the global rotation (ANNY: zeros)

    def candidate(label, forward, body_up, upright):
        R_world = np.stack([np.cross(body_up, forward), forward, body_up], axis=1)  # left, forward, up
        p = base.copy()
        p.global_rotation = log(R_world @ R_body.T)
        p.translation = centre_W - rodrigues(p.global_rotation) @ (torso_rest - root) - root
        return (label, p, depth, upright)

    head_W = _lying_head_direction(kp, cam, depth, up)
    if head_W is not None:
        # The 2D torso lies closer to the image horizontal than to the vertical: the person
        # is lying (on a bed, a sofa), so try face-up and face-down, and no upright prior.
        return [candidate("lying face up", up, head_W, False), candidate("lying face down", -up, head_W, False)]
    candidates = []
    for label, sign in (("front", 1.0), ("back", -1.0)):
        candidates.append(candidate(label, facing * (sign if not away else -sign), up, True))
    # The 180 deg trial runs for side views (shoulders close in the image) and whenever the
    # left/right cues disagree (a detector's left/right swap of one limb, shoulder included).
    if shoulder_px >= config.orientation_flip_threshold and len(set(votes.values())) == 1:
        candidates = candidates[:1]
    if "sit" in config.start_poses and _looks_seated(kp, config.seated_gate):
        seated = []
        for label, p, d, upright in candidates:
            q = p.copy()
            q.pose = start_pose(model, "sit")  # the torso keypoints (and so the placement) do not move
            seated.append((f"{label} seated", q, d, upright))
        candidates += seated
    return candidates


FACING_PAIRS = ("Shoulder", "Hip", "Eye", "Ear")


def facing_votes(kp: np.ndarray, min_px: float = 2.0) -> dict[str, int]:
    """Facing cues of the 2D left/right pairs: +1 where the subject's left point is on the
    image's right (facing the camera), -1 where it is on the left (facing away), for each of
    ``FACING_PAIRS`` detected on both sides at least ``min_px`` apart."""
    votes = {}
    for pair in FACING_PAIRS:
        left, right = kp[_IDX["L" + pair]], kp[_IDX["R" + pair]]
        dx = left[0] - right[0]
        if left[2] > 0 and right[2] > 0 and abs(dx) >= min_px:
            votes[pair] = 1 if dx > 0 else -1
    return votes


def arm_swap_repaired(data: FrameData) -> FrameData | None:
    """The frame with the left and right arms' keypoints exchanged when the shoulders' facing
    cue contradicts at least two other cues that agree (``facing_votes``): the signature of a
    detector's left/right swap of one arm, shoulder included.  None when the cues agree.

    The fit tries both keypoint sets and keeps the cheaper (``fit_frame``): a swap that is
    really a twisted torso loses that comparison.
    """
    kp = np.asarray(data.keypoints, float)
    votes = facing_votes(kp)
    others = [v for k, v in votes.items() if k != "Shoulder"]
    if "Shoulder" not in votes or len(others) < 2 or len(set(others)) != 1 or votes["Shoulder"] == others[0]:
        return None
    out = kp.copy()
    for part in ARM_CHAIN:
        left, right = _IDX["L" + part], _IDX["R" + part]
        out[[left, right]] = kp[[right, left]]
    return replace(data, keypoints=out)


def _looks_seated(kp, gate: float) -> bool:
    """True when the 2D thighs are short in the image's vertical relative to the torso
    (hip-to-knee height below ``gate`` torso lengths on the detected sides): a seated or
    crouching person, for whom a standing start may swing the thighs the wrong way."""
    have = lambda n: kp[_IDX[n], 2] > 0  # noqa: E731
    sh = [kp[_IDX[n], :2] for n in ("LShoulder", "RShoulder") if have(n)]
    hp = [kp[_IDX[n], :2] for n in ("LHip", "RHip") if have(n)]
    thighs = [abs(kp[_IDX[k], 1] - kp[_IDX[h], 1]) for h, k in (("LHip", "LKnee"), ("RHip", "RKnee"))
              if have(h) and have(k)]
    if not sh or not hp or not thighs:
        return False
    torso = np.linalg.norm(np.mean(sh, axis=0) - np.mean(hp, axis=0))
    return torso > 5 and float(np.mean(thighs)) < gate * torso


def _lying_head_direction(kp, cam: Camera, depth: float, up: np.ndarray, max_tilt_deg: float = 50.0):
    """World horizontal direction from hips to shoulders when the 2D torso is more horizontal
    than ``max_tilt_deg`` from the image vertical; None for an upright torso."""
    have = lambda n: kp[_IDX[n], 2] > 0  # noqa: E731
    sh = [kp[_IDX[n], :2] for n in ("LShoulder", "RShoulder") if have(n)]
    hp = [kp[_IDX[n], :2] for n in ("LHip", "RHip", "MidHip") if have(n)]
    if not sh or not hp:
        return None
    a, b = np.mean(sh, axis=0), np.mean(hp, axis=0)
    d = a - b
    if np.linalg.norm(d) < 5 or np.degrees(np.arctan2(abs(d[0]), abs(d[1]))) < max_tilt_deg:
        return None
    axis = cam.R_WC[:, 2]
    rays = cam.pixel_rays(np.stack([a, b]))
    pts = cam.p_WC + rays * (depth / (rays @ axis))[:, None]
    h = pts[0] - pts[1]
    h -= (h @ up) * up
    n = np.linalg.norm(h)
    return None if n < 1e-6 else h / n



# ----------------------------------------------------------------------------- depth from the scene
def scene_depth_search(model, params, data: FrameData, config: FitConfig, ctx: dict,
                       scales=np.linspace(0.75, 1.3, 23)) -> BodyParams:
    """Slide the body along the camera ray through its root to the depth the scene supports.

    A single view fixes the body's image, not its depth; the scene tells which depths are
    possible.  For each candidate depth (a scale of the camera-to-root distance, so the image
    barely changes) we score ``100 * penetration + contact distance`` (summed penetration of the
    non-penetration candidates, mean clipped distance of the contact vertices to the scene)
    and return the body at the best scale, preferring the current depth on ties.
    """
    sdf = data.scene.sdf
    cam = data.camera.p_WC
    root = params.translation + model.root_offset(params)
    pen_ids, contact_ids = ctx["pen_candidates"], ctx["contact_points"].ids
    v_pen = model.forward(params, vertex_ids=pen_ids).vertices
    v_con = model.forward(params, vertex_ids=contact_ids).vertices
    scored = []
    for s in np.concatenate([[1.0], scales]):
        shift = (s - 1.0) * (root - cam)
        pen = np.maximum(-sdf.query(v_pen + shift) - config.penetration_tolerance, 0.0).sum()
        contact = np.minimum(np.abs(sdf.query(v_con + shift)), 0.3).mean() if config.contact else 0.0
        scored.append((100.0 * pen + contact + 0.02 * abs(s - 1.0), len(scored), s))  # small preference for the image's depth
    s = min(scored)[2]
    out = params.copy()
    out.translation = params.translation + (s - 1.0) * (root - cam)
    return out



def fit_frame(model: BodyModel, data: FrameData, config: FitConfig | None = None,
              init: BodyParams | None = None, customize=None) -> FrameFit:
    """Fit one frame (see module docstring).

    Args:
        init: warm start (skips the initialisation and its orientation trial).
        customize: optional callable(problem, stage) called on every stage's ``FitProblem``
            before it is solved (add a cost or a constraint of your own: it is honoured by
            every solver and kept through the stage's active-set rounds).
    """
    config = config or FitConfig()
    t_start = time.perf_counter()
    kp = np.asarray(data.keypoints, float)
    if kp.shape != (25, 3) or not np.all(np.isfinite(kp)):
        raise NoPersonError(data.name or None, f"keypoints must be a finite (25, 3) array, got {kp.shape}")
    if not np.any(kp[:, 2] > 0):
        raise NoPersonError(data.name or None, "no keypoint has positive confidence (no person detected)")
    ctx: dict = {}
    if config.uses_scene and data.scene is not None:
        ctx.update(scene_context(model, config))
    budget = config.solver.frame_time_limit
    deadline = None if budget is None else t_start + budget

    def run(p, stage, d, **kw):
        left = None if deadline is None else max(deadline - time.perf_counter(), 0.0)
        return _run_stage(model, p, stage, d, config, ctx, customize=customize, time_left=left, **kw)

    if init is not None:
        starts = [("warm", init, None, True, data)]
    else:
        starts = [(*c, data) for c in initial_params(model, data, config)]
        unswapped = arm_swap_repaired(data) if config.swap_trial else None
        if unswapped is not None:
            starts += [(f"{c[0]}, arms unswapped", *c[1:], unswapped) for c in initial_params(model, unswapped, config)]
    stages = list(config.stages)
    # Orientation trial: run the first two stages from every candidate, keep the cheapest.
    best = None
    for label, params, depth, upright, cand_data in starts:
        ctx["depth"], ctx["upright"] = depth, upright
        reports = []
        p = params
        for stage in stages[:2] if len(starts) > 1 else []:
            p, rep = run(p, stage, cand_data)
            reports.append((stage.name, rep))
        total = sum(sum(r.cost_terms.values()) for _, r in reports[-1:])
        if best is None or total < best[0]:
            best = (total, label, p, reports, depth, upright, cand_data)
    _, label, params, reports, depth, upright, data = best
    ctx["depth"], ctx["upright"] = depth, upright
    final = reports[-1][1] if reports else None  # the last stage's kept report
    for stage in stages[len(reports):]:
        if stage.scene and config.uses_scene and data.scene is not None and config.penetration != "off":
            # A start inside the furniture needs no stage of its own: the solver's feasibility
            # phase (gn.py) and the reference solvers' own restoration take the body out.
            params = scene_depth_search(model, params, data, config, ctx)
        params, rep = run(params, stage, data, polish=stage is stages[-1])
        final = rep
        polish = getattr(rep, "polish", None)
        if polish is None:
            reports.append((stage.name, rep))
        else:  # Gauss-Newton's answer and the reference solver's, each reported (the kept one is ``rep``)
            other = POLISH[config.solver.name]
            reports += [(stage.name, polish["gn"]), (f"{stage.name} polish ({other})", polish[other])]
    fit = FrameFit(params=params, stages=reports, orientation=label, problem=getattr(final, "problem", None))
    for _, r in reports:
        r.problem = None
    # A polish that stopped at its iteration limit still leaves a feasible, improved point.
    fit.success = (all(r.success for n, r in reports if "polish" not in n)
                   and final.max_violation <= config.solver.feasibility * 10)
    if config.uses_scene and data.scene is not None and config.exact_check:
        # The answer on the scan itself: never "success" deeper than exact_limit inside it.
        fit.exact = final.scan if isinstance(final.scan, ScanCheck) else scan_check(model, params, data.scene, config)
        reason = fit.exact.infeasible(config)
        if reason is not None:
            fit.success = False
            if reason not in final.status:
                final.status = f"{final.status}; {reason}"
    fit.time = time.perf_counter() - t_start
    return fit


def stage_problem(model: BodyModel, params: BodyParams, stage: Stage, data: FrameData, config: FitConfig,
                  ctx: dict | None = None):
    """The ``FitProblem`` of one stage of one frame from ``params`` (before its rows are placed:
    ``core.solve_rounds`` places them; ``build_problem`` adds the scene context ``ctx`` lacks)."""
    return build_problem(model, [data], [params], stage, config, ctx, name=stage.name)


def _run_stage(model, params, stage: Stage, data: FrameData, config: FitConfig, ctx: dict, max_rounds: int = 5,
               exact_rounds: int | None = None, customize=None, time_left: float | None = None,
               polish: bool = False):
    """Solve one stage (``core.solve_rounds``): its solver is ``config.solver.name`` ("gn+snopt" /
    "gn+ipopt": Gauss-Newton in every stage, the polish in the last, ``polish``), its time
    budget the stage's and what is left of the frame's (``time_left``)."""
    problem = stage_problem(model, params, stage, data, config, ctx)
    if customize is not None:
        customize(problem, stage)
    name = config.solver.name
    if name in POLISH and not polish:
        name = "gn"
    iterations = stage.gn_iterations if name == "gn" or name in POLISH else stage.max_iterations
    limits = [v for v in (config.solver.stage_time_limit, time_left) if v is not None]
    out, report = solve_rounds(problem, name, iterations, max_rounds, exact_rounds,
                               time_limit=min(limits) if limits else None, feasibility=config.solver.feasibility,
                               options=dict(config.solver.options), polish_iterations=config.solver.polish_iterations)
    report.problem = problem  # fit_frame keeps the last stage's (FrameFit.problem) and drops the others
    return out[0], report
