"""Review fitted bodies in the browser: a served review page, a self-contained HTML, 2D overlays.

Usage::

    python programs/view.py OUT/REC                       # serve the review, open the browser
    python programs/view.py OUT --recording REC --frames 0:60 --gt --compare OTHER_OUT
    python programs/view.py OUT/REC --html review.html    # one file, no server needed
    python programs/view.py OUT/REC --overlays overlays/  # PNGs + an H.264 video over the images
    python programs/view.py OUT/REC --no-browser --host 0.0.0.0 --port 7010   # on a remote box

The page's panel (top left) shows the frame (name, number; the timeline in Open Controls ->
Animations counts frames), its reprojection error, deepest penetration, contact share and solver
status, a legend, one-click toggles (fit, ground truth, second run, scene, rays), "follow body"
and "recording camera" (the view from the RGB camera with its colour frame behind the scan).
URL parameters: ?frame=K&follow=0&view=camera&hide=scene.  Red: body vertices inside the scene
(sdf < -1 cm); green: contact vertices in contact (|sdf| < 2 cm); blue: the fit; teal: the
ground truth (--gt); purple: the --compare run.  The dataset comes from the run's config.json
(or --dataset); without its scene the viewer stops (--no-scene shows the bodies alone).  PNG
plots in OUT/REC/plots, OUT/plots[/REC] (evaluate.py --plots) or --plots DIR[/REC] are shown as thumbnails.
"""

from __future__ import annotations

import argparse
import sys
import time
import webbrowser
from pathlib import Path

from prox_drake.cli import EXIT_CODES_EPILOG, run_main
from prox_drake.cli_config import parse_args
from prox_drake.errors import InputError


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _plots(args, out: Path, rec: str) -> list[Path]:
    # evaluate.py --plots DIR writes DIR/<rec>/*.png; a flat folder of PNGs works too.
    bases = [args.plots] if args.plots else [out / rec / "plots", out / "plots", out.parent / "plots"]
    for folder in [f for base in bases for f in (base / rec, base)]:
        if folder.is_dir() and any(folder.glob("*.png")):
            return sorted(folder.glob("*.png"))
    return []


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[1:]) + "\n\n" + EXIT_CODES_EPILOG)
    parser.add_argument("results", type=Path, help="a recording's results folder OUT/REC, or OUT with --recording")
    parser.add_argument("--recording", help="recording name inside OUT")
    parser.add_argument("--frames", help="'a:b[:step]' over the result frames (0-based; default all)")
    parser.add_argument("--dataset", type=Path, help="dataset folder (default: from the run's config.json)")
    parser.add_argument("--no-scene", action="store_true", help="view the bodies even if the scene is not found")
    parser.add_argument("--gt", action="store_true", help="also show the ground truth (synthetic data)")
    parser.add_argument("--compare", type=Path, help="a second results folder to show side by side")
    parser.add_argument("--html", type=Path, help="write a self-contained HTML file instead of serving")
    parser.add_argument("--overlays", type=Path, help="write 2D overlays (PNGs + video) into this folder")
    parser.add_argument("--no-video", action="store_true", help="with --overlays: PNGs only")
    parser.add_argument("--body-faces", type=int, default=2500, help="decimated body faces (0: full mesh)")
    parser.add_argument("--scene-faces", type=int, default=30000, help="decimated scene faces (0: full mesh)")
    parser.add_argument("--no-rays", action="store_true", help="do not draw the keypoint rays")
    parser.add_argument("--no-images", action="store_true",
                        help="do not embed the colour frames (the camera view then has no image)")
    parser.add_argument("--plots", type=Path, help="folder of PNG plots to show (default: OUT/REC/plots, OUT/plots)")
    parser.add_argument("--fps", type=float, default=30.0, help="timeline playback rate, frames per second")
    parser.add_argument("--host", default="127.0.0.1",
                        help="interface to serve on (default 127.0.0.1; 0.0.0.0: every interface, no authentication)")
    parser.add_argument("--port", type=int, help="port to serve on (default: the first free from 7000)")
    parser.add_argument("--no-browser", action="store_true", help="only print the address")
    parser.add_argument("--serve-seconds", type=float, help="stop serving after this long (tests)")
    args = parse_args(parser, argv)  # with --config FILE

    from prox_drake.viz.review import load_review, resolve_results

    if args.html is not None and args.html.is_dir():
        return _error(f"{args.html}: --html names a directory; give a file name (e.g. {args.html / 'review.html'})")
    if args.port is not None and not 0 < args.port < 65536:
        return _error(f"--port {args.port}: not a TCP port")
    try:
        out, rec = resolve_results(args.results, args.recording)
        review = load_review(out, rec, args.frames, gt=args.gt, compare=args.compare, dataset=args.dataset,
                             require_scene=not args.no_scene)
    except InputError as exc:
        return _error(str(exc))
    print(f"{review.recording}: {len(review.frames)} frames, scene {review.scene}"
          + (f" ({review.scene_mesh_path})" if review.scene_mesh_path else " (not shown)"))
    kwargs = dict(body_faces=args.body_faces, scene_faces=args.scene_faces, rays=not args.no_rays, fps=args.fps)

    if args.overlays:
        from prox_drake.viz.overlay import write_overlays

        if review.camera is None:
            return _error("--overlays needs the dataset (camera and images)")
        written = write_overlays(review, args.overlays, video=not args.no_video)
        print(f"overlays: {len(written['png'])} PNGs in {args.overlays}"
              + (f", video {written['video']}" if written.get("video") else ""))
        if not args.html and not (args.no_browser or args.port or args.serve_seconds):
            return 0  # overlays alone: nothing to serve

    from prox_drake.viz import meshcat_view

    html, stats = meshcat_view.static_html(review, images=not args.no_images, plots=_plots(args, out, rec), **kwargs)
    summary = (f"{len(html.encode()) / 1e6:.1f} MB; {stats.n_frames} frames, body {stats.body_faces} faces, "
               f"scene {stats.scene_faces} faces")
    if args.html:
        try:
            args.html.parent.mkdir(parents=True, exist_ok=True)
            args.html.write_text(html)
        except OSError as exc:
            return _error(f"{args.html}: cannot write ({exc.strerror or exc})")
        print(f"html: {args.html} ({summary})")
        return 0

    from prox_drake.viz.serve import ReviewServer

    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: serving on {args.host}: anyone who can reach this machine on port "
              f"{args.port or '7000+'} can see the review (there is no authentication)", file=sys.stderr)
    try:
        server = ReviewServer(html, args.host, args.port)
    except InputError as exc:
        return _error(str(exc))
    url = server.url
    print(f"review: {url}  ({summary}; Ctrl-C to stop)", flush=True)
    if args.host in ("0.0.0.0", "::", ""):
        import socket

        print(f"on the network: http://{socket.gethostname()}:{server.port}/", flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        t_end = None if args.serve_seconds is None else time.monotonic() + args.serve_seconds
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


def main(argv=None) -> int:
    """Exit status as every program: 0 done, 2 bad usage/input or an OS error (one line)."""
    return run_main(lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main())
