"""Depth -> colour-frame points: a hand-computed plane, IR->Color transform, masks, flip."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from prox_drake.errors import InputError
from prox_drake.io.calibration import CameraCalibration, read_calibration, write_calibration, write_cam2world
from prox_drake.io.dataset import ProxDataset
from prox_drake.io.depth import depth_points, points_to_world
from prox_drake.io.images import read_depth, write_depth_png, write_mask_png

# A 4x3 depth camera (fx = fy = 100, cx = 2, cy = 1.5) whose frame is offset from the device
# frame D by p_ID = (0.1, 0, 0); the colour camera is rotated 90 deg about z from D and
# shifted: p_C = Rz90 p_D + (-0.05, 0, 0), with fx = fy = 100, cx = 4, cy = 5 on an 8x6 image.
RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
IR = CameraCalibration(100.0, 100.0, 2.0, 1.5, view_mtx=np.hstack([np.eye(3), [[0.1], [0.0], [0.0]]]))
COLOR = CameraCalibration(100.0, 100.0, 4.0, 5.0, view_mtx=np.hstack([RZ90, [[-0.05], [0.0], [0.0]]]))
PLANE = np.full((3, 4), 2.0)  # every pixel sees the plane z_I = 2 m


def expected_point(u: int, v: int) -> np.ndarray:
    """By hand: p_I = 2 * ((u-2)/100, (v-1.5)/100, 1); p_D = p_I - (0.1, 0, 0); p_C = Rz90 p_D + (-0.05, 0, 0)."""
    x_I, y_I = 2 * (u - 2) / 100, 2 * (v - 1.5) / 100
    x_D, y_D = x_I - 0.1, y_I
    return np.array([-y_D - 0.05, x_D, 2.0])


def test_plane_without_mask_matches_hand_computation():
    points = depth_points(PLANE, IR, COLOR)
    expected = np.array([expected_point(u, v) for v in range(3) for u in range(4)])
    assert points.shape == (12, 3)
    assert np.allclose(points, expected, atol=1e-12)
    # e.g. pixel (3, 1): p_C = (-0.04, -0.08, 2) exactly
    assert np.allclose(points[1 * 4 + 3], [-0.04, -0.08, 2.0], atol=1e-12)


def test_colour_mask_keeps_only_body_pixels_inside_image():
    # Pixel (u, v) lands on colour pixel (3 - v, u - 2): only u in {2, 3} are inside the 8x6 image.
    mask = np.full((6, 8), 255, np.uint8)
    mask[1, 2] = 0  # body at colour pixel (x=2, y=1) <- depth pixel (3, 1)
    points = depth_points(PLANE, IR, COLOR, mask=mask, mask_on_color=True)
    assert np.allclose(points, [expected_point(3, 1)], atol=1e-12)
    everything = depth_points(PLANE, IR, COLOR, mask=np.zeros((6, 8), np.uint8))
    assert len(everything) == 6  # u in {2, 3} x v in {0, 1, 2}


def test_depth_sized_kinect_mask_and_invalid_depth_and_min_z():
    depth = PLANE.copy()
    depth[0, 0] = 0.0  # no measurement
    depth[2, 3] = 0.005  # too close: dropped by z > 0.01
    body_index = np.full((3, 4), 255, np.uint8)
    body_index[:, :2] = 0  # Kinect body index 0 = first tracked body
    points = depth_points(depth, IR, COLOR, mask=body_index, mask_on_color=False)
    assert np.allclose(points, [expected_point(1, 0), expected_point(0, 1), expected_point(1, 1),
                                expected_point(0, 2), expected_point(1, 2)], atol=1e-12)


def test_distortion_is_undone():
    ir = CameraCalibration(300.0, 300.0, 20.0, 15.0, k=np.array([0.1, -0.05, 0.001, 0.002, 0.0]))
    p_true = np.array([[0.05, -0.03, 1.5]])
    uv = cv2.projectPoints(p_true, np.zeros(3), np.zeros(3), ir.K, ir.k)[0].ravel()
    # Depth image holding only that (sub-pixel rounded) pixel; compare the ray direction.
    u, v = int(round(uv[0])), int(round(uv[1]))
    depth = np.zeros((40, 50))
    depth[v, u] = 1.5
    p = depth_points(depth, ir, CameraCalibration(300.0, 300.0, 20.0, 15.0))[0]
    back = cv2.projectPoints(p[None], np.zeros(3), np.zeros(3), ir.K, ir.k)[0].ravel()
    assert np.allclose(back, [u, v], atol=1e-3)


def test_depth_png_units_and_flip(tmp_path):
    depth = np.zeros((3, 4))
    depth[1, 3] = 1.234
    write_depth_png(tmp_path / "d.png", depth, flip=True)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[1, 0] == round(1.234 * 8000)  # stored mirrored, mm x 8
    assert np.array_equal(read_depth(tmp_path / "d.png", flip=True), depth)
    assert read_depth(tmp_path / "d.png", flip=False)[1, 0] == pytest.approx(1.234)


def _dataset(tmp_path, flip_written: bool):
    write_calibration(tmp_path / "calibration" / "IR.json", IR.fx, IR.fy, IR.cx, IR.cy, view_mtx=IR.view_mtx)
    write_calibration(tmp_path / "calibration" / "Color.json", COLOR.fx, COLOR.fy, COLOR.cx, COLOR.cy,
                      view_mtx=COLOR.view_mtx)
    X_WC = np.eye(4)
    X_WC[:3, 3] = [1.0, 2.0, 3.0]
    write_cam2world(tmp_path / "cam2world" / "Lab.json", X_WC)
    rec = tmp_path / "recordings" / "Lab_00001_01"
    frame = "s001_frame_00001__00.00.00.033"
    mask = np.zeros((6, 8), bool)
    mask[1, 2] = True
    write_depth_png(rec / "Depth" / f"{frame}.png", PLANE, flip=flip_written)
    write_mask_png(rec / "BodyIndexColor" / f"{frame}.png", mask, flip=flip_written)
    return frame


@pytest.mark.parametrize("flip", [True, False])
def test_dataset_depth_points_with_flip(tmp_path, flip):
    frame = _dataset(tmp_path, flip_written=flip)
    ds = ProxDataset(tmp_path, flip=flip)
    points = ds.depth_points("Lab_00001_01", frame)
    assert np.allclose(points, [expected_point(3, 1)], atol=1e-4)  # png quantisation: 1/8 mm
    assert np.allclose(ds.depth_points_world("Lab_00001_01", frame), points + [1.0, 2.0, 3.0])
    assert np.allclose(points_to_world(points, ds.camera("Lab")), points + [1.0, 2.0, 3.0])
    assert len(ds.depth_points("Lab_00001_01", frame, mask=False)) == 12


def test_dataset_flip_mismatch_changes_the_cloud(tmp_path):
    # Files written un-mirrored but read with flip=True: the body pixel moves, so the cloud differs.
    frame = _dataset(tmp_path, flip_written=False)
    points = ProxDataset(tmp_path, flip=True).depth_points("Lab_00001_01", frame)
    assert not (len(points) == 1 and np.allclose(points, [expected_point(3, 1)], atol=1e-4))


def test_missing_mask_and_bad_depth_name_the_file(tmp_path):
    frame = _dataset(tmp_path, flip_written=True)
    ds = ProxDataset(tmp_path)
    (tmp_path / "recordings" / "Lab_00001_01" / "BodyIndexColor" / f"{frame}.png").unlink()
    with pytest.raises(InputError, match="BodyIndexColor"):
        ds.depth_points("Lab_00001_01", frame)
    bad = tmp_path / "recordings" / "Lab_00001_01" / "Depth" / f"{frame}.png"
    cv2.imwrite(str(bad), np.zeros((3, 4, 3), np.uint8))
    with pytest.raises(InputError) as info:
        ds.depth_points("Lab_00001_01", frame, mask=False)
    assert str(bad) in str(info.value) and "uint16" in str(info.value)
    bad.write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot decode"):
        ds.read_depth("Lab_00001_01", frame)
    assert read_calibration(tmp_path / "calibration" / "Color.json").fx == 100.0


def test_dataset_flips_depth_before_backprojection(tmp_path):
    frame = _dataset(tmp_path, flip_written=True)
    depth = np.zeros((3, 4))
    depth[1, 3] = 2.0  # in the (flipped) frame the fit sees
    path = tmp_path / "recordings" / "Lab_00001_01" / "Depth" / f"{frame}.png"
    write_depth_png(path, depth, flip=True)
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[1, 0] == 16000  # the file holds it mirrored
    points = ProxDataset(tmp_path, flip=True).depth_points("Lab_00001_01", frame, mask=False)
    assert np.allclose(points, [expected_point(3, 1)], atol=1e-12)
