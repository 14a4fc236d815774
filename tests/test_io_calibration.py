"""Calibration and cam2world files: write -> read round trips and malformed input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from prox_drake.camera import Camera
from prox_drake.errors import InputError
from prox_drake.io.calibration import read_calibration, read_cam2world, write_calibration, write_cam2world
from prox_drake.io.dataset import ProxDataset

FX, FY, CX, CY = 1060.531764702488, 1060.3856705041237, 951.2999547224418, 536.7703598373467


def _rigid(rng) -> np.ndarray:
    R = cv2.Rodrigues(rng.normal(size=(3, 1)))[0]
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, rng.normal(size=3)
    return X


def test_calibration_round_trip(tmp_path, rng):
    view = np.hstack([cv2.Rodrigues(np.array([[0.01], [-0.02], [0.005]]))[0], [[-0.05265], [-1.9e-5], [-8.8e-5]]])
    k = [0.1, -0.2, 0.001, 0.002, 0.05]
    write_calibration(tmp_path / "Color.json", FX, FY, CX, CY, k=k, view_mtx=view)
    data = json.loads((tmp_path / "Color.json").read_text())
    assert set(data) == {"c", "f", "k", "camera_mtx", "view_mtx", "R", "T"}
    calib = read_calibration(tmp_path / "Color.json")
    assert (calib.fx, calib.fy, calib.cx, calib.cy) == (FX, FY, CX, CY)
    assert np.array_equal(calib.k, k)
    assert np.allclose(calib.view_mtx, view, atol=1e-15)
    # The R/T pair written describes the same transform as view_mtx.
    assert np.allclose(cv2.Rodrigues(np.asarray(data["R"]))[0], view[:, :3], atol=1e-12)
    # device_to_camera and camera_to_device are inverse and follow p_X = R p_D + t.
    p_D = rng.normal(size=(5, 3))
    assert np.allclose(calib.device_to_camera(p_D), p_D @ view[:, :3].T + view[:, 3])
    assert np.allclose(calib.camera_to_device(calib.device_to_camera(p_D)), p_D)


def test_write_calibration_from_R_T(tmp_path):
    write_calibration(tmp_path / "IR.json", 365.0, 365.0, 256.0, 212.0, R=[0.0, 0.0, np.pi / 2], T=[0.1, 0, 0])
    calib = read_calibration(tmp_path / "IR.json")
    assert np.allclose(calib.view_mtx, [[0, -1, 0, 0.1], [1, 0, 0, 0], [0, 0, 1, 0]], atol=1e-12)
    with pytest.raises(ValueError, match="T disagrees"):
        write_calibration(tmp_path / "bad.json", 1, 1, 0, 0, view_mtx=np.hstack([np.eye(3), np.zeros((3, 1))]), T=[1, 0, 0])


def test_cam2world_round_trip_and_camera(tmp_path, rng):
    X_WC = _rigid(rng)
    write_cam2world(tmp_path / "cam2world" / "MPH16.json", X_WC)
    assert np.array_equal(read_cam2world(tmp_path / "cam2world" / "MPH16.json"), X_WC)
    write_calibration(tmp_path / "calibration" / "Color.json", FX, FY, CX, CY)
    write_calibration(tmp_path / "calibration" / "IR.json", 365.0, 365.0, 256.0, 212.0)
    camera = ProxDataset(tmp_path).camera("MPH16")
    expected = Camera(FX, FY, CX, CY, 1920, 1080, X_WC)
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height) == (
        expected.fx, expected.fy, expected.cx, expected.cy, 1920, 1080)
    assert np.array_equal(camera.X_WC, X_WC)


def _good_calibration() -> dict:
    return {"c": [CX, CY], "f": [FX, FY], "k": [0, 0, 0, 0, 0],
            "camera_mtx": [[FX, 0, CX], [0, FY, CY], [0, 0, 1]],
            "view_mtx": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "R": [0, 0, 0], "T": [0, 0, 0]}


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("f"), "missing key 'f'"),
        (lambda d: d.update(camera_mtx=[[FX + 5, 0, CX], [0, FY, CY], [0, 0, 1]]), "non-matching calibration: camera_mtx"),
        (lambda d: d.update(T=[0.05, 0, 0]), "non-matching calibration: R/T"),
        (lambda d: d.update(view_mtx=[[1, 0, 0], [0, 1, 0]]), "'view_mtx' has shape (2, 3)"),
        (lambda d: d.update(view_mtx=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]), "not a rotation"),
        (lambda d: d.update(k=[0.1, 0.2, 0.3]), "3 coefficients"),
        (lambda d: d.update(c=[float("nan"), 1.0]), "NaN"),
        (lambda d: d.update(f=[-1.0, 1.0]), "positive"),
        (lambda d: d.update(R=[0.0, 0.0]), "key 'R' has shape (2,)"),
        (lambda d: d.update(R=np.diag([1.0, 1.0, -1.0]).tolist()), "non-matching calibration: R/T"),
    ],
)
def test_malformed_calibration_names_the_file(tmp_path, edit, message):
    data = _good_calibration()
    edit(data)
    path = tmp_path / "Color.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as info:
        read_calibration(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_non_strict_accepts_inconsistent_R_T(tmp_path):
    data = _good_calibration()
    data["T"] = [0.05, 0, 0]
    (tmp_path / "Color.json").write_text(json.dumps(data))
    assert read_calibration(tmp_path / "Color.json", strict=False).p_XD.tolist() == [0, 0, 0]


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "not found"),
        ("[[1, 0, 0, 0], [0, 1", "not valid JSON"),
        (json.dumps(np.eye(3).tolist()), "shape (3, 3), expected (4, 4)"),
        (json.dumps(np.eye(4).ravel().tolist()), "shape (16,)"),
        (json.dumps([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]), "last row"),
        (json.dumps((np.eye(4) * [2, 1, 1, 1]).tolist()), "not a rotation"),
        (json.dumps([["a"] * 4] * 4), "4x4 nested list"),
        ("[[NaN, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]", "NaN"),
    ],
)
def test_malformed_cam2world_names_the_file(tmp_path, content, message):
    path = tmp_path / "N3Office.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(InputError) as info:
        read_cam2world(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_rotation_matrix_R_is_accepted(tmp_path):
    data = _good_calibration()
    data["R"] = np.eye(3).tolist()
    (tmp_path / "Color.json").write_text(json.dumps(data))
    assert np.array_equal(read_calibration(tmp_path / "Color.json").R_XD, np.eye(3))
