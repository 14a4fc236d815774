"""OpenPose keypoint files (``keypoints/<recording>/<frame>_keypoints.json``).

Keypoints are in pixels of the colour image *as stored* (PROX's quantitative keypoints are
already in the horizontally flipped frame, so they are never flipped here).  Each row is
(x, y, confidence); a zero confidence means "not detected".

Person selection when a file holds several people (``person=``):

* ``"max_conf"`` (default): the person with the highest summed BODY_25 confidence;
  ties go to the earlier person.  More robust than PROX, which takes the first.
* ``"first"``: the first usable person (below; PROX/SMPLify-X order).
* an ``int``: that index in ``people``.

Only *usable* people are candidates for ``"first"``/``"max_conf"``: some non-zero body
confidence and not degenerate (confident body keypoints spanning at least a few pixels,
see :func:`prox_drake.io.validate.degenerate_reason`; all keypoints on one pixel fit a body
at any distance).  A file with no usable person raises :class:`NoPersonError`, as does an
explicitly indexed person that is not usable.

Files are read with the bounded reader :func:`prox_drake.io.jsonio.load_json` (size,
nesting depth, finite numbers), and every keypoint must be finite with a confidence in
[0, 2] (:func:`prox_drake.io.validate.check_keypoint_values`).  Whether the keypoints lie
inside the image needs the image size: :meth:`prox_drake.io.ProxDataset.keypoints` checks it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prox_drake.errors import InputError, NoPersonError
from prox_drake.io.jsonio import load_json
from prox_drake.io.validate import check_keypoint_values, degenerate_reason
from prox_drake.paths import atomic_open

# An OpenPose file is ~4 KB per person; 16 MiB would be thousands of people.
MAX_KEYPOINT_FILE_BYTES = 16 * 1024 * 1024

# OpenPose part name -> (json key, number of keypoints).  Order = OpenPose's key order.
_PARTS = {
    "body": ("pose_keypoints_2d", 25),
    "face": ("face_keypoints_2d", 70),
    "left_hand": ("hand_left_keypoints_2d", 21),
    "right_hand": ("hand_right_keypoints_2d", 21),
}
_EMPTY_3D_KEYS = ("pose_keypoints_3d", "face_keypoints_3d", "hand_left_keypoints_3d", "hand_right_keypoints_3d")


def _zeros(n: int):
    return lambda: np.zeros((n, 3))


@dataclass
class Keypoints2D:
    """One detected person.  All arrays are (n, 3) = (x px, y px, confidence in [0, 1]).

    Attributes:
        body: (25, 3) BODY_25.
        left_hand, right_hand: (21, 3) each, zeros if not detected.
        face: (70, 3), zeros if not detected.
        path: the file read from (None if built in memory).
        person_index: index in the file's ``people`` list (None if built in memory).
        gender: ``gender_gt`` or ``gender_pd`` if the file gives one.
        landmarks: points of the file's format that BODY_25 lacks (``io.keypoint_formats``:
            MPII's and BODY_25B's ``HeadTop`` and ``UpperNeck``), name -> (3,) (x px, y px,
            confidence); the fit's E_J uses them as the body model's own landmarks
            (``body/landmarks.py``).  Empty for OpenPose BODY_25.
    """

    body: np.ndarray = field(default_factory=_zeros(25))
    left_hand: np.ndarray = field(default_factory=_zeros(21))
    right_hand: np.ndarray = field(default_factory=_zeros(21))
    face: np.ndarray = field(default_factory=_zeros(70))
    path: str | None = None
    person_index: int | None = None
    gender: str | None = None
    landmarks: dict = field(default_factory=dict)

    @property
    def body_confidence(self) -> float:
        """Summed BODY_25 confidence (the ``max_conf`` selection score)."""
        return float(np.sum(self.body[:, 2]))

    def stacked(self, face_contour: bool = False) -> np.ndarray:
        """PROX's (118, 3) stack: body 25 + left hand 21 + right hand 21 + face 51
        (face ``[17:68]``; with ``face_contour`` the 17 contour points are appended -> 135)."""
        face = self.face[17:68]
        if face_contour:
            face = np.concatenate([face, self.face[:17]])
        return np.concatenate([self.body, self.left_hand, self.right_hand, face])


def _parse_part(path, person: dict, index: int, name: str) -> np.ndarray:
    key, n = _PARTS[name]
    # OpenPose < 1.2 wrote the same arrays without the "_2d" suffix.
    raw = person.get(key, person.get(key[: -len("_2d")]))
    if raw is None or (isinstance(raw, list) and len(raw) == 0):
        if name == "body":
            raise InputError(path, f"people[{index}] has no {key!r}")
        return np.zeros((n, 3))  # OpenPose writes [] for a disabled hand/face detector
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(path, f"people[{index}].{key} is not a flat list of numbers") from None
    if arr.ndim != 1 or arr.size != 3 * n:
        raise InputError(path, f"people[{index}].{key} has {arr.size} values, expected {3 * n} ({n} x 3)")
    if not np.all(np.isfinite(arr)):
        raise InputError(path, f"people[{index}].{key} holds NaN or infinite values")
    return arr.reshape(n, 3)


def read_openpose_people(path: str | os.PathLike) -> list[Keypoints2D]:
    """All people in an OpenPose JSON file, in file order (zero-confidence ones included).

    Raises:
        InputError naming ``path`` for a missing, oversized or too deeply nested file,
        broken JSON, missing ``people``/``pose_keypoints_2d``, wrong lengths, NaNs, or
        confidences outside [0, 2].
    """
    path = Path(path)
    data = load_json(path, "keypoint file", max_bytes=MAX_KEYPOINT_FILE_BYTES)
    if not isinstance(data, dict) or not isinstance(data.get("people"), list):
        raise InputError(path, "expected an OpenPose object with a 'people' list")
    people = []
    for index, person in enumerate(data["people"]):
        if not isinstance(person, dict):
            raise InputError(path, f"people[{index}] is not an object")
        parts = {name: _parse_part(path, person, index, name) for name in _PARTS}
        check_keypoint_values({f"people[{index}].{_PARTS[n][0]}": v for n, v in parts.items()}, path)
        gender = person.get("gender_gt", person.get("gender_pd"))
        people.append(
            Keypoints2D(**parts, path=str(path), person_index=index, gender=gender if isinstance(gender, str) else None)
        )
    return people


def select_person(people: list[Keypoints2D], person: str | int = "max_conf", path=None) -> Keypoints2D:
    """Pick one person by the rule in the module docstring.

    Raises:
        NoPersonError naming ``path`` if no usable person (module docstring); InputError
        for a bad ``person``.
    """
    reasons = [degenerate_reason(p.body) for p in people]
    usable = [p for p, why in zip(people, reasons) if why is None]
    if isinstance(person, (int, np.integer)) and not isinstance(person, bool):
        if not 0 <= person < len(people):
            raise NoPersonError(path, f"person {person} requested but the file holds {len(people)} people")
        if reasons[person] is not None:
            raise NoPersonError(path, f"person {person} is not usable ({reasons[person]})")
        return people[person]
    if person not in ("first", "max_conf"):
        raise InputError(path, f"unknown person rule {person!r}; use 'first', 'max_conf' or an index")
    if not usable:
        if not people:
            what = "no people"
        elif all(r == "all-zero body confidence" for r in reasons):
            what = f"{len(people)} people, all with zero body confidence"
        else:
            what = f"{len(people)} people: " + "; ".join(f"people[{i}]: {r}" for i, r in enumerate(reasons))
        raise NoPersonError(path, f"no usable person ({what})")
    if person == "first":
        return usable[0]
    # max() keeps the first of equal scores, so ties go to the earlier person.
    return max(usable, key=lambda p: p.body_confidence)


def read_openpose_json(path: str | os.PathLike, person: str | int = "max_conf") -> Keypoints2D:
    """Read one person from an OpenPose JSON file (see :func:`select_person`)."""
    return select_person(read_openpose_people(path), person, path)


def _flat(arr: np.ndarray, n: int, name: str) -> list[float]:
    arr = np.asarray(arr, dtype=float)
    if arr.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {arr.shape}")
    return [float(v) for v in arr.ravel()]


def openpose_dict(people: list[Keypoints2D]) -> dict:
    """The OpenPose 1.3 JSON object for ``people`` (key order as OpenPose writes it)."""
    out = []
    for p in people:
        entry = {"person_id": [-1]}
        for name, (key, n) in _PARTS.items():
            entry[key] = _flat(getattr(p, name), n, name)
        for key in _EMPTY_3D_KEYS:
            entry[key] = []
        out.append(entry)
    return {"version": 1.3, "people": out}


def write_openpose_json(path: str | os.PathLike, people: list[Keypoints2D]) -> None:
    """Write ``people`` in OpenPose's exact layout, compact like OpenPose (atomically)::

        {"version":1.3,"people":[{"person_id":[-1],"pose_keypoints_2d":[75],
         "face_keypoints_2d":[210],"hand_left_keypoints_2d":[63],
         "hand_right_keypoints_2d":[63],"pose_keypoints_3d":[],...}]}
    """
    text = json.dumps(openpose_dict(people), separators=(",", ":"))
    with atomic_open(path, "w") as handle:
        handle.write(text + "\n")
