"""Body-model benchmark: forward passes and analytic Jacobians of the ANNY backend.

Targets (one core): BODY_25 keypoints with Jacobian <= 5 ms; 2 000 vertices with Jacobian
<= 20 ms.  Run: ``.venv/bin/python benchmarks/bench_body.py`` (pins BLAS to one thread).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine, median_time, table  # noqa: E402

from prox_drake.body import FitLayout, default_layout_spec, load_body_model  # noqa: E402


def main() -> None:
    model = load_body_model("anny")
    rng = np.random.default_rng(0)
    pose_layout = FitLayout(model, default_layout_spec(model))
    shape_layout = FitLayout(model, default_layout_spec(model, free_shape=True))
    params = pose_layout.unpack(pose_layout.pack(model.rest_params()) + rng.normal(size=pose_layout.size) * 0.2,
                                model.rest_params())
    kp = model.keypoint_points()
    v2k = model.vertex_points(rng.choice(model.n_vertices, 2000, replace=False))
    allv = model.vertex_points()
    cases = [
        ("BODY_25 keypoints + Jacobian (pose, global, transl)", lambda: model.evaluate(kp, params, pose_layout, True), 5),
        ("2 000 vertices + Jacobian (pose, global, transl)", lambda: model.evaluate(v2k, params, pose_layout, True), 20),
        ("all 13 718 vertices, no Jacobian", lambda: model.evaluate(allv, params), None),
        ("BODY_25 keypoints + Jacobian incl. shape", lambda: model.evaluate(kp, params, shape_layout, True), None),
        ("2 000 vertices + Jacobian incl. shape", lambda: model.evaluate(v2k, params, shape_layout, True), None),
    ]
    rows = []
    for name, fn, target in cases:
        t = median_time(fn) * 1e3
        status = "" if target is None else ("ok" if t <= target else "MISSED")
        rows.append([name, f"{t:.2f}", "" if target is None else f"<= {target}", status])
    print(f"ANNY body benchmark ({pose_layout.size} fit variables without shape; machine: {machine()}; 1 BLAS thread)")
    print(table(["case", "median ms", "target ms", ""], rows))


if __name__ == "__main__":
    main()
