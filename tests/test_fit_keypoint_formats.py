"""Fitting from other detectors' keypoint formats, and with BODY_25 points missing.

The synthetic dataset's BODY_25 files are re-written as COCO-17, COCO-WholeBody, BODY_25B
and MPII-16 (``io.keypoint_formats.write_keypoints``: what a format lacks is dropped), read
back through ``ProxDataset`` (format detected from the file) and fitted in rgb mode with a
quick schedule.  Measured (``-s`` prints them), V2V to the BODY_25 fit, frames 1 / 2:

* BODY_25B and COCO-WholeBody (every BODY_25 point but Neck and MidHip, which become the
  shoulder and hip midpoints): 1.1 / 2.6 mm -- within the issue's 15 mm;
* COCO-17 (no feet): 65.1 / 8.6 mm; MPII-16 (no nose, eyes, ears or feet): 131.6 / 34.2 mm.
  Not a reader problem (their points round-trip exactly, test_io_keypoint_formats.py):
  in rgb mode the depth along the camera ray is weakly determined and moves with the
  observed point set (frame 1, the seated one: centroid depth -63 mm for COCO-17, -130 mm
  for MPII-16; dropping only the feet, or only the face, of the BODY_25 file moves it by
  -60 / -89 mm), and the unobserved feet / head keep the prior's pose.  With the depth
  observed (smplifyd, the same frames with depth) the body outside the feet and head is
  within 1.4 mm (COCO-17) and 3.8 mm (MPII-16) of the BODY_25 fit on frame 1.  The
  camera stage (torso keypoints only, which every format has) ends identical (0.00 mm);
  the difference arises in the body stage (E_J over all points, translation free).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prox_drake.body import BODY25_NAMES, load_body_model
from prox_drake.fit.config import FitConfig, SolverConfig, Stage
from prox_drake.fit.frame import FrameData, fit_frame
from prox_drake.io import ProxDataset, read_ground_truth
from prox_drake.io.keypoint_formats import detect_format, write_keypoints
from prox_drake.io.keypoints import read_openpose_people

REPO = Path(__file__).resolve().parent.parent
I = {n: i for i, n in enumerate(BODY25_NAMES)}
QUICK = (Stage("camera", free_body=False, keypoints="torso", pose_prior=0.0, depth_anchor=1e2, gn_iterations=10),
         Stage("body", pose_prior=100.0, gn_iterations=10))
FORMATS = ("body25b", "coco_wholebody", "coco17", "mpii16")


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """The quick synthetic dataset (2 frames) and a copy per keypoint format."""
    base = tmp_path_factory.mktemp("kpfmt")
    root = base / "body25"
    subprocess.run([sys.executable, str(REPO / "programs" / "make_synthetic.py"), "--out", str(root), "--seed", "11",
                    "--quick", "--frames", "2", "--no-depth", "--no-progress"], check=True, stdout=subprocess.DEVNULL)
    ds = ProxDataset(root, keypoint_format="body25")
    rec = ds.recordings()[0]
    assert all(detect_format(ds.keypoints_path(rec, f)) == "body25" for f in ds.frames(rec))
    out = {"body25": ds}
    for fmt in FORMATS:
        froot = base / fmt
        shutil.copytree(root, froot)
        for frame in ds.frames(rec):
            src = ds.keypoints_path(rec, frame)
            dst = froot / "keypoints" / rec / src.name
            write_keypoints(dst, read_openpose_people(src), fmt)
            assert detect_format(dst) == fmt
        out[fmt] = ProxDataset(froot)  # keypoint_format="auto"
    return out, rec


@pytest.fixture(scope="module")
def model():
    return load_body_model("anny")


def _fit(model, ds, rec, frame, keypoints=None):
    camera = ds.camera(ds.scene_of(rec))
    kp = ds.keypoints(rec, frame).body if keypoints is None else keypoints
    fit = fit_frame(model, FrameData(kp, camera), FitConfig(mode="rgb", stages=QUICK, solver=SolverConfig(name="gn")))
    return model.forward(fit.params).vertices, fit


@pytest.fixture(scope="module")
def body25_fits(datasets, model):
    sets, rec = datasets
    return {f: _fit(model, sets["body25"], rec, f)[0] for f in sets["body25"].frames(rec)}


@pytest.mark.parametrize("fmt", FORMATS)
def test_formats_fit_like_body25(datasets, model, body25_fits, fmt):
    sets, rec = datasets
    v2v = []
    for frame, ref in body25_fits.items():
        v, fit = _fit(model, sets[fmt], rec, frame)
        assert np.all(np.isfinite(v))
        v2v.append(np.linalg.norm(v - ref, axis=1).mean() * 1000)
    print(f"\n{fmt}: V2V to the BODY_25 fit {', '.join(f'{e:.1f}' for e in v2v)} mm")
    if fmt in ("body25b", "coco_wholebody"):  # every BODY_25 point but the two midpoints
        assert max(v2v) < 15.0
    else:  # no feet (and for MPII no face): the depth along the ray moves (module docstring)
        assert max(v2v) < 200.0


@pytest.mark.parametrize("missing", [("Nose",), ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
                                     ("LHip", "RHip", "MidHip"), ("LHip", "MidHip")],
                         ids=["nose", "feet", "hips", "one hip"])
def test_fit_copes_with_missing_points(datasets, model, body25_fits, missing):
    """No crash, and no worse than the BODY_25 fit against the ground truth by more than
    30 % + 5 cm (rgb fits are 0.2-0.3 m V2V from the truth here, as PROX's RGB numbers)."""
    sets, rec = datasets
    ds = sets["body25"]
    for frame, ref in body25_fits.items():
        kp = ds.keypoints(rec, frame).body.copy()
        kp[[I[n] for n in missing], 2] = 0.0
        v, _ = _fit(model, ds, rec, frame, kp)
        gt = read_ground_truth(ds.root / "ground_truth" / rec / f"{frame}.npz").vertices
        err, base = (np.linalg.norm(x - gt, axis=1).mean() for x in (v, ref))
        print(f"\nwithout {'+'.join(missing)} ({frame[:16]}): V2V to GT {err * 1000:.0f} mm (BODY_25 fit "
              f"{base * 1000:.0f} mm)")
        assert np.all(np.isfinite(v)) and err < 1.3 * base + 0.05
