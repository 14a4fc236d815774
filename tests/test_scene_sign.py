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
    # Distances always agree; signs wherever the pseudo-normal sign is kept (not ambiguous).
    assert np.allclose(np.abs(d), np.abs(s))
    _, amb = sdf.pseudo_normals(C, sdf.closest(P)[2], P)
    assert amb.mean() < 0.5
    assert np.allclose(d[~amb], s[~amb])
    # The returned normal is consistent with the sign everywhere.
    side = np.einsum("ij,ij->i", P - C, N)
    far = np.abs(d) > 1e-6
    assert np.all(np.sign(side[far]) == np.sign(d[far]))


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


def _extrude(yz: np.ndarray, x0: float, x1: float) -> tuple[np.ndarray, np.ndarray]:
    """Quads (2 triangles each) between consecutive (y, z) profile points, extruded along x."""
    n = len(yz)
    V = np.concatenate([np.c_[np.full(n, x0), yz], np.c_[np.full(n, x1), yz]])
    F = []
    for i in range(n - 1):
        a, b, c, d = i, i + 1, n + i + 1, n + i
        F += [[a, b, c], [a, c, d]]
    return V, np.asarray(F)


def folded_desk() -> trimesh.Trimesh:
    """Known-answer scan of issue #18's desk edge: a floor and an open desk slab whose front
    edge carries a noise flap folded back *over* the top.

    Cross-section (y, z), extruded over x in [-0.6, 0.6]: top sheet z = 0.74 for y in
    [-1, -0.43] (normal +z); at the front edge E = (-0.43, 0.74) the surface folds back into a
    2 cm flap rising to (-0.45, 0.745) (normal ~(0, -0.24, -0.97), as on the chair scan), then
    drops through the top to the underside z = 0.70 and runs back to y = -1 and up the back.
    No end caps, no legs: open like a scan.  The edge pseudo-normal, (+z + flap normal)
    normalised = (0, -0.99, 0.13), points *into* the desk, so Eq. 6 calls the free space above
    and in front of the edge (nearest feature: edge E) "inside".
    """
    profile = np.array([[-1.0, 0.70], [-1.0, 0.74], [-0.43, 0.74], [-0.45, 0.745], [-0.45, 0.70], [-1.0, 0.70]])
    Vd, Fd = _extrude(profile, -0.6, 0.6)
    Fd = Fd[:, ::-1]  # outward = +z on the top sheet
    Vf = np.array([[-2.0, -2.0, 0.0], [2.0, -2.0, 0.0], [2.0, 2.0, 0.0], [-2.0, 2.0, 0.0]])
    Ff = np.array([[0, 1, 2], [0, 2, 3]]) + len(Vd)
    mesh = trimesh.Trimesh(np.concatenate([Vd, Vf]), np.concatenate([Fd, Ff]), process=False)
    # Orient as a scan: the top sheet and the floor face up.
    fn = mesh.face_normals
    assert fn[2][2] > 0.99 and fn[-1][2] > 0.99, "profile orientation"
    return mesh


# Points in free space whose nearest feature is the folded edge E, and control points.
DESK_FREE = np.array([[0.0, 0.05, 1.08], [0.2, 0.05, 1.01], [-0.1, -0.1, 1.0], [0.0, 0.0, 0.9]])
DESK_CONTROL_FREE = np.array([[0.0, -0.7, 0.3], [0.0, -0.7, 1.0], [0.0, -1.3, 1.0], [0.0, 0.5, 0.2]])
DESK_CONTROL_INSIDE = np.array([[0.0, -0.7, 0.72], [0.3, -0.9, 0.715]])


def test_folded_desk_edge_sign_issue18():
    """Issue #18: the pseudo-normal of a folded (inverted) scan edge must not decide the sign of
    free space half a metre away.  Old code: DESK_FREE all negative; now all positive."""
    mesh = folded_desk()
    sdf = PseudoNormalSDF(mesh.vertices, mesh.faces)
    d, C, N = sdf.signed(DESK_FREE)
    assert np.allclose(C[:, 1:], [-0.43, 0.74], atol=1e-9), "nearest feature must be the folded edge"
    assert np.all(d > 0), f"free space above the desk edge reads {d}"
    assert np.allclose(np.abs(d), np.linalg.norm(DESK_FREE - C, axis=1))
    assert np.all(sdf.signed(DESK_CONTROL_FREE)[0] > 0)
    assert np.all(sdf.signed(DESK_CONTROL_INSIDE)[0] < 0)
    # The exact query (Scene.exact) and its gradient agree with the sign.
    q, g = sdf.query(DESK_FREE, with_gradient=True)
    assert np.all(q > 0)
    assert np.allclose(g, (DESK_FREE - C) / np.abs(d)[:, None])
    # And the grid built from it (adaptive builder, exact near the surface, bounds farther out).
    grid = SDFGrid.from_mesh(mesh, dim=49, padding=0.3, progress=False, cache=False)
    assert np.all(grid.query(DESK_FREE) > 0.2)
    assert np.all(grid.query(DESK_CONTROL_FREE) > 0)


def test_ray_sign_closed_box(rng):
    """The visibility vote on a closed box: -1 inside, +1 outside (0, undecided, where all 40 rays
    miss the small box from far away: then :meth:`PseudoNormalSDF.signed` keeps Eq. 6's sign)."""
    box = trimesh.creation.box(extents=[1.0, 2.0, 0.5])
    sdf = PseudoNormalSDF(box.vertices, box.faces)
    inside = rng.uniform([-0.45, -0.95, -0.2], [0.45, 0.95, 0.2], (200, 3))
    outside = rng.uniform(-3, 3, (2000, 3))
    outside = outside[np.any(np.abs(outside) > [0.55, 1.05, 0.3], axis=1)]
    assert np.all(sdf.ray_sign(inside) == -1)
    v = sdf.ray_sign(outside)
    assert np.all(v >= 0) and np.mean(v == 1) > 0.5
    near = outside[np.all(np.abs(outside) < [1.0, 1.5, 0.75], axis=1)]
    assert len(near) > 20 and np.all(sdf.ray_sign(near) == 1)
