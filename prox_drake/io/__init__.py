"""The data layer: the PROX dataset layout (read), fit results and keypoints (write/read).

Modules: ``calibration`` (Color/IR.json, cam2world), ``keypoints`` (OpenPose JSON),
``images`` (Color/Depth/mask png/jpg with PROX's horizontal flip), ``depth`` (depth ->
points in the colour frame C), ``dataset`` (``ProxDataset``), ``results`` (PROX output
layout, ``FrameResult``), ``ground_truth`` (evaluation ground truth), ``jsonio`` (the one
bounded JSON reader: size, nesting depth, finite numbers), ``validate`` (pre-fit
plausibility checks of intrinsics, keypoints, cam2world, image sizes, with their bounds), ``keypoint_formats``
(COCO-17 / COCO-WholeBody / BODY_25B / MPII-16 onto BODY_25), ``prox_params`` (PROX's SMPL-X
``000.pkl``), ``convert`` (npz / pkl / ply conversions).
No pydrake here: plain numpy/OpenCV/trimesh.
"""

from prox_drake.io.calibration import (
    CameraCalibration,
    read_calibration,
    read_cam2world,
    write_calibration,
    write_cam2world,
)
from prox_drake.io.dataset import ProxDataset, SequenceLoad, load_sequence, read_body_segment, scene_of
from prox_drake.io.depth import backproject_depth, depth_points, points_to_world
from prox_drake.io.ground_truth import GroundTruth, read_ground_truth, write_ground_truth
from prox_drake.io.images import read_color, read_depth, read_mask, write_color, write_depth_png, write_mask_png
from prox_drake.io.keypoints import (
    Keypoints2D,
    read_openpose_json,
    read_openpose_people,
    select_person,
    write_openpose_json,
)
from prox_drake.io.results import (
    FrameResult,
    check_frame_name,
    frame_status,
    needs_fit,
    read_frame_failure,
    recover_frames,
    write_frame_failure,
    read_frame_result,
    read_prox_pkl,
    result_done,
    result_frames,
    write_frame_result,
    write_run_config,
)

__all__ = [
    "CameraCalibration", "read_calibration", "read_cam2world", "write_calibration", "write_cam2world",
    "ProxDataset", "SequenceLoad", "load_sequence", "read_body_segment", "scene_of",
    "backproject_depth", "depth_points", "points_to_world",
    "GroundTruth", "read_ground_truth", "write_ground_truth",
    "read_color", "read_depth", "read_mask", "write_color", "write_depth_png", "write_mask_png",
    "Keypoints2D", "read_openpose_json", "read_openpose_people", "select_person", "write_openpose_json",
    "FrameResult", "read_frame_result", "read_prox_pkl", "result_done", "result_frames",
    "write_frame_result", "write_run_config", "check_frame_name", "frame_status", "needs_fit",
    "read_frame_failure", "recover_frames", "write_frame_failure",
]
