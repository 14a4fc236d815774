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

from prox_drake.body import BODY25_NAMES, BodyModel, BodyParams, FitLayout, LayoutSpec
from prox_drake.body.contact import contact_union
from prox_drake.body.start_poses import start_pose
from prox_drake.camera import Camera
from prox_drake.errors import NoPersonError
from prox_drake.fit import terms as T
from prox_drake.fit.config import FitConfig, Stage
from prox_drake.fit.gn import solve_gauss_newton
from prox_drake.fit.lbfgs import solve_lbfgs
from prox_drake.fit.program import SolveReport, build_program, solve
from prox_drake.fit.state import FitState
from prox_drake.rotations import log, rodrigues

_IDX = {n: i for i, n in enumerate(BODY25_NAMES)}
ARM_CHAIN = ("Shoulder", "Elbow", "Wrist")  # BODY_25 keypoints of an arm, without the side letter


@dataclass
class FrameData:
    """Inputs of one frame.

    Attributes:
        keypoints: (25, 3) OpenPose BODY_25 (x px, y px, confidence).
        camera: the colour camera (X_WC, intrinsics).
        scene: a ``prox_drake.scene.Scene`` (sdf, mesh) or None.
        depth_points_W: (M, 3) body-masked depth points in world coordinates, or None.
        name: label for messages (the keypoint file).
        landmarks: the keypoint format's points BODY_25 lacks (``Keypoints2D.landmarks``:
            name -> (3,) x px, y px, confidence), fitted to the body model's landmarks of
            those names (``body/landmarks.py``) in the stages on all keypoints; names the
            model does not define are ignored.
    """

    keypoints: np.ndarray
    camera: Camera
    scene: object = None
    depth_points_W: np.ndarray | None = None
    name: str = ""
    landmarks: dict | None = None


@dataclass
class FrameFit:
    """Result of ``fit_frame``.

    Attributes:
        params: fitted BodyParams; stages: per-stage SolveReports (with ``stage`` names);
        time: total wall seconds; success: every stage's solver reported success, the
        last stage is feasible, and (scene modes with ``exact_check``) no skin vertex is deeper
        than ``exact_limit`` inside the scan; orientation: which initial orientation won;
        exact: the final answer checked on the scan (``ScanCheck``), None without a scene.
    """

    params: BodyParams
    stages: list[tuple[str, SolveReport]] = field(default_factory=list)
    time: float = 0.0
    success: bool = False
    orientation: str = "front"
    exact: "ScanCheck | None" = None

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


# ----------------------------------------------------------------------------- helpers
def farthest_point_sample(points: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """Indices of ``k`` points spread by farthest-point sampling (deterministic)."""
    n = len(points)
    if k >= n:
        return np.arange(n)
    chosen = np.empty(k, dtype=int)
    chosen[0] = seed % n
    d = np.linalg.norm(points - points[chosen[0]], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[chosen[i]], axis=1))
    return np.sort(chosen)


_SAMPLES: dict = {}


def body_samples(model: BodyModel, key: str, ids: np.ndarray, k: int) -> np.ndarray:
    """A cached farthest-point subsample (vertex ids) of ``ids`` on the rest mesh."""
    cache_key = (model.cache_token, key, k, len(ids))
    if cache_key not in _SAMPLES:
        rest = model.forward(model.rest_params()).vertices
        _SAMPLES[cache_key] = ids[farthest_point_sample(rest[ids], k)]
    return _SAMPLES[cache_key]


_SAMPLE_SETS: dict = {}


def _sample_set(model: BodyModel, key: str, ids: np.ndarray, k: int):
    """A cached farthest-point subsample as (PointSet, rest normals (k, 3))."""
    cache_key = (model.cache_token, key, k, len(ids))
    if cache_key not in _SAMPLE_SETS:
        sub = body_samples(model, key, ids, k)
        _SAMPLE_SETS[cache_key] = (model.vertex_points(sub), T.rest_vertex_normals(model, sub))
    return _SAMPLE_SETS[cache_key]


def scene_context(model: BodyModel, config: FitConfig) -> dict:
    """Scene-term inputs shared by every frame: contact vertices (with rest normals) and the
    candidates for non-penetration rows."""
    surface = model.surface_ids
    parts = [p for p in config.contact_parts if p in model.contact_sets]
    union = contact_union(model.contact_sets, parts) if parts else surface[:1]
    points, normals = _sample_set(model, "contact", union, 600)
    return {"contact_points": points, "contact_normals": normals,
            "pen_candidates": body_samples(model, "penetration", surface, config.penetration_vertices)}


def depth_context(model: BodyModel, config: FitConfig, points_W: np.ndarray) -> dict:
    """E_D inputs of one frame: the depth points (subsampled to ``config.depth_points``, fixed
    seed) and the candidate body vertices with their rest normals."""
    pts = np.asarray(points_W, float)
    if len(pts) > config.depth_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), config.depth_points, replace=False)]
    body, normals = _sample_set(model, "depth", model.surface_ids, 2000)
    return {"depth_points": pts, "depth_body": body, "depth_normals": normals}


def _stage_layout(model: BodyModel, stage: Stage) -> FitLayout:
    joints = tuple((n, "xyz") for n in model.body_joints) if stage.free_body else ()
    return FitLayout(model, LayoutSpec(
        joints=joints, free_global_rotation=stage.free_global, free_translation=stage.free_translation,
        free_shape=tuple(range(model.n_shape)) if stage.free_shape else (),
    ))  # fmt: skip


# ----------------------------------------------------------------------------- initialisation
def _world_up(camera: Camera) -> np.ndarray:
    return np.array([0.0, 0.0, 1.0])  # PROX scans and our synthetic scenes are z-up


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

    up = _world_up(cam)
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


# ----------------------------------------------------------------------------- terms per stage
def _ignored_keypoints(keypoints: np.ndarray, config: FitConfig) -> tuple[str, ...]:
    """``config.ignored_keypoints``, but the hips count when MidHip is not detected: PROX
    ignores them because MidHip observes the pelvis (and hip annotations are ambiguous);
    without MidHip (a missed detection, or a format without it) they are the only pelvis
    observation, and ignoring them lets the body drift along the camera ray."""
    if np.asarray(keypoints)[_IDX["MidHip"], 2] > 0:
        return tuple(config.ignored_keypoints)
    return tuple(n for n in config.ignored_keypoints if n not in ("LHip", "RHip"))


def observed_landmarks(model: BodyModel, data: FrameData) -> tuple[str, ...]:
    """Names of ``data.landmarks`` the model defines and the detector saw (confidence > 0),
    in the model's ``landmark_names`` order."""
    got = data.landmarks or {}
    return tuple(n for n in getattr(model, "landmark_names", ()) if n in got and np.asarray(got[n], float)[2] > 0)


def _stage_terms(model, state, layout, stage: Stage, data: FrameData, config: FitConfig, ctx: dict):
    costs, constraints, linear = [], [], []
    # The camera stage uses the torso alone (hips included, as PROX's init_joints_idxs).
    weights = (T.prox_joint_weights((), only=T.TORSO_KEYPOINTS) if stage.keypoints == "torso"
               else T.prox_joint_weights(_ignored_keypoints(data.keypoints, config)))
    costs.append(T.KeypointReprojection(data.camera, data.keypoints, weights, sigma=config.keypoint_sigma,
                                        weight=stage.data_weight))
    names = observed_landmarks(model, data) if stage.keypoints == "all" else ()
    if names:
        obs = np.array([data.landmarks[n] for n in names], float)
        costs.append(T.KeypointReprojection(data.camera, obs, np.ones(len(names)), sigma=config.keypoint_sigma,
                                            weight=stage.data_weight, points=model.landmark_points(names),
                                            name="E_J landmarks"))
    if stage.free_body and stage.pose_prior > 0:
        mean = layout.pack(replace_pose(state.base, nearest_pose_mode(model, state.base.pose, config)))
        costs.append(T.PosePrior(layout, axis_weights=T.pose_axis_weights(layout, config.pose_prior_stiffness),
                                 mean=mean[layout.variables_of("pose.")], weight=stage.pose_prior))
    if layout.spec.free_global_rotation and stage.upright_prior > 0 and ctx.get("upright", True):
        costs.append(T.UprightPrior(layout, model.body_up, _world_up(data.camera), weight=stage.upright_prior))
    if stage.free_shape and stage.shape_prior > 0:
        std = 0.15 if model.name == "anny" else 1.0  # ANNY's values live in [0, 1]; SMPL-X betas are unit-variance
        costs.append(T.ShapePrior(layout, mean=model.default_shape, std=np.full(model.n_shape, std),
                                  weight=stage.shape_prior))
    spheres = getattr(model, "spheres", None)
    if stage.free_body and stage.self_contact and config.self_penetration != "off" and spheres is not None:
        pairs = T.screened_sphere_pairs(spheres, state.at(layout.pack(state.base)).joints()[0])
        if len(pairs):
            term = T.SelfPenetration(spheres, pairs)
            (constraints if config.self_penetration == "constraint" else costs).append(term)
    root_offset = model.root_offset(state.base)
    if layout.translation_free:
        linear.append(T.InFrontOfCamera(data.camera, layout, root_offset, min_depth=config.min_depth))
        if config.scene_box and data.scene is not None:
            linear.append(T.InsideBox(layout, root_offset, *scene_box(data.scene)))
        if stage.depth_anchor > 0:
            costs.append(T.TranslationAnchor(data.camera, layout, root_offset, ctx["depth"], weight=stage.depth_anchor))
    if config.uses_depth and stage.depth and data.depth_points_W is not None and len(data.depth_points_W):
        costs.append(T.DepthScanToMesh(ctx["depth_points"], data.camera, ctx["depth_body"], ctx["depth_normals"],
                                       rho=config.depth_rho, weight=stage.depth_weight))
    if config.uses_scene and stage.scene and data.scene is not None:
        sdf = data.scene.sdf
        if config.contact:
            costs.append(T.Contact(sdf, ctx["contact_points"], ctx["contact_normals"], rho=config.contact_rho,
                                   angle=config.contact_angle, weight=stage.contact_weight,
                                   average=config.contact_average, max_distance=config.contact_max_distance))
        if config.penetration != "off":
            pen = T.Penetration(sdf, ctx["pen_points"], tolerance=config.penetration_tolerance)
            if config.penetration == "constraint":
                constraints.append(pen)
                if ctx.get("scan_points") is not None:  # rows the grid misjudged (ActiveSet)
                    constraints.append(scan_rows(data.scene, ctx["scan_points"], config))
            else:
                pen.weight = config.penalty_weight
                costs.append(pen)
    return costs, constraints, linear


def nearest_pose_mode(model, pose: np.ndarray, config: FitConfig) -> np.ndarray:
    """(J, 3) mean of the L2 pose prior: the mode of ``config.pose_prior_modes`` nearest to
    ``pose`` (a max-mixture prior, as SMPLify's GMM is evaluated at its best component).

    An L2 prior centred on the standing rest pose charges a seated body ~1.5 rad per leg joint,
    so a seated start that explains the image better still loses the candidate comparison on
    total cost; centring each fit on its nearest mode makes that comparison fair.  The mode is
    chosen once per stage (a switch inside a solve would make the cost non-smooth).
    """
    best, best_d = np.zeros_like(pose), None
    for name in config.pose_prior_modes:
        try:
            mode = start_pose(model, name)
        except ValueError:  # a model without that mode
            continue
        d = float(np.sum((pose - mode) ** 2))
        if best_d is None or d < best_d:
            best, best_d = mode, d
    return best


def replace_pose(params: BodyParams, pose: np.ndarray) -> BodyParams:
    out = params.copy()
    out.pose = np.asarray(pose, float).copy()
    return out


def scene_box(scene, headroom: float = 2.2) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) box (W, m) the root must stay in: the scan's bounding box, raised to at least
    ``headroom`` above its floor (a scan of a floor and furniture without walls or ceiling
    still has room for a standing body above it)."""
    lo, hi = (np.array(b, float) for b in scene.mesh.bounds)
    hi[2] = max(hi[2], lo[2] + headroom)  # z is up (see _world_up)
    return lo, hi


def _max_penetration(model, params, sdf, ids) -> float:
    return float(max(-sdf.query(model.forward(params, vertex_ids=ids).vertices).min(), 0.0))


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


def _screened_penetration_points(model, params, sdf, candidates, config, extra=(), exclude=()):
    """Vertex ids that get a non-penetration row on the grid: candidates within
    ``screen_distance`` of the scene (or inside it), plus any ``extra`` ids found penetrating
    after a solve, less the ``exclude`` ids (vertices whose row is on the scan: ``ActiveSet``)."""
    if len(exclude):
        keep = ~np.isin(candidates, exclude)
        candidates = candidates[keep] if keep.any() else candidates
        extra = np.setdiff1d(extra, exclude)
    v = model.forward(params, vertex_ids=candidates).vertices
    d = sdf.query(v)
    ids = candidates[d < config.screen_distance]
    if len(extra):
        ids = np.union1d(ids, extra)
    if len(ids) == 0:
        ids = candidates[np.argsort(d)[:10]]
    return model.vertex_points(ids)


# ----------------------------------------------------------------------------- active set
ACTIVE_SLACK = 1e-3  # m beyond penetration_tolerance before a vertex counts as penetrating
EXACT_ROUNDS = 2  # re-solves a stage (or window) may spend on rows the grid misjudged


@dataclass
class ScanCheck:
    """Exact signed distances of a body's skin vertices to the scan (``Scene.exact``).

    Attributes:
        depth: deepest penetration on the scan (m, >= 0) over every skin vertex.
        deep: (n,) skin vertex ids deeper than ``penetration_tolerance`` + ``ACTIVE_SLACK``.
        beyond: how many skin vertices are deeper than ``exact_limit``.
        rounds: re-solves spent on rows from the exact check before this check.
        time: seconds of the query.
    """

    depth: float
    deep: np.ndarray
    beyond: int
    rounds: int = 0
    time: float = 0.0

    def infeasible(self, config: FitConfig) -> str | None:
        """The reason when deeper than ``config.exact_limit`` inside the scan, else None."""
        if self.depth <= config.exact_limit:
            return None
        return (f"infeasible: {self.beyond} vertices up to {1e3 * self.depth:.1f} mm inside the scan after "
                f"{self.rounds} exact rounds")


def scan_check(model: BodyModel, params: BodyParams, scene, config: FitConfig, rounds: int = 0) -> ScanCheck:
    """Check every skin vertex of ``params`` against the scan's exact signed distance
    (closest point on the mesh, PROX Eq. 6 pseudo-normal sign: ``scene.exact``)."""
    t0 = time.perf_counter()
    ids = model.surface_ids
    d = scene.exact.query(model.forward(params, vertex_ids=ids).vertices)
    deep = ids[d < -config.penetration_tolerance - ACTIVE_SLACK]
    return ScanCheck(depth=float(max(-d.min(), 0.0)), deep=deep, beyond=int((d < -config.exact_limit).sum()),
                     rounds=rounds, time=time.perf_counter() - t0)


def scan_rows(scene, points, config: FitConfig) -> T.Penetration:
    """Non-penetration rows of the vertices the grid misjudged (``points``), from the scan:
    ``d_scan(v) >= -tol``, the scan's exact signed distance with its exact gradient
    (``PseudoNormalSDF.query``; the pseudo-normal inside a face), evaluated at every iteration,
    so the closest feature follows the vertex.  Tangent planes frozen at the round's start and
    the grid plus a frozen offset were measured worse where the grid cannot see a thin part
    (benchmarks/RESULTS.md, "Exact check on the scan")."""
    return T.Penetration(scene.exact, points, tolerance=config.penetration_tolerance, name="penetration (scan)")


@dataclass
class ActiveSet:
    """The non-penetration rows of one body across a stage's (or window's) active-set rounds.

    After each solve ``update`` checks every skin vertex on the grid; vertices deeper than the
    tolerance (+ ``ACTIVE_SLACK``) that had no row get one (``grid``).  Once the grid finds
    none (or its rounds are spent), every skin vertex is checked on the scan itself
    (``scan_check``); vertices the grid accepted but the scan puts deeper get rows on the scan
    (``scan``, see ``scan_rows``) and replace their grid rows.  Shared by ``fit_frame``'s stages
    and ``sequence.fit_window`` (one per frame).

    Attributes:
        grid: ids added to the grid rows; scan: ids with rows on the scan; exact_rounds:
        re-solves triggered by the scan; check: the last ``ScanCheck`` (at the last solve).
    """

    grid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    scan: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    exact_rounds: int = 0
    check: ScanCheck | None = None

    def scan_points(self, model: BodyModel):
        """PointSet of the scan rows, or None."""
        return model.vertex_points(self.scan) if len(self.scan) else None

    def update(self, model: BodyModel, params: BodyParams, scene, config: FitConfig, rows: np.ndarray | None = None,
               grid_round: bool = True, exact_rounds: int = 0) -> str | None:
        """Add the rows ``params`` (the last solve) shows missing; which kind, or None.

        Args:
            rows: the grid rows the solve had (default: ``grid``); an offender already among
                them is not added again.
            grid_round: whether a grid round may still be spent.
            exact_rounds: how many re-solves the scan may trigger in all (0: check only).

        Returns "grid" or "scan" when rows were added (re-solve), None when the set is final.
        """
        if grid_round and self.update_grid(model, params, scene, config, rows):
            return "grid"
        if config.exact_check and self.update_scan(model, params, scene, config, self.exact_rounds < exact_rounds):
            self.exact_rounds += 1
            return "scan"
        return None

    def update_grid(self, model: BodyModel, params: BodyParams, scene, config: FitConfig,
                    rows: np.ndarray | None = None) -> bool:
        """Add grid rows for skin vertices deeper than the tolerance on the grid that had none
        (in ``rows``, default ``grid``; vertices with rows on the scan are judged there)."""
        rows = self.grid if rows is None else rows
        surface = model.surface_ids
        d = scene.sdf.query(model.forward(params, vertex_ids=surface).vertices)
        bad = surface[d < -config.penetration_tolerance - ACTIVE_SLACK]
        new = np.setdiff1d(np.setdiff1d(bad, rows), self.scan)
        self.grid = np.union1d(self.grid, new)
        return len(new) > 0

    def update_scan(self, model: BodyModel, params: BodyParams, scene, config: FitConfig, add: bool = True) -> bool:
        """Check every skin vertex on the scan (``check``); when ``add``, give the vertices
        deeper than the tolerance there rows on the scan.  True when rows were added."""
        self.check = scan_check(model, params, scene, config, self.exact_rounds)
        new = np.setdiff1d(self.check.deep, self.scan)
        if not add or len(new) == 0:
            return False
        self.scan = np.union1d(self.scan, new)
        return True


def fit_frame(model: BodyModel, data: FrameData, config: FitConfig | None = None,
              init: BodyParams | None = None) -> FrameFit:
    """Fit one frame (see module docstring).  ``init`` skips the initialisation (warm start)."""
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
    if config.uses_depth and data.depth_points_W is not None:
        ctx.update(depth_context(model, config, data.depth_points_W))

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
            p, rep = _run_stage(model, p, stage, cand_data, config, ctx)
            reports.append((stage.name, rep))
        total = sum(sum(r.cost_terms.values()) for _, r in reports[-1:])
        if best is None or total < best[0]:
            best = (total, label, p, reports, depth, upright, cand_data)
    _, label, params, reports, depth, upright, data = best
    ctx["depth"], ctx["upright"] = depth, upright
    for stage in stages[len(reports):]:
        if stage.scene and config.uses_scene and data.scene is not None and config.penetration != "off":
            params = scene_depth_search(model, params, data, config, ctx)
            if _max_penetration(model, params, data.scene.sdf, ctx["pen_candidates"]) > config.penetration_tolerance:
                restore = Stage("scene entry", free_body=False, free_shape=False, scene=True, pose_prior=0.0,
                                contact_weight=0.0, max_iterations=100, gn_iterations=30)
                params, rep = _run_stage(model, params, restore, data, config, ctx, exact_rounds=0)
                reports.append((restore.name, rep))
        params, rep = _run_stage(model, params, stage, data, config, ctx)
        reports.append((stage.name, rep))
    solved = list(reports)
    polish = POLISH_SOLVERS.get(config.solver.name)
    if polish is not None:
        # Gauss-Newton's answer handed to SNOPT / IPOPT for a short polish of the last stage's
        # program (same terms, hard constraints); kept only when it ends feasible, every skin
        # vertex included.
        last = stages[-1]
        pol = replace(last, name=f"{last.name} polish ({polish})", max_iterations=config.solver.polish_iterations)
        # One round: the Gauss-Newton stage already found the active vertices.
        pol_params, rep = _run_stage(model, params, pol, data, config.with_(solver=replace(config.solver, name=polish)),
                                     ctx, max_rounds=1, exact_rounds=0)
        reports.append((pol.name, rep))
        feasible = rep.max_violation <= config.solver.feasibility * 10
        if feasible and last.scene and config.uses_scene and data.scene is not None and config.penetration != "off":
            # Its rows were the Gauss-Newton stage's active set: check every skin vertex.
            feasible = (_max_penetration(model, pol_params, data.scene.sdf, model.surface_ids)
                        <= config.penetration_tolerance + ACTIVE_SLACK)
            if feasible and config.exact_check:  # and no deeper on the scan than Gauss-Newton's answer
                before = getattr(solved[-1][1], "scan", None) or scan_check(model, params, data.scene, config)
                rep.scan = scan_check(model, pol_params, data.scene, config, before.rounds)
                feasible = rep.scan.depth <= max(before.depth, config.penetration_tolerance + ACTIVE_SLACK)
        if feasible:
            params = pol_params
            solved = reports
    fit = FrameFit(params=params, stages=reports, orientation=label)
    fit.time = time.perf_counter() - t_start
    final = solved[-1][1]
    # A polish that stopped at its iteration limit still leaves a feasible, improved point.
    fit.success = (all(r.success for name, r in solved if "polish" not in name)
                   and final.max_violation <= config.solver.feasibility * 10)
    if config.uses_scene and data.scene is not None and config.exact_check:
        # The answer on the scan itself: never "success" deeper than exact_limit inside it.
        fit.exact = getattr(final, "scan", None) or scan_check(model, params, data.scene, config)
        reason = fit.exact.infeasible(config)
        if reason is not None:
            fit.success = False
            final.status = f"{final.status}; {reason}"
        fit.time = time.perf_counter() - t_start
    return fit


POLISH_SOLVERS = {"gn+snopt": "snopt", "gn+ipopt": "ipopt"}


def _run_stage(model, params, stage: Stage, data: FrameData, config: FitConfig, ctx: dict, max_rounds: int = 5,
               exact_rounds: int | None = None):
    """Solve one stage with active-set rounds (``ActiveSet``): at most ``max_rounds`` solves
    for rows found on the grid, plus ``exact_rounds`` (default ``EXACT_ROUNDS`` when
    ``config.exact_check``) for rows the grid misjudged on the scan; vertices misjudged
    already at the start have rows on the scan from the first solve.  The report carries the
    last check on the scan as ``scan`` (None when not checked)."""
    if exact_rounds is None:
        exact_rounds = EXACT_ROUNDS if config.exact_check else 0
    layout = _stage_layout(model, stage)
    state = FitState(model, layout, params)
    scene_on = config.uses_scene and stage.scene and data.scene is not None
    active = ActiveSet()
    if scene_on and config.penetration == "constraint" and exact_rounds > 0:
        active.update_scan(model, params, data.scene, config)  # vertices the grid misjudges at the start
    t_stage = time.perf_counter()
    history: list = []  # every round's iterations, in order
    grid_rounds = 0
    for round_ in range(max_rounds + exact_rounds):  # add vertices found penetrating, re-solve
        ctx["scan_points"] = None
        if scene_on and config.penetration != "off":
            ctx["pen_points"] = _screened_penetration_points(model, params, data.scene.sdf, ctx["pen_candidates"],
                                                             config, active.grid, exclude=active.scan)
            ctx["scan_points"] = active.scan_points(model)
        costs, constraints, linear = _stage_terms(model, state, layout, stage, data, config, ctx)
        ctx["scan_points"] = None
        lb, ub = layout.bounds()
        x0 = np.clip(layout.pack(params), lb, ub)
        if config.solver.name == "lbfgs":
            report = solve_lbfgs(state, costs, lb, ub, x0, max_iterations=stage.max_iterations)
        elif config.solver.name == "gn" or config.solver.name in POLISH_SOLVERS:
            report = solve_gauss_newton(state, costs, constraints, lb, ub, linear, x0,
                                        max_iterations=stage.gn_iterations, feasibility=config.solver.feasibility)
        else:
            program = build_program(state, costs, constraints, lb, ub, linear)
            options = dict(config.solver.options)
            key = "Major iterations limit" if config.solver.name == "snopt" else "max_iter"
            options.setdefault(key, stage.max_iterations)
            report = solve(program, x0, config.solver.name, options, config.solver.feasibility)
        params = layout.unpack(report.x, params)
        history += report.history
        state = FitState(model, layout, params)
        if not scene_on or config.penetration != "constraint":
            break
        # Check every skin vertex, not just the rows we had: on the grid, then on the scan.
        added = active.update(model, params, data.scene, config, rows=ctx["pen_points"].ids,
                              grid_round=grid_rounds < max_rounds - 1, exact_rounds=exact_rounds)
        if added is None:
            break
        grid_rounds += added == "grid"
    report.time = time.perf_counter() - t_stage  # all rounds
    report.rounds = round_ + 1
    report.history = history
    report.scan = active.check
    if len(active.scan):  # rows on the scan (from the start's check or the exact rounds)
        report.status = f"{report.status}; {active.exact_rounds} exact rounds ({len(active.scan)} rows on the scan)"
    return params, report
