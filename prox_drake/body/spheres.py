"""Spheres on the skeleton, for a CPU self-penetration test (replaces PROX's CUDA BVH).

Each limb segment (upper arm, forearm, hand, thigh, shin, foot), the torso and the head carry a
few spheres whose centres are fixed blends of two joint positions,
``c = (1 - alpha) p_a + alpha p_b``, so their Jacobians are blends of joint Jacobians.  Radii
are measured once on the rest mesh: a fraction of the median distance from the segment axis to
the vertices skinned mostly to that segment, so the spheres sit inside the skin and two body
parts that merely touch do not count as penetrating.  Pairs of spheres on the same or on
neighbouring parts (and the two thighs, which touch at the crotch, as PROX ignores some part
pairs) are never tested.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# part -> (joint a, joint b, blend positions, joints whose vertices measure the radius)
_ANNY_PARTS = {
    "torso_low": ("root", "spine03", (0.35, 0.8), ("spine05", "spine04", "pelvis.L", "pelvis.R")),
    "torso_high": ("spine03", "neck01", (0.3, 0.75), ("spine03", "spine02", "spine01")),
    "head": ("head", "eye.L", (0.45,), ("head",)),
}
for _s in ("L", "R"):
    _ANNY_PARTS.update({
        f"upperarm.{_s}": (f"upperarm01.{_s}", f"lowerarm01.{_s}", (0.25, 0.6, 0.9), (f"upperarm01.{_s}", f"upperarm02.{_s}")),
        f"forearm.{_s}": (f"lowerarm01.{_s}", f"wrist.{_s}", (0.2, 0.55, 0.9), (f"lowerarm01.{_s}", f"lowerarm02.{_s}")),
        f"hand.{_s}": (f"wrist.{_s}", f"finger3-1.{_s}", (0.6,), (f"wrist.{_s}",)),
        f"thigh.{_s}": (f"upperleg01.{_s}", f"lowerleg01.{_s}", (0.25, 0.55, 0.85), (f"upperleg01.{_s}", f"upperleg02.{_s}")),
        f"shin.{_s}": (f"lowerleg01.{_s}", f"foot.{_s}", (0.2, 0.55, 0.9), (f"lowerleg01.{_s}", f"lowerleg02.{_s}")),
        f"foot.{_s}": (f"foot.{_s}", f"toe3-1.{_s}", (0.5,), (f"foot.{_s}",)),
    })  # fmt: skip
_NEIGHBOURS = [("torso_low", "torso_high"), ("torso_high", "head"), ("thigh.L", "thigh.R")]
for _s in ("L", "R"):
    _NEIGHBOURS += [("torso_high", f"upperarm.{_s}"), (f"upperarm.{_s}", f"forearm.{_s}"),
                    (f"forearm.{_s}", f"hand.{_s}"), ("torso_low", f"thigh.{_s}"), (f"thigh.{_s}", f"shin.{_s}"),
                    (f"shin.{_s}", f"foot.{_s}"), ("torso_low", f"upperarm.{_s}")]


@dataclass
class SphereSet:
    """K spheres: centre = (1 - alpha) * joint_a + alpha * joint_b (posed joints), radius r.

    Attributes:
        joint_a, joint_b: (K,) joint indices; alpha: (K,); radius: (K,) metres;
        part: (K,) part names; pairs: (P, 2) sphere index pairs that may be tested.
    """

    joint_a: np.ndarray
    joint_b: np.ndarray
    alpha: np.ndarray
    radius: np.ndarray
    part: list[str]
    pairs: np.ndarray

    def centres(self, joints: np.ndarray) -> np.ndarray:
        """(K, 3) centres from posed joint positions (J, 3)."""
        a = self.alpha[:, None]
        return (1 - a) * joints[self.joint_a] + a * joints[self.joint_b]

    def centre_jacobian(self, joint_jac: np.ndarray) -> np.ndarray:
        """(K, 3, n) centre Jacobian from the joint Jacobian (J, 3, n)."""
        a = self.alpha[:, None, None]
        return (1 - a) * joint_jac[self.joint_a] + a * joint_jac[self.joint_b]


def anny_spheres(model, radius_scale: float = 0.75) -> SphereSet:
    """Skeleton spheres for ANNY, radii measured on the rest mesh of the default shape."""
    out = model.forward(model.rest_params())
    v, joints = out.vertices, out.joints
    dominant = model._skin_idx[np.arange(model.n_vertices), np.argmax(model._skin_w, axis=1)]
    ja, jb, al, rad, part = [], [], [], [], []
    for name, (a, b, alphas, owners) in _ANNY_PARTS.items():
        ia, ib = model.joint_index(a), model.joint_index(b)
        own = np.isin(dominant, [model.joint_index(o) for o in owners])
        own[model.surface_ids.max() + 1:] = False
        pa, pb = joints[ia], joints[ib]
        axis = pb - pa
        length = np.linalg.norm(axis)
        u = axis / length
        rel = v[own] - pa
        t = np.clip(rel @ u, 0.0, length)
        dist = np.linalg.norm(rel - t[:, None] * u, axis=1)
        r = radius_scale * float(np.median(dist)) if len(dist) else 0.03
        for alpha in alphas:
            ja.append(ia), jb.append(ib), al.append(alpha), rad.append(r), part.append(name)
    part_arr = np.array(part)
    excluded = {frozenset(p) for p in _NEIGHBOURS}
    pairs = [(i, j) for i in range(len(part)) for j in range(i + 1, len(part))
             if part[i] != part[j] and frozenset((part[i], part[j])) not in excluded]
    return SphereSet(np.array(ja), np.array(jb), np.array(al), np.array(rad), list(part_arr), np.array(pairs))
