"""Fixed decimation of the body, vertex states and results-folder resolution (no browser)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from prox_drake.body import load_body_model
from prox_drake.errors import InputError
from prox_drake.viz.decimate import ClusterDecimation, decimate_static
from prox_drake.viz.review import CONTACT, FREE, PENETRATING, parse_frames, resolve_results, vertex_states


@pytest.fixture(scope="module")
def body():
    model = load_body_model("anny")
    return model, model.forward(model.rest_params()).vertices


def test_body_decimation_hits_target_and_stays_on_the_surface(body):
    model, rest = body
    dec = ClusterDecimation.from_mesh(rest, model.faces, 2500)
    assert abs(len(dec.faces) - 2500) <= 0.1 * 2500
    assert dec.faces.max() < dec.n_clusters
    v = dec.apply(rest)
    # Decimated vertices lie near the full surface (cluster means of a ~3 cm grid).
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(rest, model.faces, process=False), v)
    assert np.percentile(dist, 95) < 0.01 and dist.max() < 0.03
    # No degenerate or repeated faces.
    assert np.all((dec.faces[:, 0] != dec.faces[:, 1]) & (dec.faces[:, 1] != dec.faces[:, 2]))
    assert len(np.unique(np.sort(dec.faces, axis=1), axis=0)) == len(dec.faces)


def test_decimation_is_reused_for_posed_frames(body):
    model, rest = body
    dec = ClusterDecimation.from_mesh(rest, model.faces, 1500)
    p = model.rest_params()
    p.pose[model.joint_index("lowerleg01.L"), 0] = 1.2
    p.translation = np.array([1.0, 2.0, 0.5])
    posed = model.forward(p).vertices
    v = dec.apply(posed)
    assert v.shape == (dec.n_clusters, 3)
    # A pure translation moves every decimated vertex by the same amount.
    p2 = model.rest_params()
    p2.translation = np.array([0.3, -0.2, 0.1])
    moved = dec.apply(model.forward(p2).vertices) - dec.apply(rest)
    np.testing.assert_allclose(moved, np.tile([0.3, -0.2, 0.1], (dec.n_clusters, 1)), atol=1e-9)
    # States reduce as "worst of the merged vertices".
    mask = np.zeros(len(rest), bool)
    mask[0] = True
    assert dec.reduce_any(mask).sum() == (1 if dec.labels[0] >= 0 else 0)
    assert np.all(dec.reduce_min(np.zeros(len(rest))) == 0)


def test_static_decimation_of_a_box_keeps_it_small():
    box = trimesh.creation.box((1, 2, 3)).subdivide().subdivide().subdivide()
    v, f, c = decimate_static(box.vertices, box.faces, 200, colors=np.full((len(box.vertices), 3), 0.5))
    assert len(f) <= 260 and c.shape == (len(v), 3)
    assert np.allclose(c, 0.5)


def test_vertex_states_thresholds():
    sdf = np.array([0.5, 0.015, -0.005, -0.02, 0.015])
    contact = np.array([True, True, True, True, False])
    s = vertex_states(sdf, contact, 5)
    assert list(s) == [FREE, CONTACT, CONTACT, PENETRATING, FREE]
    assert list(vertex_states(None, contact, 5)) == [FREE] * 5


def test_parse_frames_and_resolve(tmp_path):
    assert list(parse_frames("1:3", 5)) == [1, 2]
    assert list(parse_frames(None, 3)) == [0, 1, 2]
    assert list(parse_frames("::2", 5)) == [0, 2, 4]
    assert list(parse_frames("4", 5)) == [4]
    (tmp_path / "out" / "RecA" / "results").mkdir(parents=True)
    assert resolve_results(tmp_path / "out" / "RecA") == (tmp_path / "out", "RecA")
    assert resolve_results(tmp_path / "out") == (tmp_path / "out", "RecA")
    (tmp_path / "out" / "RecB" / "results").mkdir(parents=True)
    with pytest.raises(InputError, match="--recording"):
        resolve_results(tmp_path / "out")
    with pytest.raises(InputError):
        resolve_results(tmp_path / "nothing")
