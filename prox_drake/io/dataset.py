"""The PROX dataset layout, read-only.

::

    <root>/scenes/<Scene>.ply               scene mesh, world frame W (z-up, metres)
    <root>/cam2world/<Scene>.json           4x4 X_WC (PROX cam2world)
    <root>/calibration/{Color,IR}.json      see prox_drake.io.calibration
    <root>/sdf/<Scene>.json, _sdf.npy       read by prox_drake.scene.SDFGrid.load_prox
    <root>/body_segments/<part>.json        {"verts_ind": [...], ...}; body_mask.json = flat list
    <root>/keypoints/<rec>/<frame>_keypoints.json
    <root>/recordings/<rec>/{Color/*.jpg, Depth/*.png, BodyIndexColor/*.png, BodyIndex/*.png}

Recording names are ``Scene_Subject_Seq``; the scene is ``rec.split('_')[0]``.  Frame names
(``s001_frame_00001__00.00.00.033``; the timestamps differ per recording) are always
globbed and sorted, never constructed: from ``keypoints/<rec>/*_keypoints.json`` if there
are any, else from ``recordings/<rec>/Color/*.jpg``.  ``X_WC`` is built here and nowhere else.

Pre-fit checks (bounds and reasons in :mod:`prox_drake.io.validate`) run here because this
is where the pieces meet: :meth:`ProxDataset.camera` checks Color.json's intrinsics against
the colour image size and the camera position against the scene's box;
:meth:`ProxDataset.keypoints` checks the keypoints lie in the image; depth images and masks
must have the size their calibration / the colour image implies.  The image size is taken
from the scene's first Color image; without one it is the PROX default 1920 x 1080, a guess,
so then the intrinsics are not checked against it.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from prox_drake.camera import Camera
from prox_drake.errors import InputError
from prox_drake.io import depth as depth_mod
from prox_drake.io import images, validate
from prox_drake.io.calibration import CameraCalibration, read_calibration, read_cam2world
from prox_drake.io.jsonio import load_json
from prox_drake.io.keypoints import Keypoints2D, read_openpose_people, select_person
from prox_drake.io.results import check_frame_name

KEYPOINT_SUFFIX = "_keypoints.json"
DEFAULT_IMAGE_SIZE = (1920, 1080)
FRAME_RATE_TOLERANCE = 0.05  # timestamps' frame period within 5 % of 1/fps: exactly 1/fps
_FRAME_NUMBER = re.compile(r"frame_(\d+)")
_TIMESTAMP = re.compile(r"__(\d+)\.(\d+)\.(\d+)\.(\d+)$")


def scene_of(recording: str) -> str:
    """``'N3OpenArea_00157_01'`` -> ``'N3OpenArea'``."""
    return recording.split("_")[0]


def frame_numbers(frames: list[str]) -> list[int]:
    """Frame numbers from ``..._frame_<N>...`` names; positions if any name has none."""
    found = [_FRAME_NUMBER.search(f) for f in frames]
    if all(found):
        return [int(m.group(1)) for m in found]
    return list(range(len(frames)))


def frame_timestamps(frames: list[str]) -> np.ndarray | None:
    """Seconds from PROX's ``..__HH.MM.SS.mmm`` name suffix; None unless every name has one."""
    found = [_TIMESTAMP.search(f) for f in frames]
    if not frames or not all(found):
        return None
    return np.array([int(m[1]) * 3600 + int(m[2]) * 60 + int(m[3]) + int(m[4]) / 1000.0 for m in found])


def frame_times(frames: list[str], fps: float = 30.0) -> np.ndarray:
    """Each frame's time in seconds, (len(frames),), from its name; strictly increasing.

    * Names with PROX timestamps (``s001_frame_00001__00.00.00.029``: ``__HH.MM.SS.mmm``): the
      stamps give the frame period ``P`` (least squares over the frames, per frame-number step)
      and each frame's place on that grid, so a gap in the stamps is a dropped frame even where
      the numbers run on, and the millisecond rounding (a 30 fps video's stamps are 33 or 34 ms
      apart) is removed: time = (first frame number + grid index) * P.  ``P`` is exactly
      ``1 / fps`` when within ``FRAME_RATE_TOLERANCE`` (5 %) of it, so a 30 fps recording's
      frames are exactly 1/30 s apart.  Stamps off that grid by more than a quarter period
      (irregular timing), or not increasing, are used as they are / not at all (then: numbers).
    * Otherwise frame number / ``fps`` (a gap in the numbers is a dropped frame); names
      without numbers: position / ``fps``.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    numbers = np.asarray(frame_numbers(frames), float)
    nominal = 1.0 / fps
    if len(numbers) > 1 and np.any(np.diff(numbers) <= 0):  # unsorted or repeated numbers: positions
        numbers = np.arange(len(frames), dtype=float)
    stamps = frame_timestamps(frames)
    if stamps is None or len(stamps) < 2 or np.any(np.diff(stamps) <= 0):
        return numbers * nominal
    rel = stamps - stamps[0]
    period = float(np.median(np.diff(rel) / np.diff(numbers)))  # per frame-number step, to ~3 %
    for _ in range(3):  # grid steps between successive frames, then the period fitting them best
        k = np.concatenate([[0.0], np.cumsum(np.maximum(np.round(np.diff(rel) / period), 1.0))])
        period = float(k @ rel / (k @ k))
    if np.max(np.abs(rel / period - k)) > 0.25:
        return stamps  # irregular timing: the stamps as they are
    if abs(period - nominal) <= FRAME_RATE_TOLERANCE * nominal:
        period = nominal
    return (numbers[0] + k) * period


class ProxDataset:
    """Read access to a PROX-layout folder.

    Args:
        root: the dataset folder.
        flip: mirror Color/Depth/masks horizontally after reading (PROX's ``flip: True``).
        strict_calibration: reject Color/IR files whose R/T disagree with view_mtx.
        keypoint_format: the keypoint files' format (``io.keypoint_formats.FORMATS``) or
            ``"auto"`` (default: detected per file); every format is mapped onto BODY_25.
    """

    def __init__(self, root: str | os.PathLike, flip: bool = True, strict_calibration: bool = True,
                 keypoint_format: str = "auto"):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(self.root, "dataset folder not found")
        self.flip = flip
        self.strict_calibration = strict_calibration
        from prox_drake.io.keypoint_formats import FORMATS

        if keypoint_format not in ("auto",) + FORMATS:
            raise InputError(None, f"unknown keypoint format {keypoint_format!r}; use auto or one of "
                             f"{', '.join(FORMATS)}")
        self.keypoint_format = keypoint_format
        self._calib: dict[str, CameraCalibration] = {}
        self._image_size: dict[str, tuple[tuple[int, int], Path | None]] = {}
        self._scene_box: dict[str, tuple[np.ndarray, np.ndarray, Path] | None] = {}
        self._depth_shape: tuple[tuple[int, ...], Path] | None = None

    # -- layout ---------------------------------------------------------------------------
    @property
    def sdf_dir(self) -> Path:
        """Folder holding ``<Scene>.json`` + ``<Scene>_sdf.npy`` (for SDFGrid.load_prox)."""
        return self.root / "sdf"

    def sdf_paths(self, scene: str) -> tuple[Path, Path]:
        """(json, npy) paths of a scene's SDF."""
        return self.sdf_dir / f"{scene}.json", self.sdf_dir / f"{scene}_sdf.npy"

    def scene_mesh_path(self, scene: str) -> Path:
        return self.root / "scenes" / f"{scene}.ply"

    def cam2world_path(self, scene: str) -> Path:
        return self.root / "cam2world" / f"{scene}.json"

    def calibration_path(self, name: str) -> Path:
        """``name`` is ``'Color'`` or ``'IR'``."""
        return self.root / "calibration" / f"{name}.json"

    def recording_dir(self, rec: str) -> Path:
        return self.root / "recordings" / rec

    def keypoints_path(self, rec: str, frame: str) -> Path:
        return self.root / "keypoints" / rec / f"{frame}{KEYPOINT_SUFFIX}"

    def color_path(self, rec: str, frame: str) -> Path:
        return self.recording_dir(rec) / "Color" / f"{frame}.jpg"

    def depth_path(self, rec: str, frame: str) -> Path:
        return self.recording_dir(rec) / "Depth" / f"{frame}.png"

    def mask_path(self, rec: str, frame: str) -> tuple[Path, bool]:
        """(path, on_color): BodyIndexColor if present, else the Kinect BodyIndex."""
        color_mask = self.recording_dir(rec) / "BodyIndexColor" / f"{frame}.png"
        if color_mask.is_file():
            return color_mask, True
        depth_mask = self.recording_dir(rec) / "BodyIndex" / f"{frame}.png"
        if depth_mask.is_file():
            return depth_mask, False
        raise InputError(color_mask, "no body mask (neither BodyIndexColor/ nor BodyIndex/ has this frame)")

    # -- listing --------------------------------------------------------------------------
    def recordings(self) -> list[str]:
        """Sorted recording names found under ``recordings/`` or ``keypoints/``."""
        names = set()
        for sub in ("recordings", "keypoints"):
            folder = self.root / sub
            if folder.is_dir():
                names.update(p.name for p in folder.iterdir() if p.is_dir())
        return sorted(names)

    def scene_of(self, rec: str) -> str:
        return scene_of(rec)

    def frames(self, rec: str) -> list[str]:
        """Sorted frame names of a recording (see module docstring for the source)."""
        kp_dir = self.root / "keypoints" / rec
        names = sorted(p.name[: -len(KEYPOINT_SUFFIX)] for p in kp_dir.glob(f"*{KEYPOINT_SUFFIX}"))
        if names:
            return [check_frame_name(n, kp_dir / f"{n}{KEYPOINT_SUFFIX}") for n in names]
        color_dir = self.recording_dir(rec) / "Color"
        names = sorted(p.stem for p in color_dir.glob("*.jpg"))
        if names:
            return [check_frame_name(n, color_dir / f"{n}.jpg") for n in names]
        raise InputError(kp_dir, f"recording {rec!r} has no frames (no keypoints/{rec}/*{KEYPOINT_SUFFIX}, no recordings/{rec}/Color/*.jpg)")

    # -- camera ---------------------------------------------------------------------------
    def calibration(self, name: str) -> CameraCalibration:
        """``Color`` or ``IR`` calibration (cached)."""
        if name not in self._calib:
            self._calib[name] = read_calibration(self.calibration_path(name), strict=self.strict_calibration)
        return self._calib[name]

    def image_size(self, scene: str) -> tuple[int, int]:
        """(width, height) of the first Color image of any recording of ``scene``, else 1920x1080."""
        return self._image_size_and_source(scene)[0]

    def _image_size_and_source(self, scene: str) -> tuple[tuple[int, int], Path | None]:
        """((width, height), the image it was read from, or None for the 1920x1080 default)."""
        if scene not in self._image_size:
            self._image_size[scene] = self._find_image_size(scene)
        return self._image_size[scene]

    def _find_image_size(self, scene: str) -> tuple[tuple[int, int], Path | None]:
        for rec in self.recordings():
            if scene_of(rec) != scene:
                continue
            color_dir = self.recording_dir(rec) / "Color"
            first = sorted(color_dir.glob("*.jpg"))[:1] if color_dir.is_dir() else []
            if first:
                w, h = images.image_size(first[0])
                return validate.check_image_size(w, h, first[0], "colour image"), first[0]
        return DEFAULT_IMAGE_SIZE, None

    def scene_box(self, scene: str) -> tuple[np.ndarray, np.ndarray, Path] | None:
        """(lo (3,), hi (3,), source) box of the scene in W (metres), or None if unknown.

        From ``sdf/<scene>.json`` (tiny; the scene loader checks that it covers the scan), else
        from the scan mesh's bounds (loaded once); None if neither file exists.  A malformed SDF
        json is skipped here: loading the scene reports it.
        """
        if scene not in self._scene_box:
            self._scene_box[scene] = self._find_scene_box(scene)
        return self._scene_box[scene]

    def _find_scene_box(self, scene: str):
        jpath = self.sdf_paths(scene)[0]
        if jpath.is_file():
            try:
                meta = load_json(jpath, "SDF json file", max_bytes=1024 * 1024)
                lo = np.asarray(meta["min"], dtype=float).reshape(3)
                hi = np.asarray(meta["max"], dtype=float).reshape(3)
                if np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all():
                    return lo, hi, jpath
            except (InputError, TypeError, ValueError, KeyError, OverflowError, IndexError):
                pass
        mpath = self.scene_mesh_path(scene)
        if mpath.is_file():
            from prox_drake.scene.mesh import load_scene_mesh  # lazy: only without an SDF json

            bounds = np.asarray(load_scene_mesh(mpath).bounds, dtype=float)
            return bounds[0], bounds[1], mpath
        return None

    def camera(self, scene: str) -> Camera:
        """Colour camera of a scene: Color.json intrinsics, ``X_WC`` from cam2world.

        Raises:
            InputError naming Color.json if its intrinsics do not fit the colour image size
            (focal lengths 0.1x..20x the longer side, principal point inside), naming the
            cam2world file if it is not a rigid transform in metres or puts the camera more
            than 3 m outside the scene's box (:meth:`scene_box`), or holds an upside-down camera.
        """
        color = self.calibration("Color")
        (width, height), size_source = self._image_size_and_source(scene)
        if size_source is not None:  # the 1920x1080 default is a guess: nothing to check against
            validate.check_intrinsics(color.fx, color.fy, color.cx, color.cy, width, height,
                                      self.calibration_path("Color"), size_source)
        path = self.cam2world_path(scene)
        X_WC = read_cam2world(path)
        validate.check_camera_upright(X_WC, path)
        box = self.scene_box(scene)
        if box is not None:
            validate.check_camera_near_scene(X_WC[:3, 3], box[0], box[1], path, box[2])
        return Camera(color.fx, color.fy, color.cx, color.cy, width, height, X_WC)

    # -- per-frame data -------------------------------------------------------------------
    def keypoints(self, rec: str, frame: str, person: str | int = "max_conf") -> Keypoints2D:
        """One person's keypoints on BODY_25 (as stored, i.e. in the flipped frame), pixels, read in
        ``keypoint_format`` (OpenPose BODY_25 files are read as they always were).

        Raises:
            InputError / NoPersonError naming the file: see :func:`read_openpose_people` and
            :func:`select_person`; also if the chosen person's confident keypoints lie
            outside the scene's colour image (:meth:`image_size`) by more than 25 %.
        """
        path = self.keypoints_path(rec, frame)
        if self.keypoint_format == "body25":
            chosen = select_person(read_openpose_people(path), person, path)
        else:
            from prox_drake.io.keypoint_formats import read_keypoints

            chosen = read_keypoints(path, self.keypoint_format, person)
        (width, height), size_source = self._image_size_and_source(scene_of(rec))
        parts = {"body": chosen.body, "left hand": chosen.left_hand, "right hand": chosen.right_hand, "face": chosen.face}
        validate.check_keypoints_in_image(parts, width, height, path, size_source)
        return chosen

    def read_color(self, rec: str, frame: str) -> np.ndarray:
        """(H, W, 3) uint8 BGR, flipped if ``self.flip``; InputError if not the scene's image size."""
        path = self.color_path(rec, frame)
        img = images.read_color(path, self.flip)
        (width, height), source = self._image_size_and_source(scene_of(rec))
        if source is not None and img.shape[:2] != (height, width):
            raise InputError(path, f"colour image is {img.shape[1]} x {img.shape[0]} px, the scene's first ({source}) "
                                   f"is {width} x {height}")
        return img

    def read_depth(self, rec: str, frame: str) -> np.ndarray:
        """(H, W) metres, flipped if ``self.flip``.

        Raises:
            InputError naming the png if its size differs from the first depth image read,
            or (when IR.json exists) does not fit IR.json's principal point
            (:func:`prox_drake.io.validate.check_depth_size`).
        """
        path = self.depth_path(rec, frame)
        depth = images.read_depth(path, self.flip)
        if self._depth_shape is not None and depth.shape != self._depth_shape[0]:
            raise InputError(path, f"depth image is {depth.shape[1]} x {depth.shape[0]} px, but "
                                   f"{self._depth_shape[1]} is {self._depth_shape[0][1]} x {self._depth_shape[0][0]}")
        if self._depth_shape is None:
            ir_path = self.calibration_path("IR")
            if ir_path.is_file():
                ir = self.calibration("IR")
                validate.check_depth_size(depth.shape, ir.cx, ir.cy, path, ir_path)
            self._depth_shape = (depth.shape, path)
        return depth

    def read_mask(self, rec: str, frame: str) -> tuple[np.ndarray, bool]:
        """(mask, on_color); see :meth:`mask_path`.  A BodyIndexColor mask must be colour-sized."""
        path, on_color = self.mask_path(rec, frame)
        mask = images.read_mask(path, self.flip)
        (width, height), source = self._image_size_and_source(scene_of(rec))
        if on_color and source is not None and mask.shape[:2] != (height, width):
            raise InputError(path, f"BodyIndexColor mask is {mask.shape[1]} x {mask.shape[0]} px, the colour images "
                                   f"({source}) are {width} x {height}")
        return mask, on_color

    def depth_points(self, rec: str, frame: str, mask: bool = True, min_z: float = 0.01) -> np.ndarray:
        """(N, 3) body points p_C (metres, colour camera frame); see prox_drake.io.depth."""
        self.calibration("IR")  # before read_depth, so its size check always runs
        depth_m = self.read_depth(rec, frame)
        mask_img, on_color = self.read_mask(rec, frame) if mask else (None, True)
        if mask_img is not None and not on_color and mask_img.shape != depth_m.shape:
            raise InputError(self.mask_path(rec, frame)[0], f"BodyIndex mask is {mask_img.shape[1]} x {mask_img.shape[0]} "
                                                            f"px, the depth image is {depth_m.shape[1]} x {depth_m.shape[0]}")
        return depth_mod.depth_points(
            depth_m, self.calibration("IR"), self.calibration("Color"), mask_img, on_color, min_z
        )

    def depth_points_world(self, rec: str, frame: str, mask: bool = True) -> np.ndarray:
        """(N, 3) body points p_W (metres, world frame)."""
        return depth_mod.points_to_world(self.depth_points(rec, frame, mask), self.camera(scene_of(rec)))

    def body_segments(self) -> dict[str, np.ndarray]:
        """``{part: (n,) int vertex ids}`` from ``body_segments/*.json`` (``body_mask`` included)."""
        folder = self.root / "body_segments"
        if not folder.is_dir():
            raise InputError(folder, "body_segments folder not found")
        return {p.stem: read_body_segment(p) for p in sorted(folder.glob("*.json"))}


def read_body_segment(path: str | os.PathLike) -> np.ndarray:
    """Vertex ids of one body-segment file: ``{"verts_ind": [...]}`` or a flat list."""
    path = Path(path)
    data = load_json(path, "file")
    ids = data.get("verts_ind") if isinstance(data, dict) else data
    try:
        arr = np.asarray(ids, dtype=float)
    except (TypeError, ValueError, OverflowError):
        arr = None
    # Upper bound: ids >= 2**63 would wrap negative in int64; a body model has ~1e4-1e5 vertices.
    if (arr is None or arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr >= 2**31)
            or np.any(arr != np.round(arr))):
        raise InputError(path, "expected a list of integer vertex ids in 0..2**31-1 (or {'verts_ind': [...]})")
    # De-duplicate, as PROX does per part, keeping first-occurrence order.
    _, first = np.unique(arr.astype(np.int64), return_index=True)
    return arr.astype(np.int64)[np.sort(first)]


@dataclass
class SequenceLoad:
    """Result of :func:`load_sequence`.

    Attributes:
        good: [(frame, value)] in frame order, for frames that loaded.
        skipped: [(frame, error message)] for frames that raised InputError.
    """

    good: list[tuple[str, Any]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)

    @property
    def frames(self) -> list[str]:
        return [frame for frame, _ in self.good]

    @property
    def values(self) -> list[Any]:
        return [value for _, value in self.good]


def load_sequence(
    dataset: ProxDataset,
    rec: str,
    load: Callable[[str], Any] | None = None,
    frames: Iterable[str] | None = None,
    start: int = 0,
    step: int = 1,
    report: Callable[[str, str], None] | None = None,
) -> SequenceLoad:
    """Load every frame of a recording, skipping (and reporting) bad ones.

    Args:
        load: ``frame -> value``; default ``dataset.keypoints(rec, frame)``.
        frames: frame names; default ``dataset.frames(rec)[start::step]``.
        report: called as ``report(frame, message)`` for every skipped frame.

    Only :class:`InputError` (bad data, including NoPersonError) is caught; programming
    errors still propagate.
    """
    if load is None:
        load = lambda frame: dataset.keypoints(rec, frame)  # noqa: E731
    names = list(frames) if frames is not None else dataset.frames(rec)[start::step]
    out = SequenceLoad()
    for frame in names:
        try:
            out.good.append((frame, load(frame)))
        except InputError as exc:
            out.skipped.append((frame, str(exc)))
            if report is not None:
                report(frame, str(exc))
    return out
