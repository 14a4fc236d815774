"""SDF grid values against closed-form signed distances; query gradient; outside-the-grid behaviour."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from prox_drake.scene import SDFGrid
from prox_drake.scene.build import build_sdf_grid
from prox_drake.scene.synthetic import box_parts, grid_quad, soup

ROOM = (np.array([0.0, 0.0, 0.0]), np.array([3.0, 2.5, 2.0]))


def rect_sdf(P, rects):
    """Closed-form distance to a union of rectangles (origin, u, v, normal) and a mask of nodes
    whose paper-rule sign is unambiguous (all rectangles within 1e-9 of the minimum agree)."""
    dists, signs = [], []
    for o, u, v, n in rects:
        rp = P - o
        s = np.clip(rp @ u / (u @ u), 0, 1)
        t = np.clip(rp @ v / (v @ v), 0, 1)
        foot = o + s[:, None] * u + t[:, None] * v
        diff = P - foot
        dists.append(np.linalg.norm(diff, axis=1))
        signs.append(np.where(diff @ n >= 0, 1.0, -1.0))
    D, S = np.array(dists), np.array(signs)
    dmin = D.min(axis=0)
    near = D <= dmin + 1e-9
    s_hi = np.where(near, S, -np.inf).max(axis=0)
    s_lo = np.where(near, S, np.inf).min(axis=0)
    return s_hi * dmin, s_hi == s_lo


def room_rects():
    (x0, y0, z0), (x1, y1, z1) = ROOM
    X, Y, Z = np.eye(3)
    L = np.array
    return [
        (L([x0, y0, z0]), (x1 - x0) * X, (y1 - y0) * Y, Z),  # floor, normal up
        (L([x0, y0, z0]), (y1 - y0) * Y, (z1 - z0) * Z, X),  # wall x = x0, normal +x
        (L([x1, y0, z0]), (y1 - y0) * Y, (z1 - z0) * Z, -X),
        (L([x0, y0, z0]), (x1 - x0) * X, (z1 - z0) * Z, Y),
        (L([x0, y1, z0]), (x1 - x0) * X, (z1 - z0) * Z, -Y),
    ]


def open_room_mesh():
    return soup(box_parts(*ROOM, spacing=0.25, inward=True, skip=("+z",)))


def half_diag(grid):
    return 0.5 * float(np.linalg.norm(grid.voxel_size))


def node_points(grid):
    x, y, z = grid.sample_coords()
    return np.stack(np.meshgrid(x, y, z, indexing="ij"), -1).reshape(-1, 3)


@pytest.fixture(scope="module")
def room_grid():
    return SDFGrid.from_mesh(open_room_mesh(), dim=64, padding=0.4, progress=False, cache=False)


def test_open_room_matches_closed_form(room_grid):
    P = node_points(room_grid)
    exact, unambiguous = rect_sdf(P, room_rects())
    got = room_grid.values.reshape(-1)
    err = np.abs(got - exact)[unambiguous]
    assert unambiguous.mean() > 0.95
    assert err.max() <= half_diag(room_grid)
    # Both signs are exercised: inside the room (free space) and behind walls / below the floor.
    assert (exact[unambiguous] > 0.2).sum() > 1000 and (exact[unambiguous] < -0.2).sum() > 1000


def test_sphere_matches_closed_form():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    grid = SDFGrid.from_mesh(mesh, dim=56, padding=0.6, progress=False, cache=False)
    P = node_points(grid)
    exact = np.linalg.norm(P, axis=1) - 1.0
    err = np.abs(grid.values.reshape(-1) - exact)
    assert err.max() <= half_diag(grid) + 2e-3  # + the icosphere's chord error
    assert np.all(np.sign(grid.values.reshape(-1)[np.abs(exact) > 0.05]) == np.sign(exact[np.abs(exact) > 0.05]))


def test_plane_matches_closed_form():
    V, F = grid_quad([-1, -1, 0], [2, 0, 0], [0, 2, 0], 8, 8)  # normal +z
    mesh = trimesh.Trimesh(V, F, process=False)
    grid = SDFGrid.from_mesh(mesh, dim=48, padding=0.7, progress=False, cache=False)
    P = node_points(grid)
    X, Y, Z = np.eye(3)
    exact, _ = rect_sdf(P, [(np.array([-1.0, -1, 0]), 2 * X, 2 * Y, Z)])
    err = np.abs(grid.values.reshape(-1) - exact)
    assert err.max() <= half_diag(grid)


def test_adaptive_builder_matches_exact_queries():
    mesh = open_room_mesh()
    lo, hi = mesh.bounds[0] - 0.5, mesh.bounds[1] + 0.5
    fast, stats = build_sdf_grid(mesh.vertices, mesh.faces, lo, hi, 80)
    slow, _ = build_sdf_grid(mesh.vertices, mesh.faces, lo, hi, 80, exact=True)
    assert stats["exact_queries"] < 0.8 * 80**3
    assert np.abs(fast - slow).max() <= stats["tol"]
    assert np.array_equal(np.sign(fast), np.sign(slow))


def test_gradient_matches_finite_differences(room_grid, rng):
    lo, hi = room_grid.bbox_min, room_grid.bbox_max
    P = rng.uniform(lo + 1e-3, hi - 1e-3, (2000, 3))
    d, g = room_grid.query(P, with_gradient=True)
    h = 1e-6
    fd = np.stack(
        [(room_grid.query(P + h * e) - room_grid.query(P - h * e)) / (2 * h) for e in np.eye(3)], axis=1
    )
    ok = np.abs(fd - g).max(axis=1) < 1e-4
    assert ok.mean() > 0.995  # the rest straddle a cell face, where the interpolant has a kink
    assert np.allclose(d, room_grid.query(P))


def test_query_reproduces_node_values(room_grid, rng):
    ijk = rng.integers(0, room_grid.dim, (500, 3))
    P = room_grid.sample_points(ijk)
    assert np.allclose(room_grid.query(P), room_grid.values[ijk[:, 0], ijk[:, 1], ijk[:, 2]], atol=1e-6)


def test_query_speed(room_grid, rng):
    import time

    P = rng.uniform(room_grid.bbox_min, room_grid.bbox_max, (10000, 3))
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        room_grid.query(P, with_gradient=True)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 0.02  # target 5 ms; loose bound for loaded CI machines


@pytest.mark.parametrize("mode", ["continue", "add"])
def test_outside_points_push_back(room_grid, rng, mode):
    lo, hi = room_grid.bbox_min, room_grid.bbox_max
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    dirs = rng.normal(size=(3000, 3))
    P = centre + dirs / np.abs(dirs / half).max(axis=1, keepdims=True) * rng.uniform(1.05, 1.6, (3000, 1))
    q = np.clip(P, lo, hi)
    r = np.linalg.norm(P - q, axis=1)
    assert (r > 0).all()
    border = room_grid.query(q)
    d, g = room_grid.query(P, with_gradient=True, outside=mode)
    outward = np.einsum("ij,ij->i", g, P - q) / r
    if mode == "add":
        assert np.all(d > border)
        assert np.allclose(d, border + r)
        assert np.all(outward > 0.99)  # gradient points away from the box
    else:
        s = np.where(border >= 0, 1.0, -1.0)
        assert np.all(np.abs(d) > np.abs(border))
        assert np.allclose(d, border + s * r)
        # |d| grows away from the box: descending |d| (contact) or -d for d < 0 (penetration)
        # moves the point back towards the grid.
        assert np.all(s * outward > 0.99)
        assert (border < 0).any() and (border > 0).any()
    # Gradient of the extension is exact too (finite differences; points are well outside).
    h = 1e-6
    fd = np.stack([(room_grid.query(P + h * e, outside=mode) - room_grid.query(P - h * e, outside=mode)) / (2 * h)
                   for e in np.eye(3)], axis=1)
    assert np.mean(np.abs(fd - g).max(axis=1) < 1e-4) > 0.99


def test_query_rejects_nan(room_grid):
    from prox_drake.errors import InputError

    with pytest.raises(InputError):
        room_grid.query(np.array([[np.nan, 0.0, 0.0]]))
