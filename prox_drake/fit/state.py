"""Per-frame evaluation state: the body posed at the current decision vector, cached.

A solver calls several terms at the same iterate; ``FitState.at(x)`` poses the body once
(kinematics, and each point set's positions and Jacobians on first request) and every term
reads from it.  Plain numpy.
"""

from __future__ import annotations

import numpy as np

from prox_drake.body import BodyModel, BodyParams, FitLayout
from prox_drake.body import lbs


class FitState:
    """The body at one decision vector ``x`` (layout order), with cached evaluations.

    Attributes:
        model, layout: the body model and the fit layout.
        base: BodyParams holding every value the layout keeps fixed.
    """

    def __init__(self, model: BodyModel, layout: FitLayout, base: BodyParams):
        self.model = model
        self.layout = layout
        self.base = base
        self._x: np.ndarray | None = None
        self._cache: dict = {}
        self.evaluations = 0  # number of distinct iterates posed (for reports)
        # Line searches need values only: terms then get zero Jacobians (broadcast, no work).
        self.want_jacobian = True

    def at(self, x: np.ndarray) -> "FitState":
        """Move to ``x`` (no work if it is the current iterate)."""
        x = np.asarray(x, dtype=float)
        if self._x is None or x.shape != self._x.shape or not np.array_equal(x, self._x):
            self._x = x.copy()
            self._cache = {}
            self.evaluations += 1
        return self

    @property
    def x(self) -> np.ndarray:
        return self._x

    @property
    def params(self) -> BodyParams:
        if "params" not in self._cache:
            self._cache["params"] = self.layout.unpack(self._x, self.base)
        return self._cache["params"]

    def _kinematics(self, with_shape: bool):
        key = ("kin", with_shape)
        if key not in self._cache:
            self._cache[key] = self.model.kinematics(self.params, shape_derivatives=with_shape)
        return self._cache[key]

    def points(self, points: lbs.PointSet, with_jacobian: bool = True):
        """Positions (N, 3) and, with ``with_jacobian``, Jacobian (N, 3, layout.size).

        With ``want_jacobian`` False the Jacobian is a read-only zero array (values-only
        evaluation for line searches)."""
        if with_jacobian and not self.want_jacobian:
            x = self.points(points, with_jacobian=False)
            return x, np.broadcast_to(np.zeros(1), (len(x), 3, self.layout.size))
        key = ("pts", id(points), with_jacobian)
        hit = self._cache.get(key)
        if hit is None or hit[0] is not points:  # the id of a freed point set can be reused
            need_shape = with_jacobian and self.layout.n_shape_free > 0
            kin = self._kinematics(need_shape)
            hit = (points, self.model.evaluate(points, self.params, self.layout, with_jacobian, kinematics=kin))
            self._cache[key] = hit
        return hit[1]

    def keypoints(self, with_jacobian: bool = True):
        """BODY_25 keypoints (25, 3) [and Jacobian (25, 3, n)]."""
        return self.points(self.model.keypoint_points(), with_jacobian)

    def joints(self):
        """Joint positions (J, 3) and Jacobian (J, 3, n)."""
        if not self.want_jacobian:
            x = self.model.forward(self.params, vertex_ids=[0]).joints
            return x, np.broadcast_to(np.zeros(1), (len(x), 3, self.layout.size))
        if "joints" not in self._cache:
            self._cache["joints"] = self.model.joints_jacobian(self.params, self.layout)
        return self._cache["joints"]

    def slot_rotations(self, points: lbs.PointSet) -> np.ndarray:
        """(N, 3, 3) rotation of each point's dominant joint (to carry rest normals along)."""
        _, kin = self._kinematics(False)
        dominant = points.idx[np.arange(points.n), np.argmax(points.w, axis=1)]
        return kin.RG[dominant]
