"""Exact signed distance to an open triangle mesh with the paper's sign rule (PROX Eq. 6).

``d(p) = sign((p - p_s) . n_s) * |p - p_s|`` where ``p_s`` is the closest surface point and
``n_s`` the angle-weighted pseudo-normal there (Baerentzen & Aanaes 2005): the face normal in
a face's interior, the mean of the incident face normals on an edge, the angle-weighted
vertex normal at a vertex.  This makes the sign stable next to creases and corners; for
watertight meshes it equals inside/outside, for open scans it is "which side of the nearest
surface", exactly what the paper asks for.

Nearest points come from libigl's AABB tree (C++, both cores), built once per mesh; the
pseudo-normal choice is vectorised numpy here.  All coordinates are world frame W, metres.
"""

from __future__ import annotations

import numpy as np
import trimesh

try:  # libigl is a pinned dependency; keep the import error readable if it is missing.
    import igl
except ImportError as exc:  # pragma: no cover
    raise ImportError("prox_drake.scene needs libigl (pip install libigl==2.6.3)") from exc


def weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices and drop zero-area faces (for pseudo-normals only).

    Scans and triangle soups repeat vertices along seams; without welding, edge and vertex
    pseudo-normals would degenerate to single face normals and the sign could flip at creases.
    Returns float64 vertices (V', 3) and int64 faces (F', 3).  Geometry is unchanged.
    """
    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    area = mesh.area_faces
    scale = max(float(np.ptp(mesh.vertices, axis=0).max()), 1e-12)
    keep = area > (1e-14 * scale * scale)
    F = np.asarray(mesh.faces[keep], dtype=np.int64)
    used = np.unique(F)
    remap = np.full(len(mesh.vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return np.ascontiguousarray(mesh.vertices[used], dtype=np.float64), np.ascontiguousarray(remap[F])


class PseudoNormalSDF:
    """Exact signed distance of points to a (possibly open, non-manifold) triangle mesh.

    Args:
        vertices: (V, 3) world coordinates (m).
        faces: (F, 3) vertex indices.  Coincident vertices are welded internally.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        V, F = weld(vertices, faces)
        self.V, self.F = V, F
        self.tree = igl.AABB()
        self.tree.init(V, F)
        e0 = V[F[:, 1]] - V[F[:, 0]]
        e1 = V[F[:, 2]] - V[F[:, 0]]
        fn = np.cross(e0, e1)
        fn /= np.linalg.norm(fn, axis=1, keepdims=True)
        self.face_normals = fn
        # Angle-weighted vertex normals.
        angles = trimesh.triangles.angles(V[F])  # (F, 3), angle at each corner
        vn = np.zeros_like(V)
        for c in range(3):
            np.add.at(vn, F[:, c], fn * angles[:, c : c + 1])
        self.vertex_normals = _normalize(vn)
        # Edge normals: sum of incident face normals over unique edges.  Edge c of a face is
        # opposite corner c: (F[c+1], F[c+2]).
        edges = np.stack([F[:, [1, 2]], F[:, [2, 0]], F[:, [0, 1]]], axis=1).reshape(-1, 2)
        edges.sort(axis=1)
        uniq, emap = np.unique(edges[:, 0] * len(V) + edges[:, 1], return_inverse=True)  # 1-D key: fast
        en = np.zeros((len(uniq), 3))
        np.add.at(en, emap.ravel(), np.repeat(fn, 3, axis=0))
        self.edge_normals = _normalize(en)
        self.emap = emap.reshape(-1, 3)

    def closest(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unsigned distance (N,), closest point (N, 3) and closest face index (N,) for points P (N, 3)."""
        P = np.ascontiguousarray(P, dtype=np.float64).reshape(-1, 3)
        sqd, I, C = self.tree.squared_distance(self.V, self.F, P)
        return np.sqrt(np.maximum(sqd, 0.0)), C, I

    def pseudo_normals(self, C: np.ndarray, I: np.ndarray) -> np.ndarray:
        """Pseudo-normal (N, 3) at closest points C (N, 3) lying on faces I (N,)."""
        F = self.F[I]
        A, B, Cc = self.V[F[:, 0]], self.V[F[:, 1]], self.V[F[:, 2]]
        bary = _barycentric(C, A, B, Cc)
        tol = 1e-7
        zero = bary <= tol  # corner c has ~zero weight -> point lies on the edge opposite c
        nz = zero.sum(axis=1)
        N = self.face_normals[I].copy()
        on_edge = nz == 1
        if on_edge.any():
            c = np.argmax(zero[on_edge], axis=1)
            N[on_edge] = self.edge_normals[self.emap[I[on_edge], c]]
        at_vertex = nz >= 2
        if at_vertex.any():
            c = np.argmax(bary[at_vertex], axis=1)  # the corner carrying (almost) all weight
            N[at_vertex] = self.vertex_normals[F[at_vertex, c]]
        return N

    def signed(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance (N,) (positive on the normal side), closest points (N, 3), pseudo-normals (N, 3)."""
        P = np.ascontiguousarray(P, dtype=np.float64).reshape(-1, 3)
        d, C, I = self.closest(P)
        N = self.pseudo_normals(C, I)
        s = np.where(np.einsum("ij,ij->i", P - C, N) < 0.0, -1.0, 1.0)
        return s * d, C, N


    def query(self, p_W: np.ndarray, with_gradient: bool = False):
        """Exact signed distance at points p_W (N, 3) (W, metres), in :meth:`SDFGrid.query`'s form.

        The value is :meth:`signed`'s (PROX Eq. 6 pseudo-normal sign), so a term written for
        the grid (``terms.Penetration``) runs on the scan itself.  The gradient is the exact
        gradient of the signed distance wherever it is differentiable: ``s (p - p_s) / |p - p_s|``
        (unit, pointing to the free side of the nearest surface); on the surface (distance
        below 1e-9 m), where that direction is undefined, the pseudo-normal.

        Returns:
            d (N,) float64 in metres, or (d, grad) with grad (N, 3) in metres/metre.
        """
        P = np.ascontiguousarray(p_W, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(P).all():
            from ..errors import InputError

            raise InputError(None, "exact distance query points contain NaN or infinite coordinates")
        d, C, N = self.signed(P)
        if not with_gradient:
            return d
        r = np.abs(d)
        far = r > 1e-9
        grad = N.copy()
        grad[far] = np.sign(d[far])[:, None] * (P[far] - C[far]) / r[far, None]
        return d, grad


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _barycentric(P, A, B, C) -> np.ndarray:
    """Barycentric coordinates (N, 3) of points P in triangles (A, B, C), each (N, 3)."""
    v0, v1, v2 = B - A, C - A, P - A
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(den == 0, 1e-300, den)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - v - w, v, w], axis=1)
