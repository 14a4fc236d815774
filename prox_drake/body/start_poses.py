"""Named start poses for the fit's initial candidates (plain numpy).

A single view leaves the thigh direction ambiguous when the thigh is foreshortened or
horizontal in the image (a seated person seen from the front or the side): a local solver
started from the standing rest pose must swing the thigh through 90 deg and often settles on
the wrong side.  The initialisation therefore tries a seated start as well and keeps the one
that ends cheaper after a short solve (``fit/frame.py``).

Poses are (J, 3) local axis-angles (radians) with row 0 (the root) zero; the global rotation
is separate.  Axis conventions, measured on the models (tests/test_body_start_poses.py checks
the result geometrically: knees forward of the hips at hip height, ankles below the knees):

* ANNY: hip ``upperleg01`` flexion is -X, knee ``lowerleg01`` flexion +X, ankle ``foot`` +X
  plantar-flexes (``synth/poses.py`` lists the measurements).
* SMPL-X: hip ``L_Hip``/``R_Hip`` flexion is -x (x = the subject's left; the thigh swings
  toward +z, the facing direction), knee ``L_Knee``/``R_Knee`` flexion +x.
"""

from __future__ import annotations

import numpy as np

SEAT_HIP = 1.45  # rad (83 deg): a chair or sofa seat, thighs about horizontal
SEAT_KNEE = 1.45  # rad: shins about vertical

_LEG_JOINTS = {
    "anny": (("upperleg01.L", "upperleg01.R"), ("lowerleg01.L", "lowerleg01.R"), ("foot.L", "foot.R")),
    "smplx": (("L_Hip", "R_Hip"), ("L_Knee", "R_Knee"), ("L_Ankle", "R_Ankle")),
}

START_POSES = ("stand", "sit")


def start_pose(model, name: str) -> np.ndarray:
    """(J, 3) start pose ``name`` ("stand": the rest pose; "sit": hips and knees flexed)."""
    pose = np.zeros((model.n_joints, 3))
    if name == "stand":
        return pose
    if name != "sit":
        raise ValueError(f"unknown start pose {name!r}; choose from {START_POSES}")
    if model.name not in _LEG_JOINTS:
        raise ValueError(f"no seated start pose for body model {model.name!r}")
    hips, knees, ankles = _LEG_JOINTS[model.name]
    index = {n: i for i, n in enumerate(model.joint_names)}
    for hip, knee, ankle in zip(hips, knees, ankles):
        pose[index[hip], 0] = -SEAT_HIP
        pose[index[knee], 0] = SEAT_KNEE
        if model.name == "anny":  # ANNY's foot follows the shin: keep it flat (hip - knee)
            pose[index[ankle], 0] = SEAT_KNEE - SEAT_HIP
    return pose
