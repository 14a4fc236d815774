"""Anatomical joint limits, per joint and per local axis, used as bound constraints.

Limits bound the components of each joint's local axis-angle vector (not Euler angles):
for the moderate rotations of a fit the components are close to the anatomical angles
about each axis, and a bound on them keeps the solver inside a box it can treat exactly.

ANNY local axes (checked numerically: pose one joint, see where its child goes; the test
``test_joint_limit_axes`` keeps these facts true):

* X is the flexion hinge.  ``upperleg01`` +X moves the knee backward (hip *extension*);
  ``lowerleg01`` +X moves the ankle backward (knee *flexion*); ``foot`` +X points the toes
  down (plantar flexion); ``upperarm01`` +X swings the arm forward (shoulder flexion);
  ``lowerarm01`` +X flexes the elbow; spine and neck +X bend forward.
* Y is the twist about the bone.
* Z is ab/adduction, and is **not mirrored** between sides: +Z moves the child towards
  -X on both legs (left-leg adduction, right-leg abduction) and lifts the left arm
  sideways but lowers the right one.  Side-dependent signs below follow from that.

Ranges (degrees) from the standard clinical references: AAOS, *The Clinical Measurement
of Joint Motion* (Greene & Heckman, 1994) and Soucie et al., "Range of motion
measurements: reference values and a database for comparison studies", Haemophilia 17
(2011) 500-507; shoulder ranges are taken relative to ANNY's A-pose rest (arm 45 deg down),
spine and neck totals are shared out over ANNY's 5 spine and 3 neck bones.
"""

from __future__ import annotations

import numpy as np

_D = np.pi / 180.0


def _box(x, y, z) -> np.ndarray:
    """(3, 2) radians from three (lo, hi) pairs in degrees."""
    return np.array([x, y, z], dtype=float) * _D


def anny_joint_limits(model=None) -> dict[str, np.ndarray]:
    """Joint name -> (3, 2) [lo, hi] radians for ANNY's local X, Y, Z axis-angle components."""
    lim: dict[str, np.ndarray] = {}
    # Spine: total flexion ~90, extension ~30, lateral bend ~35 per side, twist ~45 per side,
    # over five bones.
    for name in ("spine05", "spine04", "spine03", "spine02", "spine01"):
        lim[name] = _box((-8, 20), (-10, 10), (-8, 8))
    # Neck: flexion 50, extension 60, lateral 45, rotation 80 per side, over three bones.
    for name in ("neck01", "neck02", "neck03"):
        lim[name] = _box((-20, 18), (-27, 27), (-15, 15))
    lim["head"] = _box((-30, 30), (-30, 30), (-20, 20))
    for side, s in (("L", 1.0), ("R", -1.0)):
        # Hip: flexion 120 (-X), extension 20 (+X); abduction 45, adduction 30; rotation 45.
        add, abd = 30, 45
        lim[f"upperleg01.{side}"] = _box((-125, 25), (-45, 45), (-abd, add) if s > 0 else (-add, abd))
        # Knee: flexion 0..150, almost no twist or varus/valgus.
        lim[f"lowerleg01.{side}"] = _box((0, 150), (-20, 20), (-8, 8))
        # Ankle: dorsiflexion 20 (-X), plantar flexion 50 (+X); inversion/eversion ~20/35.
        lim[f"foot.{side}"] = _box((-25, 50), (-20, 20), (-30, 30))
        # Shoulder (gleno-humeral) from the A-pose: flexion 180 / extension 60; abduction up to
        # 180 (135 above rest) / adduction to the body and a little across (60); rotation 90.
        up, down = 135, 60
        lim[f"upperarm01.{side}"] = _box((-60, 180), (-90, 90), (-down, up) if s > 0 else (-up, down))
        # Clavicle and the acromial helper bone: small elevation/protraction.
        lim[f"clavicle.{side}"] = _box((-15, 15), (-15, 15), (-15, 25) if s > 0 else (-25, 15))
        lim[f"shoulder01.{side}"] = _box((-15, 15), (-15, 15), (-15, 15))
        # Elbow: flexion 0..150 (ANNY rests slightly bent: allow a few degrees back);
        # pronation/supination ~80 each is carried by the forearm twist.
        lim[f"lowerarm01.{side}"] = _box((-5, 150), (-80, 80), (-8, 8))
        # Wrist: flexion/extension 70, radial/ulnar deviation 20/30.
        lim[f"wrist.{side}"] = _box((-70, 70), (-15, 15), (-30, 30))
        # In-line segments: twist only.
        for seg in ("upperarm02", "lowerarm02", "upperleg02", "lowerleg02"):
            lim[f"{seg}.{side}"] = _box((-2, 2), (-60, 60), (-2, 2))
    return lim
