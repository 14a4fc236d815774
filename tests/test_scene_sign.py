"""Sign of the SDF for an open, non-watertight, scan-like triangle soup (PROX Eq. 6 rule)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from prox_drake.scene import SceneSurface, SDFGrid
from prox_drake.scene.sign import PseudoNormalSDF
from prox_drake.scene.synthetic import scan_like_room


def _inside_any(P, boxes, grow):
    m = np.zeros(len(P), dtype=bool)
    for lo, hi in boxes:
        m |= np.all((P > lo - grow) & (P < hi + grow), axis=1)
    return m


def _samples(room, margin, rng, n_each=6000, hidden_floor=False):
    """Points inside furniture (sign -) and in free space (sign +), >= margin from any surface.

    With ``hidden_floor`` (the floor continues inside the furniture) inside points must be
    nearer (by the margin) to the furniture's own sides than to the hidden floor."""
    solids = room.solids
    inside = []
    while sum(len(a) for a in inside) < n_each:
        lo, hi = solids[rng.integers(len(solids))]
        lo_s, hi_s = lo + margin, hi - margin
        lo_s[2] = max(lo_s[2], room.room_lo[2] + margin)  # above the floor the furniture sinks into
        if np.any(hi_s <= lo_s):
            continue
        P = rng.uniform(lo_s, hi_s, (500, 3))
        if hidden_floor:
            own = np.minimum(P - lo, hi - P)
            own[:, 2] = hi[2] - P[:, 2]  # the bottom face is below the floor
            P = P[P[:, 2] - room.room_lo[2] > own.min(axis=1) + margin]
        inside.append(P)
    inside = np.concatenate(inside)[:n_each]
    # Free space: inside the room and above it (no ceiling), away from walls, floor, furniture.
    lo, hi = room.room_lo + margin, room.room_hi - margin
    hi = hi.copy()
    hi[2] = room.room_hi[2] + 0.4
    P = rng.uniform(lo, hi, (4 * n_each, 3))
    P = P[~_inside_any(P, solids, margin)]
    top = np.abs(P[:, 2] - room.room_hi[2]) < margin  # stay clear of the wall tops' level too
    free = P[~top][:n_each]
    assert len(free) == n_each
    return inside, free


@pytest.mark.parametrize(
    "explode, hidden_floor", [(False, False), (True, False), (False, True)],
    ids=["piecewise-soup", "full-soup", "floor-inside-furniture"],
)
def test_sign_on_scan_like_room(rng, explode, hidden_floor):
    room = scan_like_room(spacing=0.1, noise=0.004, seed=3, floor_under_furniture=hidden_floor)
    mesh = room.mesh
    if explode:  # every triangle with its own three vertices
        mesh = trimesh.Trimesh(mesh.vertices[mesh.faces].reshape(-1, 3), np.arange(3 * len(mesh.faces)).reshape(-1, 3),
                               process=False)
    grid = SDFGrid.from_mesh(mesh, dim=96, padding=0.5, progress=False, cache=False)
    margin = float(np.linalg.norm(grid.voxel_size))  # one voxel diagonal
    inside, free = _samples(room, margin, rng, hidden_floor=hidden_floor)
    d_in = grid.query(inside)
    d_free = grid.query(free)
    n = len(inside) + len(free)
    correct = (d_in < 0).sum() + (d_free > 0).sum()
    assert n >= 10000
    assert correct / n >= 0.999, f"{n - correct} of {n} signs wrong"


def test_exact_sign_matches_libigl(rng):
    import igl

    room = scan_like_room(spacing=0.2, noise=0.003)
    sdf = PseudoNormalSDF(room.mesh.vertices, room.mesh.faces)
    P = rng.uniform(room.mesh.bounds[0] - 0.5, room.mesh.bounds[1] + 0.5, (20000, 3))
    d, C, N = sdf.signed(P)
    s, _, _, _ = igl.signed_distance(P, sdf.V, sdf.F, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
    assert np.allclose(d, s)


def test_surface_closest_point(rng):
    room = scan_like_room(spacing=0.2)
    surf = SceneSurface(room.mesh)
    P = rng.uniform([0.4, 0.4, 0.05], [4.6, 3.6, 0.3], (400, 3))
    P = P[~_inside_any(P, room.solids, 0.4)]
    assert len(P) > 50
    dist, C, N = surf.closest(P)
    # Near the floor (and far from furniture/walls) the closest point is straight below.
    assert np.allclose(dist, P[:, 2], atol=1e-9)
    assert np.allclose(C, np.c_[P[:, :2], np.zeros(len(P))], atol=1e-9)
    assert np.allclose(N, [0, 0, 1])
    assert surf.vertex_normals.shape == room.mesh.vertices.shape
    dv, iv = surf.nearest_vertex(P)
    assert np.allclose(np.linalg.norm(room.mesh.vertices[iv] - P, axis=1), dv)
    d2, _, _, faces = surf.closest(P, return_faces=True)
    assert faces.shape == (len(P),)
