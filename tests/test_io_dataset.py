"""ProxDataset listing, frames, camera, body segments and bad-frame skipping."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prox_drake.errors import InputError, NoPersonError
from prox_drake.io.calibration import write_calibration, write_cam2world
from prox_drake.io.dataset import ProxDataset, load_sequence, read_body_segment
from prox_drake.io.images import write_color
from prox_drake.io.keypoints import Keypoints2D, write_openpose_json

REC = "N3Office_03301_01"
# Timestamps deliberately irregular: names must be globbed, never constructed.
FRAMES = ["s001_frame_00001__00.00.00.029", "s001_frame_00002__00.00.00.063", "s001_frame_00003__00.00.00.096"]


def _person(conf: float, x: float = 100.0) -> Keypoints2D:
    body = np.column_stack([np.full(25, x), np.linspace(50, 500, 25), np.full(25, conf)])
    return Keypoints2D(body=body)


@pytest.fixture
def dataset(tmp_path):
    write_calibration(tmp_path / "calibration" / "Color.json", 1060.53, 1060.38, 951.30, 536.77)
    write_calibration(tmp_path / "calibration" / "IR.json", 365.0, 365.0, 256.0, 212.0)
    X_WC = np.eye(4)
    X_WC[:3, 3] = [0.5, -1.0, 1.2]
    write_cam2world(tmp_path / "cam2world" / "N3Office.json", X_WC)
    for frame in reversed(FRAMES):  # creation order must not matter
        write_openpose_json(tmp_path / "keypoints" / REC / f"{frame}_keypoints.json", [_person(0.3, 10), _person(0.8, 20)])
        # 1280x720 (not PROX's 1920x1080, so the size must come from the file); the calibration's
        # principal point and the keypoints must lie inside it.
        write_color(tmp_path / "recordings" / REC / "Color" / f"{frame}.jpg", np.zeros((720, 1280, 3), np.uint8))
    segments = tmp_path / "body_segments"
    segments.mkdir()
    (segments / "L_Leg.json").write_text(json.dumps({"verts_ind": [5, 3, 5, 9], "faces_ind": [1, 2]}))
    (segments / "body_mask.json").write_text(json.dumps([0, 1, 2]))
    return ProxDataset(tmp_path)


def test_listing_and_paths(dataset):
    assert dataset.recordings() == [REC]
    assert dataset.scene_of(REC) == "N3Office"
    assert dataset.frames(REC) == FRAMES
    assert dataset.scene_mesh_path("N3Office") == dataset.root / "scenes" / "N3Office.ply"
    assert dataset.sdf_dir == dataset.root / "sdf"
    assert dataset.sdf_paths("N3Office")[1].name == "N3Office_sdf.npy"
    assert dataset.color_path(REC, FRAMES[0]).is_file()


def test_frames_fall_back_to_color_images(dataset):
    for path in (dataset.root / "keypoints" / REC).iterdir():
        path.unlink()
    (dataset.root / "keypoints" / REC).rmdir()
    assert dataset.frames(REC) == FRAMES
    with pytest.raises(InputError, match="has no frames"):
        dataset.frames("N3Office_99999_01")


def test_camera_uses_first_colour_image_size(dataset):
    camera = dataset.camera("N3Office")
    assert (camera.width, camera.height) == (1280, 720)
    assert camera.fx == 1060.53 and np.allclose(camera.p_WC, [0.5, -1.0, 1.2])
    assert dataset.image_size("OtherScene") == (1920, 1080)  # no images: the PROX default


def test_keypoints_person_rule_and_color(dataset):
    assert dataset.keypoints(REC, FRAMES[0]).body[0, 0] == 20.0  # max_conf
    assert dataset.keypoints(REC, FRAMES[0], person="first").body[0, 0] == 10.0
    img = dataset.read_color(REC, FRAMES[0])
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8


def test_body_segments(dataset):
    segments = dataset.body_segments()
    assert set(segments) == {"L_Leg", "body_mask"}
    assert segments["L_Leg"].tolist() == [5, 3, 9]  # de-duplicated, order kept
    assert segments["body_mask"].tolist() == [0, 1, 2]
    bad = dataset.root / "body_segments" / "R_Leg.json"
    bad.write_text(json.dumps({"verts_ind": [1.5]}))
    with pytest.raises(InputError) as info:
        read_body_segment(bad)
    assert str(bad) in str(info.value)


def test_sequence_reports_and_skips_bad_frames(dataset):
    broken = dataset.keypoints_path(REC, FRAMES[1])
    broken.write_text('{"people": [{"pose_keypoints_2d": [1, 2')
    empty = dataset.keypoints_path(REC, FRAMES[2])
    write_openpose_json(empty, [_person(0.0)])
    reported = []
    seq = load_sequence(dataset, REC, report=lambda frame, msg: reported.append(frame))
    assert seq.frames == [FRAMES[0]]
    assert [frame for frame, _ in seq.skipped] == FRAMES[1:] == reported
    assert str(broken) in seq.skipped[0][1] and "not valid JSON" in seq.skipped[0][1]
    assert str(empty) in seq.skipped[1][1] and "zero body confidence" in seq.skipped[1][1]
    with pytest.raises(NoPersonError):
        dataset.keypoints(REC, FRAMES[2])
    # start/step selection works on the sorted names
    assert load_sequence(dataset, REC, step=2).frames == [FRAMES[0]]


def test_missing_files_name_the_file(dataset, tmp_path):
    with pytest.raises(InputError) as info:
        dataset.keypoints(REC, "s001_frame_00099__00.00.03.300")
    assert "s001_frame_00099__00.00.03.300_keypoints.json" in str(info.value)
    with pytest.raises(InputError, match="cam2world/Nowhere.json: file not found"):
        dataset.camera("Nowhere")
    with pytest.raises(InputError, match="colour image not found"):
        dataset.read_color(REC, "s001_frame_00099__00.00.03.300")
    with pytest.raises(InputError, match="dataset folder not found"):
        ProxDataset(tmp_path / "nope")
