"""Procedural scan-like scenes with known geometry, for tests and benchmarks.

All meshes are in the world frame W (metres, z-up).  Nothing here is downloaded.
Normals follow PROX scans: they point from the surface into free space, so the
signed distance is positive in free space and negative behind walls and inside objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh


def grid_quad(origin, u, v, nu: int, nv: int, keep=None) -> tuple[np.ndarray, np.ndarray]:
    """A planar rectangle ``origin + s*u + t*v`` (s, t in [0, 1]) split into nu x nv cells, 2 triangles each.

    The face normal is ``u x v`` (right-hand rule).  ``keep(s, t) -> bool mask`` may drop
    cells (by their centre) to cut holes.  Returns (vertices (V,3), faces (F,3)).
    """
    origin, u, v = (np.asarray(a, dtype=float) for a in (origin, u, v))
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    S, T = np.meshgrid(s, t, indexing="ij")
    verts = origin + S.reshape(-1, 1) * u + T.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    i, j = i.ravel(), j.ravel()
    if keep is not None:
        m = np.asarray(keep((i + 0.5) / nu, (j + 0.5) / nv), dtype=bool)
        i, j = i[m], j[m]
    a = i * (nv + 1) + j
    b = (i + 1) * (nv + 1) + j
    c = (i + 1) * (nv + 1) + j + 1
    d = i * (nv + 1) + j + 1
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def _cells(length: float, spacing: float) -> int:
    return max(1, int(np.ceil(length / spacing)))


def box_parts(lo, hi, spacing: float, inward: bool = False, skip=(), keep=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The six sides of an axis-aligned box as separate (unwelded) grids.

    Normals point outward (``inward=False``: a solid object) or into the box (a room).
    ``skip`` lists sides to leave out, named "-x", "+x", "-y", "+y", "-z", "+z".
    ``keep`` maps a side name to a cell filter ``keep(s, t) -> mask`` (holes), where s and t in
    [0, 1] run along the side's two in-plane axes in cyclic order after the normal axis
    (x side: y, z; y side: z, x; z side: x, y), whatever the orientation.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    parts = []
    for axis in range(3):
        a1, a2 = (axis + 1) % 3, (axis + 2) % 3
        for side, name in ((0, f"-{'xyz'[axis]}"), (1, f"+{'xyz'[axis]}")):
            if name in skip:
                continue
            origin = lo.copy()
            origin[axis] = lo[axis] if side == 0 else hi[axis]
            u = np.zeros(3)
            v = np.zeros(3)
            u[a1] = ext[a1]
            v[a2] = ext[a2]
            outward_positive = side == 1  # u x v points along +axis
            if outward_positive == inward:
                u, v = v, u  # flip orientation
                flt = None if keep is None or name not in keep else (lambda s, t, f=keep[name]: f(t, s))
            else:
                flt = None if keep is None or name not in keep else keep[name]
            nu = _cells(np.linalg.norm(u), spacing)
            nv = _cells(np.linalg.norm(v), spacing)
            parts.append(grid_quad(origin, u, v, nu, nv, flt))
    return parts


def soup(parts) -> trimesh.Trimesh:
    """Concatenate (V, F) parts into one mesh without welding vertices (a triangle soup of pieces)."""
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)


@dataclass
class SyntheticRoom:
    """A scan-like room and the solids placed in it (for ground-truth signs).

    Attributes:
        mesh: open triangle soup (W frame, metres).
        room_lo, room_hi: the room's inner box (floor at z = room_lo[2], no ceiling).
        solids: list of (lo, hi) axis-aligned boxes that are furniture (inside = negative).
        window: (lo, hi) box of the hole cut through the +x wall.
    """

    mesh: trimesh.Trimesh
    room_lo: np.ndarray
    room_hi: np.ndarray
    solids: list = field(default_factory=list)
    window: tuple | None = None


def scan_like_room(
    spacing: float = 0.1, noise: float = 0.0, seed: int = 0, floor_under_furniture: bool = False
) -> SyntheticRoom:
    """A room without ceiling, with a window hole in the +x wall and furniture standing in the floor.

    Room interior: [0, 5] x [0, 4] x [0, 2.6].  Furniture (disjoint solids): a cabinet, a sofa
    block, a side block and a table made of 5 boxes (top + 4 legs; the legs pierce the top).
    All furniture sinks 5 cm below the floor plane, intersecting it; as in a real scan the floor
    is not captured under the furniture (floor cells whose centre lies in a footprint are
    missing) unless ``floor_under_furniture``, which keeps the floor as a face hidden inside the
    furniture (points in furniture nearer to it than to the furniture's own sides then get the
    free-space sign by the Eq. 6 rule).  Every box side, wall and the floor is a separate grid (a triangle soup of
    pieces whose seam vertices coincide but are not shared).  ``spacing`` (m) sets the triangle
    size, so the face count grows like 1/spacing^2 (0.028 gives ~ 220k faces).  ``noise`` (m)
    moves every distinct vertex *position* by a uniform random offset (scanner noise; coincident
    seam vertices move together, so seams stay closed as in a connected scan).
    """
    room_lo, room_hi = np.array([0.0, 0.0, 0.0]), np.array([5.0, 4.0, 2.6])
    win_lo, win_hi = np.array([5.0, 1.2, 0.9]), np.array([5.0, 2.6, 1.9])

    def window(s, t):  # +x wall: s runs along y, t along z
        y = room_lo[1] + s * (room_hi[1] - room_lo[1])
        z = room_lo[2] + t * (room_hi[2] - room_lo[2])
        return ~((y > win_lo[1]) & (y < win_hi[1]) & (z > win_lo[2]) & (z < win_hi[2]))

    solids = [
        (np.array([0.3, 3.2, -0.05]), np.array([1.5, 3.8, 1.9])),  # cabinet
        (np.array([2.0, 0.3, -0.05]), np.array([4.0, 1.2, 0.45])),  # sofa block
        (np.array([0.8, 0.4, -0.05]), np.array([1.5, 1.1, 0.9])),  # side block
    ]
    table_lo, table_hi = np.array([2.4, 2.0, 0.7]), np.array([3.8, 3.0, 0.76])
    table = [(table_lo, table_hi)]
    for cx, cy in ((2.5, 2.1), (3.7, 2.1), (2.5, 2.9), (3.7, 2.9)):
        table.append((np.array([cx - 0.04, cy - 0.04, -0.05]), np.array([cx + 0.04, cy + 0.04, 0.74])))
    solids += table

    def floor(s, t):  # -z side: s runs along x, t along y
        x = room_lo[0] + s * (room_hi[0] - room_lo[0])
        y = room_lo[1] + t * (room_hi[1] - room_lo[1])
        hole = np.zeros(np.shape(x), dtype=bool)
        for lo, hi in [] if floor_under_furniture else solids:
            if lo[2] < room_lo[2]:
                hole |= (x > lo[0]) & (x < hi[0]) & (y > lo[1]) & (y < hi[1])
        return ~hole

    parts = box_parts(room_lo, room_hi, spacing, inward=True, skip=("+z",), keep={"+x": window, "-z": floor})
    for lo, hi in solids:
        parts += box_parts(lo, hi, spacing)
    mesh = soup(parts)
    if noise > 0:
        rng = np.random.default_rng(seed)
        _, inv = np.unique(np.round(mesh.vertices, 9), axis=0, return_inverse=True)
        offsets = rng.uniform(-noise, noise, (inv.max() + 1, 3))
        mesh.vertices = mesh.vertices + offsets[inv.ravel()]
    return SyntheticRoom(mesh, room_lo, room_hi, solids, (win_lo, win_hi))
