"""The main job on the embedded default: synthesise, fit, evaluate and review one recording.

``make demo`` runs this.  On a fresh machine, with nothing downloaded:

1. a small synthetic PROX-layout recording (one living room, a few frames, ground truth);
2. per-frame fits in ``prox`` mode with the Gauss-Newton SQP solver (``--solver gn``);
3. the evaluation against the ground truth (PJE, V2V, penetration, contact, ...);
4. the review: a self-contained HTML (open it in any browser; no server) and 2D overlays.

Everything goes to ``--out`` (default ``demo_out/``)::

    demo_out/dataset/                 the synthetic recording (PROX layout + ground_truth/)
    demo_out/results/<rec>/...        fits (PROX results layout)
    demo_out/evaluation.json          metrics; the table is printed (the still recording's
                                      frames are unrelated poses: no jitter or skating)
    demo_out/plots/<rec>/*.png        per-frame error / penetration / contact, per-joint error,
                                      cost per stage and per iteration
    demo_out/review.html              3D review: scene, bodies (fit blue, ground truth teal),
                                      camera, keypoint rays, timeline
    demo_out/overlays/*.png, overlay.mp4   the fit drawn over the camera images
    demo_out/review.png               a screenshot of review.html (if Chromium is installed)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from prox_drake.cli import EXIT_CODES_EPILOG, run_main
from prox_drake.cli_config import parse_args, section
from prox_drake.paths import atomic_write_json


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[1:]) + "\n" + EXIT_CODES_EPILOG)
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: demo_out)")
    parser.add_argument("--frames", type=int, default=4, help="frames in the synthetic recording (default 4)")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--solver", default="gn", help="fit solver (default gn; --config FILE may hold a fit: section)")
    return run_main(lambda: _run(parser, parse_args(parser, argv, sections={"fit": "prox_drake.fit.config:FitConfig"})))


def _run(parser, args) -> int:  # args: with --config FILE
    if args.frames < 1:
        parser.error("--frames must be >= 1")
    from prox_drake.body import load_body_model
    from prox_drake.eval.evaluation import evaluate, markdown_table
    from prox_drake.eval.plots import write_plots
    from prox_drake.fit.config import FitConfig
    from prox_drake.fit.run import fit_recording
    from prox_drake.io import ProxDataset
    from prox_drake.synth.generate import SynthConfig, generate
    from prox_drake.viz.browser import screenshot
    from prox_drake.viz.meshcat_view import static_html
    from prox_drake.viz.overlay import write_overlays
    from prox_drake.viz.review import load_review

    out = args.out
    t_all = time.perf_counter()
    steps: list[tuple[str, float]] = []

    def step(name: str, t0: float) -> None:
        steps.append((name, time.perf_counter() - t0))
        print(f"[{steps[-1][1]:5.1f} s] {name}", flush=True)

    t0 = time.perf_counter()
    ds_dir = out / "dataset"
    # The quick generator settings (one scene) with larger images for readable overlays and the
    # benchmark's SDF resolution: at 64^3 (9 cm voxels) the interpolated SDF cannot represent a
    # sofa cushion and non-penetration rows can stall.
    generate(SynthConfig.quick(ds_dir, args.seed, frames=args.frames, image_scale=0.25, sdf_dim=128, progress=False))
    dataset = ProxDataset(ds_dir)
    rec = dataset.recordings()[0]
    step(f"synthetic recording {rec}: {len(dataset.frames(rec))} frames -> {ds_dir}", t0)

    t0 = time.perf_counter()
    model = load_body_model("anny")
    config = section(args, "fit", FitConfig, {"solver.name": "solver"})  # prox mode unless the file's fit: says
    results = out / "results"
    summary = fit_recording(dataset, rec, model, config, results, overwrite=True, progress=False)
    step(f"fit ({config.mode}, {config.solver.name}): {summary.line()}", t0)
    for frame, why in summary.failed:
        print(f"  failed {frame}: {why}")

    t0 = time.perf_counter()
    report = evaluate(ds_dir, {f"{config.mode}-{config.solver.name}": results})
    atomic_write_json(out / "evaluation.json", report)
    figures = write_plots(report, out / "plots")
    step(f"evaluation -> {out / 'evaluation.json'}; {len(figures)} figures -> {out / 'plots'}", t0)
    print(markdown_table(report))

    t0 = time.perf_counter()
    review = load_review(results / rec, gt=True)
    html, stats = static_html(review, plots=sorted((out / "plots" / rec).glob("*.png")))  # the page links the figures
    (out / "review.html").write_text(html)
    written = write_overlays(review, out / "overlays")
    step(f"review -> {out / 'review.html'} ({len(html.encode()) / 1e6:.1f} MB, {stats.n_frames} frames; "
         f"penetrating frames {stats.penetrating_frames}, frames with contact {stats.contact_frames}); "
         f"overlays -> {out / 'overlays'} ({len(written['png'])} PNGs, video {written['video']})", t0)

    t0 = time.perf_counter()
    shot = screenshot(out / "review.html", out / "review.png")
    if shot is not None:
        step(f"screenshot -> {shot}", t0)

    print(f"\ndone in {time.perf_counter() - t_all:.0f} s.  Open {out / 'review.html'} in a browser "
          f"(blue: fit, teal: ground truth, red: inside the scene, green: in contact); "
          f"live view: python programs/view.py {results / rec} --gt")
    return 1 if summary.failed else 0


if __name__ == "__main__":
    sys.exit(main())
