"""Fit bodies to a PROX-layout dataset: per frame (default) in rgb, prox, smplifyd or proxd mode.

With --sequence each recording is fitted as one trajectory in overlapping windows (one shape,
temporal smoothness, static contacts; frames without a detection are bridged), with the same
outputs and resume behaviour.

Examples:
    python programs/fit.py --dataset DIR --recording SynOffice_00001_01 --mode prox --out OUT
    python programs/fit.py --dataset DIR --recording all --frames 0:20 --solver ipopt --out OUT
    python programs/fit.py --dataset DIR --recording SynOpenArea_00001_01 --sequence --out OUT
    python programs/fit.py --dataset PROX --recording N3Office_00034_01 --body smplx \\
        --model-path SMPLX_MALE.npz --out OUT

Results go to OUT/<recording>/results/<frame>/000.npz (+ meshes/<frame>/000.ply) with the run
configuration in OUT/<recording>/config.json; frames already written are skipped unless
--overwrite.  A frame that fails (bad input, an error in the fit, an implausible result) is
reported with its reason, gets OUT/<recording>/results/<frame>/000.failed.json instead of a
result, and the run goes on; reruns skip it unless --retry-failed.  Per-frame status:
OUT/<recording>/run_manifest.json.  One run per output recording folder at a time (a second
one is refused).  A rerun into a folder whose results were fitted with a different
configuration is refused unless --overwrite.

--config FILE.yaml (or .json) gives options (top-level keys: dataset, recording, mode, frames, ...)
and the full per-frame / sequence settings (sections fit: FitConfig, sequence: SequenceConfig);
command-line flags override it.  Presets per mode are in configs/; a run's config.json replays it:
    python programs/fit.py --config configs/proxd.yaml --dataset DIR --recording REC --out OUT
    python programs/fit.py --config OUT/REC/config.json --out OUT2

Exit status: 0 all selected frames done; 1 some frames failed (now or in an earlier run, not
retried); 2 bad usage or input, or an OS error such as an unwritable or full --out (one line
'error: ...'); 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from prox_drake.cli import EXIT_FAILED_FRAMES, EXIT_OK, run_main
from prox_drake.cli_config import parse_args as parse_with_config
from prox_drake.cli_config import section
from prox_drake.errors import InputError
from prox_drake.fit.config import SOLVERS, FitConfig
from prox_drake.io.keypoint_formats import FORMATS as KEYPOINT_FORMATS


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n", 1)[1].strip())  # the rest: once each
    p.add_argument("--dataset", type=Path, required=True, help="PROX-layout dataset folder")
    p.add_argument("--recording", nargs="+", default=["all"], help="recording name(s), or 'all'")
    p.add_argument("--mode", choices=["rgb", "prox", "smplifyd", "proxd"], default="prox")
    p.add_argument("--out", type=Path, required=True, help="results folder")
    p.add_argument("--frames", default=None, help="'a:b[:step]' (0-based) or 'name1,name2' (default: all)")
    p.add_argument("--solver", choices=list(SOLVERS), default="gn",
                   help="gn (default: Gauss-Newton SQP, hard scene rows), gn+snopt / gn+ipopt (then a short "
                        "SNOPT / IPOPT polish), snopt, ipopt, lbfgs (penalty baseline)")
    p.add_argument("--penetration", choices=["constraint", "penalty"], default="constraint",
                   help="non-penetration as hard constraints (default) or as a PROX-style penalty")
    p.add_argument("--self-penetration", choices=["constraint", "penalty", "off"], default="off",
                   help="skeleton-sphere self-penetration (default off, as benchmarked)")
    p.add_argument("--body", choices=["anny", "smplx"], default="anny")
    p.add_argument("--model-path", type=Path, default=None, help="SMPL-X model file (--body smplx)")
    p.add_argument("--keypoint-format", choices=("auto",) + KEYPOINT_FORMATS, default="auto",
                   help="keypoint files' format, mapped onto BODY_25 (default auto: detected per file; OpenPose "
                        "BODY_25 / BODY_25B, COCO-17 / COCO-WholeBody / MPII-16 as COCO results or MMPose JSON)")
    p.add_argument("--overwrite", action="store_true", help="refit frames that already have results")
    p.add_argument("--retry-failed", action="store_true",
                   help="refit frames that failed in an earlier run, and results whose solver did not succeed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--sequence", action="store_true",
                   help="fit each recording as a sequence (windows and the per-frame tracking that seeds them are "
                        "solved by --solver: one program per window)")
    p.add_argument("--window", type=int, default=30, help="--sequence: window length in frames")
    p.add_argument("--overlap", type=int, default=10, help="--sequence: frames shared by neighbouring windows")
    p.add_argument("--fps", type=float, default=30.0,
                   help="--sequence: frame rate (Hz) of recordings whose frame names carry no PROX timestamps "
                        "(time = frame number / fps; with timestamps, the nominal rate; default 30)")
    p.add_argument("--iterations", type=int, default=15,
                   help="--sequence: Gauss-Newton iterations per window and active-set round")
    p.add_argument("--init-results", type=Path, default=None,
                   help="--sequence: start from these per-frame results (default: tracking)")
    p.add_argument("--track-candidates", default="forward,backward",
                   help="--sequence with --init-results: tracked seeds each window is also solved from, "
                        "comma-separated ('forward', 'backward'; 'none': the per-frame seed alone; default: both)")
    return parse_with_config(p, argv, sections={"fit": FitConfig, "sequence": "prox_drake.fit.sequence:SequenceConfig"},
                             aliases={"model": "body"})


def main(argv=None) -> int:
    return run_main(lambda: _run(parse_args(argv), argv))  # a bad --config file is an error line too


def _run(args, argv) -> int:
    from prox_drake.body import load_body_model
    from prox_drake.fit.run import fit_recording, select_frames
    from prox_drake.io import ProxDataset

    dataset = ProxDataset(args.dataset, keypoint_format=args.keypoint_format)
    recordings = dataset.recordings() if args.recording == ["all"] else args.recording
    unknown = [r for r in recordings if r not in dataset.recordings()]
    if unknown:
        raise InputError(args.dataset, f"no recording named {', '.join(unknown)}")
    if not recordings:
        raise InputError(args.dataset, "no recordings (neither recordings/ nor keypoints/ has a folder)")
    if args.out.exists() and not args.out.is_dir():
        raise InputError(args.out, "--out is not a folder")
    for rec in recordings:  # a bad --frames or frame name is an error before anything is loaded or fitted
        select_frames(dataset.frames(rec), args.frames)
    model = load_body_model(args.body, model_path=args.model_path)
    config = section(args, "fit", FitConfig, {"mode": "mode", "solver.name": "solver",
                                              "penetration": "penetration", "self_penetration": "self_penetration"})
    header = {"argv": list(sys.argv if argv is None else argv)}
    failed = 0
    if args.sequence:
        from prox_drake.fit.run_sequence import fit_recording_sequence
        from prox_drake.fit.sequence import SequenceConfig

        def tracks(text):
            return tuple(t.strip() for t in text.split(",") if t.strip() not in ("", "none"))

        seq_config = section(args, "sequence", SequenceConfig, {
            "window": "window", "overlap": "overlap", "iterations": "iterations", "fps": "fps",
            "track_candidates": ("track_candidates", tracks)}, frame=config)
    for rec in recordings:
        if args.sequence:
            summary = fit_recording_sequence(dataset, rec, model, seq_config, args.out, frames=args.frames,
                                             overwrite=args.overwrite, progress=not args.quiet,
                                             init_results=args.init_results, retry_failed=args.retry_failed,
                                             header=header)
        else:
            summary = fit_recording(dataset, rec, model, config, args.out, frames=args.frames,
                                    overwrite=args.overwrite, progress=not args.quiet,
                                    retry_failed=args.retry_failed, header=header)
        print(summary.line())
        for frame, why in summary.failed:
            print(f"  failed {frame}: {why}")
        if summary.failed_before:
            print(f"  {len(summary.failed_before)} frame(s) failed in an earlier run (--retry-failed refits them; "
                  f"reasons in {args.out / rec / 'run_manifest.json'})")
        failed += len(summary.failed) + len(summary.failed_before)
    return EXIT_FAILED_FRAMES if failed else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
