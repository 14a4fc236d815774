"""Signed distance field on a uniform grid: PROX file format, trilinear query with exact gradient.

Sample-position convention (voxel CORNERS, PyTorch ``align_corners=True``): along each axis a
the ``dim`` samples sit at ``x_i = min[a] + i * (max[a] - min[a]) / (dim - 1)``, i = 0..dim-1,
so the first and last samples lie exactly on the faces of the box [min, max].
``values[i, j, k]`` is the signed distance at ``(x_i, y_j, z_k)`` (PROX's ``sdf[i, j, k]``;
its grid_sample call reverses the coordinate order to match).  This is what PROX's lookup
``norm = (v - min) / (max - min) * 2 - 1`` + ``grid_sample`` computes under PyTorch 1.0/1.1
(their pinned versions behave as ``align_corners=True``), so our files and PROX's code agree.
Note PROX computes ``voxel_size = (max - min) / dim`` for its nearest-voxel normal lookup;
our :attr:`SDFGrid.voxel_size` is the sample spacing ``(max - min) / (dim - 1)``.

Sign: positive in free space (the side the scan normals point to), negative behind surfaces
(inside objects, behind walls), as in PROX Eq. 6.  Units metres, frame W (scene/world).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError, SceneError
from ..io.jsonio import check_file_size, load_json
from ..paths import atomic_save_npy, atomic_write_json, cache_dir
from .mesh import mesh_hash, mesh_path, validate_mesh

# PROX's grids are 256^3 float32 (64 MiB); 1024^3 float64 (8 GiB) is the largest read.
MAX_SDF_DIM = 1024
_NPY_HEADER_SLACK = 64 * 1024  # npy header + alignment padding

BUILD_VERSION = "adaptive-pseudonormal-rayvote-v3"  # part of the cache key; bump when values change


class SDFGrid:
    """Signed distance samples on a dim^3 grid of voxel corners over [bbox_min, bbox_max] (W, m).

    Attributes:
        values: (D, D, D) float32, ``values[i, j, k] = d(x_i, y_j, z_k)`` in metres.
        bbox_min, bbox_max: (3,) float64 box corners; samples lie on its faces (corner convention).
        dim: D, samples per axis.
        source: file the grid was read from / cached in, or None (for error messages).
    """

    def __init__(self, values: np.ndarray, bbox_min, bbox_max, source: str | os.PathLike | None = None):
        self.source = None if source is None else str(source)
        values = np.asarray(values)
        if values.ndim != 3 or len(set(values.shape)) != 1 or values.shape[0] < 2:
            raise SceneError(self.source, f"SDF values must have shape (D, D, D) with D >= 2, got {values.shape}")
        self.values = np.ascontiguousarray(values, dtype=np.float32)
        self.bbox_min = np.asarray(bbox_min, dtype=np.float64).reshape(3)
        self.bbox_max = np.asarray(bbox_max, dtype=np.float64).reshape(3)
        if not (np.isfinite(self.bbox_min).all() and np.isfinite(self.bbox_max).all()):
            raise SceneError(self.source, "SDF bounding box has non-finite coordinates")
        if not (self.bbox_max > self.bbox_min).all():
            raise SceneError(
                self.source,
                f"degenerate SDF bounding box (max must exceed min on every axis): min={self.bbox_min.tolist()}, "
                f"max={self.bbox_max.tolist()}",
            )
        self._flat = self.values.reshape(-1)

    # ------------------------------------------------------------------ geometry
    @property
    def dim(self) -> int:
        return int(self.values.shape[0])

    @property
    def voxel_size(self) -> np.ndarray:
        """(3,) sample spacing in metres, ``(max - min) / (dim - 1)`` (corner convention)."""
        return (self.bbox_max - self.bbox_min) / (self.dim - 1)

    def sample_coords(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sample coordinates along x, y, z: three (D,) arrays (W, metres)."""
        return tuple(self.bbox_min[a] + self.voxel_size[a] * np.arange(self.dim) for a in range(3))

    def sample_points(self, ijk: np.ndarray) -> np.ndarray:
        """World positions (N, 3) of integer sample indices ijk (N, 3)."""
        return self.bbox_min + np.asarray(ijk, dtype=np.float64) * self.voxel_size

    # ------------------------------------------------------------------ query
    def query(self, p_W: np.ndarray, with_gradient: bool = False, outside: str = "continue"):
        """Trilinearly interpolated signed distance at points p_W (N, 3), W frame, metres.

        Inside the box this is exactly PROX's ``grid_sample`` (align_corners=True) value, and the
        gradient is the exact gradient of the trilinear interpolant (piecewise polynomial; on a
        cell face the one-sided value of the cell with the lower index is used).

        Outside the box the point is clamped to the box (q) and the distance ``r = |p - q|`` to the
        box is added to the border value so the penalty keeps growing away from the grid:
          * ``outside="continue"`` (default): ``d = d(q) + sign(d(q)) * r`` -- the magnitude grows,
            as the true distance would, so a negative (penetrating) border value gets more
            negative farther out and a penetration hinge pulls the point back towards the grid,
            while a positive (free-space) border value gets larger, as a contact/distance term
            expects.  Gradient component normal to the box: ``sign(d(q)) * (p - q) / r``.
          * ``outside="add"``: ``d = d(q) + r`` regardless of sign; gradient ``(p - q) / r`` points
            away from the box.
        Along clamped axes the interpolant contributes no gradient; along the others it does.

        Args:
            p_W: (N, 3) (or (3,)) points.
            with_gradient: also return the gradient.
            outside: "continue" or "add", see above.

        Returns:
            d (N,) float64, or (d, grad) with grad (N, 3) float64 in metres/metre.
        """
        p = np.asarray(p_W, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(p).all():
            raise InputError(None, "SDF query points contain NaN or infinite coordinates")
        lo, hi, D = self.bbox_min, self.bbox_max, self.dim
        sp = (hi - lo) / (D - 1)
        q = np.minimum(np.maximum(p, lo), hi)
        g = (q - lo) / sp
        i0 = np.minimum(g.astype(np.int64), D - 2)  # g >= 0, so truncation is floor
        t = g - i0
        base = (i0[:, 0] * D + i0[:, 1]) * D + i0[:, 2]
        v = self._flat
        sx, sy = D * D, D
        c000 = v[base].astype(np.float64)
        c001 = v[base + 1]
        c010 = v[base + sy]
        c011 = v[base + sy + 1]
        c100 = v[base + sx]
        c101 = v[base + sx + 1]
        c110 = v[base + sx + sy]
        c111 = v[base + sx + sy + 1]
        tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
        # Interpolate along z first.
        c00 = c000 + (c001 - c000) * tz
        c01 = c010 + (c011 - c010) * tz
        c10 = c100 + (c101 - c100) * tz
        c11 = c110 + (c111 - c110) * tz
        c0 = c00 + (c01 - c00) * ty
        c1 = c10 + (c11 - c10) * ty
        d = c0 + (c1 - c0) * tx

        delta = p - q
        r = np.sqrt(np.einsum("ij,ij->i", delta, delta))
        out = r > 0
        if outside == "continue":
            s = np.where(d >= 0, 1.0, -1.0)
        elif outside == "add":
            s = np.ones_like(d)
        else:
            raise ValueError(f"outside must be 'continue' or 'add', got {outside!r}")
        d_out = d + s * r if out.any() else d
        if not with_gradient:
            return d_out

        gx = c1 - c0
        gy = (c01 - c00) + ((c11 - c10) - (c01 - c00)) * tx
        dz0 = (c001 - c000) + ((c011 - c010) - (c001 - c000)) * ty
        dz1 = (c101 - c100) + ((c111 - c110) - (c101 - c100)) * ty
        gz = dz0 + (dz1 - dz0) * tx
        grad = np.stack([gx, gy, gz], axis=1) / sp
        if out.any():
            clamped = delta != 0.0
            grad[clamped] = 0.0
            grad[out] += (s[out] / r[out])[:, None] * delta[out]
        return d_out, grad

    # ------------------------------------------------------------------ PROX files
    @classmethod
    def load_prox(cls, sdf_dir: str | os.PathLike, scene_name: str) -> "SDFGrid":
        """Read PROX's ``<sdf_dir>/<scene>.json`` (keys min, max, dim; extra keys ignored) and
        ``<sdf_dir>/<scene>_sdf.npy`` (flat or (dim, dim, dim) float array).

        Raises:
            SceneError: a file is missing/unreadable, keys are missing or malformed, the box is
                degenerate, the array size does not match ``dim``, or values are not finite.
        """
        sdf_dir = Path(sdf_dir)
        jpath = sdf_dir / f"{scene_name}.json"
        npath = sdf_dir / f"{scene_name}_sdf.npy"
        if not jpath.is_file():
            raise SceneError(jpath, "SDF json file not found")
        if not npath.is_file():
            raise SceneError(npath, "SDF array file not found")
        meta = load_json(jpath, "SDF json file", max_bytes=1024 * 1024, error=SceneError)
        if not isinstance(meta, dict) or not {"min", "max", "dim"} <= set(meta):
            raise SceneError(jpath, "SDF json must hold keys 'min', 'max' and 'dim'")
        try:
            bmin = np.asarray(meta["min"], dtype=np.float64).reshape(3)
            bmax = np.asarray(meta["max"], dtype=np.float64).reshape(3)
            dim_f = float(meta["dim"])
        except (TypeError, ValueError, OverflowError) as exc:
            raise SceneError(jpath, f"'min'/'max' must be 3 numbers and 'dim' an integer ({exc})") from None
        if not (np.isfinite(dim_f) and dim_f == int(dim_f) and 2 <= dim_f <= MAX_SDF_DIM):
            raise SceneError(jpath, f"'dim' must be an integer in 2..{MAX_SDF_DIM}, got {meta['dim']!r}")
        dim = int(dim_f)
        if not (bmax > bmin).all():
            raise SceneError(jpath, f"degenerate SDF bounding box: min={bmin.tolist()}, max={bmax.tolist()}")
        # Bound the file by what dim allows (float64 at most), so a bogus header cannot make
        # np.load allocate gigabytes; any decoder exception is the file's fault.
        check_file_size(npath, 8 * dim**3 + _NPY_HEADER_SLACK, f"SDF array file (dim={dim} from {jpath.name})",
                        SceneError)
        try:
            arr = np.load(npath, allow_pickle=False)
        except Exception as exc:  # OSError/ValueError/EOFError/MemoryError/...
            raise SceneError(npath, f"cannot read SDF array ({type(exc).__name__}: {exc})") from None
        if not isinstance(arr, np.ndarray):
            raise SceneError(npath, f"not an .npy array (got {type(arr).__name__})")
        if arr.size != dim**3 or arr.ndim not in (1, 3) or (arr.ndim == 3 and arr.shape != (dim, dim, dim)):
            raise SceneError(
                npath,
                f"SDF array shape {arr.shape} does not match dim={dim} from {jpath.name} (want {(dim,) * 3} or flat)",
            )
        if arr.dtype.kind not in "iuf":
            raise SceneError(npath, f"SDF array has non-numeric dtype {arr.dtype}")
        with np.errstate(over="ignore"):  # float64 beyond float32's range -> inf, rejected next
            arr = arr.reshape(dim, dim, dim).astype(np.float32)
        if not np.isfinite(arr).all():
            raise SceneError(npath, "SDF array contains NaN or infinite values (or values beyond float32)")
        return cls(arr, bmin, bmax, source=npath)

    def check_matches_mesh(self, mesh: trimesh.Trimesh, json_path: str | os.PathLike | None = None,
                           samples: int = 2000) -> None:
        """Check that this grid is the SDF of ``mesh`` (both W, metres); SceneError otherwise.

        1. The mesh's bounding box must lie inside the grid's box, up to ``max(voxel, 5 cm)``
           per axis: outside the box the query only extrapolates, so a grid shifted off its
           scan gives smooth nonsense (issue #20: 10 m off ran 142 s per frame to a wrong pose).
           The error names ``json_path`` (the file holding the box), else :attr:`source`.
        2. At up to ``samples`` vertices (evenly spaced indices) the median |d| must be at
           most 1.5 voxel diagonals + 1 cm.  A correct grid's trilinear value at a surface
           point is within one voxel diagonal of 0 (d is 1-Lipschitz) plus the builder's
           tolerance (half a diagonal); a grid of another scene, or one shifted by less than
           its padding, fails this.  The median keeps a few stray vertices from deciding.
        """
        V = np.asarray(mesh.vertices, dtype=np.float64)
        where = mesh_path(mesh) or "the scene mesh"
        name = str(json_path) if json_path is not None else self.source
        lo, hi = V.min(axis=0), V.max(axis=0)
        slack = np.maximum(self.voxel_size, 0.05)
        below, above = self.bbox_min - slack - lo, hi - (self.bbox_max + slack)
        if (below > 0).any() or (above > 0).any():
            raise SceneError(
                name,
                f"SDF box {np.round(self.bbox_min, 3).tolist()}..{np.round(self.bbox_max, 3).tolist()} does not cover "
                f"the scan {where} (bounds {np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()}, sticking out by up "
                f"to {max(below.max(), above.max()):.3g} m beyond a {slack.max():.3g} m tolerance); "
                "is this the SDF of this scene?",
            )
        idx = np.unique(np.linspace(0, len(V) - 1, min(samples, len(V))).astype(np.int64))
        med = float(np.median(np.abs(self.query(V[idx]))))
        limit = 1.5 * float(np.linalg.norm(self.voxel_size)) + 0.01
        if med > limit:
            raise SceneError(
                self.source,
                f"the SDF is not zero on the scan {where}: median |d| at {len(idx)} scan vertices is {med:.3g} m "
                f"(> {limit:.3g} m, 1.5 voxel diagonals + 1 cm); is this the SDF of this scene?",
            )

    def save_prox(self, sdf_dir: str | os.PathLike, scene_name: str) -> tuple[Path, Path]:
        """Write ``<sdf_dir>/<scene>.json`` and ``<sdf_dir>/<scene>_sdf.npy`` (float32 (D,D,D)) atomically.

        Returns the two paths.
        """
        sdf_dir = Path(sdf_dir)
        jpath = sdf_dir / f"{scene_name}.json"
        npath = sdf_dir / f"{scene_name}_sdf.npy"
        atomic_save_npy(npath, self.values)
        atomic_write_json(jpath, {"min": self.bbox_min.tolist(), "max": self.bbox_max.tolist(), "dim": self.dim})
        return jpath, npath

    # ------------------------------------------------------------------ building
    @classmethod
    def from_mesh(
        cls,
        mesh: trimesh.Trimesh,
        dim: int = 256,
        padding: float | np.ndarray = 0.5,
        progress: bool = True,
        cache: bool = True,
        tol: float | None = None,
    ) -> "SDFGrid":
        """Build the signed distance grid of a scene mesh (PROX Eq. 6 sign rule; a ray visibility
        vote where the pseudo-normal is ambiguous, see :mod:`prox_drake.scene.sign`).

        Args:
            mesh: scene mesh in W (metres); may be open, non-manifold, a triangle soup.
            dim: samples per axis (PROX: 256).
            padding: metres added on each side of the mesh bounding box (scalar or (3,)).
            progress: show a tqdm progress bar.
            cache: reuse / store the grid under ``cache_dir("sdf")``, keyed on a SHA-256 of the
                mesh vertex+face bytes, dim, padding, tol and the builder version.
            tol: error bound (m) for values not computed exactly; default half a voxel diagonal.

        Values within a few voxels of the surface are exact; farther out they are within ``tol``
        of the exact signed distance (see :mod:`prox_drake.scene.build`).

        Raises:
            SceneError: invalid mesh, bad dim, or a degenerate padded bounding box.
        """
        from .build import build_sdf_grid

        path = mesh_path(mesh)
        validate_mesh(mesh, path)
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 2:
            raise SceneError(path, f"grid dimension must be an integer >= 2, got {dim!r}")
        dim = int(dim)
        pad = np.broadcast_to(np.asarray(padding, dtype=np.float64), (3,)).copy()
        if not np.isfinite(pad).all() or (pad < 0).any():
            raise SceneError(path, f"padding must be finite and >= 0, got {padding!r}")
        lo = np.asarray(mesh.bounds[0], float) - pad
        hi = np.asarray(mesh.bounds[1], float) + pad
        ext = hi - lo
        if not (ext > 1e-9 * max(float(ext.max()), 1e-9)).all():
            raise SceneError(
                path,
                f"degenerate (flat / zero-volume) bounding box, extents {ext.tolist()} m; use padding > 0",
            )
        key = None
        if cache:
            h = hashlib.sha256()
            h.update(mesh_hash(mesh).encode())
            h.update(json.dumps([dim, pad.tolist(), tol, BUILD_VERSION]).encode())
            key = h.hexdigest()[:32]
            cdir = cache_dir("sdf")
            if (cdir / f"{key}.json").is_file() and (cdir / f"{key}_sdf.npy").is_file():
                try:
                    return cls.load_prox(cdir, key)
                except SceneError:
                    pass  # corrupt cache entry: rebuild and overwrite
        values, _stats = build_sdf_grid(mesh.vertices, mesh.faces, lo, hi, dim, tol=tol, progress=progress)
        grid = cls(values, lo, hi, source=path)
        if key is not None:
            grid.save_prox(cache_dir("sdf"), key)
        return grid

    def __repr__(self) -> str:
        return f"SDFGrid(dim={self.dim}, min={self.bbox_min.round(3).tolist()}, max={self.bbox_max.round(3).tolist()})"
