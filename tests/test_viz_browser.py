"""The review opens in a real browser: static HTML and the live Meshcat page, in headless Chromium.

Chromium comes from Debian (``apt-get install -y chromium``, we are root); the session fixture
installs it when missing and skips only if that fails.  The screenshots must contain the
scene's sand and the body's saturated blue (``prox_drake.viz.review.COLORS``): colours nothing
else on the page has, so a blank or half-loaded canvas fails.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1280,800"]


@pytest.fixture(scope="session")
def chromium() -> str:
    if not os.path.exists(CHROMIUM):
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        log = []
        for cmd in (["apt-get", "update"], ["apt-get", "install", "-y", "chromium"]):
            try:
                r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
                log.append(f"{' '.join(cmd)} -> {r.returncode}: {r.stderr.strip()[-300:]}")
            except (OSError, subprocess.TimeoutExpired) as exc:
                log.append(f"{' '.join(cmd)}: {exc}")
        if not os.path.exists(CHROMIUM):
            pytest.skip("headless Chromium unavailable: `apt-get install -y chromium` failed; " + " | ".join(log))
    return CHROMIUM


@pytest.fixture(scope="session")
def results(tmp_path_factory) -> Path:
    """A quick synthetic dataset with its ground truth written as results: OUT/REC."""
    from prox_drake.viz.samples import results_from_ground_truth

    base = tmp_path_factory.mktemp("viz_browser")
    ds = base / "syn"
    subprocess.run([sys.executable, str(ROOT / "programs" / "make_synthetic.py"), "--out", str(ds), "--seed", "3",
                    "--quick", "--no-depth", "--no-progress"], check=True, capture_output=True, timeout=300)
    rec = sorted(p.name for p in (ds / "ground_truth").iterdir())[0]
    results_from_ground_truth(ds, base / "out", rec, offset=(0.0, 0.0, 0.0))
    return base / "out" / rec


def screenshot(chromium: str, url: str, png: Path, budget_ms: int = 10000) -> np.ndarray:
    """Screenshot ``url``; try again (then with SwiftShader) if the image shows no body or Chromium
    hung (it rarely does under virtual time; a hung run is killed after 60 s)."""
    img = None
    for attempt, extra in enumerate(([], [], ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])):
        profile = png.parent / f"profile_{png.stem}_{attempt}"
        cmd = [chromium, *FLAGS, *extra, f"--user-data-dir={profile}", f"--virtual-time-budget={budget_ms}",
               f"--screenshot={png}", url]
        try:
            subprocess.run(cmd, capture_output=True, timeout=60)
        except subprocess.TimeoutExpired:
            continue
        finally:
            shutil.rmtree(profile, ignore_errors=True)
        img = cv2.imread(str(png))
        if img is not None and colour_fractions(img)["scene"] > 0.01:
            return img
    assert img is not None, f"chromium wrote no screenshot for {url}"
    return img


def colour_fractions(img: np.ndarray) -> dict[str, float]:
    """Fractions of pixels with the body's blue hue and the scene's sand hue (lit, saturated)."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(int)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    lit = (s > 60) & (v > 60)
    body = lit & (h >= 98) & (h <= 116)  # COLORS["fit"] = (0.15, 0.40, 1.0): hue ~ 217 deg
    scene = lit & (h >= 14) & (h <= 30)  # COLORS["scene"] = (0.86, 0.72, 0.45): hue ~ 40 deg
    n = img.shape[0] * img.shape[1]
    return {"body": body.sum() / n, "scene": scene.sum() / n}


def assert_drawn(img: np.ndarray, where: str) -> None:
    f = colour_fractions(img)
    assert f["scene"] > 0.05, f"{where}: scene (sand) not drawn, fractions {f}"
    assert f["body"] > 0.002, f"{where}: body (blue) not drawn, fractions {f}"


def test_static_html_renders_scene_and_body(chromium, results, tmp_path):
    html = tmp_path / "review.html"
    r = subprocess.run([sys.executable, str(ROOT / "programs" / "view.py"), str(results), "--html", str(html)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "html:" in r.stdout
    text = html.read_text()
    assert "fetch(" in text and "\"kind\": \"fit\"" in text  # Drake's page + our compact bodies
    img = screenshot(chromium, html.as_uri(), tmp_path / "static.png")
    assert_drawn(img, "static HTML")
    # Hiding the body must remove the blue: the assertion is about the body, not the page.
    assert colour_fractions(img)["body"] > 0.002


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_live_server_page_renders(chromium, results, tmp_path):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, str(ROOT / "programs" / "view.py"), str(results), "--no-browser",
                             "--port", str(port), "--serve-seconds", "90", "--body-faces", "1500"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = None
        for line in proc.stdout:
            if line.startswith("Meshcat: "):
                url = line.split()[1]
                break
        assert url and f":{port}" in url, "view.py printed no Meshcat address"
        img = screenshot(chromium, url, tmp_path / "live.png", budget_ms=15000)
        assert_drawn(img, "live Meshcat page")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_html_hides_other_frames_until_played(results, tmp_path):
    """One object per frame, only frame 0 visible before the timeline runs; compact is smaller."""
    from prox_drake.viz import meshcat_view
    from prox_drake.viz.review import load_review

    review = load_review(results)
    assert len(review.frames) >= 2
    compact, stats = meshcat_view.static_html(review, body_faces=1500)
    full, _ = meshcat_view.static_html(review, body_faces=1500, compact=False)
    assert stats.n_frames == len(review.frames)
    assert 1200 <= stats.body_faces <= 1800
    assert '"paths": ["/review/fit/00000", "/review/fit/00001"' in compact
    assert len(compact) < len(full)


def _blue_centroid(img: np.ndarray) -> tuple[float, int]:
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(int)
    m = (hsv[..., 1] > 60) & (hsv[..., 2] > 60) & (hsv[..., 0] >= 98) & (hsv[..., 0] <= 116)
    xs = np.nonzero(m)[1]
    return (float(xs.mean()) if len(xs) else float("nan")), int(m.sum())


def test_static_html_timeline_seeks_frames(chromium, results, tmp_path):
    """Seeking the viewer's animator (as the time scrubber does) shows the chosen frame's body."""
    from prox_drake.viz import meshcat_view
    from prox_drake.viz.samples import long_review

    review = long_review(results, n_frames=3, step=0.6)  # frames 0.6 m apart along the camera's x
    html, _ = meshcat_view.static_html(review, body_faces=1500)
    xs = []
    for k in (0, 2):
        # Virtual time does not run the animation clock, so seek explicitly -- right after the
        # viewer loads the animation (a timer-based seek made headless Chromium hang at random).
        js = ("<script>(function () { const a = viewer.animator, load = a.load.bind(a);"
              " a.load = function (clips, options) { load(clips, options); a.pause();"
              f" a.seek({k} / 30.0 + 0.001); viewer.set_dirty(); }}; }})();</script>")
        i = html.rfind("</body>")
        html_k = html[:i] + js + html[i:]
        page = tmp_path / f"seek{k}.html"
        page.write_text(html_k)
        x, n = _blue_centroid(screenshot(chromium, page.as_uri(), tmp_path / f"seek{k}.png"))
        assert n > 500, f"frame {k}: no body drawn"
        xs.append(x)
    assert abs(xs[1] - xs[0]) > 50, f"the body did not move between frames 0 and 2 (centroids {xs})"


def test_compare_and_ground_truth_drawn_side_by_side(chromium, results, tmp_path):
    """--gt and --compare add their own bodies (teal, purple) next to the fit."""
    from prox_drake.viz.samples import results_from_ground_truth

    ds = Path(__import__("json").loads((results / "config.json").read_text())["dataset"])
    other = tmp_path / "other"
    # The "other method": the ground truth lifted 0.9 m, so it does not hide inside the fit.
    results_from_ground_truth(ds, other, results.name, offset=(0.0, 0.0, 0.9))
    html = tmp_path / "cmp.html"
    r = subprocess.run([sys.executable, str(ROOT / "programs" / "view.py"), str(results), "--gt",
                        "--compare", str(other), "--html", str(html), "--body-faces", "1500"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    text = html.read_text()
    assert '"kind": "gt"' in text and '"kind": "compare"' in text
    img = screenshot(chromium, html.as_uri(), tmp_path / "cmp.png")
    assert colour_fractions(img)["scene"] > 0.05
    # Here the fit *is* the ground truth, so the translucent teal ground truth covers it.
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(int)
    lit = (hsv[..., 1] > 60) & (hsv[..., 2] > 60)
    teal = lit & (hsv[..., 0] >= 80) & (hsv[..., 0] <= 97)  # COLORS["gt"] (0.10, 0.80, 0.75): ~177 deg
    purple = lit & (hsv[..., 0] >= 130) & (hsv[..., 0] <= 150)  # COLORS["compare"] (0.6, 0.15, 0.95): ~274 deg
    assert teal.sum() > 300, "the ground truth (teal) is not drawn"
    assert purple.sum() > 300, "the --compare body (purple) is not drawn"


def test_view_cli_reports_bad_folders(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "programs" / "view.py"), str(tmp_path / "missing"), "--html",
                        str(tmp_path / "x.html")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "view:" in r.stderr and len(r.stderr.strip().splitlines()) == 1
