"""Limb depth trial: the two-fold depth ambiguity of each arm segment in one view (plain numpy).

A segment seen in one image (shoulder to elbow, elbow to wrist) fixes its projection, not
the sign of its extent along the camera ray: the elbow may point toward the camera or away
by the same angle, and both explain the keypoints equally well.  A local solver started
from the rest pose settles on whichever side it reaches first.  This trial makes the choice
global over that discrete set: for each arm it builds the three alternatives (upper arm
mirrored in depth, forearm mirrored, both), moves the arm there by a small bounded inverse
kinematics on the arm's joints (so joint limits rule out the impossible ones), and keeps
whichever configuration the stage's own cost — keypoints plus priors — prefers.

Mirroring is done about the plane through the segment's proximal joint perpendicular to
its camera ray; the targets are then put back on the current keypoints' rays, so the image
stays the same and only depth changes.  Frames: world (W), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prox_drake.body import BODY25_NAMES, FitLayout, LayoutSpec
from prox_drake.fit.state import FitState

_IDX = {n: i for i, n in enumerate(BODY25_NAMES)}

# Body-model joints that move each arm: (shoulder ball joint, elbow).
ARM_JOINTS = {
    "anny": {"L": ("upperarm01.L", "lowerarm01.L"), "R": ("upperarm01.R", "lowerarm01.R")},
    "smplx": {"L": ("L_Shoulder", "L_Elbow"), "R": ("R_Shoulder", "R_Elbow")},
}
FLIPS = ("upper arm", "forearm", "both")
ARM_CHAIN = ("Shoulder", "Elbow", "Wrist")  # BODY_25 keypoints of an arm, without the side letter


@dataclass
class LimbTrial:
    """One tried alternative: side, which segments were mirrored, the cost before and after."""

    side: str
    flip: str
    cost: float
    base_cost: float
    kept: bool


def mirror_in_depth(p_from: np.ndarray, p_to: np.ndarray, p_WC: np.ndarray) -> np.ndarray:
    """``p_to`` mirrored about the plane through ``p_from`` perpendicular to the camera ray
    to ``p_from`` (W, m): the segment keeps its length and (to first order) its image."""
    r = p_from - p_WC
    r = r / np.linalg.norm(r)
    v = p_to - p_from
    return p_from + v - 2.0 * (v @ r) * r


def on_ray(p_target: np.ndarray, p_current: np.ndarray, p_WC: np.ndarray) -> np.ndarray:
    """The point on the camera ray through ``p_current`` at ``p_target``'s distance along it."""
    ray = p_current - p_WC
    ray = ray / np.linalg.norm(ray)
    return p_WC + ray * float((p_target - p_WC) @ ray)


def arm_targets(kp: np.ndarray, side: str, flip: str, p_WC: np.ndarray) -> np.ndarray:
    """(2, 3) elbow and wrist targets (W) of one alternative, on the current image rays."""
    s, e, w = (kp[_IDX[side + n]] for n in ARM_CHAIN)
    e2 = mirror_in_depth(s, e, p_WC) if flip in ("upper arm", "both") else e
    forearm = w - e
    if flip in ("forearm", "both"):
        forearm = mirror_in_depth(e, w, p_WC) - e
    w2 = e2 + forearm
    return np.stack([on_ray(e2, e, p_WC), on_ray(w2, w, p_WC)])


def arm_ik(model, params, side: str, targets: np.ndarray, iterations: int = 12, regularisation: float = 1e-4,
           tolerance: float = 0.005):
    """Params with the arm's joints moved so its elbow and wrist keypoints reach ``targets``
    (within the joints' limits); returns (params, norm of the stacked elbow and wrist
    residuals, m)."""
    joints = ARM_JOINTS[model.name][side]
    layout = FitLayout(model, LayoutSpec(joints=tuple((j, "xyz") for j in joints), free_global_rotation=False,
                                         free_translation=False))
    state = FitState(model, layout, params)
    rows = [_IDX[side + "Elbow"], _IDX[side + "Wrist"]]
    lb, ub = layout.bounds()
    x0 = np.clip(layout.pack(params), lb, ub)

    # Damped Gauss-Newton projected on the joint limits: six variables, one body evaluation
    # per iteration.  A weak pull to the start (m per rad) picks, among the twists that place
    # the elbow and wrist, the one that turns the arm least.
    def evaluate(x):
        kp, J = state.at(x).keypoints()
        return (kp[rows] - targets).ravel(), J[rows].reshape(-1, layout.size)

    x = x0
    r, J = evaluate(x)
    damping = 1e-3
    for _ in range(iterations):
        if np.linalg.norm(r) < tolerance:
            break
        g = J.T @ r + regularisation * (x - x0)
        H = J.T @ J + (regularisation + damping) * np.eye(layout.size)
        x_new = np.clip(x - np.linalg.solve(H, g), lb, ub)
        r_new, J_new = evaluate(x_new)
        before = r @ r + regularisation * np.sum((x - x0) ** 2)
        after = r_new @ r_new + regularisation * np.sum((x_new - x0) ** 2)
        if after < before:
            x, r, J, damping = x_new, r_new, J_new, damping * 0.3
            if after > 0.95 * before:  # stalled: the target is out of reach (a limit)
                break
        else:
            damping *= 10.0
    return layout.unpack(x, params), float(np.linalg.norm(r))


def limb_depth_trial(model, params, observed: np.ndarray, camera, score, max_ik_residual: float = 0.05,
                     min_gain: float = 0.02):
    """Try the depth-mirrored alternatives of each arm; keep any that ``score`` prefers.

    Args:
        params: the current fit (BodyParams).
        observed: (25, 3) OpenPose keypoints; an arm is tried only when its shoulder,
            elbow and wrist are all detected.
        camera: the colour camera (its centre p_WC).
        score: params -> float, the cost that decides (the next stage's terms).
        max_ik_residual: alternatives the arm cannot reach within this (m, norm of the
            stacked elbow and wrist residuals; e.g. past a joint limit) are skipped.
        min_gain: an alternative is kept only when it lowers the cost by this fraction of the
            current cost (a near tie says the view cannot tell; keep the local solution).

    Returns:
        (params, trials): the chosen params and the list of LimbTrial records.
    """
    if model.name not in ARM_JOINTS:
        return params, []
    trials = []
    best, best_cost = params, score(params)
    for side in ("L", "R"):
        if not all(observed[_IDX[side + n], 2] > 0 for n in ARM_CHAIN):
            continue
        kp = model.forward(best, vertex_ids=[0]).keypoints
        base, base_cost, chosen = best, best_cost, None
        for flip in FLIPS:
            cand, err = arm_ik(model, base, side, arm_targets(kp, side, flip, camera.p_WC))
            if err > max_ik_residual:
                continue
            cost = score(cand)
            trials.append(LimbTrial(side, flip, cost, base_cost, False))
            if cost < best_cost - min_gain * base_cost:
                best, best_cost, chosen = cand, cost, len(trials) - 1
        if chosen is not None:
            trials[chosen].kept = True
    return best, trials
