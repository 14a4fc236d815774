"""Batch throughput: frames per second of ``prox_drake.batch`` with 1 and 2 workers, local
process pool vs Ray (a local instance), on a small synthetic dataset.

Figures are end to end for ``run_batch`` (spawning/attaching workers, loading the body model in
each, fitting, writing results and the manifest); starting the Ray instance itself is timed
separately.  The median per-frame fit time comes from the manifest.  The dataset (seed 2027, one
living room, --frames still frames) is generated once into ``.cache/bench/`` and reused.

Run: ``.venv/bin/python benchmarks/bench_batch.py [--frames 8] [--mode rgb] [--chunk-size 2]
[--repeats 2]``.  The load average is printed: on a shared machine the figures are only as good
as the idle cores.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, table  # noqa: E402

from prox_drake.paths import cache_dir  # noqa: E402


def dataset(seed: int, frames: int) -> Path:
    from prox_drake.synth.generate import SynthConfig, generate

    root = cache_dir("bench") / f"batch-s{seed}-f{frames}"
    if not (root / "ground_truth").is_dir():
        shutil.rmtree(root, ignore_errors=True)
        print(f"generating {root}", flush=True)
        generate(SynthConfig.quick(root, seed=seed, frames=frames, depth=False, progress=False))
    return root


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--seed", type=int, default=2027)
    p.add_argument("--mode", default="rgb", choices=["rgb", "prox"])
    p.add_argument("--solver", default="gn")
    p.add_argument("--chunk-size", type=int, default=2)
    p.add_argument("--workers", default="1,2")
    p.add_argument("--executors", default="local,ray")
    p.add_argument("--repeats", type=int, default=1, help="runs per row; the fastest is reported (shared machines)")
    args = p.parse_args(argv)

    from prox_drake.batch import BatchSpec, make_executor, plan_tasks, read_manifest, run_batch
    from prox_drake.fit.config import FitConfig, SolverConfig
    from prox_drake.io import ProxDataset

    root = dataset(args.seed, args.frames)
    ds = ProxDataset(root)
    tasks = plan_tasks(ds, ds.recordings(), None, args.chunk_size)
    config = FitConfig(mode=args.mode, solver=SolverConfig(name=args.solver))
    rows = []
    for name in args.executors.split(","):
        for workers in [int(w) for w in args.workers.split(",")]:
            best = None
            for _ in range(args.repeats):
                out = Path(tempfile.mkdtemp(prefix=f"bench_batch_{name}{workers}_"))
                t0 = time.perf_counter()
                executor = make_executor(name, workers=workers)
                start = time.perf_counter() - t0
                try:
                    summary = run_batch(BatchSpec(str(root), str(out), config), tasks, executor, progress=False)
                finally:
                    executor.close()
                assert not summary.failed, summary.lines()
                records = read_manifest(out)["tasks"].values()
                per_frame = [s for r in records for s in r.get("frame_seconds", {}).values()]
                shutil.rmtree(out, ignore_errors=True)
                if best is None or summary.seconds < best[1].seconds:
                    best = (start, summary, per_frame)
            start, summary, per_frame = best
            rows.append([name, workers, summary.frames_fitted, f"{start:.1f}", f"{summary.seconds:.1f}",
                         f"{summary.fps:.2f}", f"{np.median(per_frame):.2f}"])
            print(rows[-1], flush=True)
    load = os.getloadavg()[0]
    print(f"\nBatch throughput, {args.mode} mode, solver {args.solver}, {len(tasks)} tasks of {args.chunk_size} frames "
          f"({ds.recordings()[0]}, seed {args.seed})")
    print(f"Machine: {machine()}; load average at the end {load:.1f}\n")
    print(table(["executor", "workers", "frames", "engine start s", "batch s", "frames/s", "median s/frame fit"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
