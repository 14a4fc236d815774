"""Fit layout: which degrees of freedom of a body model a program optimises.

The decision vector is ``x = [translation (3) | global rotation (3) | joint DoFs | free shape]``
(translation and global rotation only when free).  Joint DoFs are components of each
joint's local axis-angle vector (``"xyz"`` for a ball joint, ``"y"`` for twist only about
ANNY's bone axis, ...).  Every other joint keeps the value of a base ``BodyParams``
(rest, or a hand preset).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prox_drake.body.model import BodyModel, BodyParams

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class LayoutSpec:
    """Typed description of a layout (saved with results).

    Attributes:
        joints: (joint name, axes) pairs, e.g. ("lowerleg01.L", "xyz").
        free_global_rotation, free_translation: whether the root transform is free.
        free_shape: indices of free shape values (empty tuple: shape fixed).
    """

    joints: tuple[tuple[str, str], ...]
    free_global_rotation: bool = True
    free_translation: bool = True
    free_shape: tuple[int, ...] = ()


class FitLayout:
    """Maps between a flat decision vector and ``BodyParams``.

    Attributes:
        size: length of x.
        names: (size,) variable names, e.g. ``"pose.lowerleg01.L.x"``.
        active_joints: (A,) joint indices with at least one free component (0 = global).
        pose_component_index: (P,) indices into the flattened (A, 3) pose components of the
            free components, in x order.
        pose_slice, translation_slice, shape_slice: slices of x.
        shape_free: (Sf,) indices of the free shape values.
    """

    def __init__(self, model: BodyModel, spec: LayoutSpec):
        self.model = model
        self.spec = spec
        comps: list[tuple[int, int]] = []
        if spec.free_global_rotation:
            comps += [(0, a) for a in range(3)]
        for name, axes in spec.joints:
            j = model.joint_index(name)
            if j == 0:
                raise ValueError("the root joint is driven by the global rotation")
            for ch in axes:
                comps.append((j, _AXES[ch]))
        joints = []
        for j, _ in comps:
            if j not in joints:
                joints.append(j)
        self.active_joints = np.array(joints, dtype=int)
        pos = {j: k for k, j in enumerate(joints)}
        self.pose_component_index = np.array([pos[j] * 3 + a for j, a in comps], dtype=int)
        self._comps = comps
        n_t = 3 if spec.free_translation else 0
        n_p = len(comps)
        self.translation_free = spec.free_translation
        self.translation_slice = slice(0, n_t)
        self.pose_slice = slice(n_t, n_t + n_p)
        self.shape_free = np.array(spec.free_shape, dtype=int)
        self.n_shape_free = len(self.shape_free)
        self.shape_slice = slice(n_t + n_p, n_t + n_p + self.n_shape_free)
        self.size = n_t + n_p + self.n_shape_free
        names = [f"translation.{c}" for c in "xyz"][:n_t]
        for j, a in comps:
            names.append(("global_rotation" if j == 0 else f"pose.{model.joint_names[j]}") + "." + "xyz"[a])
        names += [f"shape.{i}" for i in self.shape_free]
        self.names = names

    def pack(self, params: BodyParams) -> np.ndarray:
        """BodyParams -> x (the free values only)."""
        x = np.zeros(self.size)
        if self.translation_free:
            x[self.translation_slice] = params.translation
        pose = params.full_pose()
        x[self.pose_slice] = [pose[j, a] for j, a in self._comps]
        x[self.shape_slice] = np.asarray(params.shape)[self.shape_free]
        return x

    def unpack(self, x: np.ndarray, base: BodyParams) -> BodyParams:
        """x -> BodyParams, taking every fixed value from ``base``."""
        x = np.asarray(x, dtype=float)
        out = base.copy()
        if self.translation_free:
            out.translation = x[self.translation_slice].copy()
        pose = out.full_pose()
        for (j, a), v in zip(self._comps, x[self.pose_slice]):
            pose[j, a] = v
        out.global_rotation = pose[0].copy()
        pose[0] = 0.0
        out.pose = pose
        if self.n_shape_free:
            out.shape = np.array(out.shape, dtype=float)
            out.shape[self.shape_free] = x[self.shape_slice]
        return out

    def bounds(self, limits: dict[str, np.ndarray] | None = None, translation_box: np.ndarray | None = None):
        """Lower and upper bounds on x.

        Args:
            limits: joint name -> (3, 2) [lo, hi] per local axis (radians); missing joints
                are unbounded.  Defaults to the model's ``joint_limits``.
            translation_box: (3, 2) bounds on the translation, or None (unbounded).
        """
        limits = getattr(self.model, "joint_limits", {}) if limits is None else limits
        lb = np.full(self.size, -np.inf)
        ub = np.full(self.size, np.inf)
        if self.translation_free and translation_box is not None:
            lb[self.translation_slice], ub[self.translation_slice] = translation_box[:, 0], translation_box[:, 1]
        off = self.pose_slice.start
        for k, (j, a) in enumerate(self._comps):
            if j == 0:
                continue
            lim = limits.get(self.model.joint_names[j])
            if lim is not None:
                lb[off + k], ub[off + k] = lim[a]
        if self.n_shape_free:
            sb = self.model.shape_bounds[self.shape_free]
            lb[self.shape_slice], ub[self.shape_slice] = sb[:, 0], sb[:, 1]
        return lb, ub

    def variables_of(self, prefix: str) -> np.ndarray:
        """Indices of x whose names start with ``prefix`` (e.g. ``"pose."``)."""
        return np.array([i for i, n in enumerate(self.names) if n.startswith(prefix)], dtype=int)


def default_layout_spec(model: BodyModel, free_shape: bool = False, twist_segments: bool = False) -> LayoutSpec:
    """The standard body fit: global rotation + translation, the model's body ball joints,
    optionally twist-only in-line segments and all shape values."""
    joints = tuple((name, "xyz") for name in model.body_joints)
    if twist_segments:
        joints += tuple((name, "y") for name in model.twist_segments)
    return LayoutSpec(joints=joints, free_shape=tuple(range(model.n_shape)) if free_shape else ())
