"""Frame-rate invariance of the sequence fit (issue #17 item 5): one synthetic walk at 30 fps and
the same walk at 10 fps (every third frame: its names' PROX timestamps are 0.1 s apart, so the
fit sees 10 fps exactly as a 10 fps recording), fitted per frame and as a sequence.

Printed (markdown, with the machine): per rate, PJE (mm) of the per-frame fits and of the
sequence fit (started from those per-frame fits, ``--track-candidates none``) on the common
frames (the 10 fps ones) and on all of the rate's frames, the sequence's keypoint jitter
(m/s^2, second difference over the rate's own time step) beside the truth's, and the mean
distance (mm, BODY_25 keypoints) between the 10 and the 30 fps sequence trajectories on the
common frames.  A last row fits the 10 fps frames with the former per-frame units (the 30 fps
weights per frame^-4 / frame^-2, the flip jump 0.15 m per frame, the smoothing 2 frames),
i.e. what a 10 fps recording got before time was in seconds.

Data and results are cached in ``.cache/bench/fps-*`` (reruns resume).  Run:
``.venv/bin/python benchmarks/bench_fps.py [--frames 30] [--seed 3031] [--action walk]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, table  # noqa: E402

from prox_drake.paths import REPO_ROOT, cache_dir  # noqa: E402


def dataset(seed: int, frames: int, action: str) -> Path:
    root = cache_dir("bench") / f"fps-s{seed}-f{frames}-{action}"
    if not (root / "ground_truth").is_dir():
        scene = "open_area" if action == "walk" else "living_room"
        cmd = [sys.executable, str(REPO_ROOT / "programs" / "make_synthetic.py"), "--out", str(root), "--seed",
               str(seed), "--scenes", scene, "--frames", "0", "--sequences", action, "--sequence-frames",
               str(frames), "--no-depth", "--no-progress", "--workers", "1"]
        print("generating", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return root


def former_units(seq, fps: float):
    """The SequenceConfig that reproduces the former per-frame units at ``fps``: a weight w per
    frame^-4 is w / fps^4 per s^-4 (w / fps^2 for the velocity), 0.15 m/frame is 0.15 fps m/s,
    2 frames are 2 / fps s."""
    h = 1.0 / fps
    return seq.with_(keypoint_accel=3e5 * h**4, pose_accel=30.0 * h**4, contact_static=3e3 * h**2,
                     init_jump=0.15 / h, init_sigma=2.0 * h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="frames at 30 fps (the 10 fps run has a third)")
    ap.add_argument("--seed", type=int, default=3031)
    ap.add_argument("--action", default="walk", choices=("walk", "sit_down", "stand_up"))
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from prox_drake.body import load_body_model
    from prox_drake.fit.config import FitConfig, SolverConfig
    from prox_drake.fit.run import fit_recording
    from prox_drake.fit.run_sequence import fit_recording_sequence
    from prox_drake.fit.sequence import SequenceConfig
    from prox_drake.io import ProxDataset, read_frame_result
    from prox_drake.io.dataset import frame_times

    root = dataset(args.seed, args.frames, args.action)
    ds = ProxDataset(root)
    rec = ds.recordings()[0]
    names = ds.frames(rec)
    model = load_body_model("anny")
    frame = FitConfig(mode="prox", solver=SolverConfig(name="gn"))
    seq = SequenceConfig(frame=frame, track_candidates=())
    out = root.parent / f"{root.name}-results"
    runs = {  # label -> (frames spec, config)
        "30 fps": (None, seq),
        "10 fps": ("0::3", seq),
        "10 fps, former per-frame units": ("0::3", former_units(seq, 10.0)),
    }
    walls = {}
    t0 = time.perf_counter()
    pf = fit_recording(ds, rec, model, frame, out / "per_frame", progress=False)
    walls["per frame"] = time.perf_counter() - t0
    print("per frame:", pf.line(), flush=True)
    dirs = {}
    for label, (spec, cfg) in runs.items():
        d = out / label.replace(" ", "_").replace(",", "")
        t0 = time.perf_counter()
        s = fit_recording_sequence(ds, rec, model, cfg, d, frames=spec, progress=False,
                                   init_results=out / "per_frame")
        walls[label] = time.perf_counter() - t0
        dirs[label] = d
        print(f"{label}:", s.line(), flush=True)

    gt = {f: np.load(root / "ground_truth" / rec / f"{f}.npz")["keypoints"] for f in names}
    common = names[::3]

    def kp(d, frames):
        return np.stack([read_frame_result(d, rec, f, with_pkl=False).keypoints for f in frames]).astype(float)

    def pje(d, frames):
        return float(np.linalg.norm(kp(d, frames) - np.stack([gt[f] for f in frames]), axis=-1).mean() * 1000)

    def jitter(K, h):
        return float(np.linalg.norm(K[2:] - 2 * K[1:-1] + K[:-2], axis=-1).mean() / h**2)

    h30, h10 = np.diff(frame_times(names)).mean(), np.diff(frame_times(common)).mean()
    gap = np.linalg.norm(kp(dirs["10 fps"], common) - kp(dirs["30 fps"], common), axis=-1).mean(axis=1) * 1000
    gap_old = np.linalg.norm(kp(dirs["10 fps, former per-frame units"], common) - kp(dirs["30 fps"], common),
                             axis=-1).mean(axis=1) * 1000
    rows = []
    for label, frames, h in (("30 fps", names, h30), ("10 fps", common, h10),
                             ("10 fps, former per-frame units", common, h10)):
        K = kp(dirs[label], frames)
        G = np.stack([gt[f] for f in frames])
        rows.append([label, len(frames), f"{pje(out / 'per_frame', common):.1f}", f"{pje(dirs[label], common):.1f}",
                     f"{pje(out / 'per_frame', frames):.1f}", f"{pje(dirs[label], frames):.1f}",
                     f"{jitter(K, h):.2f}", f"{jitter(G, h):.2f}",
                     "–" if label == "30 fps" else f"{(gap if label == '10 fps' else gap_old).mean():.1f} "
                                                   f"(max {(gap if label == '10 fps' else gap_old).max():.1f})",
                     f"{walls[label]:.0f}"])
    print()
    print(f"Machine: {machine()}")
    print(f"Synthetic {args.action} (seed {args.seed}), {len(names)} frames at 30 fps; 10 fps = every third frame "
          f"({len(common)} frames). Per-frame fits: {walls['per frame']:.0f} s for the {len(names)} frames.")
    print()
    print(table(["run", "frames", "per-frame PJE (common)", "sequence PJE (common)", "per-frame PJE (all)",
                 "sequence PJE (all)", "seq. jitter m/s²", "GT jitter m/s²", "gap to 30 fps seq. mm",
                 "seq. wall s"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
