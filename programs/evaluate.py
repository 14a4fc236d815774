"""Evaluate fitted bodies: against ground truth (PJE, V2V, p.PJE, p.V2V in mm) when the dataset has
it, and always the physical metrics (penetration, contact, jitter, foot skating).

Usage:
    python programs/evaluate.py --results OUT [--results OUT2 ...] [--method NAME ...]
        [--dataset DIR] [--json FILE] [--plots DIR] [--no-scene] [--no-ground-truth] [--fps 30]
    (--results A B --method a b also works)

Results are read from OUT/<rec>/results/<frame>/000.npz.  The dataset defaults to the one
named in OUT/<rec>/config.json ("dataset"); its sdf/ gives the scene metrics.  With
DIR/ground_truth/<rec>/<frame>.npz the frames with ground truth are evaluated for accuracy
too; without (PROX's qualitative recordings) every result frame gets the physical metrics.
Jitter and skating are reported only over runs of consecutive frames ("n/a (frames not
consecutive)" otherwise).  Prints a markdown table, one row per method; --json writes the full
report (summary, per frame, per sequence); --plots DIR writes PNGs to DIR/<rec>/ (per_frame.png,
per_joint.png, costs.png).  See prox_drake/eval/evaluation.py for the conventions.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from prox_drake.cli import EXIT_CODES_EPILOG, run_main  # noqa: E402
from prox_drake.cli_config import parse_args  # noqa: E402
from prox_drake.errors import InputError  # noqa: E402
from prox_drake.eval.evaluation import evaluate, markdown_table  # noqa: E402
from prox_drake.paths import atomic_write_json  # noqa: E402


def dataset_from_results(results: list[Path]) -> Path:
    """The dataset named in the first ``<results>/<rec>/config.json`` that has one."""
    for folder in results:
        for config in sorted(Path(folder).glob("*/config.json")):
            try:
                dataset = json.loads(config.read_text()).get("dataset")
            except (OSError, ValueError, AttributeError) as exc:
                raise InputError(config, f"cannot read run configuration ({exc})") from None
            if dataset:
                return Path(dataset)
    raise InputError(results[0], "no <rec>/config.json names the dataset; pass --dataset")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog="\n\n".join(__doc__.split("\n\n")[1:] + [EXIT_CODES_EPILOG]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", required=True, action="extend", nargs="+", type=Path,
                        help="results folder(s); repeatable")
    parser.add_argument("--dataset", type=Path, default=None,
                        help="dataset folder (sdf/, optional ground_truth/; default: from OUT/<rec>/config.json)")
    parser.add_argument("--method", action="extend", nargs="+", default=None,
                        help="display name per --results folder, in order (default: folder names)")
    parser.add_argument("--json", type=Path, default=None, help="write the full report to this JSON file")
    parser.add_argument("--plots", type=Path, default=None, help="write PNG figures to DIR/<rec>/*.png")
    parser.add_argument("--no-scene", action="store_true", help="skip SDF-based metrics (penetration, contact)")
    parser.add_argument("--no-ground-truth", action="store_true",
                        help="physical metrics only, even where the dataset has ground truth")
    parser.add_argument("--fps", type=float, default=30.0,
                        help="frame rate of the recordings when frame names carry no timestamps (default 30)")
    return run_main(lambda: _run(parse_args(parser, argv)))  # parse_args: with --config FILE


def _run(args) -> int:
    names = args.method or [p.name for p in args.results]
    if len(names) != len(args.results):
        raise InputError(None, f"{len(names)} --method names for {len(args.results)} --results folders")
    if len(set(names)) != len(names):
        raise InputError(None, f"method names must be distinct, got {names}")
    for folder in args.results:
        if not folder.is_dir():
            raise InputError(folder, "results folder not found")
    dataset = args.dataset
    if dataset is None:
        try:
            dataset = dataset_from_results(args.results)
        except InputError:
            if not args.no_scene:  # the scene metrics need it; jitter alone does not
                raise
    if dataset is not None and not dataset.is_dir():
        raise InputError(dataset, "dataset folder not found")
    report = evaluate(dataset, dict(zip(names, args.results)), use_scene=not args.no_scene, fps=args.fps,
                      ground_truth=False if args.no_ground_truth else None)
    if args.json is not None:
        atomic_write_json(args.json, report)
    plots = []
    if args.plots is not None:
        from prox_drake.eval.plots import write_plots

        plots = write_plots(report, args.plots)
    if not any(m["ground_truth"] for m in report["methods"].values()):
        print(f"no ground truth{f' in {dataset}' if dataset else ''}: physical metrics only")
    print(markdown_table(report))
    if plots:
        print(f"{len(plots)} figures -> {args.plots}/<rec>/")
    for name, method in report["methods"].items():
        if method["missing"] or method["errors"]:
            print(f"{name}: {len(method['missing'])} frames without result, {len(method['errors'])} unreadable",
                  file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
