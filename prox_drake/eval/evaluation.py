"""Evaluate fit results against ground truth (the library behind ``programs/evaluate.py``).

Inputs: ``<dataset>/ground_truth/<rec>/<frame>.npz`` (see prox_drake.io.ground_truth) and
``<results>/<rec>/results/<frame>/000.npz`` (prox_drake.io.results).  Only frames with
ground truth are evaluated; ground-truth frames without a result are listed as missing,
unreadable files are listed as errors and skipped.

Choices (documented here because they change the numbers):

* Joints for PJE / p.PJE are the 25 BODY_25 3D ``keypoints`` when both sides have them
  (body-model independent), else the model ``joints`` if their shapes agree.
* Vertices are compared 1:1 (same body model); if the counts differ V2V and contact are
  left out for that frame (noted), PJE still counts.
* Penetration uses the predicted vertices and the scene SDF; contact labels are the GT's
  ``contact`` array, or, if absent, GT vertices with sdf < 2 cm.
* Sequences: frames are split into runs of consecutive frame numbers (``frame_<N>`` in
  the name, the smallest gap being one step); h = step / fps.  Jitter uses the predicted
  BODY_25 keypoints (else joints); ``gt_jitter`` is the same for the ground truth.  Foot skating uses the predicted BODY_25 foot keypoints
  (big toe, small toe, heel, both feet); a foot keypoint is in contact when a GT vertex
  labelled contact lies within 5 cm of the GT keypoint (BODY_25 foot keypoints sit inside the
  foot, 2-4 cm above the sole: the vertex nearest to them is on the instep, never labelled), or
  without labels when the GT keypoint has sdf < 2 cm; with neither, skating is not computed.
* Aggregates: per-frame metrics are averaged over frames; penetration max is the max over
  frames; jitter and skating are averaged over all samples of all runs.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Callable

import numpy as np

from prox_drake.errors import InputError
from prox_drake.eval import metrics as M
from prox_drake.io.dataset import scene_of
from prox_drake.io.ground_truth import GroundTruth, ground_truth_dir, ground_truth_frames, read_ground_truth
from prox_drake.io.results import FrameResult, read_frame_result, result_path

BODY25_FEET = (19, 20, 21, 22, 23, 24)  # LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe, RHeel
FOOT_CONTACT_RADIUS = 0.05  # m: a foot keypoint is in contact when a contact vertex is this close
_FRAME_NUMBER = re.compile(r"frame_(\d+)")

SUMMARY_COLUMNS = (
    ("n_frames", "frames", "{:d}"),
    ("pje", "PJE mm", "{:.1f}"),
    ("v2v", "V2V mm", "{:.1f}"),
    ("p_pje", "p.PJE mm", "{:.1f}"),
    ("p_v2v", "p.V2V mm", "{:.1f}"),
    ("pen_mean_mm", "pen. mean mm", "{:.1f}"),
    ("pen_max_mm", "pen. max mm", "{:.1f}"),
    ("pen_deep_share", "frames >1cm", "{:.2f}"),
    ("contact_recall", "contact", "{:.2f}"),
    ("false_contact", "false contact", "{:.2f}"),
    ("jitter", "jitter m/s²", "{:.2f}"),
    ("gt_jitter", "GT jitter m/s²", "{:.2f}"),
    ("skating", "skating m/s", "{:.3f}"),
)


def sdf_callable(grid) -> M.SDF:
    """Turn an SDF object into ``sdf(p_W (N, 3)) -> (N,)`` (callable, or a known method)."""
    if callable(grid):
        return grid
    for name in ("query", "distance", "signed_distance", "value", "evaluate"):  # SDFGrid.query first
        method = getattr(grid, name, None)
        if callable(method):
            return method
    raise InputError(None, f"scene SDF object {type(grid).__name__} has no distance method")


def load_scene_sdf(dataset_dir: str | Path, scene: str) -> M.SDF:
    """The scene's SDF via ``prox_drake.scene.SDFGrid.load_prox(<dataset>/sdf, scene)``."""
    try:
        from prox_drake.scene import SDFGrid  # imported late: the scene module is optional here
    except ImportError as exc:
        raise InputError(None, f"scene SDF support is unavailable ({exc}); rerun with --no-scene") from None
    return sdf_callable(SDFGrid.load_prox(Path(dataset_dir) / "sdf", scene))


def frame_numbers(frames: list[str]) -> list[int]:
    """Frame numbers from ``..._frame_<N>...`` names; positions if any name has none."""
    found = [_FRAME_NUMBER.search(f) for f in frames]
    if all(found):
        return [int(m.group(1)) for m in found]
    return list(range(len(frames)))


def consecutive_runs(frames: list[str]) -> tuple[list[list[int]], int]:
    """Split sorted frames into runs of equally spaced frame numbers.

    Returns:
        (runs as lists of positions into ``frames``, step in frames).
    """
    if not frames:
        return [], 1
    numbers = np.asarray(frame_numbers(frames))
    gaps = np.diff(numbers)
    step = int(gaps[gaps > 0].min()) if np.any(gaps > 0) else 1
    runs, current = [], [0]
    for i in range(1, len(frames)):
        if numbers[i] - numbers[i - 1] == step:
            current.append(i)
        else:
            runs.append(current)
            current = [i]
    runs.append(current)
    return runs, step


def _joint_pair(pred: FrameResult, gt: GroundTruth):
    if gt.keypoints is not None and pred.keypoints is not None and np.shape(pred.keypoints) == np.shape(gt.keypoints):
        return np.asarray(pred.keypoints, float), gt.keypoints
    if np.shape(pred.joints) == np.shape(gt.joints):
        return np.asarray(pred.joints, float), gt.joints
    return None, None


def evaluate_frame(pred: FrameResult, gt: GroundTruth, sdf: M.SDF | None = None,
                   contact_threshold: float = M.CONTACT_THRESHOLD) -> dict:
    """All per-frame metrics of one predicted body (None where not computable)."""
    out: dict = {key: None for key in ("pje", "p_pje", "v2v", "p_v2v", "pen_mean_mm", "pen_max_mm",
                                       "pen_deep", "contact_recall", "false_contact")}
    notes = []
    pj, gj = _joint_pair(pred, gt)
    if pj is None:
        notes.append(f"joint shapes differ ({np.shape(pred.joints)} vs {np.shape(gt.joints)}): PJE not computed")
    else:
        out["pje"], out["p_pje"] = M.pje(pj, gj), M.p_pje(pj, gj)
    vertices = np.asarray(pred.vertices, dtype=float)
    same_mesh = vertices.shape == gt.vertices.shape
    if same_mesh:
        out["v2v"], out["p_v2v"] = M.v2v(vertices, gt.vertices), M.p_v2v(vertices, gt.vertices)
    else:
        notes.append(f"vertex counts differ ({len(vertices)} vs {len(gt.vertices)}, models "
                     f"{pred.model!r} vs {gt.model!r}): V2V and contact not computed")
    if sdf is not None:
        pen = M.penetration(vertices, sdf)
        out["pen_mean_mm"], out["pen_max_mm"], out["pen_deep"] = pen["mean_depth_mm"], pen["max_depth_mm"], pen["deep"]
        if same_mesh:
            labels = gt.contact if gt.contact is not None else M.sdf_values(sdf, gt.vertices) < contact_threshold
            out.update(M.contact_scores(vertices, labels, sdf, contact_threshold))
    if notes:
        out["notes"] = notes
    return out


def _foot_contact(gts: list[GroundTruth], sdf: M.SDF | None, threshold: float) -> np.ndarray | None:
    """(T, 6) bool contact of the BODY_25 foot keypoints, from the GT (see module docstring)."""
    if any(g.keypoints is None or len(g.keypoints) != 25 for g in gts):
        return None
    if all(g.contact is not None for g in gts):
        rows = []
        for g in gts:
            feet = g.keypoints[list(BODY25_FEET)]
            touching = g.vertices[np.asarray(g.contact, bool)]
            if not len(touching):
                rows.append(np.zeros(len(feet), bool))
                continue
            d = np.linalg.norm(touching[None] - feet[:, None], axis=-1).min(axis=1)
            rows.append(d < FOOT_CONTACT_RADIUS)
        return np.asarray(rows)
    if sdf is not None:
        return M.contact_from_sdf(np.stack([g.keypoints[list(BODY25_FEET)] for g in gts]), sdf, threshold)
    return None


def sequence_metrics(preds: list[FrameResult], gts: list[GroundTruth], frames: list[str], fps: float,
                     sdf: M.SDF | None = None, threshold: float = M.CONTACT_THRESHOLD) -> dict:
    """Jitter and foot skating of one recording, with sample counts for pooling."""
    runs, step = consecutive_runs(frames)
    rate = fps / step  # samples per second of the evaluated frames
    jit_sum = jit_n = gt_jit_sum = skate_sum = skate_n = 0.0
    for run in runs:
        p = [preds[i] for i in run]
        g = [gts[i] for i in run]
        use_kp = all(x.keypoints is not None and len(x.keypoints) == 25 for x in p + g)
        J = np.stack([x.keypoints if use_kp else x.joints for x in p]).astype(float)
        if len(run) >= 3:
            n = (len(run) - 2) * J.shape[1]
            jit_sum += M.jitter(J, rate) * n
            # The ground truth's own acceleration: the floor a smooth prediction cannot beat.
            gt_jit_sum += M.jitter(np.stack([x.keypoints if use_kp else x.joints for x in g]), rate) * n
            jit_n += n
        if len(run) >= 2 and use_kp:
            contact = _foot_contact([gts[i] for i in run], sdf, threshold)
            if contact is not None:
                both = contact[:-1] & contact[1:]
                value = M.foot_skating(J[:, list(BODY25_FEET)], rate, contact)
                if value is not None:
                    skate_sum += value * both.sum()
                    skate_n += both.sum()
    return {
        "jitter": jit_sum / jit_n if jit_n else None,
        "jitter_samples": int(jit_n),
        "gt_jitter": gt_jit_sum / jit_n if jit_n else None,
        "gt_jitter_samples": int(jit_n),
        "skating": skate_sum / skate_n if skate_n else None,
        "skating_samples": int(skate_n),
        "runs": len(runs),
        "step": step,
    }


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _pooled(sequences: dict, key: str) -> float | None:
    """Sample-weighted mean of a per-recording metric (None if no recording has it)."""
    usable = [s for s in sequences.values() if s[key] is not None and s[f"{key}_samples"] > 0]
    if not usable:
        return None
    return sum(s[key] * s[f"{key}_samples"] for s in usable) / sum(s[f"{key}_samples"] for s in usable)


def evaluate_method(dataset_dir: str | Path, results_dir: str | Path,
                    sdf_for_scene: Callable[[str], M.SDF] | None = None, fps: float = 30.0) -> dict:
    """Evaluate one results folder.

    Args:
        sdf_for_scene: ``scene -> sdf`` (e.g. ``lambda s: load_scene_sdf(dataset, s)``);
            None skips penetration, contact and SDF-based skating contact.

    Returns:
        {"summary": {...}, "per_frame": {rec: {frame: {...}}}, "sequences": {rec: {...}},
         "missing": ["rec/frame", ...], "errors": ["message", ...]}
    """
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise InputError(results_dir, "results folder not found")
    gt_root = ground_truth_dir(dataset_dir)
    if not gt_root.is_dir():
        raise InputError(gt_root, "ground-truth folder not found")
    recordings = sorted(p.name for p in gt_root.iterdir() if p.is_dir())
    per_frame, sequences, missing, errors = {}, {}, [], []
    sdf_cache: dict[str, M.SDF] = {}
    for rec in recordings:
        sdf = None
        if sdf_for_scene is not None:
            scene = scene_of(rec)
            if scene not in sdf_cache:
                sdf_cache[scene] = sdf_for_scene(scene)
            sdf = sdf_cache[scene]
        frames, preds, gts = [], [], []
        for frame in ground_truth_frames(dataset_dir, rec):
            rpath = result_path(results_dir, rec, frame)
            if not rpath.is_file():
                missing.append(f"{rec}/{frame}")
                continue
            try:
                gt = read_ground_truth(gt_root / rec / f"{frame}.npz")
                pred = read_frame_result(rpath, with_pkl=False)
                if not (np.all(np.isfinite(pred.vertices)) and np.all(np.isfinite(pred.keypoints))):
                    raise InputError(rpath, "result holds NaN or infinite values")
            except InputError as exc:
                errors.append(str(exc))
                continue
            per_frame.setdefault(rec, {})[frame] = evaluate_frame(pred, gt, sdf)
            frames.append(frame)
            preds.append(pred)
            gts.append(gt)
        if frames:
            sequences[rec] = sequence_metrics(preds, gts, frames, fps, sdf)
    rows = [r for rec in per_frame.values() for r in rec.values()]
    pen_rows = [r for r in rows if r["pen_max_mm"] is not None]
    summary = {
        "n_frames": len(rows),
        "n_missing": len(missing),
        "n_errors": len(errors),
        **{key: _mean(r[key] for r in rows) for key in ("pje", "v2v", "p_pje", "p_v2v", "pen_mean_mm",
                                                          "contact_recall", "false_contact")},
        "pen_max_mm": max((r["pen_max_mm"] for r in pen_rows), default=None),
        "pen_deep_share": float(np.mean([r["pen_deep"] for r in pen_rows])) if pen_rows else None,
        "jitter": _pooled(sequences, "jitter"),
        "gt_jitter": _pooled(sequences, "gt_jitter"),
        "skating": _pooled(sequences, "skating"),
    }
    return {"summary": summary, "per_frame": per_frame, "sequences": sequences, "missing": missing, "errors": errors}


def evaluate(dataset_dir: str | Path, methods: dict[str, str | Path], use_scene: bool = True,
             fps: float = 30.0) -> dict:
    """Evaluate several results folders; ``methods`` maps a display name to a folder."""
    sdf_for_scene = (lambda scene: load_scene_sdf(dataset_dir, scene)) if use_scene else None
    return {
        "dataset": str(dataset_dir),
        "fps": fps,
        "use_scene": use_scene,
        "methods": {name: {"results": str(path), **evaluate_method(dataset_dir, path, sdf_for_scene, fps)}
                    for name, path in methods.items()},
    }


def markdown_table(report: dict) -> str:
    """One row per method with the summary metrics ("–" where not computed)."""
    header = "| method | " + " | ".join(title for _, title, _ in SUMMARY_COLUMNS) + " |"
    lines = [header, "|" + "---|" * (len(SUMMARY_COLUMNS) + 1)]
    for name, method in report["methods"].items():
        s = method["summary"]
        cells = ["–" if s.get(key) is None else fmt.format(s[key]) for key, _, fmt in SUMMARY_COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
