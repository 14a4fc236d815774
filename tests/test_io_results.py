"""Result files: exact round trips, PROX pkl/ply side files, atomic writes and rerun skipping."""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import trimesh

from prox_drake.errors import InputError
from prox_drake.io.ground_truth import read_ground_truth, write_ground_truth
from prox_drake.io.results import (
    FrameResult,
    mesh_path,
    pkl_path,
    read_frame_result,
    read_prox_pkl,
    result_done,
    result_frames,
    result_path,
    write_frame_result,
    write_run_config,
)

REC, FRAME = "MPH16_00157_01", "s001_frame_00012__00.00.00.396"


def _result(rng, **overrides) -> FrameResult:
    tet = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    kwargs = dict(
        vertices=rng.normal(size=(4, 3)),
        joints=rng.normal(size=(3, 3)).astype(np.float32),
        keypoints=rng.normal(size=(25, 3)),
        params={"shape": rng.normal(size=10), "pose": rng.normal(size=(21, 3)),
                "global_rotation": rng.normal(size=3), "translation": rng.normal(size=3)},
        model="smplx",
        status="SNOPT: optimal",
        iterations=412,
        time=12.375,
        faces=tet,
        metadata={"stage": 6, "gender": "male", "converged": True, "final_cost": 0.1 + 0.2},
        prox_params={"betas": rng.normal(size=(1, 10)).astype(np.float32),
                     "camera_rotation": np.eye(3, dtype=np.float32)[None]},
    )
    kwargs.update(overrides)
    return FrameResult(**kwargs)


def _assert_same(a: FrameResult, b: FrameResult) -> None:
    for name in ("vertices", "joints", "keypoints", "faces"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.params.keys() == b.params.keys()
    for key in a.params:
        assert a.params[key].dtype == b.params[key].dtype and np.array_equal(a.params[key], b.params[key])
    assert (a.model, a.status, a.iterations, a.time) == (b.model, b.status, b.iterations, b.time)
    assert a.metadata == b.metadata
    assert {k: type(v) for k, v in a.metadata.items()} == {k: type(v) for k, v in b.metadata.items()}


def test_round_trip_is_exact(tmp_path, rng):
    result = _result(rng)
    assert write_frame_result(tmp_path, REC, FRAME, result)
    path = result_path(tmp_path, REC, FRAME)
    assert path == tmp_path / REC / "results" / FRAME / "000.npz"
    back = read_frame_result(tmp_path, REC, FRAME)
    _assert_same(result, back)
    assert back.prox_params.keys() == result.prox_params.keys()
    for key, value in result.prox_params.items():
        assert back.prox_params[key].dtype == np.float32 and np.array_equal(back.prox_params[key], value)
    # No pickles inside the npz.
    with np.load(path, allow_pickle=False) as data:
        assert {"vertices", "param_shape", "meta_gender", "model", "solver_status", "iterations", "time"} <= set(data.files)
    assert result_frames(tmp_path, REC) == [FRAME]


def test_ply_and_prox_pkl(tmp_path, rng):
    result = _result(rng, prox_params={"betas": np.arange(10.0), "transl": [0.1, 0.2, 0.3], "global_orient": np.zeros((1, 3))})
    write_frame_result(tmp_path, REC, FRAME, result)
    mesh = trimesh.load(mesh_path(tmp_path, REC, FRAME), process=False)
    assert np.allclose(mesh.vertices, result.vertices) and np.array_equal(mesh.faces, result.faces)
    with open(pkl_path(tmp_path, REC, FRAME), "rb") as handle:
        raw = pickle.load(handle)
    assert raw["betas"].shape == (1, 10) and raw["betas"].dtype == np.float32
    assert raw["transl"].shape == (1, 3)
    with pytest.raises(ValueError, match="unknown PROX pkl keys"):
        write_frame_result(tmp_path, REC, "other", _result(rng, prox_params={"bogus": np.zeros(3)}))


def test_pkl_reader_refuses_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "000.pkl"
    path.write_bytes(pickle.dumps({"betas": Evil()}))
    with pytest.raises(InputError, match="refusing to unpickle"):
        read_prox_pkl(path)


def test_without_faces_or_pkl(tmp_path, rng):
    result = _result(rng, faces=None, prox_params=None, metadata={})
    write_frame_result(tmp_path, REC, FRAME, result)
    assert not mesh_path(tmp_path, REC, FRAME).exists() and not pkl_path(tmp_path, REC, FRAME).exists()
    back = read_frame_result(result_path(tmp_path, REC, FRAME))
    assert back.faces is None and back.prox_params is None and back.metadata == {}


def test_rerun_skips_done_frames_unless_overwrite(tmp_path, rng):
    first, second = _result(rng), _result(rng)
    assert not result_done(tmp_path, REC, FRAME)
    assert write_frame_result(tmp_path, REC, FRAME, first)
    assert result_done(tmp_path, REC, FRAME)
    assert not write_frame_result(tmp_path, REC, FRAME, second)  # skipped
    assert np.array_equal(read_frame_result(tmp_path, REC, FRAME).vertices, first.vertices)
    assert write_frame_result(tmp_path, REC, FRAME, second, overwrite=True)
    assert np.array_equal(read_frame_result(tmp_path, REC, FRAME).vertices, second.vertices)


def test_failure_mid_write_leaves_old_file_intact(tmp_path, rng, monkeypatch):
    first = _result(rng)
    write_frame_result(tmp_path, REC, FRAME, first)
    before = result_path(tmp_path, REC, FRAME).read_bytes()
    mesh_before = mesh_path(tmp_path, REC, FRAME).read_bytes()

    def crash(handle, **arrays):
        handle.write(b"PK\x03\x04 half a zip")  # some bytes reach the disk, then the process dies
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(RuntimeError, match="disk full"):
        write_frame_result(tmp_path, REC, FRAME, _result(rng), overwrite=True)
    monkeypatch.undo()
    assert result_path(tmp_path, REC, FRAME).read_bytes() == before
    assert mesh_path(tmp_path, REC, FRAME).read_bytes() == mesh_before  # the frame is not half-updated
    leftovers = [p.name for p in (tmp_path / REC).rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []
    _assert_same(first, read_frame_result(tmp_path, REC, FRAME))


def test_failure_while_replacing_leaves_old_file_and_no_temp(tmp_path, rng, monkeypatch):
    first = _result(rng, faces=None, prox_params=None)
    write_frame_result(tmp_path, REC, FRAME, first)
    before = result_path(tmp_path, REC, FRAME).read_bytes()
    import os

    def no_replace(src, dst):
        raise OSError("interrupted")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError, match="interrupted"):
        write_frame_result(tmp_path, REC, FRAME, _result(rng, faces=None, prox_params=None), overwrite=True)
    monkeypatch.undo()
    assert result_path(tmp_path, REC, FRAME).read_bytes() == before
    assert sorted(p.name for p in result_path(tmp_path, REC, FRAME).parent.iterdir()) == ["000.npz"]


def test_failure_on_first_write_leaves_nothing(tmp_path, rng, monkeypatch):
    monkeypatch.setattr(np, "savez_compressed", lambda handle, **a: (_ for _ in ()).throw(OSError("boom")))
    with pytest.raises(OSError):
        write_frame_result(tmp_path, REC, FRAME, _result(rng, faces=None, prox_params=None))
    assert not result_done(tmp_path, REC, FRAME)
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_metadata_must_be_scalar(tmp_path, rng):
    with pytest.raises(TypeError, match="metadata 'weights'"):
        write_frame_result(tmp_path, REC, FRAME, _result(rng, metadata={"weights": [1, 2]}))
    assert not result_done(tmp_path, REC, FRAME)


def test_broken_result_names_the_file(tmp_path):
    path = result_path(tmp_path, REC, FRAME)
    with pytest.raises(InputError, match="result file not found"):
        read_frame_result(path)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"garbage")
    with pytest.raises(InputError) as info:
        read_frame_result(path)
    assert str(path) in str(info.value)
    np.savez(path.with_name("x.npz"), joints=np.zeros((3, 3)))
    with pytest.raises(InputError, match="missing array 'vertices'"):
        read_frame_result(path.with_name("x.npz"))


@dataclasses.dataclass
class _Config:
    solver: str = "snopt"
    weights: tuple = (1.0, 2.0)
    out: Path = Path("/tmp/out")
    init: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))


def test_run_config(tmp_path):
    path = write_run_config(tmp_path, REC, _Config())
    assert path == tmp_path / REC / "config.json"
    assert json.loads(path.read_text()) == {"solver": "snopt", "weights": [1.0, 2.0], "out": "/tmp/out", "init": [0.0, 0.0]}
    write_run_config(tmp_path, REC, {"fps": np.float64(30.0)})
    assert json.loads(path.read_text()) == {"fps": 30.0}


def test_ground_truth_round_trip_and_errors(tmp_path, rng):
    path = tmp_path / "ground_truth" / REC / f"{FRAME}.npz"
    v, j, k = rng.normal(size=(6, 3)), rng.normal(size=(4, 3)), rng.normal(size=(25, 3))
    contact = np.array([1, 0, 0, 1, 0, 0], bool)
    write_ground_truth(path, v, j, k, contact, model="smplx")
    gt = read_ground_truth(path)
    assert np.array_equal(gt.vertices, v) and np.array_equal(gt.keypoints, k)
    assert np.array_equal(gt.contact, contact) and gt.model == "smplx"
    write_ground_truth(path, v, j, k, contact[:5])
    with pytest.raises(InputError, match="'contact' has 5 entries"):
        read_ground_truth(path)
    write_ground_truth(path, v * np.nan, j)
    with pytest.raises(InputError) as info:
        read_ground_truth(path)
    assert str(path) in str(info.value) and "NaN" in str(info.value)
