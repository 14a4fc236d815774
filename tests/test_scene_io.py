"""PROX SDF file format, sample-position convention, caching, bad input, make_sdf.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from prox_drake.errors import SceneError
from prox_drake.scene import Scene, SDFGrid, load_scene_mesh
from prox_drake.scene.synthetic import grid_quad, scan_like_room

REPO = Path(__file__).resolve().parent.parent
PLANE_Z = 0.3


def plane_mesh(z=PLANE_Z, half=3.0):
    V, F = grid_quad([-half, -half, z], [2 * half, 0, 0], [0, 2 * half, 0], 4, 4)
    return trimesh.Trimesh(V, F, process=False)


def reference_grid_sample(grid, P):
    """PROX's lookup re-implemented independently: norm = (v - min)/(max - min)*2 - 1, then
    F.grid_sample(sdf.view(1,1,D,D,D), norm[..., [2,1,0]], align_corners=True, padding='border')."""
    from scipy.ndimage import map_coordinates

    norm = (P - grid.bbox_min) / (grid.bbox_max - grid.bbox_min) * 2 - 1
    idx = (norm + 1) / 2 * (grid.dim - 1)  # align_corners=True unnormalisation
    idx = np.clip(idx, 0, grid.dim - 1)  # padding_mode='border'
    # grid_sample's (x, y, z) = norm[..., [2, 1, 0]] index (W, H, D) = (k, j, i)  =>  sdf[i, j, k]
    return map_coordinates(grid.values.astype(np.float64), idx.T, order=1, mode="nearest")


def test_sample_position_convention_voxel_corners():
    """A plane z = c has SDF z - c (exact, linear): node k must hold z_k - c with corner samples."""
    # tol ~ 0 makes every sample exact, so the linear field is reproduced to float precision.
    grid = SDFGrid.from_mesh(plane_mesh(), dim=33, padding=np.array([0.0, 0.0, 0.7]), progress=False, cache=False,
                             tol=1e-9)
    z = grid.sample_coords()[2]
    assert z[0] == grid.bbox_min[2] and np.isclose(z[-1], grid.bbox_max[2])
    col = grid.values[16, 16, :]
    corners = grid.bbox_min[2] + np.arange(33) * (grid.bbox_max[2] - grid.bbox_min[2]) / 32 - PLANE_Z
    centres = grid.bbox_min[2] + (np.arange(33) + 0.5) * (grid.bbox_max[2] - grid.bbox_min[2]) / 33 - PLANE_Z
    assert np.allclose(col, corners, atol=1e-5)
    assert not np.allclose(col, centres, atol=1e-2)
    # The query of a linear field is exact everywhere inside the box, equal to PROX's lookup.
    rng = np.random.default_rng(0)
    P = rng.uniform(grid.bbox_min, grid.bbox_max, (1000, 3))
    P[:, :2] *= 0.5  # away from the plane's rim
    assert np.allclose(grid.query(P), P[:, 2] - PLANE_Z, atol=1e-5)
    assert np.allclose(grid.query(P), reference_grid_sample(grid, P), atol=1e-6)


def test_prox_roundtrip_identical_queries(tmp_path, rng):
    grid = SDFGrid.from_mesh(scan_like_room(0.25).mesh, dim=40, padding=0.5, progress=False, cache=False)
    jpath, npath = grid.save_prox(tmp_path, "Room")
    assert jpath.name == "Room.json" and npath.name == "Room_sdf.npy"
    meta = json.loads(jpath.read_text())
    assert set(meta) == {"min", "max", "dim"} and meta["dim"] == 40
    arr = np.load(npath)
    assert arr.dtype == np.float32 and arr.shape == (40, 40, 40)
    back = SDFGrid.load_prox(tmp_path, "Room")
    P = rng.uniform(grid.bbox_min - 0.3, grid.bbox_max + 0.3, (5000, 3))
    d0, g0 = grid.query(P, with_gradient=True)
    d1, g1 = back.query(P, with_gradient=True)
    assert np.array_equal(d0, d1) and np.array_equal(g0, g1)
    inside = np.all((P >= grid.bbox_min) & (P <= grid.bbox_max), axis=1)
    assert np.allclose(d1[inside], reference_grid_sample(back, P[inside]), atol=1e-6)


def test_read_flat_array_and_extra_keys(tmp_path):
    D = 6
    vals = np.arange(D**3, dtype=np.float64)
    (tmp_path / "S.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 2, 3], "dim": D, "badding_val": 0.1,
                                                 "bbox": [[0, 0, 0], [1, 2, 3]]}))
    np.save(tmp_path / "S_sdf.npy", vals)
    g = SDFGrid.load_prox(tmp_path, "S")
    assert g.values.shape == (D, D, D) and g.values.dtype == np.float32
    assert g.values[1, 2, 3] == (1 * D + 2) * D + 3  # C order: sdf[i, j, k]
    assert np.isclose(g.query(np.array([[0.2, 0.8, 1.8]]))[0], (1 * D + 2) * D + 3)  # node (x_1, y_2, z_3)


def test_cache_reuses_grid(tmp_path, monkeypatch):
    monkeypatch.setenv("PROX_DRAKE_CACHE", str(tmp_path / "cache"))
    mesh = trimesh.creation.box(extents=(1, 1, 1))
    a = SDFGrid.from_mesh(mesh, dim=24, padding=0.3, progress=False, cache=True)
    files = sorted((tmp_path / "cache" / "sdf").iterdir())
    assert len(files) == 2
    b = SDFGrid.from_mesh(mesh, dim=24, padding=0.3, progress=False, cache=True)
    assert np.array_equal(a.values, b.values) and b.source.endswith("_sdf.npy")
    SDFGrid.from_mesh(mesh, dim=20, padding=0.3, progress=False, cache=True)  # other key
    assert len(list((tmp_path / "cache" / "sdf").iterdir())) == 4


def test_scene_load_prefers_prox_files(tmp_path, monkeypatch):
    monkeypatch.setenv("PROX_DRAKE_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "Box.ply"
    trimesh.creation.box(extents=(1, 1, 1)).export(path)
    s = Scene.load(path, dim=20, progress=False)
    assert s.name == "Box" and s.sdf.dim == 20 and s.sdf.query(np.zeros((1, 3)))[0] < 0
    s.sdf.save_prox(tmp_path / "sdf", "Box")
    s2 = Scene.load(path, sdf_dir=tmp_path / "sdf", dim=99)
    assert s2.sdf.dim == 20 and s2.sdf.source == str(tmp_path / "sdf" / "Box_sdf.npy")
    assert s2.surface.closest(np.zeros((1, 3)))[0][0] == pytest.approx(0.5)


# ---------------------------------------------------------------------- bad input
def _raises_naming(file_name, fn, *args, **kw):
    with pytest.raises(SceneError) as info:
        fn(*args, **kw)
    assert file_name in str(info.value), str(info.value)
    return str(info.value)


def test_missing_files(tmp_path):
    _raises_naming("nope.ply", load_scene_mesh, tmp_path / "nope.ply")
    _raises_naming("Gone.json", SDFGrid.load_prox, tmp_path, "Gone")
    (tmp_path / "Half.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1], "dim": 4}))
    _raises_naming("Half_sdf.npy", SDFGrid.load_prox, tmp_path, "Half")


def test_empty_mesh(tmp_path):
    (tmp_path / "empty.obj").write_text("# no geometry\n")
    msg = _raises_naming("empty.obj", load_scene_mesh, tmp_path / "empty.obj")
    assert "empty" in msg


def test_nan_mesh(tmp_path):
    (tmp_path / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    msg = _raises_naming("nan.obj", load_scene_mesh, tmp_path / "nan.obj")
    assert "NaN" in msg


def test_degenerate_bbox(tmp_path):
    path = tmp_path / "flat.ply"
    plane_mesh().export(path)
    mesh = load_scene_mesh(path)
    msg = _raises_naming("flat.ply", SDFGrid.from_mesh, mesh, dim=16, padding=0.0, progress=False, cache=False)
    assert "degenerate" in msg
    (tmp_path / "Flat.json").write_text(json.dumps({"min": [0, 0, 1], "max": [1, 1, 1], "dim": 4}))
    np.save(tmp_path / "Flat_sdf.npy", np.zeros((4, 4, 4), np.float32))
    assert "degenerate" in _raises_naming("Flat.json", SDFGrid.load_prox, tmp_path, "Flat")


def test_dim_mismatch(tmp_path):
    (tmp_path / "S.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1], "dim": 8}))
    np.save(tmp_path / "S_sdf.npy", np.zeros((6, 6, 6), np.float32))
    assert "dim=8" in _raises_naming("S_sdf.npy", SDFGrid.load_prox, tmp_path, "S")
    np.save(tmp_path / "S_sdf.npy", np.zeros((8, 8, 4, 16), np.float32))  # right size, wrong shape
    _raises_naming("S_sdf.npy", SDFGrid.load_prox, tmp_path, "S")
    (tmp_path / "S.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1]}))
    assert "dim" in _raises_naming("S.json", SDFGrid.load_prox, tmp_path, "S")


# ---------------------------------------------------------------------- program
def test_make_sdf_end_to_end(tmp_path):
    mesh_path = tmp_path / "MyRoom.ply"
    scan_like_room(0.3).mesh.export(mesh_path)
    out = tmp_path / "sdf"
    env = {"PROX_DRAKE_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    py = str(REPO / ".venv" / "bin" / "python") if (REPO / ".venv" / "bin" / "python").exists() else sys.executable
    r = subprocess.run([py, str(REPO / "programs" / "make_sdf.py"), str(mesh_path), "--dim", "24", "--out", str(out),
                        "--padding", "0.4"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    g = SDFGrid.load_prox(out, "MyRoom")
    assert g.dim == 24
    mesh = load_scene_mesh(mesh_path)
    assert np.allclose(g.bbox_min, mesh.bounds[0] - 0.4) and np.allclose(g.bbox_max, mesh.bounds[1] + 0.4)
    assert g.query(np.array([[2.5, 2.0, 1.3]]))[0] > 0  # free space in the room
    # Bad input: one line on stderr, exit status 2, no traceback.
    r = subprocess.run([py, str(REPO / "programs" / "make_sdf.py"), str(tmp_path / "missing.ply"), "--dim", "8",
                        "--out", str(out)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "missing.ply" in r.stderr and r.stderr.count("\n") == 1
