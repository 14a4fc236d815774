"""Solver paths side by side (issue #10): the same synthetic frames through every solver, prox mode.

Rows: Gauss-Newton SQP (``gn``: Levenberg-Marquardt steps whose QPs keep the linearised SDF
rows hard), Gauss-Newton followed by a short SNOPT or IPOPT polish of the last stage
(``gn+snopt``, ``gn+ipopt``), SNOPT alone (tolerances 1e-4 / 1e-5, warm-started stage to
stage), IPOPT alone, and the PROX-style penalty baseline (every term a cost, penetration a
squared hinge, scipy L-BFGS-B).  Columns: median and 90th-percentile wall time per frame,
final objective (the last stage's cost terms that every row shares, i.e. without the
penalty's own penetration cost; median over frames), max penetration and the share of frames
deeper than 1 cm, PJE / V2V (mm), failures (the solver not reporting success or ending
infeasible; the result is still written and evaluated) and skipped frames (no person
detected: nothing to fit).

The dataset is ``bench_fit.py``'s (seed 2026: not used by tests), generated once into
``.cache/bench/``; results go to ``.cache/bench/solvers-s<seed>/<row>`` and are resumed, so an
interrupted run continues.  Wall times depend on what else the machine runs: ``--timing ROW``
re-fits that row alone into a fresh folder (one process) for the speed figure.

Run: ``.venv/bin/python benchmarks/bench_solvers.py [--frames 0:11] [--rows 'gn|snopt']
[--workers 2] [--timing gn]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, table  # noqa: E402
from bench_fit import dataset  # noqa: E402

from prox_drake.paths import cache_dir  # noqa: E402

ROWS = {  # name: (solver, penetration)
    "gn": ("gn", "constraint"),
    "gn+snopt": ("gn+snopt", "constraint"),
    "gn+ipopt": ("gn+ipopt", "constraint"),
    "snopt": ("snopt", "constraint"),
    "ipopt": ("ipopt", "constraint"),
    "penalty L-BFGS": ("lbfgs", "penalty"),
}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def run_row(args) -> tuple[str, list]:
    name, root, out, frames = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from prox_drake.body import load_body_model
    from prox_drake.fit.config import FitConfig, SolverConfig
    from prox_drake.fit.run import fit_recording
    from prox_drake.io import ProxDataset

    solver, penetration = ROWS[name]
    config = FitConfig(mode="prox", penetration=penetration, solver=SolverConfig(name=solver))
    ds = ProxDataset(root)
    model = load_body_model("anny")
    failed = []
    for rec in ds.recordings():
        summary = fit_recording(ds, rec, model, config, out, frames=frames, progress=False)
        failed += [f"{rec}/{frame}: {why}" for frame, why in summary.failed]
    return name, failed


def row_stats(out: Path) -> dict:
    """Per-frame times, shared-term objectives and success flags read back from the results."""
    from prox_drake.io import read_frame_result

    times, objective, failed, iterations = [], [], 0, []
    for rdir in sorted(out.glob("*/results/*")):
        r = read_frame_result(out, rdir.parent.parent.name, rdir.name)
        times.append(r.time)
        stages = json.loads(r.metadata.get("stages_json", "[]"))
        final = [s for s in stages if s.get("max_violation", 0.0) <= 1e-3] or stages
        terms = final[-1]["cost_terms"] if final else {}
        objective.append(sum(v for k, v in terms.items() if "penetration" not in k))
        iterations.append(sum(max(int(s.get("iterations", 0)), 0) for s in stages))
        failed += int(not r.metadata.get("success", True))
    return {"times": times, "objective": objective, "failed": failed, "iterations": iterations}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--frames", default="0:11", help="frames per recording (4 recordings)")
    p.add_argument("--rows", default="all", help="'all' or row names separated by |")
    p.add_argument("--ipopt-frames", default="0:2",
                   help="frames per recording for the IPOPT-alone row (~2 min per frame on 2 cores)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--timing", default=None, help="re-fit this row alone into a fresh folder and report its times")
    p.add_argument("--report-only", action="store_true",
                   help="fit nothing: tabulate the results already written (frames without one count as unfinished)")
    args = p.parse_args(argv)
    root = dataset(args.seed, 20)
    rows = list(ROWS) if args.rows == "all" else [r.strip() for r in args.rows.split("|")]
    outdir = cache_dir("bench", f"solvers-s{args.seed}")
    jobs = [(name, str(root), str(outdir / slug(name)), args.ipopt_frames if name == "ipopt" else args.frames)
            for name in rows]
    if args.timing:
        timing_out = outdir / f"timing-{slug(args.timing)}"
        shutil.rmtree(timing_out, ignore_errors=True)
        jobs = [(args.timing, str(root), str(timing_out), args.frames)]
        rows = [args.timing]
    t0 = time.perf_counter()
    if args.report_only:
        skipped = {name: [] for name in rows}
    elif len(jobs) == 1 or args.workers == 1:
        skipped = dict(run_row(job) for job in jobs)
    else:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            skipped = dict(pool.map(run_row, jobs))
    from prox_drake.eval.evaluation import evaluate

    report = evaluate(root, {name: out for name, _, out, _ in jobs}, use_scene=True)
    table_rows = []
    for name, _, out, _ in jobs:
        s = report["methods"][name]["summary"]
        st = row_stats(Path(out))
        t = np.asarray(st["times"])
        table_rows.append([
            name, s["n_frames"], f"{np.median(t):.2f}", f"{np.percentile(t, 90):.2f}",
            f"{np.median(st['objective']):.1f}", f"{np.median(st['iterations']):.0f}", f"{s['pje']:.1f}",
            f"{s['v2v']:.1f}", f"{s['p_v2v']:.1f}", f"{s['pen_max_mm']:.1f}", f"{100 * s['pen_deep_share']:.0f} %",
            st["failed"], len(skipped[name]),
        ])  # fmt: skip
    print(f"\nSolver paths, prox mode, synthetic seed {args.seed}, frames {args.frames} of each of 4 recordings "
          f"(ipopt: {args.ipopt_frames}); "
          f"machine: {machine()}; {min(args.workers, len(jobs))} worker process(es); "
          f"wall {time.perf_counter() - t0:.0f} s")
    print(table(["solver", "frames", "median s", "p90 s", "objective (median)", "iterations (median)", "PJE",
                 "V2V", "p.V2V", "pen. max mm", "frames >1 cm", "failures", "skipped"], table_rows))
    for name in rows:
        for line in sorted(set(skipped[name])):
            print(f"  {name} skipped {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
