"""Fast construction of a signed-distance grid by adaptive (octree) refinement with error bounds.

Grid nodes sit at voxel corners: ``x_i = min + i * (max - min) / (dim - 1)`` per axis (W frame).

Exact signed distances (:class:`~prox_drake.scene.sign.PseudoNormalSDF`) are computed at the
corners of coarse cells (16 voxels wide).  A cell whose interior is provably far from the
surface is filled without further exact queries; any other cell is split in 8 and its new
corner nodes are computed exactly, down to single voxels.  For a node ``x`` in a cell with
exact corner data (|d_c|, closest points C_c, pseudo-normals N_c), all corners of one sign:

* upper bound ``U(x) = min_c |x - C_c|`` (each C_c is a surface point);
* lower bound from semiconcavity: where ``|d| >= R > 0`` on the (convex) cell, ``|d| - |x|^2/(2R)``
  is concave, so by Jensen with the trilinear weights ``w_c(x)``:
  ``|d(x)| >= sum_c w_c |d_c| - sum_c w_c |x - c|^2 / (2R)``, with ``R = max_c |d_c| - diag(cell)``.

A cell is accepted when for every node ``U - L <= tol`` (``tol`` = half a voxel diagonal by
default) and, for every corner c, ``(x - C_c) . N_c`` has the corners' common sign (seen from x,
each corner's nearest surface puts x on the same side; this guards against the sign-flip
sheets that open surfaces have in free space).  The node then stores ``sign * U``, whose error
is at most ``U - L <= tol``.  A rejected cell is split in 8; its new corners are computed
exactly.  At the last level (2-voxel cells) nodes that pass are kept individually and only the
others are computed exactly.  Exact nodes are never overwritten.  Result: exact values in a
band of a few voxels around the surface, bounded-error values farther out.

Sign: :meth:`PseudoNormalSDF.signed` (Eq. 6 pseudo-normal, with a ray visibility vote where
the pseudo-normal is ambiguous); its normals always agree with its sign, so the side test
above is consistent for voted nodes too.  Caveat: the sign is discontinuous on flip sheets
(where two surface pieces facing
different ways are equally near, e.g. behind an unwelded seam).  A sheet thinner than a coarse
cell that no corner sees can be missed; on the benchmark scan ~5e-5 of the nodes differ in
sign from the exact rule, all on such sheets.

Memory: about 34 bytes per node (values, closest points, normals, masks): ~0.6 GB at 256^3.
"""

from __future__ import annotations

import numpy as np

from .sign import PseudoNormalSDF

TOP_CELL = 16  # voxels per side of the coarsest cells (power of two)
CHUNK_NODES = 600_000  # nodes evaluated per numpy batch (~ 40 bytes per node of scratch memory)
QUERY_CHUNK = 400_000  # exact queries per libigl call


def build_sdf_grid(
    vertices: np.ndarray,
    faces: np.ndarray,
    bbox_min: np.ndarray,
    bbox_max: np.ndarray,
    dim: int,
    tol: float | None = None,
    progress: bool = False,
    exact: bool = False,
) -> tuple[np.ndarray, dict]:
    """Signed distance sampled on a dim^3 grid of voxel corners spanning [bbox_min, bbox_max].

    Args:
        vertices: (V, 3) mesh vertices, W frame, metres.  faces: (F, 3) indices.
        bbox_min, bbox_max: (3,) grid box (corner nodes lie exactly on its faces).
        dim: nodes per axis.
        tol: accepted error bound (m) away from the surface; default half a voxel diagonal.
        progress: show a tqdm bar (nodes finished).
        exact: skip the adaptive scheme and query every node exactly (slow; for checks).

    Returns:
        values (dim, dim, dim) float32 with ``values[i, j, k] = d(x_i, y_j, z_k)``, and a stats dict
        (``exact_queries``, ``nodes``, ``tol``).
    """
    lo = np.asarray(bbox_min, float)
    hi = np.asarray(bbox_max, float)
    sp = (hi - lo) / (dim - 1)
    if tol is None:
        tol = 0.5 * float(np.linalg.norm(sp))
    sdf = PseudoNormalSDF(vertices, faces)
    M = TOP_CELL * int(np.ceil((dim - 1) / TOP_CELL)) + 1
    bar = _Bar(dim**3 if (exact or dim <= TOP_CELL + 1) else M**3, progress)

    if exact or dim <= TOP_CELL + 1:
        axes = [lo[a] + sp[a] * np.arange(dim) for a in range(3)]
        P = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        out = np.empty(len(P))
        for s in range(0, len(P), QUERY_CHUNK):
            out[s : s + QUERY_CHUNK] = sdf.signed(P[s : s + QUERY_CHUNK])[0]
            bar.update(min(QUERY_CHUNK, len(P) - s))
        bar.close()
        return out.reshape(dim, dim, dim).astype(np.float32), {"exact_queries": len(P), "nodes": len(P), "tol": tol}

    # Virtual grid of M >= dim nodes so that cells of TOP_CELL tile it; cropped at the end.
    val = np.full(M**3, np.nan, dtype=np.float64)
    is_exact = np.zeros(M**3, dtype=bool)
    Cst = np.zeros((M**3, 3), dtype=np.float32)  # closest points (relative to lo) at exact nodes
    Nst = np.zeros((M**3, 3), dtype=np.float32)  # pseudo-normals at exact nodes
    stats = {"exact_queries": 0, "nodes": dim**3, "tol": tol}

    def flat(ijk):
        return (ijk[..., 0] * M + ijk[..., 1]) * M + ijk[..., 2]

    def pos(ijk):  # world position relative to lo
        return ijk * sp

    mark = np.zeros(M**3, dtype=bool)

    def query(ids: np.ndarray, only_unfilled: bool = False) -> None:
        mark[ids] = True
        mark[is_exact] = False
        ids = np.flatnonzero(mark)
        mark[ids] = False
        if only_unfilled:
            ids = ids[np.isnan(val[ids])]
        if len(ids) == 0:
            return
        ijk = np.stack(np.unravel_index(ids, (M, M, M)), -1)
        for s in range(0, len(ids), QUERY_CHUNK):
            sl = slice(s, s + QUERY_CHUNK)
            d, C, N = sdf.signed(lo + pos(ijk[sl]))
            val[ids[sl]] = d
            Cst[ids[sl]] = C - lo
            Nst[ids[sl]] = N
            bar.set(val)
        is_exact[ids] = True
        stats["exact_queries"] += len(ids)

    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)])  # (8, 3)
    n_top = (M - 1) // TOP_CELL
    g = np.arange(n_top) * TOP_CELL
    cells = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    h = TOP_CELL
    gc = np.arange(n_top + 1) * TOP_CELL
    query(flat(np.stack(np.meshgrid(gc, gc, gc, indexing="ij"), -1).reshape(-1, 3)))

    while h >= 2 and len(cells):
        split = _try_accept(cells, h, corners, sp, tol, val, is_exact, Cst, Nst, flat, bar, partial=h == 2)
        if h == 2:
            # Children are single voxels: the nodes of rejected cells that did not pass the
            # per-node test (or were never tested) are computed exactly.
            off = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
            for s in range(0, len(split), 20000):
                query(flat(split[s : s + 20000, None, :] + off[None]).ravel(), only_unfilled=True)
            break
        h2 = h // 2
        off = np.stack(np.meshgrid(*[np.arange(0, h + 1, h2)] * 3, indexing="ij"), -1).reshape(-1, 3)
        query(flat(split[:, None, :] + off[None]).ravel())
        child = np.stack(np.meshgrid(*[np.arange(0, h, h2)] * 3, indexing="ij"), -1).reshape(-1, 3)
        cells = (split[:, None, :] + child[None]).reshape(-1, 3)
        h = h2
    bar.close()
    assert np.isfinite(val).all(), "internal error: unfilled SDF nodes"
    out = val.reshape(M, M, M)[:dim, :dim, :dim].astype(np.float32)
    return out, stats


def _try_accept(cells, h, corners, sp, tol, val, is_exact, Cst, Nst, flat, bar, partial=False) -> np.ndarray:
    """Fill the cells (origins (n, 3), width h) that pass the error test; return the others.

    With ``partial``, nodes that pass inside cells that fail are filled too (the caller then
    computes only the remaining nodes exactly).  Exact nodes are never overwritten.
    """
    cidx = flat(cells[:, None, :] + h * corners[None])  # (n, 8)
    dc = val[cidx]
    sgn = np.sign(dc)
    uniform = np.all(sgn == sgn[:, :1], axis=1) & (sgn[:, 0] != 0)
    diag = h * float(np.linalg.norm(sp))
    R = np.abs(dc).max(axis=1) - diag
    # Local node offsets and their constant trilinear weights / variance term.
    o = np.stack(np.meshgrid(*[np.arange(h + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)  # (k, 3)
    t = o / h
    W = np.prod(np.where(corners[None, :, :] == 1, t[:, None, :], 1.0 - t[:, None, :]), axis=2)  # (k, 8)
    rel = (h * corners[None, :, :] - o[:, None, :]) * sp  # (k, 8, 3) corner - node, metres
    var = np.einsum("kc,kc->k", W, np.einsum("kci,kci->kc", rel, rel))  # (k,)
    # Cheap necessary condition: the variance term alone must fit within tol (for every node
    # when whole cells are accepted, for some non-corner node with ``partial``).
    v_need = np.sort(var)[8] if partial else var.max()
    cand = uniform & (R > 0) & (v_need / (2 * np.maximum(R, 1e-300)) <= tol)
    accepted = np.zeros(len(cells), dtype=bool)
    idx = np.flatnonzero(cand)
    k = len(o)
    per = max(1, CHUNK_NODES // k)
    o_m = (o * sp).astype(np.float32)  # node offsets in metres (k, 3)

    def work(ci: np.ndarray) -> None:
        absd = np.abs(dc[ci])  # (n, 8)
        # Lower bound L (n, k) and tolerance slack: pass iff U^2 <= (L + tol)^2 (and L + tol >= 0).
        Lt = (absd @ W.T - var[None, :] / (2.0 * R[ci, None]) + tol).astype(np.float32)
        base = (cells[ci] * sp).astype(np.float32)  # (n, 3) cell origin rel. to lo
        X = [base[:, a : a + 1] + o_m[None, :, a] for a in range(3)]  # 3 x (n, k)
        Cc = Cst[cidx[ci]]  # (n, 8, 3)
        Ns = Nst[cidx[ci]] * sgn[ci, 0, None, None].astype(np.float32)  # normals times the cell's sign
        best2 = np.full_like(X[0], np.inf)
        min_dot = np.full_like(X[0], np.inf)
        d2 = np.empty_like(X[0])
        dot = np.empty_like(X[0])
        tmp = np.empty_like(X[0])
        for c in range(8):
            np.subtract(X[0], Cc[:, c, 0:1], out=tmp)
            np.multiply(tmp, tmp, out=d2)
            np.multiply(tmp, Ns[:, c, 0:1], out=dot)
            for a in (1, 2):
                np.subtract(X[a], Cc[:, c, a : a + 1], out=tmp)
                d2 += tmp * tmp
                dot += tmp * Ns[:, c, a : a + 1]
            np.minimum(best2, d2, out=best2)
            # Seen from the node, every corner's nearest surface point must put the node on the
            # cell's side (guards against sign-flip sheets of open surfaces inside the cell).
            np.minimum(min_dot, dot, out=min_dot)
        node_ok = (best2 <= Lt * Lt) & (Lt >= 0) & (min_dot >= 0)
        ok = node_ok.all(axis=1)
        accepted[ci[ok]] = True
        fill = node_ok if partial else (node_ok & ok[:, None])
        rows = np.flatnonzero(fill.any(axis=1))
        if len(rows):
            cells_f = cells[ci[rows]]
            nid = flat(cells_f[:, None, :] + o[None])  # (r, k)
            v = np.sqrt(best2[rows]).astype(np.float64) * sgn[ci[rows], :1]
            m = fill[rows] & ~is_exact[nid]
            val[nid[m]] = v[m]

    # (Threads over chunks were tried: no gain on the shared 2-core machine, and concurrent
    # writes to shared cell faces would make the output depend on timing.)
    for s in range(0, len(idx), per):
        work(idx[s : s + per])
        bar.set(val)
    return cells[~accepted]


class _Bar:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="node", unit_scale=True, desc="SDF", leave=False)

    def update(self, n: int) -> None:
        if self.bar is not None and n:
            self.bar.update(n)

    def set(self, val: np.ndarray) -> None:
        """Show the number of filled (non-NaN) nodes of ``val``."""
        if self.bar is not None:
            self.bar.update(int(np.count_nonzero(~np.isnan(val))) - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.n = self.bar.total
            self.bar.refresh()
            self.bar.close()
