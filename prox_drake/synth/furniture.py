"""Scan-like furniture meshes built from subdivided open boxes (W frame, metres, z-up).

Every piece is an open triangle soup: each box side is its own grid of ~``spacing``-sized
cells (so triangles are as dense as a scan's), the sides are not welded, overlapping pieces
are not merged, and faces resting on the floor are left out (a scanner never sees them).
Legs and bases start 2 cm below the floor so they intersect it, as scanned furniture does.
Normals point from the surface into free space (PROX sign convention: SDF > 0 outside).

Furniture local frame: x = width (lateral), y = depth, z = up; the *front* is local -y,
so a person sitting on a seat with the same yaw faces the front (ANNY faces its -Y).
A piece is placed by ``p_W = Rz(yaw) p_local + [x, y, 0]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SINK = 0.02  # metres furniture legs/bases reach below the floor (pieces intersect the floor)

Part = tuple  # (vertices (V, 3) float, faces (F, 3) int)


def quad_grid(origin, u, v, spacing: float, keep=None) -> Part:
    """Rectangle ``origin + s u + t v`` (s, t in [0, 1]) as a grid of cells of about ``spacing`` m.

    Normal = u x v.  ``keep(s, t) -> bool`` on cell centres cuts holes.
    Returns (V (n, 3), F (m, 3)).
    """
    origin, u, v = (np.asarray(a, dtype=float) for a in (origin, u, v))
    nu = max(1, int(np.ceil(np.linalg.norm(u) / spacing)))
    nv = max(1, int(np.ceil(np.linalg.norm(v) / spacing)))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    verts = origin + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    i, j = (a.ravel() for a in np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij"))
    if keep is not None:
        m = np.asarray(keep((i + 0.5) / nu, (j + 0.5) / nv), dtype=bool)
        i, j = i[m], j[m]
    a = i * (nv + 1) + j
    b = a + (nv + 1)
    faces = np.concatenate([np.stack([a, b, b + 1], 1), np.stack([a, b + 1, a + 1], 1)])
    return verts, faces


def box(lo, hi, spacing: float, skip=("-z",)) -> list[Part]:
    """An axis-aligned box as up to six separate outward-facing grids.

    ``skip`` names sides to leave out ("-x", "+x", "-y", "+y", "-z", "+z"); by default the
    bottom, which a scanner never sees.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    parts = []
    for axis in range(3):
        a1, a2 = (axis + 1) % 3, (axis + 2) % 3
        for sign in (-1, 1):
            name = ("-" if sign < 0 else "+") + "xyz"[axis]
            if name in skip:
                continue
            origin = lo.copy()
            if sign > 0:
                origin[axis] = hi[axis]
            u, v = np.zeros(3), np.zeros(3)
            u[a1], v[a2] = ext[a1], ext[a2]
            if sign < 0:  # u x v points along +axis; swap for the -axis side
                u, v = v, u
            parts.append(quad_grid(origin, u, v, spacing))
    return parts


@dataclass
class Seat:
    """A sittable surface (world frame).

    Attributes:
        center: (2,) xy of the seat surface centre (m).
        height: z of the seat surface top (m).
        yaw: heading (rad) of the direction a seated person faces is ``Rz(yaw) @ (0, -1, 0)``.
        width, depth: seat surface extent across / along the facing direction (m).
        back: distance (m) from the seat centre to the backrest front, along the backward direction.
    """

    center: np.ndarray
    height: float
    yaw: float
    width: float
    depth: float
    back: float

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit world direction a seated person faces."""
        return np.array([np.sin(self.yaw), -np.cos(self.yaw), 0.0])


@dataclass
class Top:
    """A horizontal top (table, desk, mattress): centre (2,), height z, yaw, width x depth (m)."""

    center: np.ndarray
    height: float
    yaw: float
    width: float
    depth: float

    def local(self, p_W: np.ndarray) -> np.ndarray:
        """(N, 2) xy of world points in the top's local frame (x along width, y along depth)."""
        d = np.atleast_2d(p_W)[:, :2] - self.center
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def to_world(self, xy_local) -> np.ndarray:
        """(2,) local xy -> world xy."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        x, y = xy_local
        return self.center + np.array([c * x - s * y, s * x + c * y])


@dataclass
class Furniture:
    """One piece: its mesh parts (world frame) and what a body can do with it.

    Attributes:
        kind: "sofa", "chair", "table", "desk", "bed".
        parts: list of (V, F) grids in W.
        footprint: (4, 2) world xy corners of its floor footprint (for camera placement).
        height: top of the piece (m).
        seat, top: a :class:`Seat` / :class:`Top` if it has one (beds have ``top`` = mattress).
    """

    kind: str
    parts: list
    footprint: np.ndarray
    height: float
    seat: Seat | None = None
    top: Top | None = None
    extra: dict = field(default_factory=dict)


def _place(parts_local: list[Part], yaw: float, xy) -> list[Part]:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([xy[0], xy[1], 0.0])
    return [(V @ R.T + t, F) for V, F in parts_local]


def _footprint(w: float, d: float, yaw: float, xy) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[-w / 2, -d / 2], [w / 2, -d / 2], [w / 2, d / 2], [-w / 2, d / 2]])
    return corners @ np.array([[c, s], [-s, c]]) + np.asarray(xy, float)


def _legs(w: float, d: float, z_top: float, size: float, inset: float, spacing: float) -> list[Part]:
    parts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (w / 2 - inset - size / 2), sy * (d / 2 - inset - size / 2)
            parts += box([cx - size / 2, cy - size / 2, -SINK], [cx + size / 2, cy + size / 2, z_top], spacing, skip=("-z", "+z"))
    return parts


def sofa(xy, yaw: float, rng: np.random.Generator, spacing: float) -> Furniture:
    """Sofa: base block, seat cushion, backrest and two arm rests.  Seat height 0.40-0.46 m."""
    w = rng.uniform(1.7, 2.1)
    d = rng.uniform(0.78, 0.85)
    seat_h = rng.uniform(0.40, 0.44)
    arm_w, back_d = 0.16, 0.25
    arm_h = seat_h + rng.uniform(0.16, 0.22)
    back_h = seat_h + rng.uniform(0.38, 0.45)
    base_h = seat_h - 0.12
    parts = box([-w / 2 + arm_w, -d / 2, -SINK], [w / 2 - arm_w, d / 2, base_h], spacing)  # base
    parts += box([-w / 2 + arm_w, -d / 2, base_h], [w / 2 - arm_w, d / 2 - back_d, seat_h], spacing)  # cushion
    parts += box([-w / 2 + arm_w, d / 2 - back_d, base_h], [w / 2 - arm_w, d / 2, back_h], spacing)  # backrest
    for sx in (-1, 1):  # arm rests
        x0, x1 = sorted((sx * w / 2, sx * (w / 2 - arm_w)))
        parts += box([x0, -d / 2, -SINK], [x1, d / 2, arm_h], spacing)
    seat_depth = d - back_d
    seat = Seat(
        center=_place([(np.array([[0.0, -d / 2 + seat_depth / 2, 0.0]]), None)], yaw, xy)[0][0][0, :2],
        height=seat_h, yaw=yaw, width=w - 2 * arm_w, depth=seat_depth, back=seat_depth / 2,
    )
    return Furniture("sofa", _place(parts, yaw, xy), _footprint(w, d, yaw, xy), back_h, seat=seat)


def chair(xy, yaw: float, rng: np.random.Generator, spacing: float) -> Furniture:
    """Chair: four legs, a seat cushion (8 cm thick, all sides scanned), two back posts and a backrest."""
    w = rng.uniform(0.48, 0.55)
    d = rng.uniform(0.42, 0.46)
    seat_h = rng.uniform(0.42, 0.46)
    cushion = 0.08
    back_t = 0.05
    back_top = seat_h + rng.uniform(0.42, 0.50)
    parts = _legs(w, d, seat_h - cushion, 0.04, 0.01, spacing)
    parts += box([-w / 2, -d / 2, seat_h - cushion], [w / 2, d / 2 - back_t, seat_h], spacing, skip=())  # seat
    for sx in (-1, 1):  # back posts from the floor to the backrest top
        x = sx * (w / 2 - 0.025)
        parts += box([x - 0.02, d / 2 - back_t, -SINK], [x + 0.02, d / 2, back_top], spacing, skip=("-z",))
    parts += box([-w / 2 + 0.045, d / 2 - back_t, seat_h + 0.12], [w / 2 - 0.045, d / 2, back_top], spacing, skip=())
    seat_depth = d - back_t
    center = _place([(np.array([[0.0, -d / 2 + seat_depth / 2, 0.0]]), None)], yaw, xy)[0][0][0, :2]
    seat = Seat(center=center, height=seat_h, yaw=yaw, width=w, depth=seat_depth, back=seat_depth / 2)
    return Furniture("chair", _place(parts, yaw, xy), _footprint(w, d, yaw, xy), back_top, seat=seat)


def table(xy, yaw: float, rng: np.random.Generator, spacing: float, kind: str = "table") -> Furniture:
    """Table (top + 4 legs) or desk (top + two side panels + a drawer block).  Height 0.72-0.76 m."""
    w = rng.uniform(1.1, 1.5)
    d = rng.uniform(0.7, 0.85)
    h = rng.uniform(0.72, 0.76)
    t = 0.04
    parts = box([-w / 2, -d / 2, h - t], [w / 2, d / 2, h], spacing, skip=())  # top, underside scanned
    if kind == "table":
        parts += _legs(w, d, h - t, 0.05, 0.04, spacing)
    else:  # desk: side panels at both ends and a drawer block under the left end
        for sx in (-1, 1):
            x0, x1 = sorted((sx * (w / 2 - 0.02), sx * (w / 2 - 0.05)))
            parts += box([x0, -d / 2 + 0.05, -SINK], [x1, d / 2 - 0.03, h - t], spacing, skip=("-z", "+z"))
        parts += box([-w / 2 + 0.05, -d / 2 + 0.08, -SINK], [-w / 2 + 0.45, d / 2 - 0.03, h - t - 0.12], spacing, skip=("-z",))
    top = Top(center=np.asarray(xy, float), height=h, yaw=yaw, width=w, depth=d)
    return Furniture(kind, _place(parts, yaw, xy), _footprint(w, d, yaw, xy), h, top=top)


def bed(xy, yaw: float, rng: np.random.Generator, spacing: float, length: float | None = None) -> Furniture:
    """Bed: frame, mattress, pillow and headboard.  The head end is local +y; mattress top 0.5-0.6 m.
    ``length`` (m, frame without headboard) defaults to a draw in [2.0, 2.15]."""
    w = rng.uniform(1.4, 1.7)
    L = rng.uniform(2.0, 2.15) if length is None else length
    frame_h = rng.uniform(0.28, 0.32)
    top_h = frame_h + rng.uniform(0.22, 0.26)
    parts = box([-w / 2, -L / 2, -SINK], [w / 2, L / 2, frame_h], spacing)  # frame
    parts += box([-w / 2 + 0.03, -L / 2 + 0.03, frame_h], [w / 2 - 0.03, L / 2 - 0.03, top_h], spacing, skip=())
    parts += box([-w / 2 + 0.15, L / 2 - 0.45, top_h - 0.01], [w / 2 - 0.15, L / 2 - 0.08, top_h + 0.10], spacing, skip=())
    parts += box([-w / 2, L / 2, -SINK], [w / 2, L / 2 + 0.06, top_h + 0.45], spacing)  # headboard
    top = Top(center=np.asarray(xy, float), height=top_h, yaw=yaw, width=w - 0.06, depth=L - 0.06)
    return Furniture("bed", _place(parts, yaw, xy), _footprint(w, L + 0.12, yaw, xy), top_h + 0.45, top=top,
                     extra={"pillow_start": L / 2 - 0.45})  # local y where the pillow begins


BUILDERS = {"sofa": sofa, "chair": chair, "table": table, "bed": bed}
