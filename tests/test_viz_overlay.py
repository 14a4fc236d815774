"""2D overlays on a fitted synthetic frame: the drawn keypoints sit on the fit's reprojection."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from prox_drake.io import ProxDataset, read_frame_result
from prox_drake.viz.overlay import (DETECTED_BGR, FITTED_BGR, draw_overlay, project_keypoints, video_codec,
                                    write_overlays, write_video)
from prox_drake.viz.review import load_review

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A quick synthetic dataset and a real prox/gn fit of its first frame: (dataset, OUT, rec)."""
    base = tmp_path_factory.mktemp("viz_overlay")
    ds = base / "syn"
    subprocess.run([sys.executable, str(ROOT / "programs" / "make_synthetic.py"), "--out", str(ds), "--seed", "5",
                    "--quick", "--no-progress"], check=True, capture_output=True, timeout=300)
    rec = ProxDataset(ds).recordings()[0]
    subprocess.run([sys.executable, str(ROOT / "programs" / "fit.py"), "--dataset", str(ds), "--recording", rec,
                    "--mode", "prox", "--solver", "gn", "--frames", "0:1", "--out", str(base / "out"), "--quiet"],
                   check=True, capture_output=True, timeout=300)
    return ds, base / "out", rec


def _first_result(fitted):
    """(dataset, frame, its fit result, camera) of the fitted recording's first frame."""
    ds_dir, out, rec = fitted
    ds = ProxDataset(ds_dir)
    frame = ds.frames(rec)[0]
    return ds, frame, read_frame_result(out, rec, frame), ds.camera(ds.scene_of(rec))


def test_drawn_keypoints_match_fit_reprojection(fitted):
    ds, frame, res, cam = _first_result(fitted)
    rec = fitted[2]
    expected, z = cam.project(res.keypoints.astype(float))  # the fit's reprojection
    assert np.all(z > 0)
    image = ds.read_color(rec, frame)
    kp2d = ds.keypoints(rec, frame).body
    ov = draw_overlay(image, cam, res.vertices, res.faces, kp2d, res.keypoints)

    inside = ((expected[:, 0] >= 0) & (expected[:, 0] < cam.width)
              & (expected[:, 1] >= 0) & (expected[:, 1] < cam.height))
    assert inside.sum() >= 15
    err = np.linalg.norm(ov.fitted_uv[inside] - expected[inside], axis=1)
    assert err.max() < 2.0, err
    # The drawn marker centres are those positions (rounded), in exactly the fit colour.
    px = ov.marker_px[inside]
    assert np.all(px >= 0)
    assert np.abs(px - expected[inside]).max() <= 0.5 + 1e-9
    for x, y in px:
        assert tuple(ov.image[y, x]) == FITTED_BGR
    # Every confident detection is drawn where OpenPose put it (a ring of the detected colour).
    good = kp2d[:, 2] >= 0.1
    np.testing.assert_allclose(ov.detected_uv[good], kp2d[good, :2])
    ring = 0
    for (u, v) in kp2d[good, :2]:
        x, y = int(round(u)), int(round(v))
        patch = ov.image[max(y - 5, 0):y + 6, max(x - 5, 0):x + 6].reshape(-1, 3).astype(int)
        ring += np.any(np.abs(patch - np.array(DETECTED_BGR)).sum(axis=1) < 60)
    assert ring >= 0.8 * good.sum()
    # The body is painted over the image where it projects (the projected root is covered).
    root_uv = np.round(cam.project(res.vertices.mean(axis=0, keepdims=True).astype(float))[0][0]).astype(int)
    assert np.any(ov.image[root_uv[1], root_uv[0]] != image[root_uv[1], root_uv[0]])


def test_overlay_scales_with_the_image(fitted):
    _, _, res, cam = _first_result(fitted)
    small = np.zeros((cam.height // 2, cam.width // 2, 3), np.uint8)
    ov = draw_overlay(small, cam, keypoints3d=res.keypoints, scale=0.5)
    np.testing.assert_allclose(ov.fitted_uv, 0.5 * project_keypoints(cam, res.keypoints), atol=1e-9)


def test_write_overlays_pngs_and_video(fitted, tmp_path):
    _, out, rec = fitted
    review = load_review(out / rec)
    written = write_overlays(review, tmp_path / "ov", scale=0.25)
    assert len(written["png"]) == len(review.frames) == 1
    img = cv2.imread(str(written["png"][0]))
    assert img.shape == (270, 480, 3)
    assert written["video"] is not None and written["video"].stat().st_size > 0
    assert written["video"].name == "overlay.mp4" and video_codec(written["video"]) == "h264"  # browsers play it
    cap = cv2.VideoCapture(str(written["video"]))
    ok, first = cap.read()
    cap.release()
    assert ok and first.shape == img.shape


def test_video_is_h264_with_odd_sizes(tmp_path):
    """Odd image sizes are padded to even (yuv420p needs it); the frames survive the round trip."""
    frames = [np.full((45, 61, 3), (40 * k, 200, 255 - 40 * k), dtype=np.uint8) for k in range(4)]
    path = write_video(tmp_path / "v.mp4", frames, fps=5)
    assert video_codec(path) == "h264"
    cap = cv2.VideoCapture(str(path))
    got = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        got.append(f)
    cap.release()
    assert len(got) == 4 and got[0].shape == (46, 62, 3)
    assert np.abs(got[2][:45, :61].astype(int) - frames[2]).mean() < 8  # same colours (lossy codec)
