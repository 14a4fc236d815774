"""Review fitted bodies in the browser: a live Meshcat view, a self-contained HTML, 2D overlays.

Usage::

    python programs/view.py OUT/REC                       # live view, opens the browser
    python programs/view.py OUT --recording REC --frames 0:60 --gt --compare OTHER_OUT
    python programs/view.py OUT/REC --html review.html    # one file, no server needed
    python programs/view.py OUT/REC --overlays overlays/  # PNGs + a short video over the images
    python programs/view.py OUT/REC --no-browser --port 7010 --serve-seconds 30

The live view prints its address and serves until Ctrl-C (or ``--serve-seconds``).  The
timeline (Animation panel) scrubs and plays the frames.  Red: body vertices inside the scene
(sdf < -1 cm); green: contact vertices in contact (|sdf| < 2 cm); blue: the fit; teal: the
ground truth (--gt); purple: the --compare method.
"""

from __future__ import annotations

import argparse
import sys
import time
import webbrowser
from pathlib import Path

from prox_drake.cli_config import parse_args
from prox_drake.errors import InputError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[1:]))
    parser.add_argument("results", type=Path, help="a recording's results folder OUT/REC, or OUT with --recording")
    parser.add_argument("--recording", help="recording name inside OUT")
    parser.add_argument("--frames", help="'a:b[:step]' over the result frames (0-based; default all)")
    parser.add_argument("--dataset", type=Path, help="dataset folder (default: from the run's config.json)")
    parser.add_argument("--gt", action="store_true", help="also show the ground truth (synthetic data)")
    parser.add_argument("--compare", type=Path, help="a second results folder to show side by side")
    parser.add_argument("--html", type=Path, help="write a self-contained HTML file instead of serving")
    parser.add_argument("--overlays", type=Path, help="write 2D overlays (PNGs + video) into this folder")
    parser.add_argument("--no-video", action="store_true", help="with --overlays: PNGs only")
    parser.add_argument("--body-faces", type=int, default=2500, help="decimated body faces (0: full mesh)")
    parser.add_argument("--scene-faces", type=int, default=30000, help="decimated scene faces (0: full mesh)")
    parser.add_argument("--no-rays", action="store_true", help="do not draw the keypoint rays")
    parser.add_argument("--fps", type=float, default=30.0, help="timeline playback rate")
    parser.add_argument("--port", type=int, help="Meshcat port (default: the first free from 7000)")
    parser.add_argument("--no-browser", action="store_true", help="only print the address")
    parser.add_argument("--serve-seconds", type=float, help="stop serving after this long (tests)")
    args = parse_args(parser, argv)  # with --config FILE

    from prox_drake.viz.review import load_review

    try:
        review = load_review(args.results, args.recording, args.frames, gt=args.gt, compare=args.compare,
                             dataset=args.dataset)
    except InputError as exc:
        print(f"view: {exc}", file=sys.stderr)
        return 2
    print(f"{review.recording}: {len(review.frames)} frames, scene {review.scene}")
    kwargs = dict(body_faces=args.body_faces, scene_faces=args.scene_faces, rays=not args.no_rays, fps=args.fps)

    if args.overlays:
        from prox_drake.viz.overlay import write_overlays

        if review.camera is None:
            print("view: --overlays needs the dataset (camera and images)", file=sys.stderr)
            return 2
        written = write_overlays(review, args.overlays, video=not args.no_video)
        print(f"overlays: {len(written['png'])} PNGs in {args.overlays}"
              + (f", video {written['video']}" if written.get("video") else ""))

    from prox_drake.viz import meshcat_view

    if args.html:
        html, stats = meshcat_view.static_html(review, **kwargs)
        args.html.parent.mkdir(parents=True, exist_ok=True)
        args.html.write_text(html)
        print(f"html: {args.html} ({len(html.encode()) / 1e6:.1f} MB; {stats.n_frames} frames, body "
              f"{stats.body_faces} faces, scene {stats.scene_faces} faces)")
        return 0
    if args.overlays and not (args.no_browser or args.port or args.serve_seconds):
        return 0  # overlays alone: nothing to serve

    meshcat = meshcat_view.start_meshcat(args.port)
    stats = meshcat_view.publish_review(meshcat, review, **kwargs)
    url = meshcat.web_url()
    print(f"Meshcat: {url}  ({stats.n_frames} frames; Ctrl-C to stop)", flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        t_end = None if args.serve_seconds is None else time.monotonic() + args.serve_seconds
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
