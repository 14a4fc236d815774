"""The synthetic PROX-layout dataset: read back by the io layer, its ground truth satisfies its
own constraints, and the keypoint noise model behaves as configured.

One tiny dataset (one living room, 5 still frames covering sit/lean/stand/wall) is generated
once for the module.
"""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from prox_drake.io import ProxDataset
from prox_drake.io.ground_truth import read_ground_truth
from prox_drake.scene import SDFGrid, SceneSurface, load_scene_mesh
from prox_drake.synth import render as R
from prox_drake.synth.generate import SynthConfig, frame_name, generate
from prox_drake.synth.keypoints import KeypointModel, NoiseConfig
from prox_drake.synth.scenes import make_scene

SIGMA = 3.0


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    cfg = SynthConfig.quick(out, seed=3, frames=5, progress=False, noise=NoiseConfig(sigma_px=SIGMA))
    summary = generate(cfg)
    ds = ProxDataset(out)
    rec = ds.recordings()[0]
    meta = json.loads((out / "ground_truth" / rec / "meta.json").read_text())
    return {"out": out, "ds": ds, "rec": rec, "meta": meta, "summary": summary}


def _gt(data, frame):
    return np.load(data["out"] / "ground_truth" / data["rec"] / f"{frame}.npz")


def test_layout_and_names(data):
    out, ds, rec = data["out"], data["ds"], data["rec"]
    scene = rec.split("_")[0]
    assert scene == "SynLivingRoom" and re.fullmatch(r"SynLivingRoom_\d{5}_\d{2}", rec)
    for path in (f"scenes/{scene}.ply", f"cam2world/{scene}.json", "calibration/Color.json", "calibration/IR.json",
                 f"sdf/{scene}.json", f"sdf/{scene}_sdf.npy"):
        assert (out / path).is_file(), path
    frames = ds.frames(rec)
    assert frames == sorted(frames) and len(frames) == 5
    assert frames[0] == "s001_frame_00001__00.00.00.033" == frame_name(0)
    assert frame_name(29) == "s001_frame_00030__00.00.01.000"
    for sub, ext in (("Color", "jpg"), ("Depth", "png"), ("BodyIndexColor", "png")):
        assert sorted(p.stem for p in (out / "recordings" / rec / sub).glob(f"*.{ext}")) == frames
    assert sorted(p.stem for p in (out / "ground_truth" / rec).glob("*.npz")) == frames
    assert data["meta"]["fps"] == 30 and data["meta"]["seed"] == 3 and data["meta"]["scene_kind"] == "living_room"
    gt = read_ground_truth(out / "ground_truth" / rec / f"{frames[0]}.npz")  # the evaluator's reader
    assert gt.model == "anny" and gt.vertices.shape == (13718, 3) and gt.contact.shape == (13718,)
    z = _gt(data, frames[0])
    assert z["vertices"].dtype == np.float32 and z["joints"].shape == (163, 3) and z["keypoints"].shape == (25, 3)
    assert z["param_pose"].shape == (163, 3) and z["param_shape"].shape == (6,)


def test_camera_reads_back(data):
    ds, meta = data["ds"], data["meta"]
    cam = ds.camera(meta["scene"])
    assert np.allclose(cam.X_WC, meta["camera_X_WC"])
    assert (cam.width, cam.height) == (1920, 1080)
    assert np.allclose([cam.fx, cam.fy, cam.cx, cam.cy], [1060.53, 1060.39, 951.30, 536.77], atol=0.01)
    height = cam.p_WC[2]
    assert 1.5 <= height <= 2.2
    ir = ds.calibration("IR")
    assert abs(ir.fx - 365.4) < 1 and abs(ir.cx - 256) < 2 and abs(ir.cy - 212) < 2


def test_ground_truth_constraints(data):
    """No surface vertex deeper than 5 mm in the written SDF; declared parts within 1 cm."""
    from prox_drake.body import load_body_model

    ds, rec = data["ds"], data["rec"]
    scene = rec.split("_")[0]
    grid = SDFGrid.load_prox(ds.sdf_dir, scene)
    surface = SceneSurface(load_scene_mesh(ds.scene_mesh_path(scene)))
    model = load_body_model("anny")
    surf = np.asarray(model.surface_ids)
    actions = set()
    for info in data["meta"]["frames"]:
        z = _gt(data, info["frame"])
        V = z["vertices"].astype(float)
        assert grid.query(V[surf]).min() >= -0.005, info
        parts = [str(p) for p in z["contact_parts"]]
        assert parts == info["contact_parts"] and parts
        for part in parts:
            d, _, _ = surface.closest(V[model.contact_sets[part]])
            assert d.min() <= 0.01, (info["frame"], part, d.min())
        # per-vertex labels agree with the exact distance (1 cm), only surface vertices
        d_all, _, _ = surface.closest(V[surf])
        assert z["contact"][surf][d_all > 0.011].sum() == 0
        assert z["contact"].sum() > 0 and not z["contact"][13348:].any()
        actions.add(info["action"])
    assert len(actions) >= 3  # stills mix sitting, leaning, standing, touching a wall


def test_keypoints_read_back(data):
    ds, rec, out = data["ds"], data["rec"], data["out"]
    for frame in ds.frames(rec):
        raw = json.loads((out / "keypoints" / rec / f"{frame}_keypoints.json").read_text())
        assert len(raw["people"]) == 1
        person = raw["people"][0]
        assert len(person["pose_keypoints_2d"]) == 75 and not any(person["hand_left_keypoints_2d"])
        assert len(person["face_keypoints_2d"]) == 210
        kp = ds.keypoints(rec, frame).body
        assert np.array_equal(kp, np.asarray(person["pose_keypoints_2d"]).reshape(25, 3))


def test_depth_points_on_body(data):
    ds, rec = data["ds"], data["rec"]
    from scipy.spatial import cKDTree

    for frame in ds.frames(rec):
        pts = ds.depth_points_world(rec, frame)
        assert len(pts) > 500, frame
        d = cKDTree(_gt(data, frame)["vertices"]).query(pts)[0]
        assert np.median(d) < 0.015, (frame, np.median(d))


def test_mask_covers_body_and_is_mirrored_on_disk(data):
    ds, rec, out = data["ds"], data["rec"], data["out"]
    cam = ds.camera(rec.split("_")[0])
    for frame in ds.frames(rec):
        mask, on_color = ds.read_mask(rec, frame)
        assert on_color and mask.shape == (1080, 1920) and (mask == 0).sum() > 1000
        uv, z = cam.project(_gt(data, frame)["vertices"][:13348].astype(float))
        uv = np.round(uv).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < 1920) & (uv[:, 1] >= 0) & (uv[:, 1] < 1080) & (z > 0)
        on = mask[uv[ok, 1], uv[ok, 0]] == 0
        assert on.mean() > 0.75, (frame, on.mean())
        raw = cv2.imread(str(out / "recordings" / rec / "BodyIndexColor" / f"{frame}.png"), cv2.IMREAD_GRAYSCALE)
        assert np.array_equal(raw, cv2.flip(mask, 1))  # PROX stores the images mirrored
        raw_on = raw[uv[ok, 1], 1919 - uv[ok, 0]] == 0
        assert raw_on.mean() > 0.75


def test_keypoint_noise_level(data):
    """Written minus projected GT keypoints = per-recording offsets + N(0, sigma) noise."""
    ds, rec, meta = data["ds"], data["rec"], data["meta"]
    cam = ds.camera(meta["scene"])
    offsets = np.asarray(meta["keypoint_offsets_px"])
    assert 0.5 < np.std(offsets) < 4.0
    res = []
    for info in meta["frames"]:
        z = _gt(data, info["frame"])
        clean, _ = cam.project(z["keypoints"])
        assert np.allclose(clean, z["keypoints_2d_clean"])
        kp = ds.keypoints(rec, info["frame"]).body
        conf = kp[:, 2]
        occ = z["keypoints_occluded"]
        vis = (conf > 0) & ~occ
        assert np.all((conf[vis] >= 0.3) & (conf[vis] <= 0.95))
        assert np.all(conf[occ] <= 0.25)
        if info["swapped"]:
            continue
        res.append(kp[vis, :2] - clean[vis] - offsets[vis])
    res = np.concatenate(res)
    assert len(res) > 50
    assert 0.7 * SIGMA < res.std() < 1.3 * SIGMA
    assert np.abs(res.mean(axis=0)).max() < 1.0


def test_occluded_keypoints_are_dropped_or_low_confidence():
    """Keypoints behind a wall are occluded: zero or low confidence; visible ones are not."""
    scene = make_scene("living_room", np.random.default_rng(0), spacing=0.1)
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    rays = RayMeshIntersector(scene.mesh)
    W, D = scene.size
    cam = R.color_camera(np.eye(4)).look_at([W / 2, 0.4, 1.6], [W / 2, D + 0.5, 1.0])
    model = KeypointModel(np.random.default_rng(1), NoiseConfig(sigma_px=3.0))
    rng = np.random.default_rng(2)
    behind = np.column_stack([np.linspace(W / 2 - 0.4, W / 2 + 0.4, 25), np.full(25, D + 0.4), np.linspace(0.9, 1.6, 25)])
    in_room = behind - [0, D / 2, 0]
    assert model.occluded(cam, behind, rays).all()
    assert not model.occluded(cam, in_room, rays).any()
    kp, _, occ, _ = model.detect(cam, behind, rays, rng)
    assert occ.all() and np.all(kp[:, 2] <= 0.25) and (kp[:, 2] == 0).any()
    kp, _, occ, _ = model.detect(cam, in_room, rays, rng)
    assert not occ.any() and np.all(kp[:, 2] >= 0.3)
