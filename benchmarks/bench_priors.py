"""Priors and initialisation (issue #9): each prior or start step on/off, from the rest pose.

Every fit starts from the standing rest pose (the real-use start; ``fit/frame.py``
``initial_params``).  Rows switch one prior or initialisation step off (or to its
alternative) against the defaults; ``rgb`` rows isolate the priors (no scene), the ``prox``
row is the default scene fit.  Columns: PJE, V2V (no alignment), p.PJE, p.V2V (Procrustes
with scale), mm; the share of frames within 150 mm V2V and the V2V quartiles; and the checks of
the issue: fits whose root ended behind the camera, outside the scene box, or with a joint
component outside its range (counts; all must be 0).

Dataset: ``bench_fit.py``'s synthetic seed 2026 (not used by tests), 4 scenes x 20 frames.
Results are cached per row in ``.cache/bench/priors-s<seed>/<row>`` (resumed).
Run: ``.venv/bin/python benchmarks/bench_priors.py [--rows 'defaults|pose prior off'] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, table  # noqa: E402
from bench_fit import dataset  # noqa: E402
from bench_solvers import slug  # noqa: E402

from prox_drake.paths import cache_dir  # noqa: E402


def _stiffness(scale: float) -> tuple:
    from prox_drake.fit.config import STIFF_JOINTS

    return tuple((j, a, f * scale / 10.0) for j, a, f in STIFF_JOINTS)


# name: (mode, FitConfig changes, Stage changes applied to every stage)
ROWS = {
    "defaults (rgb)": ("rgb", {}, {}),
    "pose prior off": ("rgb", {}, {"pose_prior": 0.0}),
    "shape prior off": ("rgb", {}, {"shape_prior": 0.0}),
    "upright prior off": ("rgb", {}, {"upright_prior": 0.0}),
    "no seated start": ("rgb", {"start_poses": ("stand",)}, {}),
    "no front/back trial": ("rgb", {"orientation_flip_threshold": 0.0}, {}),
    "one pose-prior mode (stand)": ("rgb", {"pose_prior_modes": ("stand",)}, {}),
    "no arm-swap trial": ("rgb", {"swap_trial": False}, {}),
    "no joint stiffness (girdle, hinges)": ("rgb", {"pose_prior_stiffness": ()}, {}),
    "joint stiffness 3x": ("rgb", {"pose_prior_stiffness": _stiffness(3.0)}, {}),
    "joint stiffness 30x": ("rgb", {"pose_prior_stiffness": _stiffness(30.0)}, {}),
    "defaults (prox)": ("prox", {}, {}),
    "pose prior x2 in the last two stages": ("rgb", {}, {"by_stage": {"body fine": {"pose_prior": 100.0},
                                                                        "scene": {"pose_prior": 60.0}}}),
    "pose prior x2 in the last two stages (prox)": ("prox", {}, {"by_stage": {"body fine": {"pose_prior": 100.0},
                                                                               "scene": {"pose_prior": 60.0}}}),
}


def _config(name: str):
    from dataclasses import replace

    from prox_drake.fit.config import FitConfig, SolverConfig, default_stages

    mode, changes, stage_changes = ROWS[name]
    stage_changes = dict(stage_changes)
    per_stage = stage_changes.pop("by_stage", {})  # {stage name: changes} for single stages
    stages = tuple(replace(s, **stage_changes, **per_stage.get(s.name, {})) for s in default_stages())
    return FitConfig(mode=mode, solver=SolverConfig(name="gn"), stages=stages, **changes)


def run_row(args) -> str:
    name, root, out = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from prox_drake.body import load_body_model
    from prox_drake.fit.run import fit_recording
    from prox_drake.io import ProxDataset

    ds = ProxDataset(root)
    model = load_body_model("anny")
    for rec in ds.recordings():
        fit_recording(ds, rec, model, _config(name), out, progress=False)
    return name


def checks(root: Path, out: Path) -> dict:
    """Counts of fits ending behind the camera, outside the scene box, or outside a joint range."""
    from prox_drake.body import load_body_model
    from prox_drake.fit.frame import scene_box
    from prox_drake.fit.run import load_scene_for
    from prox_drake.io import ProxDataset, read_frame_result

    ds = ProxDataset(root)
    model = load_body_model("anny")
    limits = model.joint_limits
    index = {n: i for i, n in enumerate(model.joint_names)}
    behind = outside = beyond = 0
    for rec in ds.recordings():
        cam = ds.camera(ds.scene_of(rec))
        lo, hi = scene_box(load_scene_for(ds, ds.scene_of(rec), progress=False))
        for rdir in sorted((out / rec / "results").glob("*")):
            r = read_frame_result(out, rec, rdir.name)
            root_W = r.joints[0]
            behind += int(cam.R_WC[:, 2] @ (root_W - cam.p_WC) <= 0.0)
            outside += int(np.any(root_W < lo - 1e-6) or np.any(root_W > hi + 1e-6))
            pose = np.asarray(r.params["pose"])
            beyond += int(any(np.any(pose[index[j]] < lim[:, 0] - 1e-6) or np.any(pose[index[j]] > lim[:, 1] + 1e-6)
                              for j, lim in limits.items()))
    return {"behind": behind, "outside": outside, "beyond": beyond}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--rows", default="all", help="'all' or row names separated by |")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    root = dataset(args.seed, 20)
    rows = list(ROWS) if args.rows == "all" else [r.strip() for r in args.rows.split("|")]
    outdir = cache_dir("bench", f"priors-s{args.seed}")
    jobs = [(name, str(root), str(outdir / slug(name))) for name in rows]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        list(pool.map(run_row, jobs))
    from prox_drake.eval.evaluation import evaluate

    report = evaluate(root, {name: out for name, _, out in jobs}, use_scene=False)
    table_rows = []
    for name, _, out in jobs:
        m = report["methods"][name]
        s = m["summary"]
        v2v = np.array([f["v2v"] for rec in m["per_frame"].values() for f in rec.values() if f["v2v"] is not None])
        c = checks(Path(root), Path(out))
        q1, q2, q3 = np.percentile(v2v, [25, 50, 75])
        table_rows.append([
            name, ROWS[name][0], s["n_frames"], f"{s['pje']:.1f}", f"{s['v2v']:.1f}", f"{s['p_pje']:.1f}",
            f"{s['p_v2v']:.1f}", f"{100 * np.mean(v2v < 150):.0f} %", f"{q1:.0f} / {q2:.0f} / {q3:.0f}",
            c["behind"], c["outside"], c["beyond"],
        ])  # fmt: skip
    print(f"\nPriors and initialisation from the rest pose, synthetic seed {args.seed}, 4 scenes x 20 frames; "
          f"machine: {machine()}; wall {time.perf_counter() - t0:.0f} s")
    print(table(["configuration", "mode", "frames", "PJE", "V2V", "p.PJE", "p.V2V", "V2V<150", "V2V quartiles",
                 "behind camera", "outside scene box", "joint outside range"], table_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
