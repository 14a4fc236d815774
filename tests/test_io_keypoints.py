"""OpenPose keypoint JSON: reading, person selection, exact-layout writing, malformed input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prox_drake.errors import InputError, NoPersonError
from prox_drake.io.keypoints import Keypoints2D, read_openpose_json, read_openpose_people, write_openpose_json

SAMPLE = Path(__file__).parent / "data" / "openpose_sample_keypoints.json"


def test_sample_reads_both_people():
    people = read_openpose_people(SAMPLE)
    assert len(people) == 2
    occluded, full = people
    assert occluded.body.shape == (25, 3) and occluded.face.shape == (70, 3)
    assert occluded.left_hand.shape == (21, 3) and occluded.right_hand.shape == (21, 3)
    # The occluded person has zero knees/ankles/feet and no face or right hand.
    assert np.all(occluded.body[[10, 11, 13, 14, 19, 24]] == 0)
    assert np.all(occluded.face == 0) and np.all(occluded.right_hand == 0)
    raw = json.loads(SAMPLE.read_text())["people"][1]["pose_keypoints_2d"]
    assert np.array_equal(full.body.ravel(), np.asarray(raw))
    assert full.path == str(SAMPLE) and full.person_index == 1


def test_person_selection_rules():
    assert read_openpose_json(SAMPLE).person_index == 1  # default max_conf: the fully visible one
    assert read_openpose_json(SAMPLE, person="max_conf").person_index == 1
    assert read_openpose_json(SAMPLE, person="first").person_index == 0  # PROX's rule
    assert read_openpose_json(SAMPLE, person=0).person_index == 0
    with pytest.raises(NoPersonError, match="openpose_sample_keypoints.json"):
        read_openpose_json(SAMPLE, person=5)
    with pytest.raises(InputError, match="unknown person rule"):
        read_openpose_json(SAMPLE, person="tallest")


def test_write_reproduces_openpose_layout(tmp_path):
    people = read_openpose_people(SAMPLE)
    out = tmp_path / "frame_keypoints.json"
    write_openpose_json(out, people)
    original = json.loads(SAMPLE.read_text())
    written = json.loads(out.read_text())
    assert list(written) == list(original) == ["version", "people"]
    assert written["version"] == 1.3
    for a, b in zip(written["people"], original["people"]):
        assert list(a) == list(b)  # same keys, same order
        for key in a:
            assert len(a[key]) == len(b[key])
            assert np.array_equal(np.asarray(a[key], float), np.asarray(b[key], float)), key
    # Compact, one line, like OpenPose's own files.
    assert out.read_text().count("\n") == 1 and ", " not in out.read_text()
    again = read_openpose_people(out)
    for a, b in zip(again, people):
        for name in ("body", "left_hand", "right_hand", "face"):
            assert np.array_equal(getattr(a, name), getattr(b, name))


def test_stacked_is_prox_118_rows():
    kp = read_openpose_json(SAMPLE)
    stacked = kp.stacked()
    assert stacked.shape == (118, 3)
    assert np.array_equal(stacked[67:], kp.face[17:68])


def _write(path: Path, people) -> Path:
    path.write_text(json.dumps({"version": 1.3, "people": people}))
    return path


def _spread_body(conf: float = 0.9) -> list[float]:
    # 25 distinct pixels: a detection with every keypoint on one pixel is degenerate (NoPersonError).
    return [v for i in range(25) for v in (100.0 + 10 * i, 200.0 + 20 * i, conf)]


def _person(**overrides):
    person = {"pose_keypoints_2d": _spread_body(), "hand_left_keypoints_2d": [],
              "hand_right_keypoints_2d": [], "face_keypoints_2d": []}
    person.update(overrides)
    return person


def test_empty_hand_and_face_lists_read_as_zeros(tmp_path):
    kp = read_openpose_json(_write(tmp_path / "a_keypoints.json", [_person()]))
    assert np.all(kp.face == 0) and np.all(kp.left_hand == 0)
    assert kp.body_confidence == pytest.approx(22.5)


@pytest.mark.parametrize(
    "content, error, message",
    [
        (None, InputError, "not found"),
        ("{not json", InputError, "not valid JSON"),
        (json.dumps({"version": 1.3}), InputError, "'people' list"),
        (json.dumps({"people": []}), NoPersonError, "no people"),
        (json.dumps({"people": [_person(pose_keypoints_2d=[0.0] * 75)] * 2}), NoPersonError, "zero body confidence"),
        (json.dumps({"people": [_person(pose_keypoints_2d=[1.0] * 74)]}), InputError, "74 values, expected 75"),
        (json.dumps({"people": [_person(hand_left_keypoints_2d=[1.0] * 60)]}), InputError, "hand_left_keypoints_2d has 60"),
        (json.dumps({"people": [_person(face_keypoints_2d=[1.0] * 211)]}), InputError, "face_keypoints_2d has 211"),
        (json.dumps({"people": [_person(pose_keypoints_2d=[float("nan")] * 75)]}).replace("NaN", "NaN"), InputError, "NaN"),
        (json.dumps({"people": [_person(pose_keypoints_2d=["a"] * 75)]}), InputError, "not a flat list of numbers"),
        (json.dumps({"people": [{"face_keypoints_2d": []}]}), InputError, "no 'pose_keypoints_2d'"),
    ],
)
def test_malformed_keypoint_files_name_the_file(tmp_path, content, error, message):
    path = tmp_path / "s001_frame_00007__00.00.00.233_keypoints.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(error) as info:
        read_openpose_json(path)
    assert str(path) in str(info.value)
    assert message in str(info.value)
    assert info.value.path == str(path)


def test_writer_rejects_wrong_shapes(tmp_path):
    with pytest.raises(ValueError, match="body"):
        write_openpose_json(tmp_path / "x.json", [Keypoints2D(body=np.zeros((24, 3)))])
    assert not (tmp_path / "x.json").exists()


def test_old_openpose_keys_without_2d_suffix(tmp_path):
    body = [v for i in range(25) for v in (5.0 + i, 6.0 + 2 * i, 0.5)]
    path = _write(tmp_path / "old_keypoints.json", [{"pose_keypoints": body, "hand_left_keypoints": [1.0] * 63}])
    kp = read_openpose_json(path)
    assert kp.body[3].tolist() == [8.0, 12.0, 0.5] and kp.left_hand[0, 2] == 1.0
