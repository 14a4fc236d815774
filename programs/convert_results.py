"""Convert fit results between our npz, PROX's SMPL-X 000.pkl and .ply meshes.

IN is one result file or a folder searched for <rec>/results/<frame>/000.{npz,pkl}.

  --to pkl   SMPL-X npz -> PROX pkl next to it (000.pkl; PROX's keys, float32, colour-camera
             frame; no model file needed).
  --to ply   npz -> mesh <rec>/meshes/<frame>/000.ply (world frame) from its vertices and faces.
  --to npz   PROX pkl (ours or PROX's own fits) -> our npz + ply; needs --model-path.

The camera (PROX's cam2world) comes from --cam2world, else from --dataset's (or the results
folder's config.json's dataset's) cam2world/<Scene>.json; without one the pkl stays in the
world frame of the npz (--to pkl) or the npz in the pkl's camera frame (--to npz), with a note.

Examples:
    python programs/convert_results.py OUT/N3Office_00034_01 --to pkl
    python programs/convert_results.py OUT --to ply
    python programs/convert_results.py PROXD/N3Office_00034_01 --to npz --model-path SMPLX_MALE.npz \\
        --dataset PROX --out CONVERTED
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from prox_drake.cli import EXIT_CODES_EPILOG, run_main
from prox_drake.errors import InputError


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog="\n".join(__doc__.splitlines()[1:]) + "\n\n" + EXIT_CODES_EPILOG)
    p.add_argument("input", type=Path, help="a result file, or a folder with <rec>/results/<frame>/ files")
    p.add_argument("--to", choices=["pkl", "ply", "npz"], required=True, help="output format")
    p.add_argument("--from", dest="source", choices=["npz", "pkl"], default=None,
                   help="input format (default: pkl for --to npz, else npz)")
    p.add_argument("--model-path", type=Path, default=None,
                   help="SMPL-X model file (needed for --to npz; checks the fit's shape for --to pkl)")
    p.add_argument("--cam2world", type=Path, default=None, help="PROX cam2world/<Scene>.json (X_WC)")
    p.add_argument("--dataset", type=Path, default=None,
                   help="PROX-layout dataset whose cam2world/<Scene>.json gives each recording's camera")
    p.add_argument("--out", type=Path, default=None, help="--to npz: results root to write (default: in place)")
    p.add_argument("--overwrite", action="store_true", help="--to npz: replace existing npz results")
    return p.parse_args(argv)


def _main(argv=None) -> int:
    args = parse_args(argv)
    from prox_drake.io import convert

    source = args.source or ("pkl" if args.to == "npz" else "npz")
    try:
        if (source, args.to) not in (("npz", "pkl"), ("npz", "ply"), ("pkl", "npz")):
            raise InputError(None, f"cannot convert {source} to {args.to} (npz -> pkl, npz -> ply, pkl -> npz)")
        model = None
        if args.model_path is not None:
            from prox_drake.body import load_body_model

            model = load_body_model("smplx", model_path=args.model_path)
        elif args.to == "npz":
            raise InputError(None, "--to npz rebuilds the body: pass --model-path to the SMPL-X file")
        files = convert.find_results(args.input, source)
        for path in files:
            X_WC = convert.result_camera(path, args.cam2world, args.dataset) if args.to != "ply" else None
            if X_WC is None and args.to != "ply":
                print(f"note: no camera for {path}; " + ("the pkl stays in the npz's world frame" if args.to == "pkl"
                                                         else "the npz stays in the pkl's camera frame"))
            if args.to == "ply":
                written = convert.write_result_ply(path, model=model)
            elif args.to == "pkl":
                written = convert.write_result_pkl(path, X_WC=X_WC, model=model)
            else:
                written = convert.write_pkl_result(path, model, args.out, X_WC=X_WC, overwrite=args.overwrite)
            print(f"{path} -> {written}" if written else f"{path}: npz exists, skipped (--overwrite)")
        print(f"{len(files)} converted")
    except (InputError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv=None) -> int:
    """Exit status as every program: 0 done, 2 bad usage/input or an OS error (one line)."""
    return run_main(lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main())
