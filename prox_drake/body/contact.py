"""Named contact vertex sets, as PROX names them (hands, soles, gluteus, back, thighs).

SMPL-X: PROX ships them as ``body_segments/<part>.json`` (``verts_ind``); read them with the
I/O layer.  ANNY: built here once per model from skinning weights and rest-pose normals of
an adult neutral body (rules in ``../shared/notes/body-models.md`` §4): the sets are vertex
ids, so they hold for every shape.  Eyes and tongue (ids >= 13 348) are never included.
"""

from __future__ import annotations

import numpy as np


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh (outward for ANNY)."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def _subtree_weight(model, roots: list[str]) -> np.ndarray:
    """(V,) total skinning weight of each vertex on the subtrees of the named joints."""
    inside = np.zeros(model.n_joints, dtype=bool)
    for name in roots:
        inside |= model.subtree[model.joint_index(name)]
    w = model._skin_w * inside[model._skin_idx]
    return w.sum(axis=1)


def _joint_weight(model, names: list[str]) -> np.ndarray:
    sel = np.zeros(model.n_joints, dtype=bool)
    sel[[model.joint_index(n) for n in names]] = True
    return (model._skin_w * sel[model._skin_idx]).sum(axis=1)


def _angle_ok(normals: np.ndarray, direction, degrees: float) -> np.ndarray:
    return normals @ np.asarray(direction, float) >= np.cos(np.radians(degrees))


def anny_contact_sets(model) -> dict[str, np.ndarray]:
    """PROX-named contact sets for ANNY: name -> sorted vertex ids."""
    from prox_drake.body.anny import DEFAULT_SHAPE, FIRST_NON_BODY_VERTEX

    out = model.forward(model.rest_params(DEFAULT_SHAPE))
    v, joints = out.vertices, out.joints
    n = vertex_normals(v, model.faces)
    skin = np.arange(model.n_vertices) < FIRST_NON_BODY_VERTEX
    J = lambda name: joints[model.joint_index(name)]  # noqa: E731
    sets: dict[str, np.ndarray] = {}
    for side, name in (("L", "L_Hand"), ("R", "R_Hand")):
        hand = _subtree_weight(model, [f"wrist.{side}"]) >= 0.5
        palm = np.cross(J(f"finger3-1.{side}") - J(f"wrist.{side}"), J(f"finger2-1.{side}") - J(f"finger5-1.{side}"))
        if side == "R":
            palm = -palm
        palm /= np.linalg.norm(palm)
        sets[name] = np.flatnonzero(hand & skin & (n @ palm > 0))
    for side, name in (("L", "L_Leg"), ("R", "R_Leg")):
        foot = _subtree_weight(model, [f"foot.{side}"]) >= 0.5
        low = v[foot, 2].min()
        sets[name] = np.flatnonzero(foot & skin & _angle_ok(n, [0, 0, -1], 45) & (v[:, 2] <= low + 0.02))
    hip_z = 0.5 * (J("upperleg01.L")[2] + J("upperleg01.R")[2])
    knee_z = 0.5 * (J("lowerleg01.L")[2] + J("lowerleg01.R")[2])
    glute_w = _joint_weight(model, ["pelvis.L", "pelvis.R", "upperleg01.L", "upperleg01.R", "spine05"])
    glute = (glute_w >= 0.5) & _angle_ok(n, [0, 1, 0], 50) & (v[:, 2] >= hip_z - 0.15) & (v[:, 2] <= hip_z + 0.10)
    sets["gluteus"] = np.flatnonzero(glute & skin)
    back_w = _joint_weight(model, ["spine04", "spine03", "spine02", "spine01"])
    arm_w = _subtree_weight(model, ["clavicle.L", "clavicle.R"])
    sets["back"] = np.flatnonzero((back_w >= 0.5) & (arm_w < 0.3) & _angle_ok(n, [0, 1, 0], 50) & skin)
    thigh_w = _joint_weight(model, ["upperleg01.L", "upperleg01.R", "upperleg02.L", "upperleg02.R"])
    z_lo = knee_z + 0.3 * (hip_z - knee_z)
    thigh = (thigh_w >= 0.5) & _angle_ok(n, [0, 1, 0], 45) & (v[:, 2] >= z_lo) & (v[:, 2] <= hip_z - 0.10)
    sets["thighs"] = np.flatnonzero(thigh & ~glute & skin)
    return sets


def contact_union(sets: dict[str, np.ndarray], parts=None) -> np.ndarray:
    """Sorted union of the named parts' vertex ids (all parts by default)."""
    parts = list(sets) if parts is None else parts
    return np.unique(np.concatenate([sets[p] for p in parts]))
