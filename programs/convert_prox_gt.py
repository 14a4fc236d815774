"""Convert PROX's quantitative ground truth (MoSh++ SMPL-X fits) into ground_truth/<rec>/<frame>.npz.

Usage:
    python programs/convert_prox_gt.py --prox PROX_QUANTITATIVE --model-path SMPLX_MALE.npz
        [--out DATASET] [--recording vicon_03301_01 ...] [--frame auto|vicon|camera|world]

Reads PROX/fittings/mosh/<rec>/results/<frame>/000.pkl, evaluates each with our SMPL-X model
(the user's file; 12 hand PCA components as PROX), moves the body to the scene frame with
PROX/vicon2scene.json (--frame auto; "camera" uses cam2world/<scene>.json, as PROX's own result
pkls need) and writes vertices, joints and BODY_25 keypoints to DATASET/ground_truth/ (default:
the PROX folder itself), so `programs/evaluate.py --dataset PROX --results OUT` reports PJE, V2V,
p.PJE and p.V2V as PROX's Table 1.  Frames already converted are kept unless --overwrite.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from prox_drake.cli import EXIT_CODES_EPILOG, run_main
from prox_drake.errors import InputError  # noqa: E402


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog="\n\n".join(__doc__.split("\n\n")[1:] + [EXIT_CODES_EPILOG]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--prox", required=True, type=Path, help="PROX quantitative folder (fittings/mosh/, vicon2scene.json)")
    parser.add_argument("--model-path", required=True, type=Path, help="the subject's SMPL-X file (SMPLX_MALE.npz / .pkl)")
    parser.add_argument("--out", type=Path, default=None, help="dataset folder to write ground_truth/ into (default: --prox)")
    parser.add_argument("--recording", nargs="+", default=None, help="recordings under fittings/mosh (default: all)")
    parser.add_argument("--fittings", type=Path, default=Path("fittings") / "mosh",
                        help="fits folder relative to --prox (default fittings/mosh)")
    parser.add_argument("--frame", choices=["auto", "vicon", "camera", "world"], default="auto",
                        help="frame of the pkl parameters (default auto: vicon if vicon2scene.json exists, else camera)")
    parser.add_argument("--n-betas", type=int, default=10, help="shape coefficients in the pkls (default 10)")
    parser.add_argument("--num-pca-comps", type=int, default=12, help="hand PCA components in the pkls (default 12)")
    parser.add_argument("--overwrite", action="store_true", help="rewrite frames already converted")
    args = parser.parse_args(argv)
    try:
        from prox_drake.body.smplx import SmplxModel
        from prox_drake.io.prox_gt import convert_prox_ground_truth

        model = SmplxModel(args.model_path, n_betas=args.n_betas, num_pca_comps=args.num_pca_comps)
        summary = convert_prox_ground_truth(args.prox, model, args.out, args.recording, args.fittings, args.frame,
                                            args.overwrite)
    except (InputError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"ground truth ({summary.frame} frame) -> {(args.out or args.prox) / 'ground_truth'}")
    print("\n".join(summary.lines()))
    return 0


def main(argv=None) -> int:
    """Exit status as every program: 0 done, 2 bad usage/input or an OS error (one line)."""
    return run_main(lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main())
