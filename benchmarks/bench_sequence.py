"""Sequence fitting benchmark: per-frame vs sequence fits on synthetic motions (issue 6).

Tables (printed as markdown, with the machine):

1. Per-frame (prox mode, Gauss-Newton) vs sequence (windows of 30 with 10 overlapping,
   started from the per-frame fits) on walk, sit_down and stand_up recordings of
   ``--frames`` frames each: PJE, V2V (mm), jitter (mean BODY_25 keypoint acceleration, m/s^2)
   beside the ground truth's own, foot skating (m/s), deepest penetration over all frames,
   share of frames deeper than 1 cm, seconds per frame (per-frame: its fit; sequence: the
   window solve per output frame, *plus* the per-frame fits it starts from in "total").
2. Scaling: the windowed sequence fit of the first T = 30, 60, 120, 240 frames of a long
   sit-down recording (each T in a fresh subprocess): wall time, time per frame, windows,
   the subprocess's peak resident memory (ru_maxrss) and its resident memory after every
   window (``/proc/self/status``; the peak mark is reset per window).  The recording's
   content changes along it (30 frames standing, a slow descent, seated), so a second table
   gives every window's seconds per solved frame in each T: the same window costs the same
   whatever T is when the cost is linear in T, and content shows as differences between
   windows.  Windows are independent programs, so memory should stay flat once T exceeds
   one window.
3. Missing detections: the same recordings with ``--missing`` (10 %) of the frames' keypoint
   files emptied (nobody detected); per-frame fitting cannot produce those frames, the
   sequence fit bridges them.  PJE over all frames and over the bridged frames alone.

Datasets (seed 3031 by default: not used by any test) and results are cached in
``.cache/bench/``; reruns resume.  Run: ``.venv/bin/python benchmarks/bench_sequence.py
[--frames 60] [--scaling 30,60,120,240] [--workers 2] [--skip scaling,missing]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, table  # noqa: E402

from prox_drake.paths import REPO_ROOT, cache_dir  # noqa: E402

ACTIONS = ("walk", "sit_down", "stand_up")
SCENES = "open_area,living_room,office"


def dataset(seed: int, frames: int, sequences: str = ",".join(ACTIONS), scenes: str = SCENES) -> Path:
    tag = "" if sequences == ",".join(ACTIONS) else "-" + sequences.replace(",", "_")
    root = cache_dir("bench") / f"seq-s{seed}-f{frames}{tag}"
    if not (root / "ground_truth").is_dir():
        cmd = [sys.executable, str(REPO_ROOT / "programs" / "make_synthetic.py"), "--out", str(root), "--seed",
               str(seed), "--scenes", scenes, "--frames", "0", "--sequences", sequences, "--sequence-frames",
               str(frames), "--no-depth", "--no-progress"]
        print("generating", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return root


def _config(window: int, overlap: int, candidates: str | None = None):
    from prox_drake.fit.config import FitConfig, SolverConfig
    from prox_drake.fit.sequence import SequenceConfig

    frame = FitConfig(mode="prox", solver=SolverConfig(name="gn"))
    seq = SequenceConfig(frame=frame, window=window, overlap=overlap)
    if candidates is not None:  # "none": the per-frame seed only; else tracked seeds ("forward,backward")
        seq = seq.with_(track_candidates=tuple(c for c in candidates.split(",") if c and c != "none"))
    return frame, seq


def run_job(job: dict, on_window=None) -> dict:
    """One recording: per-frame fits or a sequence fit (resumes cached results)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from prox_drake.body import load_body_model
    from prox_drake.fit.run import fit_recording
    from prox_drake.fit.run_sequence import fit_recording_sequence
    from prox_drake.io import ProxDataset

    ds = ProxDataset(job["root"])
    model = load_body_model("anny")
    frame, seq = _config(job["window"], job["overlap"], job.get("candidates"))
    t0 = time.perf_counter()
    if job["kind"] == "per_frame":
        s = fit_recording(ds, job["rec"], model, frame, job["out"], frames=job.get("frames"), progress=False)
    else:
        s = fit_recording_sequence(ds, job["rec"], model, seq, job["out"], frames=job.get("frames"), progress=False,
                                   init_results=job.get("init"), on_window=on_window)
    return {**job, "wall": time.perf_counter() - t0, "line": s.line()}


def _times(out: Path, rec: str) -> list[float]:
    from prox_drake.io import read_frame_result

    folder = out / rec / "results"
    return [read_frame_result(out, rec, p.name, with_pkl=False).time for p in sorted(folder.glob("*"))]


def _rows(root: Path, methods: dict[str, Path], per_frame_dir: Path | None = None, only: dict | None = None):
    """Evaluation rows per method and recording (+ all)."""
    from prox_drake.eval.evaluation import evaluate_method, load_scene_sdf
    from prox_drake.io import ProxDataset

    ds = ProxDataset(root)
    rows = []
    for name, out in methods.items():
        rep = evaluate_method(root, out, lambda s: load_scene_sdf(root, s))
        for rec in ds.recordings():
            pf = rep["per_frame"].get(rec, {})
            sq = rep["sequences"].get(rec, {})
            frames = list(pf) if only is None else [f for f in pf if f in only.get(rec, ())]
            if not frames:
                continue
            action = json.loads((root / "ground_truth" / rec / "meta.json").read_text())["action"]
            t = np.asarray(_times(out, rec))
            total = t
            if per_frame_dir is not None:  # the sequence starts from the per-frame fits
                total = t + np.median(_times(per_frame_dir, rec))
            mean = lambda k: float(np.mean([pf[f][k] for f in frames]))  # noqa: E731
            rows.append({
                "method": name, "action": action, "frames": len(frames), "pje": mean("pje"), "v2v": mean("v2v"),
                "jitter": sq.get("jitter"), "gt_jitter": sq.get("gt_jitter"), "skating": sq.get("skating"),
                "pen_max": max(pf[f]["pen_max_mm"] for f in frames),
                "deep": float(np.mean([pf[f]["pen_deep"] for f in frames])),
                "s_frame": float(np.mean(t)), "s_total": float(np.mean(total)),
                "missing": sum(m.startswith(rec + "/") for m in rep["missing"]),
            })  # fmt: skip
    return rows


def _fmt(rows, with_total=False, with_missing=False):
    out = []
    for r in rows:
        ratio = r["jitter"] / r["gt_jitter"] if r["jitter"] is not None and r["gt_jitter"] else float("nan")
        row = [r["method"], r["action"], r["frames"], f"{r['pje']:.1f}", f"{r['v2v']:.1f}",
               f"{r['jitter']:.2f}" if r["jitter"] is not None else "–",
               f"{r['gt_jitter']:.2f}" if r["gt_jitter"] is not None else "–", f"{ratio:.2f}",
               f"{r['skating']:.3f}" if r["skating"] is not None else "–", f"{r['pen_max']:.1f}",
               f"{100 * r['deep']:.0f} %", f"{r['s_frame']:.2f}"]
        if with_total:
            row.append(f"{r['s_total']:.2f}")
        if with_missing:
            row.append(r["missing"])
        out.append(row)
    return out


HEAD = ["method", "motion", "frames", "PJE mm", "V2V mm", "jitter m/s²", "GT jitter m/s²", "jitter/GT", "skating m/s",
        "pen. max mm", "frames >1 cm", "s/frame"]


def _pooled(rows, name):
    """An 'all' row pooled over the recordings of one method (means weighted by frames)."""
    rs = [r for r in rows if r["method"] == name]
    w = np.array([r["frames"] for r in rs], float)
    avg = lambda k: float(np.average([r[k] for r in rs], weights=w))  # noqa: E731
    opt = lambda k: (float(np.average([r[k] for r in rs], weights=w))  # noqa: E731
                     if all(r[k] is not None for r in rs) else None)
    return {"method": name, "action": "all", "frames": int(w.sum()), "pje": avg("pje"), "v2v": avg("v2v"),
            "jitter": opt("jitter"), "gt_jitter": opt("gt_jitter"), "skating": opt("skating"),
            "pen_max": max(r["pen_max"] for r in rs), "deep": avg("deep"), "s_frame": avg("s_frame"),
            "s_total": avg("s_total"), "missing": sum(r["missing"] for r in rs)}


def comparison(args, pool) -> None:
    root = dataset(args.seed, args.frames)
    from prox_drake.io import ProxDataset

    recs = ProxDataset(root).recordings()
    res = cache_dir("bench", f"seqres-s{args.seed}-f{args.frames}")
    pf, sq = res / "per_frame", res / f"sequence-w{args.window}-o{args.overlap}"
    base = {"root": str(root), "window": args.window, "overlap": args.overlap}
    t0 = time.perf_counter()
    list(pool.map(run_job, [{**base, "kind": "per_frame", "rec": r, "out": str(pf)} for r in recs]))
    list(pool.map(run_job, [{**base, "kind": "sequence", "rec": r, "out": str(sq), "init": str(pf)} for r in recs]))
    rows = _rows(root, {"per-frame": pf}) + _rows(root, {"sequence": sq}, per_frame_dir=pf)
    rows += [_pooled(rows, "per-frame"), _pooled(rows, "sequence")]
    print(f"\nPer-frame vs sequence on synthetic seed {args.seed}, {len(recs)} recordings x {args.frames} frames "
          f"(prox mode, GN; sequence: windows {args.window}/{args.overlap}, started from the per-frame fits); "
          f"machine: {machine()}; {args.workers} worker processes; wall {time.perf_counter() - t0:.0f} s")
    print(table(HEAD + ["s/frame incl. per-frame init"], _fmt(rows, with_total=True)))
    if args.json:
        _dump(args.json, "comparison", rows)


def missing(args, pool) -> None:
    root = dataset(args.seed, args.frames)
    from prox_drake.io import ProxDataset

    ds = ProxDataset(root)
    mroot = cache_dir("bench") / f"seq-s{args.seed}-f{args.frames}-missing{int(round(100 * args.missing))}"
    res = cache_dir("bench", f"seqres-s{args.seed}-f{args.frames}")
    pf = res / "per_frame"
    dropped: dict[str, list[str]] = {}
    rng = np.random.default_rng([args.seed, 6])
    for rec in ds.recordings():
        frames = ds.frames(rec)
        k = max(1, int(round(args.missing * len(frames))))
        dropped[rec] = sorted(frames[i] for i in rng.choice(len(frames), k, replace=False))
    if not (mroot / "keypoints").is_dir():
        mroot.mkdir(parents=True, exist_ok=True)
        for sub in os.listdir(root):
            if sub != "keypoints":
                (mroot / sub).symlink_to((root / sub).resolve())
        shutil.copytree(root / "keypoints", mroot / "keypoints.tmp")
        for rec, frames in dropped.items():
            for f in frames:  # nobody detected: OpenPose writes an empty people list
                path = ds.keypoints_path(rec, f)
                target = mroot / "keypoints.tmp" / path.relative_to(root / "keypoints")
                target.write_text(json.dumps({"version": 1.3, "people": []}))
        (mroot / "keypoints.tmp").rename(mroot / "keypoints")
    # The per-frame fits of the kept frames are the full dataset's; the dropped ones have none.
    pf_m = res / f"per_frame-missing{int(round(100 * args.missing))}"
    for rec in ds.recordings():
        for f in ds.frames(rec):
            link = pf_m / rec / "results" / f
            if f not in dropped[rec] and not link.exists() and (pf / rec / "results" / f).exists():
                link.parent.mkdir(parents=True, exist_ok=True)
                link.symlink_to((pf / rec / "results" / f).resolve())
    sq = res / f"sequence-missing{int(round(100 * args.missing))}-w{args.window}-o{args.overlap}"
    base = {"root": str(mroot), "window": args.window, "overlap": args.overlap}
    t0 = time.perf_counter()
    jobs = [{**base, "kind": "sequence", "rec": r, "out": str(sq), "init": str(pf_m)} for r in ds.recordings()]
    list(pool.map(run_job, jobs))
    rows = _rows(root, {"per-frame": pf_m}) + _rows(root, {"sequence": sq}, per_frame_dir=pf)
    rows += [_pooled(rows, "per-frame"), _pooled(rows, "sequence")]
    bridged = _rows(root, {"sequence, bridged frames only": sq}, only=dropped)
    from prox_drake.io import read_frame_result

    flagged = sum(bool(read_frame_result(sq, rec, f, with_pkl=False).metadata.get("bridged"))
                  for rec in dropped for f in dropped[rec])
    print(f"\nMissing detections: {100 * args.missing:.0f} % of the frames of each recording have no person "
          f"({sum(map(len, dropped.values()))} frames, {flagged} written and flagged bridged); per-frame fitting "
          f"has no result there ('missing'); machine: {machine()}; wall {time.perf_counter() - t0:.0f} s")
    print(table(HEAD + ["missing results"], _fmt(rows + bridged, with_missing=True)))
    if args.json:
        _dump(args.json, "missing", rows + bridged)


SCALING_CHILD = """
import json, resource, sys, time
sys.path.insert(0, {bench!r})
import bench_sequence as B
t0 = time.perf_counter()
windows = []
B.reset_peak_rss()
def on_window(s, e, ks, ke, report, seconds):
    windows.append({{"start": s, "end": e, "kept": ke - ks, "seconds": seconds, "rounds": getattr(report, "rounds", 1),
                     "iterations": report.iterations, **B.rss_mb()}})
    B.reset_peak_rss()
out = B.run_job({job!r}, on_window=on_window)
print(json.dumps({{"wall": time.perf_counter() - t0, "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "line": out["line"], "windows": windows}}))
"""


def rss_mb() -> dict:
    """Current resident memory and its peak since the last ``reset_peak_rss`` (MB, Linux)."""
    out = {}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(("VmRSS", "VmHWM")):
                    key, value = line.split(":")
                    out[{"VmRSS": "rss_mb", "VmHWM": "peak_mb"}[key]] = int(value.split()[0]) / 1024
    except OSError:
        pass
    return out


def reset_peak_rss() -> None:
    """Reset the kernel's peak-RSS mark of this process (``/proc/self/clear_refs`` 5)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _scaling_one(args_tuple):
    job, bench = args_tuple
    code = SCALING_CHILD.format(bench=bench, job=job)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    if run.returncode != 0:
        raise RuntimeError(run.stderr[-2000:])
    return job, json.loads(run.stdout.strip().splitlines()[-1])


def _chunks(n: int, k: int) -> list[str]:
    """``k`` contiguous frame selections covering 0:n."""
    edges = np.linspace(0, n, max(k, 1) + 1).round().astype(int)
    return [f"{a}:{b}" for a, b in zip(edges[:-1], edges[1:]) if b > a]


def scaling(args, pool) -> None:
    """Sequence fits of the first T frames, each T in a fresh process, with time and memory per window.

    The recording's content changes along it (standing, then a slow descent, then seated), so
    s/frame over the first T frames mixes length with content; the per-window table shows
    what each window costs in every T (the same window takes the same time whatever T is, if
    the cost is linear in T), and memory after every window shows whether anything
    accumulates across windows.
    """
    sizes = [int(s) for s in args.scaling.split(",")]
    root = dataset(args.seed, max(sizes), "sit_down", "office")
    from prox_drake.fit.sequence import window_plan
    from prox_drake.io import ProxDataset

    rec = ProxDataset(root).recordings()[0]
    res = cache_dir("bench", f"seqres-s{args.seed}-f{max(sizes)}")
    pf = res / "per_frame"
    base = {"root": str(root), "window": args.window, "overlap": args.overlap, "rec": rec,
            "candidates": args.scaling_candidates}
    t0 = time.perf_counter()
    list(pool.map(run_job, [{**base, "kind": "per_frame", "out": str(pf), "frames": c}
                            for c in _chunks(max(sizes), args.workers)]))
    t_pf = time.perf_counter() - t0
    jobs = []
    for T_ in sorted(sizes, reverse=True):  # longest first: the pool then balances
        tag = "" if args.scaling_candidates is None else f"-c{args.scaling_candidates.replace(',', '_')}"
        out = res / f"scaling-T{T_}-w{args.window}-o{args.overlap}{tag}"
        if out.exists():
            shutil.rmtree(out)  # timed from scratch
        jobs.append(({**base, "kind": "sequence", "out": str(out), "frames": f"0:{T_}", "init": str(pf)},
                     str(Path(__file__).resolve().parent)))
    t0 = time.perf_counter()
    by_T = {int(job["frames"].split(":")[1]): r for job, r in pool.map(_scaling_one, jobs)}
    rows = []
    first = None
    for T_ in sizes:
        r = by_T[T_]
        per = r["wall"] / T_
        first = first or per
        w = r["windows"]
        solved = sum(x["end"] - x["start"] for x in w)
        win_s = sum(x["seconds"] for x in w)
        rss = [x.get("rss_mb", float("nan")) for x in w]
        rows.append([T_, len(window_plan(T_, args.window, args.overlap)), f"{r['wall']:.0f}", f"{per:.2f}",
                     f"{per / first:.2f}", f"{win_s / solved:.2f}", f"{r['maxrss_kb'] / 1024:.0f}",
                     f"{rss[0]:.0f}", f"{rss[-1]:.0f}", f"{max(rss) - rss[0]:+.0f}"])
    print(f"\nScaling: windowed sequence fit (windows {args.window}/{args.overlap}, from per-frame fits) of the first "
          f"T frames of a {max(sizes)}-frame sit-down (seed {args.seed}; window candidates: "
          f"{args.scaling_candidates or 'default'}), one fresh process per T "
          f"({args.workers} at a time; per-frame init fits {t_pf:.0f} s before); machine: {machine()}; "
          f"wall {time.perf_counter() - t0:.0f} s")
    print(table(["T", "windows", "wall s", "s/frame", "s/frame vs T=" + str(sizes[0]), "s per solved window frame",
                 "peak RSS MB", "RSS after window 1 MB", "RSS after last MB", "RSS growth after window 1 MB"], rows))
    # Per window: seconds per solved frame in each T, and the process's peak RSS in that window.
    keys = sorted({(x["start"], x["end"]) for r in by_T.values() for x in r["windows"]})
    wrows = []
    for s_, e_ in keys:
        row = [f"{s_}:{e_}"]
        for T_ in sizes:
            x = next((x for x in by_T[T_]["windows"] if (x["start"], x["end"]) == (s_, e_)), None)
            row.append("" if x is None else f"{x['seconds'] / (e_ - s_):.2f} ({x['rounds']}r, {x.get('peak_mb', 0):.0f})")
        wrows.append(row)
    print("\nPer window: seconds per solved frame (active-set rounds, peak RSS MB within the window), by T")
    print(table(["window"] + [f"T={T_}" for T_ in sizes], wrows))
    if args.json:
        _dump(args.json, "scaling", {"rows": [dict(zip(["T", "windows", "wall", "s_frame", "ratio", "s_window_frame",
                                                        "rss_mb", "rss_first", "rss_last", "rss_growth"], r))
                                              for r in rows], "windows": {str(k): v["windows"] for k, v in by_T.items()}})


def _dump(path: Path, key: str, value) -> None:
    data = json.loads(path.read_text()) if path.is_file() else {}
    data[key] = value
    path.write_text(json.dumps(data, indent=1, default=float))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=3031)
    p.add_argument("--frames", type=int, default=60, help="frames per recording (>= 60 for the acceptance)")
    p.add_argument("--window", type=int, default=30)
    p.add_argument("--overlap", type=int, default=10)
    p.add_argument("--scaling", default="30,60,120,240", help="sequence lengths T of the scaling table")
    p.add_argument("--missing", type=float, default=0.1, help="share of frames without a detection")
    p.add_argument("--scaling-candidates", default=None,
                   help="window tracked seeds for the scaling part (comma-separated forward/backward, 'none': the per-frame seed "
                        "only; default: SequenceConfig's)")
    p.add_argument("--skip", default="", help="comma-separated parts to skip: comparison, scaling, missing")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        if "comparison" not in skip:
            comparison(args, pool)
        if "missing" not in skip:
            missing(args, pool)
        if "scaling" not in skip:
            scaling(args, pool)
    return 0


if __name__ == "__main__":
    sys.exit(main())
