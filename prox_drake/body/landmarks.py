"""Format-native landmarks: keypoints other detectors have and BODY_25 lacks, as model points.

MPII-16 and BODY_25B (and COCO-WholeBody-style head annotations) mark the top of the head and
the upper end of the neck.  BODY_25 has neither, so mapping those formats onto BODY_25 slots
drops them; here they are defined on the body mesh instead, so the keypoint term (E_J) can
use the observations the format really has.

Each landmark is a *virtual vertex*: a fixed row ``a`` (V,) of non-negative weights summing to
1 over mesh vertices, so that its world position is ``a @ vertices`` for any shape and pose
(exactly how the BODY_25 keypoints are defined from the ``coco.pth`` regressor rows; see
``anny.regressor_point_set``).  The rows are built once from the model's rest mesh at its
default shape, with area weights (each vertex weighs a third of its adjacent triangles' area),
so a row is a surface centroid and does not depend on how densely the mesh is sampled:

* ``HeadTop`` (MPII "head top", BODY_25B "HeadTop"): the centroid of the head's skin within
  ``HEAD_TOP_BAND`` (1.5 cm) along the body's up axis of its highest point -- the crown.
* ``UpperNeck`` (MPII "upper neck", BODY_25B "UpperNeck"): the centroid of the neck and head
  skin in a slab of ``UPPER_NECK_SLAB`` (2 cm) along the up axis centred on the head joint (the
  top of the cervical spine, where the head articulates) -- the neck column's centre at its top.

"The head" is the skin whose largest skinning weight is on the ``head`` joint or below it;
"neck and head" the same for the first neck joint (ANNY: ``neck01``).  Units: metres, body
frame of the model (``BodyModel`` docstring).
"""

from __future__ import annotations

import numpy as np

LANDMARK_NAMES = ("HeadTop", "UpperNeck")
HEAD_TOP_BAND = 0.015
UPPER_NECK_SLAB = 0.02


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) a third of the summed area (m^2) of the triangles at each vertex."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    out = np.zeros(len(vertices))
    np.add.at(out, faces.reshape(-1), np.repeat(area / 3.0, 3))
    return out


def landmark_rows(model, names=LANDMARK_NAMES, neck_joint: str = "neck01", head_joint: str = "head") -> np.ndarray:
    """(len(names), V) regressor rows of the landmarks (module docstring) on ``model``'s mesh.

    Raises:
        KeyError: an unknown landmark name, or a model without the neck / head joints.
    """
    rest = model.rest_params()
    out = model.forward(rest)
    v, joints = out.vertices, out.joints
    up = np.asarray(model.body_up, float)
    height = v @ up
    skin = np.zeros(model.n_vertices, bool)
    skin[model.surface_ids] = True
    dominant = model._skin_idx[np.arange(model.n_vertices), np.argmax(model._skin_w, axis=1)]
    head_j, neck_j = model.joint_index(head_joint), model.joint_index(neck_joint)
    head = skin & model.subtree[head_j][dominant]
    neck_head = skin & model.subtree[neck_j][dominant]
    area = vertex_areas(v, np.asarray(model.faces))
    rows = np.zeros((len(names), model.n_vertices))
    for k, name in enumerate(names):
        if name == "HeadTop":
            sel = head & (height >= height[head].max() - HEAD_TOP_BAND)
        elif name == "UpperNeck":
            sel = neck_head & (np.abs(height - joints[head_j] @ up) <= UPPER_NECK_SLAB / 2)
        else:
            raise KeyError(f"unknown landmark {name!r}; known: {', '.join(LANDMARK_NAMES)}")
        w = np.where(sel, area, 0.0)
        rows[k] = w / w.sum()
    return rows


__all__ = ["HEAD_TOP_BAND", "LANDMARK_NAMES", "UPPER_NECK_SLAB", "landmark_rows", "vertex_areas"]
