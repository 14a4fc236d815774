#!/usr/bin/env python
"""Benchmark of the scene layer: SDF build, SDF query, nearest-surface candidates.

Prints a markdown report.  The test mesh is procedural (no downloads): the scan-like room of
prox_drake.scene.synthetic (open, no ceiling, window hole, furniture sunk into the floor)
with ~2.8 cm triangles and 2 mm vertex noise, >= 200 000 faces.

    .venv/bin/python benchmarks/bench_scene.py [--dim 256] [--spacing 0.028]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from prox_drake.scene import SceneSurface, SDFGrid  # noqa: E402
from prox_drake.scene.build import build_sdf_grid  # noqa: E402
from prox_drake.scene.sign import PseudoNormalSDF  # noqa: E402
from prox_drake.scene.synthetic import scan_like_room  # noqa: E402


def timed(fn, *args, repeat=1, **kw):
    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--spacing", type=float, default=0.028)
    ap.add_argument("--padding", type=float, default=0.5)
    args = ap.parse_args()

    import igl
    import trimesh
    from scipy.spatial import cKDTree

    room = scan_like_room(spacing=args.spacing, noise=0.002, seed=1)
    mesh = room.mesh
    V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    lo, hi = mesh.bounds[0] - args.padding, mesh.bounds[1] + args.padding
    dim = args.dim
    print("# bench_scene\n")
    model = ""
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"machine: processor={platform.processor() or platform.machine()!r} ({model}), cpu_count={os.cpu_count()}, "
          f"load average at start {os.getloadavg()[0]:.1f}, python {platform.python_version()}, "
          f"numpy {np.__version__}, trimesh {trimesh.__version__}\n")
    print(f"mesh: procedural scan-like room, {len(F)} faces, {len(V)} vertices (triangle soup of pieces, 2 mm noise); "
          f"grid {dim}^3 over bbox +- {args.padding} m\n")

    # ---------------------------------------------------------------- candidates
    rng = np.random.default_rng(0)
    n = 100_000
    P = rng.uniform(lo, hi, (n, 3))  # grid-box points, like the grid nodes
    rows = []
    t_build, sdf = timed(PseudoNormalSDF, V, F)
    t, (d_ref, _, _) = timed(sdf.signed, P)
    rows.append(("libigl AABB (built once) squared_distance + numpy pseudo-normal sign [chosen]", n, t,
                 f"exact, Eq. 6 sign; tree+normals build {t_build:.2f} s"))
    t, (s_igl, *_rest) = timed(igl.signed_distance, P, sdf.V, sdf.F, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
    rows.append(("libigl signed_distance(PSEUDONORMAL)", n, t,
                 f"exact, same values (max diff {np.abs(s_igl - d_ref).max():.1e}); rebuilds tree per call"))
    t, _ = timed(igl.point_mesh_squared_distance, P, V, F)
    rows.append(("libigl point_mesh_squared_distance", n, t, "exact, unsigned only; rebuilds tree per call"))
    t, (s_fwn, *_r) = timed(igl.signed_distance, P, sdf.V, sdf.F, igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)
    agree = np.mean(np.sign(s_fwn) == np.sign(d_ref))
    rows.append(("libigl signed_distance(FAST_WINDING_NUMBER)", n, t,
                 f"winding-number sign, not Eq. 6: agrees on {100 * agree:.1f}% of signs for this open room"))
    n_small = 2000
    t, _ = timed(mesh.nearest.on_surface, P[:n_small])
    rows.append(("trimesh nearest.on_surface (rtree + numpy)", n_small, t,
                 "exact, unsigned; pure-Python candidate loop"))
    samples, _ = trimesh.sample.sample_surface(mesh, 1_000_000, seed=0)
    t_kd, kd = timed(cKDTree, samples)
    t, (d_kd, _) = timed(kd.query, P, workers=-1)
    rows.append(("scipy cKDTree on 1M surface samples (workers=-1)", n, t,
                 f"approximate (max over-estimate {np.max(d_kd - np.abs(d_ref)) * 1000:.1f} mm), unsigned; "
                 f"build {t_kd:.2f} s; slow far from the surface"))
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        ray = RayMeshIntersector(mesh)
        t, _ = timed(ray.intersects_first, P[:n], np.tile([0.0, 0.0, 1.0], (n, 1)))
        rows.append(("embree (embreex via trimesh) one ray per point", n, t,
                     "no closest-point query in embreex; ray parity sign is meaningless for open scans"))
    except Exception as exc:  # pragma: no cover
        rows.append(("embree (embreex via trimesh)", 0, float("nan"), f"unavailable: {exc}"))

    print("## Nearest-surface candidates (points uniform in the grid box)\n")
    print("| candidate | points | time (s) | µs / point | notes |")
    print("|---|---:|---:|---:|---|")
    for name, k, t, note in rows:
        print(f"| {name} | {k} | {t:.3f} | {1e6 * t / max(k, 1):.2f} | {note} |")
    per_pt = rows[0][2] / n
    print(f"\nBrute force over all {dim}^3 = {dim**3 / 1e6:.1f} M nodes with the chosen query: "
          f"~{per_pt * dim**3:.0f} s (extrapolated).\n")

    # ---------------------------------------------------------------- build
    t0 = time.perf_counter()
    values, stats = build_sdf_grid(V, F, lo, hi, dim, progress=False)
    t_grid = time.perf_counter() - t0
    ijk = rng.integers(0, dim, (200_000, 3))
    Pn = lo + ijk * (hi - lo) / (dim - 1)
    exact = sdf.signed(Pn)[0]
    got = values[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    same = np.sign(got) == np.sign(exact)
    print("## SDF build (adaptive octree refinement with error bounds)\n")
    print("| grid | faces | build time (s) | exact queries | max error, 200k random nodes (mm) "
          "| tolerance = half voxel diagonal (mm) | sign agreement |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    n_ex = stats["exact_queries"]
    print(f"| {dim}^3 | {len(F)} | {t_grid:.1f} | {n_ex / 1e6:.2f} M ({100 * n_ex / dim**3:.0f}%) "
          f"| {1000 * np.abs(got - exact)[same].max():.2f} | {1000 * stats['tol']:.2f} | {100 * same.mean():.3f}% |")
    print("\n(sign disagreements, if any, sit on the sign-flip sheets of open surfaces where the exact Eq. 6 value "
          "itself jumps between +d and -d.)\n")

    # ---------------------------------------------------------------- queries
    grid = SDFGrid(values, lo, hi)
    Pq = rng.uniform(lo, hi, (10_000, 3))
    t_q, _ = timed(grid.query, Pq, repeat=50, with_gradient=True)
    t_q0, _ = timed(grid.query, Pq, repeat=50)
    surf = SceneSurface(mesh)
    Pc = rng.uniform(room.room_lo, room.room_hi, (10_000, 3))
    t_c, _ = timed(surf.closest, Pc, repeat=5)
    print("## Queries (median of repeats)\n")
    print("| query | points | time (ms) |")
    print("|---|---:|---:|")
    print(f"| SDFGrid.query with gradient | 10000 | {1000 * t_q:.2f} |")
    print(f"| SDFGrid.query value only | 10000 | {1000 * t_q0:.2f} |")
    print(f"| SceneSurface.closest (exact point-to-triangle, points in the room) | 10000 | {1000 * t_c:.1f} |")
    print(f"\nload average at end {os.getloadavg()[0]:.1f} (other jobs share the machine; times scale with it)")


if __name__ == "__main__":
    main()
