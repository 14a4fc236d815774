"""Pre-fit plausibility checks (issue #20): each bad input gives an InputError naming its file.

One small dataset per test: a 640 x 360 colour camera (f = 530 px, c = (320, 180)), a
Kinect-like 512 x 424 depth camera (c = (256, 212)), cam2world near the origin, an SDF box
of [-3, 3] x [-3, 3] x [0, 3] m for the scene.  Each test breaks one thing.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import trimesh

from prox_drake.errors import InputError, NoPersonError, SceneError
from prox_drake.io import validate
from prox_drake.io.calibration import read_calibration, read_cam2world, write_calibration, write_cam2world
from prox_drake.io.dataset import ProxDataset
from prox_drake.io.ground_truth import read_ground_truth
from prox_drake.io.images import write_color, write_depth_png, write_mask_png
from prox_drake.io.keypoints import Keypoints2D, read_openpose_json, write_openpose_json
from prox_drake.io.results import read_frame_result
from prox_drake.scene import Scene, SDFGrid, load_scene_mesh

REC = "Lab_00001_01"
FRAME = "s001_frame_00001__00.00.00.033"
W, H = 640, 360


def _body(x0=200.0, y0=60.0, conf=0.8) -> np.ndarray:
    """A standing person ~240 px tall: head (nose) at the top, ankles at the bottom."""
    body = np.zeros((25, 3))
    body[:, 0] = x0 + np.linspace(0, 40, 25)
    body[:, 1] = y0 + np.linspace(0, 240, 25)
    body[:, 2] = conf
    body[[0, 15, 16, 17, 18], 1] = y0  # head rows at the top
    body[[11, 14], 1] = y0 + 240  # ankles at the bottom
    return body


@pytest.fixture
def ds(tmp_path):
    write_calibration(tmp_path / "calibration" / "Color.json", 530.0, 530.0, 320.0, 180.0)
    write_calibration(tmp_path / "calibration" / "IR.json", 365.0, 365.0, 256.0, 212.0)
    X_WC = np.eye(4)
    X_WC[:3, 3] = [0.5, -1.0, 1.2]
    write_cam2world(tmp_path / "cam2world" / "Lab.json", X_WC)
    (tmp_path / "sdf").mkdir()
    (tmp_path / "sdf" / "Lab.json").write_text(json.dumps({"min": [-3, -3, 0], "max": [3, 3, 3], "dim": 8}))
    write_color(tmp_path / "recordings" / REC / "Color" / f"{FRAME}.jpg", np.zeros((H, W, 3), np.uint8))
    write_mask_png(tmp_path / "recordings" / REC / "BodyIndexColor" / f"{FRAME}.png", np.ones((H, W), bool))
    depth = np.zeros((424, 512))
    depth[200:220, 250:260] = 2.0
    write_depth_png(tmp_path / "recordings" / REC / "Depth" / f"{FRAME}.png", depth)
    write_openpose_json(tmp_path / "keypoints" / REC / f"{FRAME}_keypoints.json", [Keypoints2D(body=_body())])
    return ProxDataset(tmp_path)


def _raises(error, path, fn, *args, match=None):
    """``fn(*args)`` raises ``error`` whose path is ``path`` (and whose message matches ``match``)."""
    with pytest.raises(error, match=match) as info:
        fn(*args)
    assert info.value.path == str(path), (info.value.path, str(path))
    return str(info.value)


def test_the_good_dataset_passes_every_check(ds):
    camera = ds.camera("Lab")
    assert (camera.width, camera.height, camera.fx) == (W, H, 530.0)
    assert ds.keypoints(REC, FRAME).body.shape == (25, 3)
    assert ds.read_depth(REC, FRAME).shape == (424, 512)
    assert len(ds.depth_points(REC, FRAME, mask=False)) == 200


# ---------------------------------------------------------------------------- intrinsics
@pytest.mark.parametrize("f", [1e300, 1e6, 0.0, -5.0])
def test_absurd_focal_length_names_color_json(ds, f):
    path = ds.calibration_path("Color")
    write_calibration(path, f, 530.0, 320.0, 180.0)
    _raises(InputError, path, read_calibration, path, match="focal lengths")
    _raises(InputError, path, ProxDataset(ds.root).camera, "Lab")


@pytest.mark.parametrize(
    "fx, cx, cy, match",
    [(20_000.0, 320.0, 180.0, "fx = 20000 px is not within 0.1x..20x"),  # 31x the 640 px side
     (30.0, 320.0, 180.0, "fx = 30 px is not within"),  # 0.05x: a 170 deg field of view
     (530.0, 951.3, 536.8, "principal point"),  # a 1920x1080 calibration with 640x360 images
     (530.0, -10.0, 180.0, "principal point")],
)
def test_intrinsics_must_fit_the_colour_image(ds, fx, cx, cy, match):
    path = ds.calibration_path("Color")
    write_calibration(path, fx, 530.0, cx, cy)
    read_calibration(path)  # plausible on its own: only the image size shows the problem
    message = _raises(InputError, path, ProxDataset(ds.root).camera, "Lab", match=match)
    assert "640 x 360" in message and FRAME in message  # names the image the size came from


def test_intrinsics_are_not_checked_against_the_default_size(ds):
    # Without colour images the size is the 1920x1080 guess: a 64x48 camera must still load.
    write_calibration(ds.calibration_path("Color"), 60.0, 60.0, 32.0, 24.0)
    for p in (ds.root / "recordings" / REC / "Color").iterdir():
        p.unlink()
    assert ProxDataset(ds.root).camera("Lab").fx == 60.0


def test_extrinsic_and_distortion_bounds(ds):
    path = ds.calibration_path("IR")
    write_calibration(path, 365.0, 365.0, 256.0, 212.0, T=[1e9, 0.0, 0.0])
    _raises(InputError, path, read_calibration, path, match="view_mtx translation")
    write_calibration(path, 365.0, 365.0, 256.0, 212.0, k=[1e300, 0, 0, 0, 0])
    _raises(InputError, path, read_calibration, path, match="distortion")


# ---------------------------------------------------------------------------- keypoints
def _write_body(ds, body):
    path = ds.keypoints_path(REC, FRAME)
    write_openpose_json(path, [Keypoints2D(body=body)])
    return path


def test_keypoints_all_on_one_pixel_are_no_person(ds):
    body = _body()
    body[:, :2] = [320.0, 180.0]
    path = _write_body(ds, body)
    _raises(NoPersonError, path, ds.keypoints, REC, FRAME, match="degenerate detection.*span 0 px")
    _raises(NoPersonError, path, read_openpose_json, path, match="degenerate")  # the plain reader too
    _raises(NoPersonError, path, read_openpose_json, path, 0, match="person 0 is not usable")
    body[3, :2] += [2.0, 2.0]  # a 2 px box is still degenerate ...
    _raises(NoPersonError, _write_body(ds, body), ds.keypoints, REC, FRAME)
    body[3, :2] += [3.0, 0.0]  # ... 5 px is not
    _write_body(ds, body)
    assert ds.keypoints(REC, FRAME).body_confidence == pytest.approx(20.0)


def test_degenerate_person_is_skipped_when_another_is_usable(ds):
    point = _body(conf=0.95)
    point[:, :2] = [10.0, 10.0]  # higher summed confidence, but one pixel
    write_openpose_json(ds.keypoints_path(REC, FRAME), [Keypoints2D(body=point), Keypoints2D(body=_body())])
    assert ds.keypoints(REC, FRAME).person_index == 1
    assert ds.keypoints(REC, FRAME, person="first").person_index == 1


@pytest.mark.parametrize("shift", [(5000.0, 0.0), (0.0, -5000.0), (-1000.0, 0.0)])
def test_keypoints_off_the_image_name_the_file(ds, shift):
    body = _body()
    body[:, :2] += shift
    path = _write_body(ds, body)
    message = _raises(InputError, path, ds.keypoints, REC, FRAME, match="outside the 640 x 360 image")
    assert "+25% margin" in message


def test_keypoints_slightly_outside_are_kept(ds):
    body = _body(x0=560.0)  # right-most keypoints at x = 600 .. ; shift so some leave the image
    body[:, 0] += 150.0  # x up to 750 px: 110 px beyond 640, within the 160 px (25 %) margin
    _write_body(ds, body)
    assert ds.keypoints(REC, FRAME).body[:, 0].max() == pytest.approx(750.0)
    body[0, 0] = 640 + 161.0  # one keypoint beyond the margin
    _raises(InputError, _write_body(ds, body), ds.keypoints, REC, FRAME, match="body\\[0\\]")
    body[0, 2] = 0.0  # ... unless it is not detected: undetected keypoints are ignored
    _write_body(ds, body)
    assert ds.keypoints(REC, FRAME).body[0, 2] == 0.0


def test_hand_keypoints_are_checked_too(ds):
    hand = np.column_stack([np.full(21, 9000.0), np.linspace(0, 50, 21), np.full(21, 0.5)])
    path = ds.keypoints_path(REC, FRAME)
    write_openpose_json(path, [Keypoints2D(body=_body(), left_hand=hand)])
    _raises(InputError, path, ds.keypoints, REC, FRAME, match="left hand")


@pytest.mark.parametrize("conf, ok", [(-0.1, False), (2.5, False), (1.0, True), (1.05, True)])
def test_keypoint_confidences(ds, conf, ok):
    body = _body()
    body[4, 2] = conf
    path = _write_body(ds, body)
    if ok:
        assert ds.keypoints(REC, FRAME).body[4, 2] == conf
    else:
        _raises(InputError, path, ds.keypoints, REC, FRAME, match="confidences")


def test_upside_down_keypoints_are_accepted_and_reported(ds):
    """Decision: a handstand / a person lying head-down is a legitimate pose, not an input error."""
    upright = _body()
    flipped = upright.copy()
    flipped[:, 1] = 360.0 - flipped[:, 1]  # the image turned upside down
    _write_body(ds, flipped)
    kp = ds.keypoints(REC, FRAME)  # no error
    assert validate.keypoints_inverted(upright) is False and validate.keypoints_inverted(kp.body) is True
    # Relative to world up: a camera rolled 180 deg about its axis sees an upright person inverted.
    R_WC = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # OpenCV camera looking along +y, z up
    rolled = R_WC @ np.diag([-1.0, -1.0, 1.0])
    assert validate.keypoints_inverted(upright, R_WC) is False
    assert validate.keypoints_inverted(flipped, rolled) is False
    no_head = upright.copy()
    no_head[[0, 15, 16, 17, 18], 2] = 0
    assert validate.keypoints_inverted(no_head) is None


# ---------------------------------------------------------------------------- cam2world
@pytest.mark.parametrize(
    "edit, match",
    [(lambda X: X.__setitem__((0, 3), 1e9), "translation"),
     (lambda X: X.__setitem__((slice(0, 3), 3), [2000.0, 1500.0, 1200.0]), "units must be metres"),  # millimetres
     (lambda X: X.__setitem__((slice(0, 3), slice(0, 3)), np.diag([1.0, 1.0, -1.0])), "not a rotation"),  # mirror
     (lambda X: X.__setitem__((slice(0, 3), slice(0, 3)), 1.1 * np.eye(3)), "not a rotation"),  # scaled
     (lambda X: X.__setitem__((0, 1), 0.2), "not a rotation"),  # sheared
     (lambda X: X.__setitem__((3, 2), 0.5), "last row")],
)
def test_non_rigid_or_huge_cam2world_names_the_file(ds, edit, match):
    X = np.eye(4)
    edit(X)
    path = ds.cam2world_path("Lab")
    write_cam2world(path, X)
    _raises(InputError, path, read_cam2world, path, match=match)
    _raises(InputError, path, ds.camera, "Lab", match=match)


def test_camera_must_be_near_its_scene(ds):
    path = ds.cam2world_path("Lab")
    X = np.eye(4)
    X[:3, 3] = [3.0 + 2.9, 0.0, 1.0]  # 2.9 m outside the box: allowed (scans miss corners)
    write_cam2world(path, X)
    assert ds.camera("Lab").p_WC[0] == pytest.approx(5.9)
    X[:3, 3] = [40.0, 0.0, 1.0]  # another scene's cam2world
    write_cam2world(path, X)
    message = _raises(InputError, path, ProxDataset(ds.root).camera, "Lab", match="37 m outside the scene box")
    assert "Lab.json" in message and "sdf" in message  # names where the box came from


def test_upside_down_camera_names_the_file(ds):
    """A camera looking along +y of a z-up scan: upright (image down = -z) and looking straight
    down pass; the same camera rolled 180 deg about its optical axis is refused."""
    path = ds.cam2world_path("Lab")
    upright = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: x_C, y_C, z_C in W
    roll = np.diag([-1.0, -1.0, 1.0])  # 180 deg about the optical axis z_C
    down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # z_C = -z_W, image down = -y_W
    for R, ok in ((upright, True), (down, True), (upright @ roll, False)):
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = R, [0.5, -1.0, 1.2]
        write_cam2world(path, X)
        if ok:
            assert np.allclose(ProxDataset(ds.root).camera("Lab").X_WC[:3, :3], R)
        else:
            _raises(InputError, path, ProxDataset(ds.root).camera, "Lab", match="upside-down camera")


def test_camera_box_from_the_mesh_without_sdf(ds):
    (ds.root / "sdf" / "Lab.json").unlink()
    mesh_path = ds.scene_mesh_path("Lab")
    mesh_path.parent.mkdir()
    trimesh.creation.box(extents=(2.0, 2.0, 2.0)).export(mesh_path)
    assert ds.camera("Lab").p_WC[2] == pytest.approx(1.2)
    X = np.eye(4)
    X[:3, 3] = [0.0, 10.0, 0.0]
    write_cam2world(ds.cam2world_path("Lab"), X)
    message = _raises(InputError, ds.cam2world_path("Lab"), ProxDataset(ds.root).camera, "Lab", match="outside")
    assert "Lab.ply" in message


# ---------------------------------------------------------------------------- depth, images
@pytest.mark.parametrize("shape", [(1080, 1920), (212, 256), (512, 424)])  # colour size, half size, transposed
def test_depth_image_of_wrong_size_names_the_file(ds, shape):
    path = ds.depth_path(REC, FRAME)
    write_depth_png(path, np.full(shape, 1.5))
    message = _raises(InputError, path, ds.read_depth, REC, FRAME, match="IR principal point")
    assert "IR.json" in message and "512 x 424" in message
    _raises(InputError, path, ds.depth_points, REC, FRAME)


def test_depth_images_of_one_dataset_share_a_size(ds):
    ds.read_depth(REC, FRAME)
    other = "s001_frame_00002__00.00.00.066"
    path = ds.depth_path(REC, other)
    write_depth_png(path, np.full((400, 500), 1.5))  # passes the principal point test alone
    _raises(InputError, path, ds.read_depth, REC, other, match="500 x 400 px, but")


def test_masks_and_colour_images_must_match_the_colour_size(ds):
    mask = ds.mask_path(REC, FRAME)[0]
    write_mask_png(mask, np.ones((180, 320), bool))
    _raises(InputError, mask, ds.read_mask, REC, FRAME, match="BodyIndexColor mask is 320 x 180")
    color = ds.color_path(REC, FRAME)
    other = "s001_frame_00002__00.00.00.066"
    write_color(ds.color_path(REC, other), np.zeros((100, 100, 3), np.uint8))
    _raises(InputError, ds.color_path(REC, other), ds.read_color, REC, other, match="100 x 100")
    assert ds.read_color(REC, FRAME).shape == (H, W, 3) and color.is_file()


def test_depth_sized_mask_of_wrong_size_names_the_mask(ds):
    ds.mask_path(REC, FRAME)[0].unlink()
    kinect = ds.recording_dir(REC) / "BodyIndex" / f"{FRAME}.png"
    write_mask_png(kinect, np.ones((100, 100), bool))
    _raises(InputError, kinect, ds.depth_points, REC, FRAME, match="BodyIndex mask is 100 x 100")


# ---------------------------------------------------------------------------- scene
@pytest.fixture
def scene_files(tmp_path):
    mesh_path = tmp_path / "Box.ply"
    trimesh.creation.box(extents=(2.0, 2.0, 2.0)).export(mesh_path)
    # 32^3 over a 3 m box: voxel 0.097 m, so the value check's limit is 0.26 m.
    grid = SDFGrid.from_mesh(load_scene_mesh(mesh_path), dim=32, padding=0.5, progress=False, cache=False)
    grid.save_prox(tmp_path / "sdf", "Box")
    return mesh_path, tmp_path / "sdf", grid


def test_sdf_of_its_mesh_loads(scene_files):
    mesh_path, sdf_dir, _ = scene_files
    assert Scene.load(mesh_path, sdf_dir=sdf_dir).sdf.dim == 32


def _shift_box(sdf_dir, grid, shift):
    jpath = sdf_dir / "Box.json"
    jpath.write_text(json.dumps({"min": (grid.bbox_min + shift).tolist(), "max": (grid.bbox_max + shift).tolist(),
                                 "dim": grid.dim}))
    return jpath


@pytest.mark.parametrize("shift", [[10.0, 0.0, 0.0], [0.0, 0.0, -10.0], [0.0, 0.7, 0.0]])
def test_sdf_shifted_off_its_mesh_names_the_sdf_json(scene_files, shift):
    mesh_path, sdf_dir, grid = scene_files
    jpath = _shift_box(sdf_dir, grid, shift)
    start = time.perf_counter()
    message = _raises(SceneError, jpath, Scene.load, mesh_path, sdf_dir, match="does not cover the scan")
    assert "Box.ply" in message and time.perf_counter() - start < 5.0


def test_sdf_shifted_within_its_padding_fails_the_value_check(scene_files):
    # The 0.5 m padding still covers the scan after a 0.3 m diagonal shift, but the grid's zero
    # set no longer passes through the scan's corners (median |d| ~0.4 m).
    mesh_path, sdf_dir, grid = scene_files
    _shift_box(sdf_dir, grid, [0.3, 0.3, 0.3])
    _raises(SceneError, sdf_dir / "Box_sdf.npy", Scene.load, mesh_path, sdf_dir, match="not zero on the scan")


def test_sdf_of_another_scene_with_the_same_box_names_the_npy(scene_files):
    mesh_path, sdf_dir, grid = scene_files
    x, y, z = np.meshgrid(*grid.sample_coords(), indexing="ij")
    SDFGrid(np.sqrt(x**2 + y**2 + z**2) - 0.3, grid.bbox_min, grid.bbox_max).save_prox(sdf_dir, "Box")  # a ball
    _raises(SceneError, sdf_dir / "Box_sdf.npy", Scene.load, mesh_path, sdf_dir, match="not zero on the scan")


def test_shift_within_a_voxel_is_tolerated(scene_files):
    mesh_path, sdf_dir, grid = scene_files
    shift = 0.02  # well below the 0.097 m voxel: both checks must pass
    _shift_box(sdf_dir, grid, shift)
    assert Scene.load(mesh_path, sdf_dir=sdf_dir).sdf.bbox_min[0] == pytest.approx(grid.bbox_min[0] + shift)


def test_mesh_bounds_and_parser_errors(tmp_path, monkeypatch):
    from prox_drake.scene import mesh as mesh_mod

    path = tmp_path / "Room.ply"
    trimesh.creation.box().export(path)
    monkeypatch.setattr(mesh_mod, "MAX_FACES", 10)
    _raises(SceneError, path, load_scene_mesh, path, match="12 triangles, more than 10")
    monkeypatch.setattr(mesh_mod, "MAX_MESH_BYTES", 100)
    _raises(SceneError, path, load_scene_mesh, path, match="byte limit")
    monkeypatch.undo()
    bad = tmp_path / "Bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999\nproperty float x\nend_header\n")
    _raises(SceneError, bad, load_scene_mesh, bad, match="cannot read mesh")
    far = tmp_path / "Far.obj"
    far.write_text("v 1e300 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n")
    _raises(SceneError, far, load_scene_mesh, far, match="metres")


# ---------------------------------------------------------------------------- deep JSON, npz
@pytest.mark.parametrize("reader, name", [(read_openpose_json, "x_keypoints.json"), (read_calibration, "Color.json"),
                                          (read_cam2world, "Lab.json")])
def test_100000_deep_json_is_a_fast_input_error(tmp_path, reader, name):
    path = tmp_path / name
    path.write_text("[" * 100_000 + "]" * 100_000)
    start = time.perf_counter()
    _raises(InputError, path, reader, path, match="nested 100000 levels deep")
    assert time.perf_counter() - start < 1.0


def test_deep_sdf_json_is_a_scene_error(tmp_path):
    (tmp_path / "S.json").write_text('{"min":' * 50_000 + "0" + "}" * 50_000)
    np.save(tmp_path / "S_sdf.npy", np.zeros((4, 4, 4), np.float32))
    _raises(SceneError, tmp_path / "S.json", SDFGrid.load_prox, tmp_path, "S", match="nested 50000 levels")


def test_huge_numbers_in_json_are_input_errors(tmp_path):
    path = tmp_path / "Lab.json"
    path.write_text("[[1e999, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]")
    _raises(InputError, path, read_cam2world, path, match="out of the float64 range")
    path.write_text("[[" + "9" * 400 + ", 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]")
    _raises(InputError, path, read_cam2world, path, match="out of range")
    kp = tmp_path / "k_keypoints.json"
    kp.write_text(json.dumps({"people": [{"pose_keypoints_2d": [1] * 75}]}).replace("[1, ", "[1" + "0" * 5000 + ", ", 1))
    _raises(InputError, kp, read_openpose_json, kp, match="out of range")


def test_result_and_ground_truth_readers_check_arrays(tmp_path):
    good = {"vertices": np.zeros((4, 3)), "joints": np.zeros((2, 3)), "keypoints": np.zeros((25, 3))}
    path = tmp_path / "000.npz"
    np.savez(path, **{**good, "vertices": np.full((4, 3), np.nan)})
    _raises(InputError, path, read_frame_result, path, match="'vertices' holds NaN")
    np.savez(path, **{**good, "iterations": np.arange(3)})
    _raises(InputError, path, read_frame_result, path, match="'iterations' must be a single value")
    np.savez(path, **{**good, "faces": np.array([[0, 1, 9]])})
    _raises(InputError, path, read_frame_result, path, match="'faces' index outside")
    np.savez(path, **good, meta_list=np.arange(3), meta_seed=np.asarray(7))
    result = read_frame_result(path)
    assert result.metadata["seed"] == 7 and result.metadata["list"].tolist() == [0, 1, 2]
    gt = tmp_path / "gt.npz"
    np.savez(gt, **{**good, "vertices": np.full((4, 3), "a")})
    _raises(InputError, gt, read_ground_truth, gt, match="non-numeric")
