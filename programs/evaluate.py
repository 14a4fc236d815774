"""Evaluate fitted bodies against ground truth: PJE, V2V, p.PJE, p.V2V (mm), penetration,
contact, jitter and foot skating.

Usage:
    python programs/evaluate.py --dataset DIR --results OUT [--results OUT2 ...]
        [--method NAME ...] --json FILE [--no-scene] [--fps 30]
    (--results A B --method a b also works)

Ground truth is read from DIR/ground_truth/<rec>/<frame>.npz, results from
OUT/<rec>/results/<frame>/000.npz.  Writes the full report (summary, per frame, per
sequence) to FILE and prints a markdown table, one row per method.  See
prox_drake/eval/evaluation.py for the conventions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from prox_drake.cli import EXIT_CODES_EPILOG, run_main  # noqa: E402
from prox_drake.errors import InputError  # noqa: E402
from prox_drake.eval.evaluation import evaluate, markdown_table  # noqa: E402
from prox_drake.paths import atomic_write_json  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=EXIT_CODES_EPILOG)
    parser.add_argument("--dataset", required=True, type=Path, help="dataset folder (with ground_truth/, sdf/)")
    parser.add_argument("--results", required=True, action="extend", nargs="+", type=Path,
                        help="results folder(s); repeatable")
    parser.add_argument("--method", action="extend", nargs="+", default=None,
                        help="display name per --results folder, in order (default: folder names)")
    parser.add_argument("--json", required=True, type=Path, help="output report JSON")
    parser.add_argument("--no-scene", action="store_true", help="skip SDF-based metrics (penetration, contact)")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate of the recordings (default 30)")
    args = parser.parse_args(argv)
    return run_main(lambda: _run(args))


def _run(args) -> int:
    names = args.method or [p.name for p in args.results]
    if len(names) != len(args.results):
        raise InputError(None, f"{len(names)} --method names for {len(args.results)} --results folders")
    if len(set(names)) != len(names):
        raise InputError(None, f"method names must be distinct, got {names}")
    report = evaluate(args.dataset, dict(zip(names, args.results)), use_scene=not args.no_scene, fps=args.fps)
    atomic_write_json(args.json, report)
    print(markdown_table(report))
    for name, method in report["methods"].items():
        if method["missing"] or method["errors"]:
            print(f"{name}: {len(method['missing'])} frames without result, {len(method['errors'])} unreadable",
                  file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
