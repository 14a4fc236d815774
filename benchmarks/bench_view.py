#!/usr/bin/env python
"""Benchmark of the review HTML: file size and build time for a long sequence, without fitting.

Makes a quick synthetic dataset (one scene), writes its ground truth as results, then builds a
review of N distinct posed bodies in that scene (``prox_drake.viz.samples.long_review``: a
gait-like swing, moved along the camera's x, detected = reprojected keypoints so the rays are
drawn) and writes Drake's StaticHtml with the compact body encoding and, for comparison, with
Drake's own per-frame mesh messages.  Prints a markdown table.

    .venv/bin/python benchmarks/bench_view.py [--frames 300] [--body-faces 2500] [--out DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._util import machine, table  # noqa: E402
from prox_drake.io import ProxDataset  # noqa: E402
from prox_drake.viz import meshcat_view  # noqa: E402
from prox_drake.viz.samples import long_review, results_from_ground_truth  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--body-faces", type=int, default=2500)
    ap.add_argument("--scene-faces", type=int, default=30000)
    ap.add_argument("--out", type=Path, help="keep the HTML files here (default: a temporary folder)")
    ap.add_argument("--skip-full", action="store_true", help="skip the uncompressed (Drake messages) variant")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="bench_view_"))
    out = args.out or work
    out.mkdir(parents=True, exist_ok=True)
    ds = work / "syn"
    subprocess.run([sys.executable, str(ROOT / "programs" / "make_synthetic.py"), "--out", str(ds), "--seed", "7",
                    "--quick", "--no-depth", "--no-progress"], check=True, capture_output=True)
    rec = ProxDataset(ds).recordings()[0]
    results_from_ground_truth(ds, work / "res", rec)

    t0 = time.perf_counter()
    review = long_review(work / "res" / rec, n_frames=args.frames)
    t_bodies = time.perf_counter() - t0
    rows = []
    for compact in ([True] if args.skip_full else [True, False]):
        t0 = time.perf_counter()
        html, stats = meshcat_view.static_html(review, compact=compact, body_faces=args.body_faces,
                                               scene_faces=args.scene_faces)
        t_html = time.perf_counter() - t0
        path = out / f"review_{args.frames}_{'compact' if compact else 'drake'}.html"
        path.write_text(html)
        size = path.stat().st_size
        rows.append(["compact (uint16 + shared faces)" if compact else "Drake SetTriangleColorMesh per frame",
                     stats.n_frames, f"{stats.body_vertices} / {stats.body_faces}",
                     f"{stats.scene_vertices} / {stats.scene_faces}", f"{size / 1e6:.1f}",
                     f"{size / stats.n_frames / 1e3:.1f}", f"{t_html:.1f}", str(path)])
    print(f"# Review HTML size ({machine()})\n")
    print(f"{args.frames} posed bodies built in {t_bodies:.1f} s (body model forward, 13 718 vertices each).\n")
    print(table(["encoding", "frames", "body verts / faces", "scene verts / faces", "HTML MB", "kB / frame",
                 "build s", "file"], rows))


if __name__ == "__main__":
    main()
