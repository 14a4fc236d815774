"""The main job on the embedded default: ANNY posed, written as a mesh, with timings.

``make demo`` runs this.  (Later layers extend it into the full demo: synthetic recording,
fit in ``prox`` mode, evaluation and the HTML review.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from prox_drake.body import FitLayout, default_layout_spec, load_body_model
from prox_drake.paths import atomic_open


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: demo_out)")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    model = load_body_model("anny")
    t_load = time.perf_counter() - t0
    params = model.rest_params()
    # A seated pose: hips flexed (-X), knees flexed (+X), arms resting forward.
    for side in ("L", "R"):
        params.pose[model.joint_index(f"upperleg01.{side}"), 0] = -1.5
        params.pose[model.joint_index(f"lowerleg01.{side}"), 0] = 1.5
        params.pose[model.joint_index(f"upperarm01.{side}"), 0] = 0.5
        params.pose[model.joint_index(f"lowerarm01.{side}"), 0] = 0.8
    params.translation = np.array([0.0, 0.0, 1.0])
    t0 = time.perf_counter()
    out = model.forward(params)
    t_forward = time.perf_counter() - t0
    layout = FitLayout(model, default_layout_spec(model))
    t0 = time.perf_counter()
    model.evaluate(model.keypoint_points(), params, layout, with_jacobian=True)
    t_kp = time.perf_counter() - t0

    mesh = trimesh.Trimesh(out.vertices, model.faces, process=False)
    path = args.out / "anny_seated.ply"
    with atomic_open(path, "wb") as fh:
        fh.write(mesh.export(file_type="ply"))
    print(f"ANNY: {model.n_vertices} vertices, {model.n_joints} joints, {model.n_shape} shape values")
    print(f"load {t_load * 1e3:.0f} ms | forward (all vertices) {t_forward * 1e3:.1f} ms | "
          f"BODY_25 + Jacobian ({layout.size} vars) {t_kp * 1e3:.1f} ms")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
