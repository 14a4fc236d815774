#!/usr/bin/env python
"""Before/after of the exact check on the scan (issue #17): prox-mode fits of a few frames.

For each recording's first ``--frames`` frames (or the 1-based ``--only`` indices) and each
variant -- "off" (``FitConfig.exact_check=False``) or "exact" (the default) -- fits the frame with the prox defaults and
prints one JSON line: deepest penetration on the scan (mm, re-measured on the final body),
success, the last stage's status, fit seconds and the check's seconds.  ``--json`` keeps all.

    .venv/bin/python benchmarks/bench_exact.py --dataset DIR --recordings A,B --frames 6 \\
        --variants off,exact [--only 2,4] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from prox_drake.body import load_body_model  # noqa: E402
from prox_drake.fit import frame as F  # noqa: E402
from prox_drake.fit.config import FitConfig  # noqa: E402
from prox_drake.fit.frame import fit_frame  # noqa: E402
from prox_drake.fit.run import frame_data, load_scene_for  # noqa: E402
from prox_drake.io import ProxDataset  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--recordings", required=True, help="comma-separated")
    ap.add_argument("--frames", type=int, default=6, help="first N frames of each recording")
    ap.add_argument("--only", default=None, help="1-based frame indices among those (comma-separated)")
    ap.add_argument("--variants", default="off,exact", help="comma-separated: off, exact")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ds = ProxDataset(args.dataset)
    model = load_body_model("anny")
    keep = None if args.only is None else {int(i) for i in args.only.split(",")}
    rows = []
    for rec in args.recordings.split(","):
        frames = [f for i, f in enumerate(ds.frames(rec)[: args.frames], 1) if keep is None or i in keep]
        scene_name = ds.scene_of(rec)
        camera = ds.camera(scene_name)
        t0 = time.perf_counter()
        scene = load_scene_for(ds, scene_name, progress=False)
        t1 = time.perf_counter()
        scene.exact  # noqa: B018  (build the tree once, timed)
        print(f"{rec}: scene {t1 - t0:.1f} s, exact tree {time.perf_counter() - t1:.2f} s, "
              f"{len(scene.mesh.faces)} faces", flush=True)
        for frame in frames:
            data = frame_data(ds, rec, frame, camera, scene, FitConfig(mode="prox"))
            for variant in args.variants.split(","):
                if variant not in ("off", "exact"):
                    ap.error(f"unknown variant {variant!r} (off, exact)")
                config = FitConfig(mode="prox", exact_check=variant != "off")
                t = time.perf_counter()
                fit = fit_frame(model, data, config)
                seconds = time.perf_counter() - t
                check = F.scan_check(model, fit.params, scene, config)
                row = dict(rec=rec, frame=frame, variant=variant, exact_mm=1e3 * check.depth, success=bool(fit.success),
                           status=fit.stages[-1][1].status, time=seconds, check_s=check.time)
                rows.append(row)
                print(json.dumps(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
