"""Stand-in results for exercising the viewer without fitting (tests, the size benchmark).

``results_from_ground_truth`` writes a synthetic dataset's ground truth, optionally shifted,
as fit results in the PROX results layout (``OUT/<rec>/results/<frame>/000.npz`` +
``config.json`` naming the dataset), so ``load_review`` and ``programs/view.py`` read it like
a real run.  ``long_review`` makes an in-memory review of many posed frames (the body model
driven by a simple gait) in a dataset's scene, to measure a long sequence's HTML size.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prox_drake.io import FrameResult, ProxDataset, read_ground_truth, write_frame_result, write_run_config
from prox_drake.viz.review import Review, ReviewFrame, load_review


def results_from_ground_truth(dataset: str | os.PathLike, out: str | os.PathLike, rec: str,
                              offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[str]:
    """Write every ground-truth frame of ``rec`` as a result, translated by ``offset`` (W, m).

    Returns the frame names written.
    """
    from prox_drake.body import load_body_model

    ds = ProxDataset(dataset)
    names = []
    faces = None
    for name in ds.frames(rec):
        path = Path(dataset) / "ground_truth" / rec / f"{name}.npz"
        if not path.is_file():
            continue
        gt = read_ground_truth(path)
        if faces is None:
            faces = load_body_model(gt.model or "anny").faces
        d = np.asarray(offset, dtype=float)
        kp = gt.keypoints if gt.keypoints is not None else gt.joints[:25]
        write_frame_result(out, rec, name, FrameResult(vertices=gt.vertices + d, joints=gt.joints + d,
                                                       keypoints=kp + d, model=gt.model or "anny",
                                                       status="ground truth", faces=faces),
                           overwrite=True)
        names.append(name)
    write_run_config(out, rec, {"model": "anny", "dataset": os.fspath(Path(dataset).resolve()),
                                "note": "ground truth written as results (viewer tests)"})
    return names


def long_review(results: str | os.PathLike, n_frames: int = 300, step: float = 0.01) -> Review:
    """A review of ``n_frames`` distinct posed bodies in the scene of an existing results folder.

    Frame i is the first result's body model re-posed with a walking-like swing of the hips,
    knees and shoulders, moved ``step`` m per frame along the camera's x axis (so every frame's
    mesh differs, as in a real sequence).  Detected keypoints are the reprojected fitted ones
    (confidence 1), so the keypoint rays are drawn too.
    """
    from prox_drake.body import load_body_model

    base = load_review(results)
    model = load_body_model("anny")
    params = model.rest_params()
    first = base.frames[0]
    cam = base.camera
    shift = first.vertices.mean(axis=0) - model.forward(params).vertices.mean(axis=0)
    frames = []
    for i in range(n_frames):
        ph = 2 * np.pi * i / 30.0
        p = model.rest_params()
        for side, sgn in (("L", 1.0), ("R", -1.0)):
            p.pose[model.joint_index(f"upperleg01.{side}"), 0] = 0.4 * sgn * np.sin(ph)
            p.pose[model.joint_index(f"lowerleg01.{side}"), 0] = 0.4 * (1 + np.sin(ph + sgn * np.pi / 2))
            p.pose[model.joint_index(f"upperarm01.{side}"), 0] = -0.3 * sgn * np.sin(ph)
        p.translation = shift + (cam.R_WC[:, 0] * step * (i - n_frames / 2) if cam is not None else 0.0)
        o = model.forward(p)
        kp3 = o.keypoints
        kp2 = None
        if cam is not None:
            uv, _ = cam.project(kp3)
            kp2 = np.concatenate([uv, np.ones((len(uv), 1))], axis=1)
        frames.append(ReviewFrame(name=f"synthetic_{i:05d}", vertices=o.vertices, keypoints3d=kp3, keypoints2d=kp2))
    base.frames = frames
    return base
