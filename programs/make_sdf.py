#!/usr/bin/env python
"""Compute the signed distance field of a scene mesh and write it in PROX's format.

    make_sdf.py MESH --dim N --out DIR [--padding P]

writes DIR/<mesh stem>.json (keys min, max, dim) and DIR/<mesh stem>_sdf.npy (float32
(dim, dim, dim), sdf[i, j, k] at (x_i, y_j, z_k), samples at voxel corners:
x_i = min + i (max - min) / (dim - 1)).  Signs follow PROX Eq. 6 (positive in free space).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from prox_drake.cli_config import parse_args  # noqa: E402
from prox_drake.cli import EXIT_CODES_EPILOG, run_main  # noqa: E402
from prox_drake.scene import SDFGrid, load_scene_mesh  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=EXIT_CODES_EPILOG)
    ap.add_argument("mesh", type=Path, help="scene mesh (.ply, .obj, ...), world frame, metres")
    ap.add_argument("--dim", type=int, default=256, help="samples per axis (default 256, as in PROX)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--padding", type=float, default=0.5,
                    help="metres added around the mesh bounding box (default 0.5)")
    ap.add_argument("--no-cache", action="store_true", help="do not read or write the SDF cache")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return run_main(lambda: _run(parse_args(ap, argv)))  # parse_args: with --config FILE


def _run(args) -> int:
    t0 = time.perf_counter()
    mesh = load_scene_mesh(args.mesh)
    grid = SDFGrid.from_mesh(mesh, dim=args.dim, padding=args.padding, progress=not args.quiet,
                             cache=not args.no_cache)
    jpath, npath = grid.save_prox(args.out, args.mesh.stem)
    if not args.quiet:
        print(f"wrote {jpath} and {npath} ({grid.dim}^3, {len(mesh.faces)} faces, {time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
