"""Exact point-to-surface queries on the scene mesh, for the contact term (W frame, metres)."""

from __future__ import annotations

import numpy as np
import trimesh

from .mesh import validate_mesh

import igl  # noqa: E402  (pinned dependency; see sign.py)


class SceneSurface:
    """Nearest points on the scene's triangles (libigl AABB tree, built once).

    Args:
        mesh: the scene mesh (W, metres).  Face and vertex indices refer to this mesh as given.
    """

    def __init__(self, mesh: trimesh.Trimesh):
        validate_mesh(mesh)
        self.mesh = mesh
        self._V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        self._F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self._V, self._F)
        self._face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self._kd = None

    def closest(self, p_W: np.ndarray, return_faces: bool = False):
        """Exact closest points on the surface (point-to-triangle).

        Args:
            p_W: (N, 3) query points.
            return_faces: also return the closest face index (N,).

        Returns:
            dist (N,) unsigned distance (m), p_closest (N, 3), normal (N, 3) unit face normal of
            the closest triangle (orientation as in the file: scans point into free space);
            plus face (N,) int64 if ``return_faces``.
        """
        P = np.ascontiguousarray(np.asarray(p_W, dtype=np.float64).reshape(-1, 3))
        sqd, I, C = self._tree.squared_distance(self._V, self._F, P)
        out = (np.sqrt(np.maximum(sqd, 0.0)), C, self._face_normals[I])
        return out + (I,) if return_faces else out

    @property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) unit vertex normals of the mesh (from the file if it has them, else trimesh's
        angle-weighted mean of incident face normals)."""
        return np.asarray(self.mesh.vertex_normals, dtype=np.float64)

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) mesh vertices (W, metres)."""
        return self._V

    def nearest_vertex(self, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest mesh *vertex* (PROX's contact uses vertex-to-vertex matching).

        Returns dist (N,) in metres and vertex index (N,) int64.
        """
        if self._kd is None:
            from scipy.spatial import cKDTree

            self._kd = cKDTree(self._V)
        d, i = self._kd.query(np.asarray(p_W, dtype=np.float64).reshape(-1, 3), workers=-1)
        return d, np.asarray(i, dtype=np.int64)
