"""The per-model point-set cache stays bounded over many distinct vertex sets (a long recording
screens a new non-penetration set every frame)."""

import numpy as np

from prox_drake.body import load_body_model
from prox_drake.body.model import POINT_SET_CACHE


def test_vertex_point_cache_is_bounded():
    model = load_body_model("anny")
    rng = np.random.default_rng(0)
    for _ in range(3 * POINT_SET_CACHE):
        ids = np.sort(rng.choice(model.n_vertices, 200, replace=False))
        pts = model.vertex_points(ids)
        np.testing.assert_array_equal(pts.ids, ids)
    assert len(model._point_sets) <= POINT_SET_CACHE + 1
    again = model.vertex_points(ids)  # the newest set is still cached
    assert again is pts
