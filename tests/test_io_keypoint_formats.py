"""Keypoint readers and writers for COCO-17, COCO-WholeBody, OpenPose BODY_25B and MPII-16,
mapped onto BODY_25: round trips through every file form, detection from the file, missing
points left empty, bad files named in one-line errors, and ``ProxDataset(keypoint_format=)``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prox_drake.body import BODY25_NAMES
from prox_drake.errors import InputError
from prox_drake.io import ProxDataset
from prox_drake.io.keypoint_formats import (
    FORMATS, POINTS, detect_format, from_body25, keypoints_dict, openpose_body_layout, read_keypoints, read_people,
    to_body25, write_keypoints,
)  # fmt: skip
from prox_drake.io.keypoints import Keypoints2D, write_openpose_json

I = {n: i for i, n in enumerate(BODY25_NAMES)}


def person(rng, shift=0.0) -> Keypoints2D:
    """A frontal BODY_25 person (image y down): compact face above the shoulders, Neck and
    MidHip at the midpoints, random confidences in (0.3, 1], hands and face detected."""
    xy = {"Nose": (0, -160), "REye": (-12, -172), "LEye": (12, -172), "REar": (-28, -166), "LEar": (28, -166),
          "Neck": (0, -110), "RShoulder": (-60, -110), "LShoulder": (60, -110), "RElbow": (-75, -20),
          "LElbow": (75, -20), "RWrist": (-80, 60), "LWrist": (80, 60), "MidHip": (0, 80), "RHip": (-30, 80),
          "LHip": (30, 80), "RKnee": (-32, 220), "LKnee": (32, 220), "RAnkle": (-34, 350), "LAnkle": (34, 350),
          "RHeel": (-36, 362), "LHeel": (36, 362), "RBigToe": (-30, 385), "LBigToe": (30, 385),
          "RSmallToe": (-48, 380), "LSmallToe": (48, 380)}
    body = np.zeros((25, 3))
    for n, (x, y) in xy.items():
        body[I[n]] = (900 + x + shift, 500 + y, rng.uniform(0.3, 1.0))
    for mid, (a, b) in (("MidHip", ("LHip", "RHip")), ("Neck", ("LShoulder", "RShoulder"))):
        body[I[mid], 2] = min(body[I[a], 2], body[I[b], 2])
    return Keypoints2D(body=body, left_hand=np.c_[rng.uniform(0, 1000, (21, 2)), rng.uniform(0.1, 1, 21)],
                       right_hand=np.c_[rng.uniform(0, 1000, (21, 2)), rng.uniform(0.1, 1, 21)],
                       face=np.c_[rng.uniform(0, 1000, (70, 2)), rng.uniform(0.1, 1, 70)])


def kept(fmt: str) -> np.ndarray:
    """BODY_25 rows the format carries (plus the midpoints it synthesises)."""
    names = {n for n in POINTS[fmt] if n is not None}
    if fmt != "body25":
        names |= {"MidHip", "Neck"}
    return np.array([n in names for n in BODY25_NAMES])


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("form", ["coco", "mmpose"])
def test_round_trip_and_detection(tmp_path, rng, fmt, form):
    if form == "mmpose" and fmt in ("body25", "body25b"):
        pytest.skip("OpenPose formats have one form")
    people = [person(rng), person(rng, shift=300)]
    people[1].body[:, 2] *= 0.5  # the first person is the most confident
    path = tmp_path / "f_keypoints.json"
    write_keypoints(path, people, fmt, form=form)
    assert detect_format(path) == fmt
    for given in ("auto", fmt):
        back = read_people(path, given)
        assert len(back) == 2
        for a, b in zip(people, back):
            k = kept(fmt)
            np.testing.assert_allclose(b.body[k], a.body[k], atol=1e-9)
            assert np.all(b.body[~k] == 0), "points the format lacks must stay empty"
            if fmt in ("coco_wholebody", "body25", "body25b"):
                np.testing.assert_allclose(b.left_hand, a.left_hand, atol=1e-9)
                np.testing.assert_allclose(b.right_hand, a.right_hand, atol=1e-9)
                n_face = 68 if fmt == "coco_wholebody" else 70
                np.testing.assert_allclose(b.face[:n_face], a.face[:n_face], atol=1e-9)
    chosen = read_keypoints(path, "auto")
    np.testing.assert_allclose(chosen.body[kept(fmt)], people[0].body[kept(fmt)], atol=1e-9)
    assert read_keypoints(path, "auto", person=1).body[I["RShoulder"], 0] == pytest.approx(
        people[1].body[I["RShoulder"], 0])


def test_mappings_follow_the_published_orders():
    # BODY_25B (OpenPose poseParameters.cpp): COCO-17, UpperNeck, HeadTop, then the feet.
    assert POINTS["body25b"][:5] == ("Nose", "LEye", "REye", "LEar", "REar")
    assert POINTS["body25b"][17:19] == (None, None) and POINTS["body25b"][19] == "LBigToe"
    # MPII: r ankle first, pelvis 6 -> MidHip, thorax 7 -> Neck, l wrist last.
    assert POINTS["mpii16"][0] == "RAnkle" and POINTS["mpii16"][6:8] == ("MidHip", "Neck")
    assert POINTS["mpii16"][15] == "LWrist"
    # COCO-WholeBody feet 17-22, face 23-90 -> OpenPose face 0-67, hands 91-132.
    pts = np.arange(133 * 3, dtype=float).reshape(133, 3)
    pts[:, 2] = 1.0
    kp = to_body25(pts, "coco_wholebody")
    assert kp.body[I["LBigToe"], 0] == pts[17, 0] and kp.body[I["RHeel"], 0] == pts[22, 0]
    assert kp.face[0, 0] == pts[23, 0] and kp.face[67, 0] == pts[90, 0] and np.all(kp.face[68:] == 0)
    assert kp.left_hand[0, 0] == pts[91, 0] and kp.right_hand[20, 0] == pts[132, 0]
    np.testing.assert_array_equal(from_body25(kp, "coco_wholebody")[17:], pts[17:])


def test_midpoints_need_both_sides(rng):
    kp = person(rng)
    pts = from_body25(kp, "coco17")
    pts[12, 2] = 0.0  # RHip not detected: no MidHip
    out = to_body25(pts, "coco17")
    assert out.body[I["MidHip"], 2] == 0 and out.body[I["Neck"], 2] > 0
    np.testing.assert_allclose(out.body[I["Neck"], :2], (kp.body[I["LShoulder"], :2] + kp.body[I["RShoulder"], :2]) / 2)
    assert to_body25(from_body25(kp, "coco17"), "coco17", midpoints=False).body[I["MidHip"], 2] == 0


def test_mmpose_wrappers_and_confidence_clipping(tmp_path, rng):
    kp = person(rng)
    inst = keypoints_dict([kp], "coco17", form="mmpose")
    cases = {"inferencer": {"predictions": [inst]},
             "demo": {"meta_info": {"dataset_name": "coco"}, "instance_info": inst},
             "video demo": {"meta_info": {"dataset_name": "coco"},
                            "instance_info": [{"frame_id": 1, "instances": inst}]}}
    for name, data in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(data))
        assert detect_format(path) == "coco17", name
        np.testing.assert_allclose(read_keypoints(path).body[kept("coco17")], kp.body[kept("coco17")])
    # COCO ground-truth style visibility flags (2 = visible) read as confidence 1.
    gt = keypoints_dict([kp], "coco17")
    gt[0]["keypoints"][2::3] = [2.0] * 17
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(gt))
    assert np.all(read_keypoints(path).body[kept("coco17"), 2] == 1.0)


def test_openpose_body25b_detected_by_geometry(tmp_path, rng):
    kp = person(rng)
    assert openpose_body_layout(kp.body) == "body25"
    assert openpose_body_layout(from_body25(kp, "body25b")) == "body25b"
    # An OpenPose file without face points stays BODY_25 (the default) under auto.
    kp.body[[I["Nose"], I["REye"], I["LEye"], I["REar"], I["LEar"]], 2] = 0
    path = tmp_path / "noface_keypoints.json"
    write_openpose_json(path, [kp])
    assert detect_format(path) == "body25"


@pytest.mark.parametrize("text, match", [
    ("{", "not valid JSON"),
    ('{"foo": 1}', "unknown keypoint JSON"),
    ('[{"keypoints": [1, 2, 3, 4, 5, 6]}]', "2 keypoints per person"),
    ('[{"keypoints": [[1, 2]]}]', "without 'keypoint_scores'"),
    ('[{"keypoints": "abc"}]', "not numeric"),
    ('[{"image_id": 1, "keypoints": []}, {"image_id": 2, "keypoints": []}]', "2 images"),
    ('[{"score": 1}]', "no 'keypoints'"),
])
def test_bad_files_name_the_file(tmp_path, text, match):
    path = tmp_path / "bad_keypoints.json"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_people(path)
    assert str(path) in str(info.value)


def test_wrong_explicit_format_and_unknown_name(tmp_path, rng):
    path = tmp_path / "coco_keypoints.json"
    write_keypoints(path, person(rng), "coco17")
    with pytest.raises(InputError, match="mpii16 has 16"):
        read_people(path, "mpii16")
    with pytest.raises(InputError, match="unknown keypoint format"):
        read_people(path, "halpe26")
    with pytest.raises(InputError, match="unknown keypoint format"):
        ProxDataset(tmp_path, keypoint_format="halpe26")


def test_dataset_reads_each_format(tmp_path, rng):
    rec, frame = "Syn_00001_01", "s001_frame_00001__00.00.00.033"
    folder = tmp_path / "keypoints" / rec
    folder.mkdir(parents=True)
    kp = person(rng)
    for fmt in FORMATS:
        write_keypoints(folder / f"{frame}_keypoints.json", kp, fmt)
        for given in ("auto", fmt):
            got = ProxDataset(tmp_path, keypoint_format=given).keypoints(rec, frame)
            np.testing.assert_allclose(got.body[kept(fmt)], kp.body[kept(fmt)], atol=1e-9)
