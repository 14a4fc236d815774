"""Fixed mesh decimation by vertex clustering, computed once and reused for every frame.

A deforming body keeps its topology, so one clustering of the rest mesh serves a whole
sequence: each frame's decimated vertices are the means of the cluster members' posed
positions (a sparse (C, V) averaging matrix), and the decimated faces never change.  That
is what lets the review write 300 frames cheaply, and keeps frames comparable.

Clusters are grid cells (edge ``h``, metres) split into connected pieces of the mesh, so
two surfaces that only happen to share a cell in the rest pose (fingers, the inner thighs)
do not get welded together and stretched when posed.  ``h`` is chosen by bisection to land
near a target face count.  Plain numpy/scipy (no quadric simplifier is installed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


@dataclass
class ClusterDecimation:
    """A vertex-clustering decimation of one mesh topology.

    Attributes:
        labels: (V,) cluster index of every original vertex (``-1``: its cluster kept no face).
        faces: (M, 3) int32 faces over clusters (orientation of the first original face kept).
        n_clusters: C, the decimated vertex count.
        average: (C, V) sparse row-normalised averaging matrix.
    """

    labels: np.ndarray
    faces: np.ndarray
    n_clusters: int
    average: sp.csr_matrix

    @classmethod
    def from_mesh(cls, vertices: np.ndarray, faces: np.ndarray, target_faces: int = 2500,
                  max_iter: int = 18) -> "ClusterDecimation":
        """Cluster ``vertices`` (V, 3, metres) of the mesh ``faces`` (F, 3) to ~``target_faces``.

        If the mesh already has at most ``target_faces`` faces it is kept as is.
        """
        vertices = np.asarray(vertices, dtype=float)
        faces = np.asarray(faces, dtype=np.int64)
        if len(faces) <= target_faces:
            return cls._build(np.arange(len(vertices)), faces, len(vertices))
        extent = float(np.max(np.ptp(vertices, axis=0)))
        lo, hi = extent * 1e-4, extent / 2.0
        best = None
        for _ in range(max_iter):
            h = np.sqrt(lo * hi)  # geometric bisection: face count scales ~ 1/h^2
            labels, n = _cluster(vertices, faces, h)
            dec = cls._build(labels, faces, n)
            if best is None or abs(len(dec.faces) - target_faces) < abs(len(best.faces) - target_faces):
                best = dec
            if abs(len(dec.faces) - target_faces) <= 0.05 * target_faces:
                break
            if len(dec.faces) > target_faces:
                lo = h
            else:
                hi = h
        return best

    @classmethod
    def _build(cls, labels: np.ndarray, faces: np.ndarray, n: int) -> "ClusterDecimation":
        c = labels[faces]
        keep = (c[:, 0] != c[:, 1]) & (c[:, 1] != c[:, 2]) & (c[:, 0] != c[:, 2])
        c = c[keep]
        # Drop duplicates (same three clusters), keeping the first face's orientation.
        _, first = np.unique(np.sort(c, axis=1), axis=0, return_index=True)
        c = c[np.sort(first)]
        # Compact the cluster ids to those used by faces, so no vertex is left dangling.
        used, inverse = np.unique(c, return_inverse=True)
        remap = -np.ones(n, dtype=np.int64)
        remap[used] = np.arange(len(used))
        new_labels = remap[labels]
        # Vertices in clusters without faces join nothing (-1 rows): they are simply unused.
        rows = new_labels
        ok = rows >= 0
        counts = np.bincount(rows[ok], minlength=len(used)).astype(float)
        avg = sp.csr_matrix((1.0 / counts[rows[ok]], (rows[ok], np.flatnonzero(ok))),
                            shape=(len(used), len(labels)))
        return cls(labels=new_labels, faces=inverse.reshape(-1, 3).astype(np.int32),
                   n_clusters=len(used), average=avg)

    def apply(self, vertices: np.ndarray) -> np.ndarray:
        """(V, 3) vertices of the original topology -> (C, 3) decimated vertices (same frame)."""
        return np.asarray(self.average @ np.asarray(vertices, dtype=float))

    def reduce_min(self, values: np.ndarray) -> np.ndarray:
        """Per-cluster minimum of a per-vertex quantity (V,) -> (C,) (e.g. the worst sdf)."""
        out = np.full(self.n_clusters, np.inf)
        ok = self.labels >= 0
        np.minimum.at(out, self.labels[ok], np.asarray(values, dtype=float)[ok])
        return out

    def reduce_any(self, mask: np.ndarray) -> np.ndarray:
        """Per-cluster logical OR of a per-vertex mask (V,) -> (C,) bool."""
        out = np.zeros(self.n_clusters, dtype=bool)
        ok = self.labels >= 0
        np.logical_or.at(out, self.labels[ok], np.asarray(mask, dtype=bool)[ok])
        return out


def _cluster(vertices: np.ndarray, faces: np.ndarray, h: float) -> tuple[np.ndarray, int]:
    """Grid cells of edge ``h`` split into mesh-connected pieces -> (labels (V,), count)."""
    cell = np.floor((vertices - vertices.min(axis=0)) / h).astype(np.int64)
    _, cell_id = np.unique(cell, axis=0, return_inverse=True)
    cell_id = cell_id.ravel()
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[cell_id[e[:, 0]] == cell_id[e[:, 1]]]
    n = len(vertices)
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64), int(count)


def decimate_static(vertices: np.ndarray, faces: np.ndarray, target_faces: int,
                    colors: np.ndarray | None = None):
    """Decimate a static mesh (e.g. the scene scan) once.

    Args:
        vertices: (V, 3) metres; faces: (F, 3); colors: optional (V, 3) in [0, 1].

    Returns:
        (vertices (C, 3), faces (M, 3) int32, colors (C, 3) or None).
    """
    dec = ClusterDecimation.from_mesh(vertices, faces, target_faces)
    cols = None if colors is None else np.clip(dec.apply(colors), 0.0, 1.0)
    return dec.apply(vertices), dec.faces, cols
