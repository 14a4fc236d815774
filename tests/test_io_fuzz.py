"""Fuzzing the readers: any file content gives a valid result or an InputError naming the file.

Never another exception (RecursionError, OverflowError, TypeError, KeyError, MemoryError,
...), and whatever a reader returns satisfies its documented invariants.  Inputs are raw
bytes, JSON values of any structure, near-valid files with one field replaced, NaN / huge
numbers, deep nesting, and corrupted or re-typed npz / npy archives.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from prox_drake.errors import InputError
from prox_drake.io.calibration import read_calibration, read_cam2world
from prox_drake.io.dataset import read_body_segment
from prox_drake.io.ground_truth import read_ground_truth
from prox_drake.io.keypoints import read_openpose_people
from prox_drake.io.results import read_frame_result
from prox_drake.scene import SDFGrid

FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    """One folder for the module (hypothesis reruns a test body many times per fixture call)."""
    return tmp_path_factory.mktemp("fuzz")

# ------------------------------------------------------------------------------ strategies
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.integers(min_value=10**300, max_value=10**320),  # overflows float64 past ~1.8e308
    st.sampled_from([0, -1, 1e300, -1e300, 1e-300, 2**63, 1e9]),
)
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=8))
json_values = st.recursive(
    scalars,
    lambda children: st.one_of(st.lists(children, max_size=6), st.dictionaries(st.text(max_size=6), children, max_size=5)),
    max_leaves=30,
)
# Lists of numbers of the lengths the formats use (so shape checks are reached), or near them.
flat_numbers = st.integers(0, 80).flatmap(lambda n: st.lists(numbers, min_size=n, max_size=n))
matrices = st.tuples(st.integers(0, 5), st.integers(0, 5)).flatmap(
    lambda s: st.lists(st.lists(numbers, min_size=s[1], max_size=s[1]), min_size=s[0], max_size=s[0])
)
field_values = st.one_of(json_values, flat_numbers, matrices)


def deep_nesting(depth: int, opener: str = "[") -> bytes:
    closer = "]" if opener == "[" else "}"
    inner = '{"a":' if opener == "{" else "["
    return (inner * depth + "1" + closer * depth).encode()


nasty_text = st.one_of(
    st.binary(max_size=600),
    st.integers(1, 200_000).map(deep_nesting),
    st.integers(1, 50_000).map(lambda d: deep_nesting(d, "{")),
    st.sampled_from([b"NaN", b"[Infinity]", b"-Infinity", b"1e999", b"[" + b"9" * 5000 + b"]", b"\xef\xbb\xbf{}",
                     b'"\\ud800"', b"", b"null", b'{"people": null}', b"[1, 2", b"\x00" * 10]),
)


def _dumps(value) -> bytes:
    return json.dumps(value, allow_nan=True).encode()


def json_files(valid: dict | list, keys: list[str]):
    """Raw nasty bytes, arbitrary JSON, or ``valid`` with some keys replaced / deleted."""

    def mutate(edits):
        out = json.loads(json.dumps(valid))
        for key, value, delete in edits:
            if isinstance(out, dict):
                if delete:
                    out.pop(key, None)
                else:
                    out[key] = value
        return _dumps(out)

    edits = st.lists(st.tuples(st.sampled_from(keys + ["extra"]), field_values, st.booleans()), min_size=1, max_size=3)
    return st.one_of(nasty_text, json_values.map(_dumps), edits.map(mutate))


def _write(folder: Path, name: str, data: bytes) -> Path:
    path = folder / name
    path.write_bytes(data)
    return path


def _expect_result_or_input_error(fn, path: Path, *args):
    """Call ``fn``; an InputError must name ``path`` (any other exception fails the test)."""
    try:
        return fn(*args) if args else fn(path)
    except InputError as exc:
        assert exc.path is not None and Path(exc.path).name == path.name, (exc.path, path)
        return None


# ------------------------------------------------------------------------------ keypoints
VALID_PERSON = {"person_id": [-1], "pose_keypoints_2d": [v for i in range(25) for v in (100 + 9 * i, 50 + 30 * i, 0.8)],
                "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []}


def person_files():
    def with_person(edits):
        person = dict(VALID_PERSON)
        for key, value in edits:
            person[key] = value
        return _dumps({"version": 1.3, "people": [person]})

    keys = list(VALID_PERSON) + ["pose_keypoints", "gender_gt"]
    return st.one_of(json_files({"version": 1.3, "people": [VALID_PERSON]}, ["version", "people"]),
                     st.lists(st.tuples(st.sampled_from(keys), field_values), min_size=1, max_size=3).map(with_person))


@FUZZ
@given(person_files())
def test_keypoint_reader_never_crashes(fuzz_dir, data):
    path = _write(fuzz_dir, "s001_frame_00001__00.00.00.033_keypoints.json", data)
    people = _expect_result_or_input_error(read_openpose_people, path)
    for p in people or []:
        for arr, n in ((p.body, 25), (p.left_hand, 21), (p.right_hand, 21), (p.face, 70)):
            assert arr.shape == (n, 3) and np.isfinite(arr).all()
            assert (arr[:, 2] >= 0).all() and (arr[:, 2] <= 2).all()


# ------------------------------------------------------------------------------ calibration
FX, FY, CX, CY = 1060.5, 1060.4, 951.3, 536.8
VALID_CALIB = {"c": [CX, CY], "f": [FX, FY], "k": [0.0] * 5, "camera_mtx": [[FX, 0, CX], [0, FY, CY], [0, 0, 1]],
               "view_mtx": [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0]], "R": [0, 0, 0], "T": [0.05, 0, 0]}


@FUZZ
@given(json_files(VALID_CALIB, list(VALID_CALIB)))
def test_calibration_reader_never_crashes(fuzz_dir, data):
    path = _write(fuzz_dir, "Color.json", data)
    calib = _expect_result_or_input_error(read_calibration, path)
    if calib is not None:
        assert 0 < calib.fx <= 4e5 and 0 < calib.fy <= 4e5
        assert np.isfinite(calib.view_mtx).all() and calib.view_mtx.shape == (3, 4)
        R = calib.R_XD
        assert np.abs(R.T @ R - np.eye(3)).max() <= 1e-3 and np.linalg.det(R) > 0


def cam2world_files():
    rows = st.lists(st.lists(numbers, min_size=4, max_size=4), min_size=4, max_size=4)
    return st.one_of(json_files(np.eye(4).tolist(), []), rows.map(_dumps), matrices.map(_dumps))


@FUZZ
@given(cam2world_files())
def test_cam2world_reader_never_crashes(fuzz_dir, data):
    path = _write(fuzz_dir, "N3Office.json", data)
    X = _expect_result_or_input_error(read_cam2world, path)
    if X is not None:
        assert X.shape == (4, 4) and np.isfinite(X).all() and np.linalg.norm(X[:3, 3]) <= 1000.0
        assert np.allclose(X[3], [0, 0, 0, 1]) and np.abs(X[:3, :3].T @ X[:3, :3] - np.eye(3)).max() <= 1e-3


@FUZZ
@given(st.one_of(json_files({"verts_ind": [1, 2, 3]}, ["verts_ind"]), flat_numbers.map(_dumps)))
@example(b'{"verts_ind": [9223372036854775296]}')  # found by fuzzing: wrapped to a negative int64 id
def test_body_segment_reader_never_crashes(fuzz_dir, data):
    path = _write(fuzz_dir, "L_Leg.json", data)
    ids = _expect_result_or_input_error(read_body_segment, path)
    if ids is not None:
        assert ids.ndim == 1 and ids.dtype == np.int64 and (ids >= 0).all()


# ------------------------------------------------------------------------------ npz / npy
dtypes = st.sampled_from([np.float32, np.float64, np.int64, np.int8, np.bool_, np.complex64, "U3", "S2", np.uint16])
shapes = st.one_of(st.just(()), st.sampled_from([(5, 3), (3,), (1,), (0, 3), (2, 2, 3), (4, 4), (25, 3)]),
                   hnp.array_shapes(min_dims=0, max_dims=3, max_side=6))
arrays = st.tuples(dtypes, shapes).flatmap(lambda ds: hnp.arrays(ds[0], ds[1]))


VALID_POINTS = {"vertices": np.zeros((5, 3)), "joints": np.ones((2, 3)), "keypoints": np.zeros((25, 3))}


def _npz(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **{**VALID_POINTS, **arrays})
    return buffer.getvalue()


# Pinned examples: the cases the unbounded readers crashed on (found by this fuzzing).
STRING_VERTICES = _npz(vertices=np.full((5, 3), "a"))
NAN_VERTICES = _npz(vertices=np.full((5, 3), np.nan))


def npz_bytes(keys: list[str]):
    """Raw bytes, archives of random arrays under the format's keys, a valid archive with one
    or two arrays replaced (wrong dtype / shape / NaN), and corrupted / truncated archives."""

    def build(items):
        buffer = io.BytesIO()
        np.savez(buffer, **dict(items))
        return buffer.getvalue()

    random_archive = st.lists(st.tuples(st.sampled_from(keys), arrays), max_size=len(keys) + 2).map(build)
    # Right (n, 3) shapes with any dtype (strings, complex, NaN-filled floats ...).
    points_like = st.tuples(dtypes, st.sampled_from([(5, 3), (25, 3), (2, 3)])).flatmap(lambda ds: hnp.arrays(*ds))
    near_valid = st.lists(st.tuples(st.sampled_from(keys), st.one_of(arrays, points_like)), min_size=1, max_size=2).map(
        lambda items: build({**VALID_POINTS, **dict(items)}.items()))
    archive = st.one_of(random_archive, near_valid)

    def corrupt(args):
        data, pos, byte, cut = args
        data = bytearray(data)
        if data:
            data[pos % len(data)] = byte
        return bytes(data[: max(0, len(data) - cut)])

    return st.one_of(st.binary(max_size=400), archive,
                     st.tuples(archive, st.integers(0, 10**6), st.integers(0, 255), st.integers(0, 60)).map(corrupt))


RESULT_KEYS = ["vertices", "joints", "keypoints", "faces", "model", "solver_status", "iterations", "time",
               "param_shape", "meta_seed", "meta_note"]


@FUZZ
@given(npz_bytes(RESULT_KEYS))
@example(STRING_VERTICES)
@example(NAN_VERTICES)
@example(_npz(iterations=np.arange(3)))
@example(_npz(meta_x=np.arange(3)))
@example(_npz(faces=np.array([[0, 1, 9]])))
def test_result_reader_never_crashes(fuzz_dir, data):
    path = _write(fuzz_dir, "000.npz", data)
    result = _expect_result_or_input_error(read_frame_result, path)
    if result is not None:
        for arr in (result.vertices, result.joints, result.keypoints):
            assert arr.ndim == 2 and arr.shape[1] == 3 and np.isfinite(arr).all()
        assert isinstance(result.iterations, int) and isinstance(result.time, float) and isinstance(result.model, str)
        if result.faces is not None:
            assert result.faces.size == 0 or result.faces.max() < len(result.vertices)


@FUZZ
@given(npz_bytes(["vertices", "joints", "keypoints", "contact", "model"]))
@example(STRING_VERTICES)
@example(_npz(contact=np.full(5, "x")))
def test_ground_truth_reader_never_crashes(fuzz_dir, data):
    path = _write(fuzz_dir, "s001_frame_00001__00.00.00.033.npz", data)
    gt = _expect_result_or_input_error(read_ground_truth, path)
    if gt is not None:
        assert gt.vertices.ndim == 2 and np.isfinite(gt.vertices).all() and np.isfinite(gt.joints).all()


def npy_bytes():
    def save(arr):
        buffer = io.BytesIO()
        np.save(buffer, arr, allow_pickle=False)
        return buffer.getvalue()

    cube = st.sampled_from([(4, 4, 4), (64,), (4, 4, 2, 2), (3, 3, 3)]).flatmap(
        lambda s: hnp.arrays(st.sampled_from([np.float32, np.float64, np.int16, np.bool_, "U2"]), s))
    return st.one_of(st.binary(max_size=300), cube.map(save), st.sampled_from([b"\x93NUMPY\x01\x00" + b"{" * 40]))


SDF_META = {"min": [-1.0, -1.0, -1.0], "max": [1.0, 1.0, 1.0], "dim": 4}


@FUZZ
@given(json_files(SDF_META, list(SDF_META)), npy_bytes())
def test_sdf_reader_never_crashes(fuzz_dir, meta, values):
    _write(fuzz_dir, "Room.json", meta)
    _write(fuzz_dir, "Room_sdf.npy", values)
    try:
        grid = SDFGrid.load_prox(fuzz_dir, "Room")
    except InputError as exc:  # SceneError is an InputError
        assert Path(exc.path).name in ("Room.json", "Room_sdf.npy")
        return
    assert grid.values.shape == (grid.dim,) * 3 and np.isfinite(grid.values).all()
    assert (grid.bbox_max > grid.bbox_min).all()


def test_deep_nesting_is_fast_and_named(fuzz_dir):
    """The issue's case: 100,000-deep JSON is an InputError in milliseconds, not a RecursionError."""
    import time

    path = _write(fuzz_dir, "deep_keypoints.json", deep_nesting(100_000))
    start = time.perf_counter()
    with pytest.raises(InputError, match="nested 100000 levels deep") as info:
        read_openpose_people(path)
    assert time.perf_counter() - start < 1.0
    assert info.value.path == str(path)
