"""SMPL-X backend benchmark on a generated file with the real array shapes (no licensed file).

Cases: BODY_25 keypoints with Jacobian, 2 000 vertices with Jacobian, all 10 475 vertices
without Jacobian (pose correctives on, as in PROX).  The pose layout frees the global
rotation, the 24 non-root body/head joints (21 body joints, jaw, both eyes; 3 DoF each) and
the translation: 78 variables; "+ shape" adds the 10 betas.
Run: ``.venv/bin/python benchmarks/bench_body_smplx.py`` (pins BLAS to one thread).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, median_time, table  # noqa: E402

from prox_drake.body import FitLayout, LayoutSpec  # noqa: E402
from prox_drake.body.smplx import SMPLX_JOINT_NAMES, SmplxModel  # noqa: E402
from prox_drake.body.smplx_synthetic import write_fake_smplx  # noqa: E402


def smplx_rows(print_table: bool = True) -> list[list[str]]:
    """Time the SMPL-X backend; print (optionally) and return the markdown table rows."""
    with tempfile.TemporaryDirectory() as d:
        model = SmplxModel(write_fake_smplx(Path(d) / "SMPLX_FAKE.npz", 400, seed=0))
    rng = np.random.default_rng(0)
    joints = tuple((name, "xyz") for name in SMPLX_JOINT_NAMES[1:25])
    pose_layout = FitLayout(model, LayoutSpec(joints=joints))
    shape_layout = FitLayout(model, LayoutSpec(joints=joints, free_shape=tuple(range(model.n_betas))))
    base = model.rest_params(rng.normal(size=model.n_betas) * 0.5)
    base.extra["left_hand_pca"] = rng.normal(size=model.num_pca_comps)
    base.extra["right_hand_pca"] = rng.normal(size=model.num_pca_comps)
    params = pose_layout.unpack(pose_layout.pack(base) + rng.normal(size=pose_layout.size) * 0.2, base)
    kp = model.keypoint_points()
    v2k = model.vertex_points(rng.choice(model.n_vertices, 2000, replace=False))
    allv = model.vertex_points()
    cases = [
        ("BODY_25 keypoints + Jacobian (global, 24 joints, transl: 78 vars)",
         lambda: model.evaluate(kp, params, pose_layout, True)),
        ("2 000 vertices + Jacobian (78 vars)", lambda: model.evaluate(v2k, params, pose_layout, True)),
        ("all 10 475 vertices, no Jacobian", lambda: model.evaluate(allv, params)),
        ("BODY_25 keypoints + Jacobian incl. 10 betas (88 vars)",
         lambda: model.evaluate(kp, params, shape_layout, True)),
        ("2 000 vertices + Jacobian incl. 10 betas (88 vars)", lambda: model.evaluate(v2k, params, shape_layout, True)),
        ("skeleton only (kinematics, no shape derivatives)", lambda: model.kinematics(params)),
    ]
    rows = [[name, f"{median_time(fn) * 1e3:.2f}"] for name, fn in cases]
    if print_table:
        print(f"SMPL-X body benchmark (generated file, pose correctives on; machine: {machine()}; 1 BLAS thread)")
        print(table(["case", "median ms"], rows))
    return rows


if __name__ == "__main__":
    smplx_rows()
