"""Loading and validating scene meshes (scans) in the world frame W (metres, z-up for PROX)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from ..errors import SceneError

# PROX's largest scans are ~100 MB binary PLY with < 2 M triangles.  Past 2 GiB / 20 M
# triangles the SDF build and the exact surface queries would take hours, so such a file
# is refused up front rather than ground through.
MAX_MESH_BYTES = 2 * 1024**3
MAX_FACES = 20_000_000
# Scans are in metres; a vertex 10 km from the origin means other units (or garbage), and
# squared distances of 1e300-sized coordinates overflow.
MAX_COORD_M = 1e4


def load_scene_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Load a scene mesh (``.ply``, ``.obj``, anything trimesh reads) as one triangle mesh.

    The mesh is loaded with ``process=False``: vertex order and duplicates are kept, so vertex
    indices match the file.  Multi-part files are concatenated.  Coordinates are taken as W
    (metres).  ``mesh.metadata["file_path"]`` holds the path, for error messages downstream.

    Raises:
        SceneError: the file is missing, larger than MAX_MESH_BYTES, unreadable (any parser
            exception), has no triangles or more than MAX_FACES, non-finite vertices,
            out-of-range face indices or zero total area.
    """
    path = Path(path)
    if not path.is_file():
        raise SceneError(path, "scene mesh file not found")
    size = path.stat().st_size
    if size > MAX_MESH_BYTES:
        raise SceneError(path, f"scene mesh is {size} bytes, more than the {MAX_MESH_BYTES}-byte limit")
    try:
        loaded = trimesh.load(path, process=False, force="mesh")
        if isinstance(loaded, trimesh.Scene):  # force="mesh" returns an empty Scene for empty files
            geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
            loaded = trimesh.util.concatenate(geoms) if geoms else trimesh.Trimesh()
    except Exception as exc:  # trimesh raises many types for unreadable files (and MemoryError)
        raise SceneError(path, f"cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise SceneError(path, f"not a triangle mesh (got {type(loaded).__name__})")
    if len(loaded.faces) > MAX_FACES:
        raise SceneError(path, f"scene mesh has {len(loaded.faces)} triangles, more than {MAX_FACES}; decimate it first")
    loaded.metadata["file_path"] = str(path)
    validate_mesh(loaded, path)
    return loaded


def validate_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike | None = None) -> trimesh.Trimesh:
    """Check that ``mesh`` is usable as a scene; return it unchanged.

    ``path`` names the file in errors (default: ``mesh.metadata["file_path"]`` if present).

    Raises:
        SceneError: no vertices/faces, non-finite vertices or farther than MAX_COORD_M from the
            origin, bad face indices, zero area.
    """
    if path is None:
        path = mesh_path(mesh)
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.faces)
    if len(V) == 0 or len(F) == 0:
        raise SceneError(path, "mesh is empty (no triangles)")
    if F.ndim != 2 or F.shape[1] != 3:
        raise SceneError(path, f"faces must be triangles, got shape {F.shape}")
    if not np.isfinite(V).all():
        bad = int((~np.isfinite(V).all(axis=1)).sum())
        raise SceneError(path, f"mesh has {bad} vertices with NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise SceneError(path, "face indices out of range")
    if np.abs(V).max() > MAX_COORD_M:
        raise SceneError(path, f"mesh has vertices {np.abs(V).max():.3g} m from the origin (> {MAX_COORD_M:g} m); "
                               "coordinates must be metres")
    try:
        area = float(mesh.area)
    except Exception as exc:  # overflow in the cross products of huge coordinates
        raise SceneError(path, f"cannot compute the mesh area ({type(exc).__name__}: {exc})") from None
    if not area > 0.0:
        raise SceneError(path, "mesh has zero surface area (all triangles degenerate)")
    return mesh


def mesh_path(mesh: trimesh.Trimesh) -> str | None:
    """The file a mesh came from (``metadata["file_path"]``), or None."""
    return mesh.metadata.get("file_path") if isinstance(mesh.metadata, dict) else None


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """SHA-256 hex digest of the vertex (float64) and face (int64) bytes."""
    import hashlib

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()
