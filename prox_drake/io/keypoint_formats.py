"""2D keypoints of other detectors, mapped onto OpenPose BODY_25 (the fit's input), and back.

Formats (``FORMATS``) and where their point orders come from:

* ``body25``: OpenPose BODY_25 (``prox_drake.io.keypoints``), the native format.
* ``coco17``: the 17 COCO keypoints (nose, l/r eye, l/r ear, l/r shoulder, elbow, wrist,
  hip, knee, ankle; COCO's ``person`` category order), as ViTPose, RTMPose and MMPose
  write them.
* ``coco_wholebody``: COCO-WholeBody's 133 points (jin-s13/COCO-WholeBody; MMPose's
  ``coco_wholebody`` dataset info): body 0-16 (= COCO-17), feet 17-22 (left big toe, left
  small toe, left heel, right big toe, right small toe, right heel), face 23-90 (the 68
  iBUG landmarks = OpenPose face 0-67), left hand 91-111, right hand 112-132 (each in
  OpenPose hand order: wrist, then thumb, index, middle, ring, pinky, 4 points each).
* ``body25b``: OpenPose's experimental BODY_25B (``POSE_BODY_25B_BODY_PARTS`` in OpenPose's
  ``src/openpose/pose/poseParameters.cpp``): COCO-17, then UpperNeck, HeadTop, then the six
  foot points in BODY_25's foot order.  Its 25 points are *not* BODY_25's order.
* ``mpii16``: MPII Human Pose (r ankle, r knee, r hip, l hip, l knee, l ankle, pelvis,
  thorax, upper neck, head top, r wrist, r elbow, r shoulder, l shoulder, l elbow, l wrist).

Mapping onto BODY_25 (``Keypoints2D.body``): points with the same anatomical name are
copied; MPII's pelvis -> MidHip and thorax -> Neck.  Points a format has and BODY_25 lacks
(BODY_25B's UpperNeck and HeadTop, MPII's upper neck and head top) go to
``Keypoints2D.landmarks`` under the names ``UpperNeck`` / ``HeadTop`` (``LANDMARKS``), which
the fit matches to the body model's own landmarks of those names (``body/landmarks.py``);
BODY_25 points the format lacks (COCO:
feet; MPII: nose, eyes, ears, feet) stay at confidence 0, so the fit ignores them.  The one
exception, ``midpoints=True`` (default): a format without MidHip / Neck gets them as the
midpoint of its two hips / shoulders (confidence = the smaller of the two), which is how
OpenPose itself defines those two BODY_25 points when it trains on COCO.  Neck has weight 0
in the fit's keypoint term (PROX ignores Neck and the hips), but MidHip does not: without it
a COCO body would have no pelvis observation at all.

File forms read (one frame per file, at ``keypoints/<rec>/<frame>_keypoints.json`` as for
OpenPose):

* OpenPose: ``{"people": [{"pose_keypoints_2d": [x, y, c] * 25, ...}]}`` (``body25``,
  ``body25b``);
* COCO results: ``[{"keypoints": [x, y, s] * n, "score": ..., "image_id": ...}, ...]``;
* MMPose instances: ``[{"keypoints": [[x, y]] * n, "keypoint_scores": [s] * n, ...}]``,
  also wrapped as ``{"predictions": [[...]]}`` (MMPoseInferencer) or
  ``{"meta_info": {...}, "instance_info": [...]}`` (MMPose demos; per-frame
  ``{"frame_id", "instances"}`` entries with a single frame are accepted).

``format="auto"`` (``detect_format``) decides by the form and the point count: 17 ->
coco17, 133 -> coco_wholebody, 16 -> mpii16; MMPose's ``meta_info.dataset_name`` when
given.  An OpenPose file is BODY_25 unless its geometry says BODY_25B (both have 75 values
under the same key): the face points (nose, eyes, ears) cluster within a fraction of the
shoulder width under one reading and not under the other.  Pass the format explicitly
when in doubt.  Scores are clipped to [0, 1] (COCO ground-truth visibility 2 -> 1).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from prox_drake.errors import InputError
from prox_drake.io.keypoints import Keypoints2D, openpose_dict, read_openpose_people, select_person
from prox_drake.paths import atomic_open

BODY25 = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye",
    "REar", "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)  # fmt: skip
_I25 = {n: i for i, n in enumerate(BODY25)}
_COCO17 = ("Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow",
           "LWrist", "RWrist", "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle")  # fmt: skip
_FEET = ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")

# Each format's points in its own order, by BODY_25 name (None: no BODY_25 counterpart).
POINTS: dict[str, tuple[str | None, ...]] = {
    "body25": BODY25,
    "coco17": _COCO17,
    "coco_wholebody": _COCO17 + _FEET,  # + 68 face, 21 + 21 hand points (not BODY_25)
    "body25b": _COCO17 + (None, None) + _FEET,  # UpperNeck, HeadTop
    # MPII's pelvis -> MidHip, thorax -> Neck; upper neck and head top have no counterpart.
    "mpii16": ("RAnkle", "RKnee", "RHip", "LHip", "LKnee", "LAnkle", "MidHip", "Neck", None, None,
               "RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist"),
}
FORMATS = tuple(POINTS)
# Points of a format without a BODY_25 counterpart, by index: the landmark names they carry.
LANDMARKS: dict[str, dict[int, str]] = {"body25b": {17: "UpperNeck", 18: "HeadTop"},
                                        "mpii16": {8: "UpperNeck", 9: "HeadTop"}}
N_POINTS = {"body25": 25, "coco17": 17, "coco_wholebody": 133, "body25b": 25, "mpii16": 16}
_BY_COUNT = {17: "coco17", 133: "coco_wholebody", 16: "mpii16"}
_MMPOSE_DATASETS = {"coco": "coco17", "coco_wholebody": "coco_wholebody", "mpii": "mpii16"}
_WB_FACE, _WB_LEFT, _WB_RIGHT = slice(23, 91), slice(91, 112), slice(112, 133)
_MAX_BYTES = 64 * 2**20


def to_body25(points: np.ndarray, fmt: str, midpoints: bool = True) -> Keypoints2D:
    """One person's (n, 3) points of format ``fmt`` -> Keypoints2D (BODY_25 body; hands and
    face from COCO-WholeBody; see the module docstring)."""
    if fmt not in POINTS:
        raise ValueError(f"unknown keypoint format {fmt!r}; use one of {', '.join(FORMATS)}")
    pts = np.asarray(points, dtype=float)
    if pts.shape != (N_POINTS[fmt], 3):
        raise ValueError(f"{fmt} needs ({N_POINTS[fmt]}, 3) points, got {pts.shape}")
    kp = Keypoints2D()
    for i, name in enumerate(POINTS[fmt]):
        if name is not None:
            kp.body[_I25[name]] = pts[i]
    kp.landmarks = {name: pts[i].copy() for i, name in LANDMARKS.get(fmt, {}).items() if pts[i, 2] > 0}
    if fmt == "coco_wholebody":
        kp.face[:68], kp.left_hand[:], kp.right_hand[:] = pts[_WB_FACE], pts[_WB_LEFT], pts[_WB_RIGHT]
    if midpoints and fmt != "body25":
        for mid, (a, b) in (("MidHip", ("LHip", "RHip")), ("Neck", ("LShoulder", "RShoulder"))):
            pa, pb = kp.body[_I25[a]], kp.body[_I25[b]]
            if mid not in POINTS[fmt] and pa[2] > 0 and pb[2] > 0:
                kp.body[_I25[mid]] = [(pa[0] + pb[0]) / 2, (pa[1] + pb[1]) / 2, min(pa[2], pb[2])]
    return kp


def from_body25(kp: Keypoints2D, fmt: str) -> np.ndarray:
    """Keypoints2D -> (n, 3) points of format ``fmt``; the format's landmarks (``LANDMARKS``)
    from ``kp.landmarks`` where given, other points BODY_25 lacks are zeros (the inverse of
    ``to_body25`` on every point both formats have)."""
    if fmt not in POINTS:
        raise ValueError(f"unknown keypoint format {fmt!r}; use one of {', '.join(FORMATS)}")
    out = np.zeros((N_POINTS[fmt], 3))
    body = np.asarray(kp.body, dtype=float)
    for i, name in enumerate(POINTS[fmt]):
        if name is not None:
            out[i] = body[_I25[name]]
    for i, name in LANDMARKS.get(fmt, {}).items():
        if name in kp.landmarks:
            out[i] = kp.landmarks[name]
    if fmt == "coco_wholebody":
        out[_WB_FACE], out[_WB_LEFT], out[_WB_RIGHT] = kp.face[:68], kp.left_hand, kp.right_hand
    return out


# ----------------------------------------------------------------------------- detection
def _face_spread(body: np.ndarray, face: tuple[int, ...], nose: int, shoulders: tuple[int, int]) -> float | None:
    """Largest nose-to-face-point distance over the shoulder width (None if not measurable)."""
    sa, sb = body[shoulders[0]], body[shoulders[1]]
    pts = [body[i] for i in face if body[i, 2] > 0]
    if body[nose, 2] <= 0 or not pts or sa[2] <= 0 or sb[2] <= 0:
        return None
    width = np.linalg.norm(sa[:2] - sb[:2])
    if width < 1.0:
        return None
    return max(np.linalg.norm(p[:2] - body[nose, :2]) for p in pts) / width


def openpose_body_layout(body: np.ndarray) -> str:
    """``"body25"`` or ``"body25b"`` for a (25, 3) OpenPose body (module docstring):
    BODY_25B only when its reading makes the face compact (nose to eyes / ears within 0.6
    shoulder widths; a real face spans about 0.3) and BODY_25's reading clearly does not
    (over 1.5; read as BODY_25, a BODY_25B body's "eyes and ears" are its ankles, upper neck
    and head top).  Undecided -> BODY_25, OpenPose's default."""
    body = np.asarray(body, dtype=float)
    r25 = _face_spread(body, (15, 16, 17, 18), 0, (2, 5))
    r25b = _face_spread(body, (1, 2, 3, 4), 0, (5, 6))
    if r25b is not None and r25b < 0.6 and (r25 is None or r25 > 1.5):
        return "body25b"
    return "body25"


def _instances(path, data) -> tuple[list, str | None]:
    """The list of person entries of a non-OpenPose file, and a format hint (MMPose meta)."""
    hint = None
    if isinstance(data, dict):
        meta = data.get("meta_info")
        if isinstance(meta, dict):
            hint = _MMPOSE_DATASETS.get(str(meta.get("dataset_name", "")).lower())
        if "predictions" in data:
            data = data["predictions"]
        elif "instance_info" in data:
            data = data["instance_info"]
        else:
            raise InputError(path, "unknown keypoint JSON: expected an OpenPose 'people' object, a COCO results "
                             "list, or MMPose 'predictions' / 'instance_info'")
    if not isinstance(data, list):
        raise InputError(path, "expected a list of detected people")
    if data and all(isinstance(d, list) for d in data):  # per-image lists (MMPoseInferencer)
        if len(data) != 1:
            raise InputError(path, f"holds {len(data)} images; expected one frame per file")
        data = data[0]
    if data and all(isinstance(d, dict) and "instances" in d for d in data):  # per-frame (MMPose video demo)
        if len(data) != 1:
            raise InputError(path, f"holds {len(data)} frames; expected one frame per file")
        data = data[0]["instances"]
    images = {d.get("image_id") for d in data if isinstance(d, dict) and "image_id" in d}
    if len(images) > 1:
        raise InputError(path, f"holds detections of {len(images)} images; expected one frame per file")
    return data, hint


def _points(path, entry, index: int) -> np.ndarray:
    """(n, 3) points of one person entry (COCO flat [x, y, s]*n or MMPose [[x, y]] + scores)."""
    if not isinstance(entry, dict) or "keypoints" not in entry:
        raise InputError(path, f"person {index} has no 'keypoints'")
    try:
        kp = np.asarray(entry["keypoints"], dtype=float)
        scores = entry.get("keypoint_scores")
        scores = None if scores is None else np.asarray(scores, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, f"person {index}: 'keypoints' / 'keypoint_scores' are not numeric") from None
    if kp.ndim == 2 and kp.shape[1] == 2:
        if scores is None:
            raise InputError(path, f"person {index}: [x, y] keypoints without 'keypoint_scores'")
        if len(scores) != len(kp):
            raise InputError(path, f"person {index}: {len(kp)} keypoints but {len(scores)} scores")
        kp = np.concatenate([kp, scores[:, None]], axis=1)
    elif kp.ndim == 1 and kp.size % 3 == 0:
        kp = kp.reshape(-1, 3)
    elif not (kp.ndim == 2 and kp.shape[1] == 3):
        raise InputError(path, f"person {index}: 'keypoints' of shape {kp.shape} is neither [x, y, s] * n "
                         "nor [[x, y]] * n")
    if not np.all(np.isfinite(kp)):
        raise InputError(path, f"person {index}: keypoints hold NaN or infinite values")
    kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
    return kp


def _load_json(path: Path):
    # The one bounded reader (size, nesting depth, finite numbers), as for OpenPose files.
    from prox_drake.io.jsonio import load_json

    return load_json(path, "keypoint file", max_bytes=_MAX_BYTES)


def _looks_openpose(path: Path) -> bool:
    """An OpenPose object (``{"version": ..., "people": [...]}``), judged from the file's head
    so that OpenPose files are parsed only by ``keypoints.read_openpose_people``."""
    if not path.is_file():
        raise InputError(path, "keypoint file not found")
    with open(path, "rb") as handle:
        head = handle.read(4096).lstrip()
    return head.startswith(b"{") and b'"people"' in head


def _openpose_layout(people: list[Keypoints2D]) -> str:
    usable = [p for p in people if np.any(p.body[:, 2] > 0)]
    return openpose_body_layout(max(usable, key=lambda p: p.body_confidence).body) if usable else "body25"


def detect_format(path: str | os.PathLike) -> str:
    """The file's format (module docstring); raises InputError naming the file if unknown."""
    path = Path(path)
    if _looks_openpose(path):
        return _openpose_layout(read_openpose_people(path))
    return _detect(path, _load_json(path))


def _detect(path: Path, data) -> str:
    if isinstance(data, dict) and "people" in data:
        return _openpose_layout(read_openpose_people(path))
    entries, hint = _instances(path, data)
    if not entries:
        return hint or "coco17"
    counts = {len(_points(path, e, i)) for i, e in enumerate(entries)}
    if len(counts) != 1:
        raise InputError(path, f"people with different point counts {sorted(counts)}")
    n = counts.pop()
    if hint is not None and N_POINTS[hint] == n:
        return hint
    if n not in _BY_COUNT:
        raise InputError(path, f"{n} keypoints per person matches no known format (17 COCO, 133 COCO-WholeBody, "
                         "16 MPII); pass the format explicitly")
    return _BY_COUNT[n]


def _read_openpose(path: Path, fmt: str, midpoints: bool) -> list[Keypoints2D]:
    people = read_openpose_people(path)
    if fmt == "auto":
        fmt = _openpose_layout(people)
    if fmt == "body25b":
        for p in people:
            mapped = to_body25(p.body, "body25b", midpoints)  # hands and face: OpenPose's own
            p.body, p.landmarks = mapped.body, mapped.landmarks
    return people


def read_people(path: str | os.PathLike, fmt: str = "auto", midpoints: bool = True) -> list[Keypoints2D]:
    """Every person of a keypoint file of format ``fmt`` (or ``"auto"``), mapped onto BODY_25.

    Raises:
        InputError naming ``path``: missing file, bad JSON, unknown form, wrong point count.
    """
    path = Path(path)
    if fmt not in FORMATS + ("auto",):
        raise InputError(path, f"unknown keypoint format {fmt!r}; use auto or one of {', '.join(FORMATS)}")
    if fmt == "body25" or (fmt in ("auto", "body25b") and _looks_openpose(path)):
        return _read_openpose(path, fmt, midpoints)
    data = _load_json(path)
    if isinstance(data, dict) and "people" in data:  # "people" past the file's first 4 kB
        if fmt not in ("auto", "body25b"):
            raise InputError(path, f"an OpenPose file holds body25 or body25b keypoints, not {fmt}")
        return _read_openpose(path, fmt, midpoints)
    if fmt == "auto":
        fmt = _detect(path, data)
    entries, _ = _instances(path, data)
    people = []
    for index, entry in enumerate(entries):
        pts = _points(path, entry, index)
        if len(pts) != N_POINTS[fmt]:
            raise InputError(path, f"person {index} has {len(pts)} keypoints, {fmt} has {N_POINTS[fmt]}")
        kp = to_body25(pts, fmt, midpoints)
        kp.path, kp.person_index = str(path), index
        people.append(kp)
    return people


def read_keypoints(path: str | os.PathLike, fmt: str = "auto", person: str | int = "max_conf",
                   midpoints: bool = True) -> Keypoints2D:
    """One person of a keypoint file (``read_people``, then ``keypoints.select_person``)."""
    return select_person(read_people(path, fmt, midpoints), person, path)


def keypoints_dict(people: list[Keypoints2D], fmt: str, form: str = "coco"):
    """The JSON object of ``people`` in format ``fmt``: OpenPose for body25/body25b, else a
    COCO results list (``form="coco"``) or MMPose instances (``form="mmpose"``)."""
    if fmt in ("body25", "body25b"):
        if fmt == "body25b":
            people = [Keypoints2D(body=from_body25(p, "body25b"), left_hand=p.left_hand, right_hand=p.right_hand,
                                  face=p.face) for p in people]  # landmarks written into the body
        return openpose_dict(people)
    out = []
    for p in people:
        pts = from_body25(p, fmt)
        seen = pts[:, 2] > 0
        score = float(pts[seen, 2].mean()) if seen.any() else 0.0
        if form == "coco":
            out.append({"image_id": 0, "category_id": 1, "keypoints": [float(v) for v in pts.ravel()],
                        "score": score})
        elif form == "mmpose":
            out.append({"keypoints": pts[:, :2].tolist(), "keypoint_scores": pts[:, 2].tolist(), "bbox_score": score})
        else:
            raise ValueError(f"unknown form {form!r}; use 'coco' or 'mmpose'")
    return out


def write_keypoints(path: str | os.PathLike, people: Keypoints2D | list[Keypoints2D], fmt: str,
                    form: str = "coco") -> None:
    """Write ``people`` (BODY_25 ``Keypoints2D``) as format ``fmt`` (``keypoints_dict``),
    dropping what the format lacks (atomically)."""
    people = [people] if isinstance(people, Keypoints2D) else list(people)
    if fmt not in FORMATS:
        raise ValueError(f"unknown keypoint format {fmt!r}; use one of {', '.join(FORMATS)}")
    text = json.dumps(keypoints_dict(people, fmt, form), separators=(",", ":"))
    with atomic_open(path, "w") as handle:
        handle.write(text + "\n")


__all__ = ["FORMATS", "LANDMARKS", "POINTS", "detect_format", "from_body25", "keypoints_dict", "openpose_body_layout",
           "read_keypoints", "read_people", "to_body25", "write_keypoints"]
