"""Fit results in PROX's output layout.

::

    <out>/<rec>/config.json                     run configuration (write_run_config)
    <out>/<rec>/results/<frame>/000.npz         FrameResult (this module's format, no pickles)
    <out>/<rec>/results/<frame>/000.pkl         PROX-compatible SMPL-X parameters (SMPL-X fits)
    <out>/<rec>/meshes/<frame>/000.ply          body mesh, world frame W
    <out>/<rec>/results/<frame>/000.failed.json a frame that failed (reason), instead of a result
    <out>/<rec>/results/<frame>/000.attempts    fits of the frame begun and not finished (a count)
    <out>/<rec>/.staging/<frame>.000/           a result being written (see below)

``000`` is the person id.  A frame's files live in two folders (PROX's layout), so no single
rename can publish them together.  :func:`write_frame_result` therefore stages: every file is
written (and fsynced) into ``.staging/<frame>.000/``, then a ``COMMIT`` file listing where each
goes is written atomically -- the commit point -- and only then are the files renamed into
place, the npz last, and the staging folder removed.  A writer killed before ``COMMIT`` leaves
the old result untouched (the staging folder is discarded); one killed after it is rolled
forward by :func:`recover_frames` (run at the start of every fit, under the output lock), so a
frame is always either its old complete result or its new one, never a mix.  Until then the
frame is in transition and :func:`result_done` says False.

Failed frames (bad input, an exception in the fit, an implausible result: see
``prox_drake.fit.checks``) get a small failure record (:func:`write_frame_failure`) and no
npz, so nothing that looks like a finished result is ever written for them;
:func:`frame_status` tells done / unsuccessful (a result whose solver did not succeed) /
failed / todo apart, for resume and ``--retry-failed``.

A crash in native code (a failed Drake assertion aborts the process) or the OOM killer cannot
be caught, and would stop every rerun at the same frame.  So a fit first counts itself in
``000.attempts`` (:func:`begin_attempt`); a result or a failure record removes the count, and
:func:`recover_frames` turns a frame whose process died ``MAX_ATTEMPTS`` (2) times in a row into
a failed frame, so the run goes on past it (``--retry-failed`` tries it again).  One death is
retried: a run killed once by its user resumes normally.

npz keys: ``vertices`` (V, 3), ``joints`` (J, 3), ``keypoints`` (25, 3) -- all world
frame, metres; optional ``faces`` (F, 3); ``param_<name>`` for each fitted parameter;
``model``, ``solver_status``, ``iterations``, ``time`` (seconds) and ``meta_<name>`` as 0-d
arrays.  Read with ``allow_pickle=False``.

``param_*`` layout (float64; angles are axis-angle in radians, parent-relative):

* ``param_translation`` (3,) metres in W and ``param_global_rotation`` (3,) in W, about the
  model's root: a rest-pose point x goes to ``R (x - c) + c + t`` with ``c`` =
  ``BodyModel.root_offset(shape)`` (ANNY: the origin, its root joint; SMPL-X: the pelvis
  joint J_0(betas, expression)), so the root joint sits at ``t + c`` = ``joints[0]``.
  This is SMPL-X's own ``global_orient`` / ``transl`` convention, but in W, not in PROX's
  camera frame (the pkl is in C; ``io.prox_params``).
* ANNY (V = 13 718, J = 163): ``param_shape`` (6,) phenotype ``[gender, age, muscle,
  weight, height, proportions]``; ``param_pose`` (163, 3), one row per ``model.joint_names``
  (body-models' ANNY order; row 0 ``root`` unused, the global rotation replaces it), each
  in its rest-bone frame (local Y along the bone).
* SMPL-X (V = 10 475, J = 55): ``param_shape`` (n_betas,) betas (PROX: 10);
  ``param_pose`` (55, 3) in SMPL-X joint order, expressed in the body axes (rest frames
  ``[I | J_j]``): row 0 pelvis (unused, = ``param_global_rotation``), rows 1-21 the body
  (PROX's 63-value ``body_pose``: L/R hip, spine1, L/R knee, spine2, L/R ankle, spine3, L/R
  foot, neck, L/R collar, head, L/R shoulder, L/R elbow, L/R wrist), 22 jaw, 23 left eye,
  24 right eye, 25-39 left-hand and 40-54 right-hand fingers (index, middle, pinky, ring,
  thumb; 3 joints each).  ``param_expression`` (n_expression,) when set.  Hands follow
  smplx's convention: a finger's axis-angle is ``param_pose[row]`` + ``hands_mean`` (unless
  the model was loaded with ``flat_hand_mean``; PROX's default is not flat) +
  ``param_{left,right}_hand_pca`` @ ``hands_components[:num_pca_comps]`` when present; the
  fit leaves finger rows at zero and no PCA, i.e. the mean hand.
"""

from __future__ import annotations

import dataclasses
import enum
import io
import json
import os
import pickle
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prox_drake.errors import InputError
from prox_drake.paths import atomic_open, atomic_write_json, atomic_write_text

# Keys of PROX's per-frame pkl (prox/fit_single_frame.py), each (1, n) or (1, 3, 3) float32.
PROX_PKL_KEYS = (
    "betas",
    "global_orient",
    "transl",
    "body_pose",
    "left_hand_pose",
    "right_hand_pose",
    "jaw_pose",
    "leye_pose",
    "reye_pose",
    "expression",
    "camera_rotation",
    "camera_translation",
)


@dataclass
class FrameResult:
    """One fitted body.

    Attributes:
        vertices: (V, 3) world-frame vertices, metres.
        joints: (J, 3) world-frame model joints, metres.
        keypoints: (25, 3) world-frame BODY_25 3D keypoints, metres.
        params: fitted parameters by name (e.g. ``shape``, ``pose``, ``global_rotation``,
            ``translation``), any numeric arrays; stored as ``param_<name>``.
        model: body-model name (``"smplx"``, ``"anny"``, ...).
        status: solver status string.
        iterations: solver iterations.
        time: wall time in seconds.
        faces: (F, 3) triangle indices (needed for the .ply mesh).
        metadata: extra scalars/strings (int, float, bool, str), stored as 0-d arrays.
        prox_params: PROX pkl parameters (keys from ``PROX_PKL_KEYS``) for SMPL-X bodies.
    """

    vertices: np.ndarray
    joints: np.ndarray
    keypoints: np.ndarray
    params: dict[str, np.ndarray] = field(default_factory=dict)
    model: str = ""
    status: str = ""
    iterations: int = 0
    time: float = 0.0
    faces: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    prox_params: dict[str, np.ndarray] | None = None


def check_frame_name(name: str, path: str | os.PathLike | None = None, what: str = "frame") -> str:
    """``name`` if it is usable as one path component, else InputError naming ``path``.

    Frame and recording names become folder names under ``<out>`` (and come from globbed file
    names, e.g. ``.._keypoints.json``), so a separator, ``..``/``.`` or an empty name would write
    outside the results folder or collide with it.
    """
    if (not isinstance(name, str) or not name or name in (".", "..") or "/" in name or "\\" in name
            or "\0" in name):
        raise InputError(path, f"invalid {what} name {name!r} (must be one non-empty path component, not '.' or '..')")
    return name


def frame_dir(out: str | os.PathLike, rec: str, frame: str) -> Path:
    check_frame_name(rec, out, "recording")
    check_frame_name(frame, Path(out) / rec, "frame")
    return Path(out) / rec / "results" / frame


def result_path(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> Path:
    return frame_dir(out, rec, frame) / f"{person:03d}.npz"


def pkl_path(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> Path:
    return frame_dir(out, rec, frame) / f"{person:03d}.pkl"


def mesh_path(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> Path:
    frame_dir(out, rec, frame)  # validates the names
    return Path(out) / rec / "meshes" / frame / f"{person:03d}.ply"


def failure_path(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> Path:
    return frame_dir(out, rec, frame) / f"{person:03d}.failed.json"


STAGING = ".staging"
COMMIT = "COMMIT"
MAX_ATTEMPTS = 2


def attempt_path(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> Path:
    return frame_dir(out, rec, frame) / f"{person:03d}.attempts"


def _attempts(path: Path) -> int:
    try:
        return int(path.read_text().strip() or 0)
    except (OSError, ValueError):
        return 0


def begin_attempt(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> int:
    """Count a fit of the frame that begins now (atomically); returns the count, this one included."""
    path = attempt_path(out, rec, frame, person)
    n = _attempts(path) + 1
    atomic_write_text(path, f"{n}\n")
    return n


def end_attempt(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> None:
    """Forget the frame's attempt count (its fit ended without a crash, e.g. on Ctrl-C)."""
    try:
        os.unlink(attempt_path(out, rec, frame, person))
    except FileNotFoundError:
        pass


def staging_dir(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> Path:
    """Where a frame's new files are written before they are committed (same filesystem)."""
    frame_dir(out, rec, frame)
    return Path(out) / rec / STAGING / f"{frame}.{person:03d}"


def result_done(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> bool:
    """True if the frame has a complete result: its npz exists and no commit of it is pending
    (a writer killed mid-commit leaves ``COMMIT`` until :func:`recover_frames` finishes it)."""
    return (result_path(out, rec, frame, person).is_file()
            and not (staging_dir(out, rec, frame, person) / COMMIT).exists())


def result_frames(out: str | os.PathLike, rec: str, person: int = 0) -> list[str]:
    """Sorted frames of ``rec`` that have a complete result (see :func:`result_done`)."""
    folder = Path(out) / rec / "results"
    if not folder.is_dir():
        return []
    names = []
    for p in folder.iterdir():
        if (p / f"{person:03d}.npz").is_file():
            try:
                if result_done(out, rec, p.name, person):
                    names.append(p.name)
            except InputError:  # a folder whose name no frame can have: not ours
                continue
    return sorted(names)


def write_frame_failure(out: str | os.PathLike, rec: str, frame: str, reason: str, stage: str = "fit",
                        person: int = 0, **fields: Any) -> Path:
    """Record that a frame failed (``stage``: ``input``, ``fit`` or ``check``; ``reason``: one line).

    Writes ``results/<frame>/000.failed.json`` atomically and nothing else: an older complete
    result of the frame (``--overwrite``) is left as it was.  Returns the record's path.
    """
    path = failure_path(out, rec, frame, person)
    record = {"recording": rec, "frame": frame, "stage": stage, "reason": str(reason),
              "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **fields}
    atomic_write_json(path, _jsonable(record))
    end_attempt(out, rec, frame, person)
    return path


def read_frame_failure(out: str | os.PathLike, rec: str, frame: str, person: int = 0) -> dict | None:
    """The frame's failure record, or None if it has none (an unreadable one reads as a failure)."""
    path = failure_path(out, rec, frame, person)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {"reason": f"{path}: not a JSON object"}
    except (OSError, ValueError) as exc:
        return {"reason": f"{path}: unreadable failure record ({exc})"}


FRAME_STATUSES = ("done", "unsuccessful", "failed", "todo")


def frame_status(out: str | os.PathLike, rec: str, frame: str, person: int = 0, check_success: bool = True) -> str:
    """``done`` (complete result), ``unsuccessful`` (complete result whose ``meta_success`` is
    False: the solver did not converge), ``failed`` (a failure record, no result) or ``todo``.

    ``check_success=False`` skips opening the npz (``unsuccessful`` then reads as ``done``).
    """
    if result_done(out, rec, frame, person):
        if check_success:
            try:
                with np.load(result_path(out, rec, frame, person), allow_pickle=False) as data:
                    if "meta_success" in data.files and not bool(data["meta_success"]):
                        return "unsuccessful"
            except Exception:  # a broken npz is no finished result
                return "failed"
        return "done"
    if failure_path(out, rec, frame, person).is_file():
        return "failed"
    return "todo"


def needs_fit(out: str | os.PathLike, rec: str, frame: str, overwrite: bool = False, retry_failed: bool = False,
              person: int = 0) -> bool:
    """Whether a run should fit ``frame``: always with ``overwrite``; else when it has no result
    and no failure record, or (``retry_failed``) when it failed or its result is unsuccessful."""
    if overwrite:
        return True
    status = frame_status(out, rec, frame, person, check_success=retry_failed)
    return status == "todo" or (retry_failed and status in ("failed", "unsuccessful"))


def _apply_commit(stage: Path) -> None:
    """Move a committed staging folder's files into place (idempotent: files already moved are
    gone from the folder), delete what the commit replaces, then remove the folder."""
    base = stage.parent.parent  # <out>/<rec>
    plan = json.loads((stage / COMMIT).read_text())
    for staged, dest in plan["moves"]:
        src = stage / staged
        if src.exists():
            target = base / dest
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, target)
    for dest in plan["deletes"]:
        try:
            os.unlink(base / dest)
        except FileNotFoundError:
            pass
    os.unlink(stage / COMMIT)
    _discard_stage(stage)


def _discard_stage(stage: Path) -> None:
    shutil.rmtree(stage, ignore_errors=True)
    try:  # the shared .staging folder, once empty (a concurrent writer recreates it: _make_stage)
        stage.parent.rmdir()
    except OSError:
        pass


def _make_stage(stage: Path) -> None:
    for _ in range(3):  # another writer may remove the empty parent between our two mkdirs
        try:
            stage.parent.mkdir(parents=True, exist_ok=True)
            stage.mkdir()
            return
        except FileNotFoundError:
            continue
    stage.mkdir(parents=True)


def _recover_stage(stage: Path) -> str:
    if (stage / COMMIT).is_file():
        try:
            _apply_commit(stage)
            return "rolled_forward"
        except (ValueError, KeyError, TypeError):  # COMMIT is written atomically; only a stranger's file gets here
            pass
    _discard_stage(stage)
    return "discarded"


def _remove_tmp(folder: Path) -> int:
    removed = 0
    if folder.is_dir():
        for tmp in folder.glob(".*.tmp"):
            try:
                tmp.unlink()
                removed += 1
            except FileNotFoundError:
                pass
    return removed


def recover_frames(out: str | os.PathLike, rec: str, frames=None, person: int = 0) -> dict[str, int]:
    """Finish or discard interrupted writes of ``rec`` (all frames, or only ``frames``).

    A committed staging folder is rolled forward, an uncommitted one discarded (the old result
    stays), and stale ``.*.tmp`` files of ``paths.atomic_open`` are removed from the frames'
    result and mesh folders (and, for the whole recording, from ``<out>/<rec>``).  Only a writer
    that was killed leaves any of these, so the caller must hold the output lock (or own the
    frames, as a batch task does).  A frame whose fitting process died ``MAX_ATTEMPTS`` times (``000.attempts``) gets a
    failure record (stage ``crash``); a done frame's leftover count is removed.  Returns counts:
    rolled_forward, discarded, tmp_removed, crashed.
    """
    counts = {"rolled_forward": 0, "discarded": 0, "tmp_removed": 0, "crashed": 0}
    root = Path(out) / rec
    staging = root / STAGING
    if frames is None:
        stages = sorted(staging.iterdir()) if staging.is_dir() else []
        folders = [root] + [p for sub in ("results", "meshes") if (root / sub).is_dir() for p in (root / sub).iterdir()]
    else:
        stages = [staging_dir(out, rec, f, person) for f in frames]
        folders = [q for f in frames for q in (frame_dir(out, rec, f), mesh_path(out, rec, f, person).parent)]
    for stage in stages:
        if stage.is_dir():
            counts[_recover_stage(stage)] += 1
    for folder in folders:
        counts["tmp_removed"] += _remove_tmp(folder)
    marker = f"{person:03d}.attempts"
    if frames is None:
        results = root / "results"
        marked = [p.parent.name for p in results.glob(f"*/{marker}")] if results.is_dir() else []
    else:
        marked = [f for f in frames if attempt_path(out, rec, f, person).is_file()]
    for frame in marked:
        try:
            path = attempt_path(out, rec, frame, person)
        except InputError:
            continue
        n = _attempts(path)
        if result_done(out, rec, frame, person):
            end_attempt(out, rec, frame, person)
        elif n >= MAX_ATTEMPTS:
            write_frame_failure(out, rec, frame, f"{path}: the fitting process died {n} times while fitting this "
                                f"frame (a crash in native code, out of memory, or killed); --retry-failed tries again",
                                stage="crash", person=person, attempts=n)
            counts["crashed"] += 1
    if frames is None and staging.is_dir():
        try:
            staging.rmdir()
        except OSError:
            pass
    return counts


def _check_meta_value(key: str, value: Any) -> np.ndarray:
    if isinstance(value, (bool, int, float, str, np.bool_, np.integer, np.floating, np.str_)):
        return np.asarray(value)
    raise TypeError(f"metadata {key!r} must be a scalar or string, got {type(value).__name__}")


def _meta_from_array(arr: np.ndarray) -> Any:
    # 0-d arrays back to plain Python values, so metadata compares equal after a round trip.
    return arr.item() if arr.dtype.kind in "biufU" else arr


def write_frame_result(
    out: str | os.PathLike,
    rec: str,
    frame: str,
    result: FrameResult,
    overwrite: bool = False,
    person: int = 0,
) -> bool:
    """Write a frame's npz (+ ply if faces given, + pkl if prox_params given).

    Returns:
        False if the frame was already done and ``overwrite`` is False (nothing written),
        else True.
    """
    if not overwrite and result_done(out, rec, frame, person):
        return False
    arrays: dict[str, Any] = {
        "vertices": np.asarray(result.vertices),
        "joints": np.asarray(result.joints),
        "keypoints": np.asarray(result.keypoints),
        "model": np.asarray(str(result.model)),
        "solver_status": np.asarray(str(result.status)),
        "iterations": np.asarray(int(result.iterations)),
        "time": np.asarray(float(result.time)),
    }
    for name, arr in (("vertices", arrays["vertices"]), ("joints", arrays["joints"]), ("keypoints", arrays["keypoints"])):
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"{name} must be (n, 3), got {arr.shape}")
    if result.faces is not None:
        arrays["faces"] = np.asarray(result.faces)
    for name, value in result.params.items():
        arrays[f"param_{name}"] = np.asarray(value)
    for key, value in result.metadata.items():
        arrays[f"meta_{key}"] = _check_meta_value(key, value)

    for key, value in arrays.items():
        if value.dtype == object:
            raise TypeError(f"refusing to save object array {key!r}")
    # Serialise everything in memory first, so bad data never leaves a half-updated frame; then
    # stage, commit, move into place (module docstring).
    rel = lambda p: os.path.relpath(p, Path(out) / rec)  # noqa: E731  (COMMIT paths survive moving <out>)
    payloads = []
    # A done frame has no failure record and no pending attempt.
    deletes = [rel(failure_path(out, rec, frame, person)), rel(attempt_path(out, rec, frame, person))]
    if result.faces is not None:
        payloads.append((mesh_path(out, rec, frame, person), _ply_bytes(arrays["vertices"], arrays["faces"])))
    else:
        deletes.append(rel(mesh_path(out, rec, frame, person)))  # an old mesh would not match
    if result.prox_params:
        payloads.append((pkl_path(out, rec, frame, person), _prox_pkl_bytes(result.prox_params)))
    else:
        deletes.append(rel(pkl_path(out, rec, frame, person)))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    payloads.append((result_path(out, rec, frame, person), buffer.getvalue()))  # last: moved last
    stage = staging_dir(out, rec, frame, person)
    if stage.exists():  # an interrupted earlier write of this frame
        _recover_stage(stage)
    _make_stage(stage)
    try:
        for path, data in payloads:
            with open(stage / path.name, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
        commit = {"moves": [[path.name, rel(path)] for path, _ in payloads], "deletes": deletes}
        atomic_write_json(stage / COMMIT, commit)
    except BaseException:
        _discard_stage(stage)  # not committed: the old result stays as it was
        raise
    _apply_commit(stage)
    return True


# A PROX result npz is ~0.5 MB (10,475 SMPL-X vertices); 1 GiB only stops absurd files.
MAX_RESULT_BYTES = 1024 * 1024 * 1024


def _scalar(path: Path, arrays: dict, key: str, kind: type, default):
    """A 0-d (or 1-element) array as ``kind``; InputError naming ``path`` otherwise."""
    if key not in arrays:
        return default
    arr = arrays[key]
    if arr.size != 1:
        raise InputError(path, f"{key!r} must be a single value, got shape {arr.shape}")
    try:
        return kind(arr.reshape(()).item()) if kind is not str else str(arr.reshape(()))
    except (TypeError, ValueError, OverflowError):
        raise InputError(path, f"{key!r} is not a {kind.__name__}: {arr.reshape(())!r}") from None


def _check_points(path: Path, arrays: dict, key: str) -> np.ndarray:
    arr = arrays[key]
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "iuf":
        raise InputError(path, f"{key!r} must be a numeric (n, 3) array, got {arr.dtype} with shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(path, f"{key!r} holds NaN or infinite values")
    return arr


def read_frame_result(path_or_out: str | os.PathLike, rec: str | None = None, frame: str | None = None,
                      person: int = 0, with_pkl: bool = True) -> FrameResult:
    """Read a FrameResult from an npz path, or from ``(out, rec, frame)``.

    Raises:
        InputError naming the file if missing, larger than 1 GiB, unreadable (any decoder
        exception), lacking required keys, with ``vertices``/``joints``/``keypoints`` not
        finite numeric (n, 3) arrays, ``faces`` not (F, 3) indices into the vertices, or
        non-scalar ``model``/``solver_status``/``iterations``/``time``.
    """
    path = Path(path_or_out) if rec is None else result_path(path_or_out, rec, frame, person)
    if not path.is_file():
        raise InputError(path, "result file not found")
    from prox_drake.io.jsonio import check_file_size

    check_file_size(path, MAX_RESULT_BYTES, "result file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as exc:  # zipfile/ValueError/OSError/EOFError/MemoryError: all mean a broken file
        raise InputError(path, f"cannot read result npz ({type(exc).__name__}: {exc})") from None
    for key in ("vertices", "joints", "keypoints"):
        if key not in arrays:
            raise InputError(path, f"missing array {key!r}")
        _check_points(path, arrays, key)
    faces = arrays.get("faces")
    if faces is not None:
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
            raise InputError(path, f"'faces' must be an integer (F, 3) array, got {faces.dtype} with shape {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(arrays["vertices"])):
            raise InputError(path, f"'faces' index outside the {len(arrays['vertices'])} vertices")
    result = FrameResult(
        vertices=arrays["vertices"],
        joints=arrays["joints"],
        keypoints=arrays["keypoints"],
        params={k[len("param_"):]: v for k, v in arrays.items() if k.startswith("param_")},
        model=_scalar(path, arrays, "model", str, ""),
        status=_scalar(path, arrays, "solver_status", str, ""),
        iterations=_scalar(path, arrays, "iterations", int, 0),
        time=_scalar(path, arrays, "time", float, 0.0),
        faces=faces,
        # Only 0-d arrays become Python scalars (.item() of a longer array would raise).
        metadata={k[len("meta_"):]: _meta_from_array(v) if v.ndim == 0 else v
                  for k, v in arrays.items() if k.startswith("meta_")},
    )
    pkl = path.with_suffix(".pkl")
    if with_pkl and pkl.is_file():
        result.prox_params = read_prox_pkl(pkl)
    return result


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    import trimesh  # imported here: only mesh writing needs it

    return trimesh.Trimesh(np.asarray(vertices, dtype=float), np.asarray(faces), process=False).export(file_type="ply")


def write_mesh_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary PLY of a triangle mesh (trimesh export, atomically); vertices in W, metres."""
    data = _ply_bytes(vertices, faces)
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def _prox_pkl_bytes(params: dict[str, np.ndarray]) -> bytes:
    unknown = set(params) - set(PROX_PKL_KEYS)
    if unknown:
        raise ValueError(f"unknown PROX pkl keys {sorted(unknown)}; allowed: {PROX_PKL_KEYS}")
    out = {}
    for key, value in params.items():
        arr = np.asarray(value, dtype=np.float32)
        out[key] = arr if arr.ndim >= 2 and arr.shape[0] == 1 else arr[None]
    return pickle.dumps(out, protocol=4)


def write_prox_pkl(path: str | os.PathLike, params: dict[str, np.ndarray]) -> None:
    """Write PROX's SMPL-X pkl: a dict of float32 arrays with a leading batch dim of 1 (atomically)."""
    data = _prox_pkl_bytes(params)
    with atomic_open(path, "wb") as handle:
        handle.write(data)


class _NumpyOnlyUnpickler(pickle.Unpickler):
    """Refuses everything but numpy arrays/dtypes and plain containers (no code execution)."""

    _ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("collections", "OrderedDict"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name}")


def read_prox_pkl(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a PROX result pkl (ours, or PROX's/MoSh's) safely: only numpy arrays allowed."""
    from prox_drake.io.jsonio import check_file_size

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "pkl file not found")
    check_file_size(path, MAX_RESULT_BYTES, "pkl file")  # read whole into memory: bound it first
    try:
        with open(path, "rb") as handle:
            data = _NumpyOnlyUnpickler(io.BytesIO(handle.read()), encoding="latin1").load()
    except Exception as exc:
        raise InputError(path, f"cannot read pkl ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a dict of arrays")
    return {str(k): np.asarray(v) for k, v in data.items()}


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, enum.Enum):
        return _jsonable(obj.value)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return repr(obj)


def write_run_config(out: str | os.PathLike, rec: str, config: Any) -> Path:
    """Write ``<out>/<rec>/config.json`` from a dataclass or dict (atomically)."""
    path = Path(out) / rec / "config.json"
    atomic_write_json(path, _jsonable(config))
    return path
