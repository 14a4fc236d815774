"""Command line of ``programs/fit_batch.py`` (argument parsing and the one-screen report)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from prox_drake.cli import EXIT_FAILED_FRAMES, EXIT_OK, run_main
from prox_drake.cli_config import parse_args as parse_with_config
from prox_drake.cli_config import section
from prox_drake.errors import InputError
from prox_drake.fit.config import SOLVERS, FitConfig

DESCRIPTION = """Fit a whole PROX-layout dataset in parallel: on a local process pool or a Ray cluster.

Examples:
    python programs/fit_batch.py --dataset DIR --out OUT --mode prox --workers 2
    python programs/fit_batch.py --dataset PROX --out /shared/out --executor ray --address auto
    python programs/fit_batch.py --dataset DIR --out OUT --recording SynOffice_00001_01 --frames 0:100

The work is split into tasks of --chunk-size consecutive frames of one recording.  Results go to
OUT/<recording>/results/<frame>/000.npz (+ meshes/), as programs/fit.py writes them; progress is
in OUT/batch_manifest.json, rewritten after every task.  Rerunning the same command redoes only
unfinished work: frames with results are skipped, stale temporary files removed.  A frame that
fails (bad input, an error in the fit, an implausible result) is reported with its reason in the
manifest (its task's frame_errors) and gets OUT/<recording>/results/<frame>/000.failed.json; the
task's other frames are kept, and reruns skip it unless --retry-failed.  A task failing as a
whole is retried --retries times, then reported.  One run per output folder at a time.

--config FILE.yaml gives the options and the full per-frame settings (section fit:, e.g. a preset
from configs/); flags on the command line override it.

Exit status: 0 all done; 1 some frames or tasks failed (now or in an earlier run, not retried);
2 bad usage or input (or OUT holds results of a differently configured run), or an OS error such
as an unwritable or full --out (one line 'error: ...'); 130 interrupted.
"""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=DESCRIPTION.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=DESCRIPTION.split("\n", 1)[1].strip())  # the rest: the first line once
    p.add_argument("--dataset", type=Path, required=True, help="PROX-layout dataset folder")
    p.add_argument("--out", type=Path, required=True, help="results folder (shared by all workers)")
    p.add_argument("--recording", nargs="+", default=["all"], help="recording name(s), or 'all'")
    p.add_argument("--frames", default=None, help="'a:b[:step]' (0-based) or 'name1,name2' per recording")
    p.add_argument("--mode", choices=["rgb", "prox", "smplifyd", "proxd"], default="prox")
    p.add_argument("--solver", choices=list(SOLVERS), default="gn",
                   help="gn (default: Gauss-Newton SQP, hard scene rows), gn+snopt / gn+ipopt (then a short "
                        "SNOPT / IPOPT polish), snopt, ipopt, lbfgs (penalty baseline)")
    p.add_argument("--penetration", choices=["constraint", "penalty"], default="constraint")
    p.add_argument("--body", choices=["anny", "smplx"], default="anny")
    p.add_argument("--model-path", type=Path, default=None, help="SMPL-X model file (--body smplx)")
    p.add_argument("--chunk-size", type=int, default=20, help="frames per task (default 20)")
    p.add_argument("--executor", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=int, default=None,
                   help="local: processes (default: CPU count); ray without --address: CPUs of the local instance")
    p.add_argument("--address", default=None,
                   help="Ray cluster address ('auto': the cluster this machine belongs to); default: a local instance")
    p.add_argument("--retries", type=int, default=2, help="retries of a failed task (default 2)")
    p.add_argument("--retry-failed", action="store_true",
                   help="refit frames that failed in an earlier run, and results whose solver did not succeed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return parse_with_config(p, argv, sections={"fit": FitConfig}, aliases={"model": "body"})


def main(argv=None) -> int:
    return run_main(lambda: _run(parse_args(argv), argv))  # a bad --config file is an error line too


def _run(args, argv) -> int:
    from prox_drake.batch.driver import plan_tasks, run_batch
    from prox_drake.batch.executors import make_executor
    from prox_drake.batch.tasks import BatchSpec
    from prox_drake.io import ProxDataset

    if args.chunk_size < 1 or args.retries < 0 or (args.workers is not None and args.workers < 1):
        raise ValueError("--chunk-size and --workers must be >= 1, --retries >= 0")
    if args.executor == "local" and args.address:
        raise ValueError("--address needs --executor ray")
    if args.body == "smplx" and args.model_path is None:
        raise ValueError("--body smplx needs --model-path to the SMPL-X file")
    if args.out.exists() and not args.out.is_dir():
        raise InputError(args.out, "--out is not a folder")
    dataset = ProxDataset(args.dataset)
    recordings = dataset.recordings() if args.recording == ["all"] else args.recording
    if not recordings:
        raise InputError(args.dataset, "no recordings (neither recordings/ nor keypoints/ has a folder)")
    tasks = plan_tasks(dataset, recordings, args.frames, args.chunk_size)
    config = section(args, "fit", FitConfig, {"mode": "mode", "solver.name": "solver", "penetration": "penetration"})
    spec = BatchSpec(dataset=str(args.dataset.resolve()), out=str(args.out.resolve()), config=config,
                     body=args.body, model_path=str(args.model_path.resolve()) if args.model_path else None,
                     retry_failed=args.retry_failed)
    try:
        executor = make_executor(args.executor, workers=args.workers, address=args.address)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ... for a bad address
        print(f"error: cannot start the {args.executor} executor: {exc}", file=sys.stderr)
        return 2
    try:
        summary = run_batch(spec, tasks, executor, retries=args.retries, progress=not args.quiet,
                            header={"argv": list(sys.argv if argv is None else argv), "chunk_size": args.chunk_size})
    finally:  # a refusal (InputError: OUT holds another configuration's results) is run_main's line
        executor.close()
    for line in summary.lines():
        print(line)
    print(f"manifest: {args.out / 'batch_manifest.json'}")
    return EXIT_FAILED_FRAMES if summary.failed else EXIT_OK
