"""Evaluate fit results, against ground truth or from the physics alone (behind ``programs/evaluate.py``).

Inputs: ``<results>/<rec>/results/<frame>/000.npz`` (prox_drake.io.results), the scene SDF
``<dataset>/sdf/`` and, when present, ``<dataset>/ground_truth/<rec>/<frame>.npz`` (see
prox_drake.io.ground_truth).  With ground truth only frames with ground truth are evaluated;
ground-truth frames without a result are listed as missing.  Without a ``ground_truth/`` folder
(PROX's qualitative recordings) every result frame is evaluated for the *physical* metrics
only: penetration, contact, jitter and foot skating.  Unreadable files are listed as errors and
skipped.

Choices (documented here because they change the numbers):

* Joints for PJE / p.PJE are the 25 BODY_25 3D ``keypoints`` when both sides have them
  (body-model independent), else the model ``joints`` if their shapes agree.
* Vertices are compared 1:1 (same body model); if the counts differ V2V and contact are
  left out for that frame (noted), PJE still counts.
* Penetration uses the predicted vertices and the scene SDF; contact labels are the GT's
  ``contact`` array, or, if absent, GT vertices with sdf < 2 cm.
* Contact (both modes): ``contact_share`` is the share of a frame's predicted vertices with
  sdf < 2 cm; ``contact_frames`` the share of frames with at least one such vertex.
* Sequences: jitter and skating are computed only over runs of truly consecutive frames
  (``sequence_runs``): consecutive frame numbers (``frame_<N>`` in the name, the smallest gap
  being one step) and, where names carry PROX timestamps (``__HH.MM.SS.mmm``), a time step
  within 0.5-1.5x the recording's median.  h = step / fps, unless the run's mean timestamp step
  differs from it by more than 10 % (a wrong ``--fps``, a subsampled recording): then that mean.  A recording whose ground-truth ``meta.json`` says
  ``"action": "still"`` (the synthetic generator's independent poses, numbered like a video)
  has no consecutive frames at all.  Where no run is long enough the report says
  "n/a (frames not consecutive)" (``jitter_note``, ``skating_note``).  Jitter uses the predicted
  BODY_25 keypoints (else joints); ``gt_jitter`` is the same for the ground truth.  Foot skating uses the predicted BODY_25 foot keypoints
  (big toe, small toe, heel, both feet); a foot keypoint is in contact when a GT vertex
  labelled contact lies within 5 cm of the GT keypoint (BODY_25 foot keypoints sit inside the
  foot, 2-4 cm above the sole: the vertex nearest to them is on the instep, never labelled), or
  without labels when the GT keypoint has sdf < 2 cm; with neither, skating is not computed.
  Without ground truth the same rule runs on the prediction: a foot keypoint is in contact when
  a predicted vertex with sdf < 2 cm lies within 5 cm of it.
* Aggregates: per-frame metrics are averaged over frames; penetration max is the max over
  frames; jitter and skating are averaged over all samples of all runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from prox_drake.errors import InputError
from prox_drake.eval import metrics as M
from prox_drake.io.dataset import frame_numbers, frame_timestamps, scene_of
from prox_drake.io.ground_truth import GroundTruth, ground_truth_dir, ground_truth_frames, read_ground_truth
from prox_drake.io.results import FrameResult, read_frame_result, result_frames, result_path

BODY25_FEET = (19, 20, 21, 22, 23, 24)  # LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe, RHeel
FOOT_CONTACT_RADIUS = 0.05  # m: a foot keypoint is in contact when a contact vertex is this close
NOT_CONSECUTIVE = "n/a (frames not consecutive)"
DT_TOLERANCE = 0.5  # a timestamp step outside (1 +- this) x the recording's median splits a run
RATE_TOLERANCE = 0.1  # timestamps override step / fps when their mean step differs by more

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
    ("contact_frames", "frames in contact", "{:.2f}"),
)
# Without ground truth: the physical metrics only.
PHYSICAL_COLUMNS = (
    ("n_frames", "frames", "{:d}"),
    ("pen_mean_mm", "pen. mean mm", "{:.1f}"),
    ("pen_max_mm", "pen. deepest mm", "{:.1f}"),
    ("pen_deep_share", "frames >1cm", "{:.2f}"),
    ("contact_frames", "frames in contact", "{:.2f}"),
    ("contact_share", "contact vertices", "{:.3f}"),
    ("jitter", "jitter m/s²", "{:.2f}"),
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


@dataclass
class Runs:
    """Runs of truly consecutive frames of one recording.

    Attributes:
        runs: lists of positions into the frame list; step: frame-number step;
        dt: seconds between samples, per run; timestamps: whether the names gave the times;
        still: the recording is declared a set of unrelated poses (no run longer than 1).
    """

    runs: list[list[int]]
    step: int
    dt: list[float] = field(default_factory=list)
    timestamps: bool = False
    still: bool = False


def sequence_runs(frames: list[str], fps: float = 30.0, still: bool = False) -> Runs:
    """Runs of consecutive frames (see module docstring): by frame number, then by timestamp.

    Args:
        frames: sorted frame names; fps: frame rate used when the names carry no timestamps;
        still: the recording's frames are unrelated poses: every frame is its own run.
    """
    if still:
        return Runs([[i] for i in range(len(frames))], 1, [1.0 / fps] * len(frames), False, True)
    runs, step = consecutive_runs(frames)
    times = frame_timestamps(frames)
    if times is None:
        return Runs(runs, step, [step / fps] * len(runs))
    steps = np.concatenate([np.diff(times[r]) for r in runs if len(r) > 1] or [np.zeros(0)])
    ref = float(np.median(steps[steps > 0])) if np.any(steps > 0) else step / fps
    out: list[list[int]] = []
    for run in runs:
        current = [run[0]]
        for a, b in zip(run[:-1], run[1:]):
            if abs((times[b] - times[a]) - ref) <= DT_TOLERANCE * ref:
                current.append(b)
            else:
                out.append(current)
                current = [b]
        out.append(current)
    nominal = step / fps
    dt = []
    for r in out:
        mean = float((times[r[-1]] - times[r[0]]) / (len(r) - 1)) if len(r) > 1 else ref
        # The nominal step unless the timestamps clearly say otherwise (a wrong --fps, a
        # subsampled recording): millisecond stamps of a 30 fps video are 33 or 34 ms apart.
        dt.append(nominal if abs(mean - nominal) <= RATE_TOLERANCE * nominal else mean)
    return Runs(out, step, dt, True)


def recording_is_still(dataset_dir: str | Path | None, rec: str) -> bool:
    """True when ``<dataset>/ground_truth/<rec>/meta.json`` declares ``"action": "still"``
    (independent poses numbered like a video: prox_drake.synth); False when absent."""
    if dataset_dir is None:
        return False
    path = ground_truth_dir(dataset_dir, rec) / "meta.json"
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("action") == "still"
    except (OSError, ValueError, AttributeError):
        return False


def _joint_pair(pred: FrameResult, gt: GroundTruth):
    if gt.keypoints is not None and pred.keypoints is not None and np.shape(pred.keypoints) == np.shape(gt.keypoints):
        return np.asarray(pred.keypoints, float), gt.keypoints
    if np.shape(pred.joints) == np.shape(gt.joints):
        return np.asarray(pred.joints, float), gt.joints
    return None, None


def physical_frame(pred: FrameResult, sdf: M.SDF | None, contact_threshold: float = M.CONTACT_THRESHOLD) -> dict:
    """The ground-truth-free metrics of one predicted body (None without an SDF).

    Returns:
        ``pen_mean_mm``, ``pen_max_mm`` (deepest vertex, mm), ``pen_deep`` (bool, > 1 cm),
        ``contact_share`` (share of vertices with sdf < ``contact_threshold`` m),
        ``in_contact`` (bool, any such vertex).
    """
    out: dict = {key: None for key in ("pen_mean_mm", "pen_max_mm", "pen_deep", "contact_share", "in_contact")}
    if sdf is None:
        return out
    vertices = np.asarray(pred.vertices, dtype=float)
    d = M.sdf_values(sdf, vertices)
    pen = M.penetration(vertices, lambda _: d)
    touching = d < contact_threshold
    out.update(pen_mean_mm=pen["mean_depth_mm"], pen_max_mm=pen["max_depth_mm"], pen_deep=pen["deep"],
               contact_share=float(touching.mean()) if d.size else 0.0, in_contact=bool(touching.any()))
    return out


def evaluate_frame(pred: FrameResult, gt: GroundTruth, sdf: M.SDF | None = None,
                   contact_threshold: float = M.CONTACT_THRESHOLD) -> dict:
    """All per-frame metrics of one predicted body (None where not computable).

    ``joint_errors_mm``: per-joint distances (mm, 0.1 mm rounding) of the PJE joints.
    """
    out: dict = {key: None for key in ("pje", "p_pje", "v2v", "p_v2v", "contact_recall", "false_contact",
                                       "joint_errors_mm")}
    out.update(physical_frame(pred, sdf, contact_threshold))
    notes = []
    pj, gj = _joint_pair(pred, gt)
    if pj is None:
        notes.append(f"joint shapes differ ({np.shape(pred.joints)} vs {np.shape(gt.joints)}): PJE not computed")
    else:
        out["pje"], out["p_pje"] = M.pje(pj, gj), M.p_pje(pj, gj)
        out["joint_errors_mm"] = np.round(np.linalg.norm(pj - gj, axis=1) * 1000.0, 1).tolist()
    vertices = np.asarray(pred.vertices, dtype=float)
    same_mesh = vertices.shape == gt.vertices.shape
    if same_mesh:
        out["v2v"], out["p_v2v"] = M.v2v(vertices, gt.vertices), M.p_v2v(vertices, gt.vertices)
    else:
        notes.append(f"vertex counts differ ({len(vertices)} vs {len(gt.vertices)}, models "
                     f"{pred.model!r} vs {gt.model!r}): V2V and contact not computed")
    if sdf is not None and same_mesh:
        labels = gt.contact if gt.contact is not None else M.sdf_values(sdf, gt.vertices) < contact_threshold
        out.update(M.contact_scores(vertices, labels, sdf, contact_threshold))
    if notes:
        out["notes"] = notes
    return out


def _feet_near_contact(bodies, sdf_or_labels, keypoints) -> np.ndarray:
    """(T, 6) bool: a contact vertex of each body lies within FOOT_CONTACT_RADIUS of the foot keypoint."""
    rows = []
    for vertices, touching_mask, kp in zip(bodies, sdf_or_labels, keypoints):
        feet = np.asarray(kp, float)[list(BODY25_FEET)]
        touching = np.asarray(vertices, float)[np.asarray(touching_mask, bool)]
        if not len(touching):
            rows.append(np.zeros(len(feet), bool))
            continue
        d = np.linalg.norm(touching[None] - feet[:, None], axis=-1).min(axis=1)
        rows.append(d < FOOT_CONTACT_RADIUS)
    return np.asarray(rows)


def _foot_contact(gts: list[GroundTruth], sdf: M.SDF | None, threshold: float) -> np.ndarray | None:
    """(T, 6) bool contact of the BODY_25 foot keypoints, from the GT (see module docstring)."""
    if any(g.keypoints is None or len(g.keypoints) != 25 for g in gts):
        return None
    if all(g.contact is not None for g in gts):
        return _feet_near_contact([g.vertices for g in gts], [g.contact for g in gts], [g.keypoints for g in gts])
    if sdf is not None:
        return M.contact_from_sdf(np.stack([g.keypoints[list(BODY25_FEET)] for g in gts]), sdf, threshold)
    return None


def _foot_contact_predicted(preds: list[FrameResult], sdf: M.SDF | None, threshold: float) -> np.ndarray | None:
    """(T, 6) bool contact of the predicted foot keypoints from the predicted vertices (no GT)."""
    if sdf is None or any(p.keypoints is None or len(p.keypoints) != 25 for p in preds):
        return None
    verts = [np.asarray(p.vertices, float) for p in preds]
    return _feet_near_contact(verts, [M.sdf_values(sdf, v) < threshold for v in verts], [p.keypoints for p in preds])


def sequence_metrics(preds: list[FrameResult], gts: list[GroundTruth] | None, frames: list[str], fps: float,
                     sdf: M.SDF | None = None, threshold: float = M.CONTACT_THRESHOLD, still: bool = False) -> dict:
    """Jitter and foot skating of one recording over its runs of consecutive frames, with
    sample counts for pooling.  ``gts`` None: no ground truth (no ``gt_jitter``; foot contact
    from the prediction).  ``jitter_note`` / ``skating_note`` say why a value is missing."""
    seq = sequence_runs(frames, fps, still)
    jit_sum = jit_n = gt_jit_sum = skate_sum = skate_n = 0.0
    for run, h in zip(seq.runs, seq.dt):
        rate = 1.0 / h  # samples per second of the evaluated frames
        p = [preds[i] for i in run]
        g = [gts[i] for i in run] if gts is not None else []
        use_kp = all(x.keypoints is not None and len(x.keypoints) == 25 for x in p + g)
        J = np.stack([x.keypoints if use_kp else x.joints for x in p]).astype(float)
        if len(run) >= 3:
            n = (len(run) - 2) * J.shape[1]
            jit_sum += M.jitter(J, rate) * n
            if g:
                # The ground truth's own acceleration: the floor a smooth prediction cannot beat.
                gt_jit_sum += M.jitter(np.stack([x.keypoints if use_kp else x.joints for x in g]), rate) * n
            jit_n += n
        if len(run) >= 2 and use_kp:
            contact = _foot_contact(g, sdf, threshold) if g else _foot_contact_predicted(p, sdf, threshold)
            if contact is not None:
                both = contact[:-1] & contact[1:]
                value = M.foot_skating(J[:, list(BODY25_FEET)], rate, contact)
                if value is not None:
                    skate_sum += value * both.sum()
                    skate_n += both.sum()
    longest = max((len(r) for r in seq.runs), default=0)
    return {
        "jitter": jit_sum / jit_n if jit_n else None,
        "jitter_samples": int(jit_n),
        "jitter_note": NOT_CONSECUTIVE if longest < 3 else None,
        "gt_jitter": gt_jit_sum / jit_n if jit_n and gts is not None else None,
        "gt_jitter_samples": int(jit_n) if gts is not None else 0,
        "skating": skate_sum / skate_n if skate_n else None,
        "skating_samples": int(skate_n),
        "skating_note": NOT_CONSECUTIVE if longest < 2 else None,
        "runs": len(seq.runs),
        "longest_run": longest,
        "step": seq.step,
        "dt": float(np.median(seq.dt)) if seq.dt else None,
        "timestamps": seq.timestamps,
        "still": seq.still,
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


def _note(sequences: dict, key: str) -> str | None:
    """NOT_CONSECUTIVE when the pooled ``key`` is missing because no recording had a long enough run."""
    if sequences and all(s[f"{key}_note"] for s in sequences.values()):
        return NOT_CONSECUTIVE
    return None


def result_recordings(results_dir: str | Path) -> list[str]:
    """Sorted recordings of a results folder (sub-folders with a ``results/`` folder)."""
    return sorted(p.name for p in Path(results_dir).iterdir() if (p / "results").is_dir())


def evaluate_method(dataset_dir: str | Path | None, results_dir: str | Path,
                    sdf_for_scene: Callable[[str], M.SDF] | None = None, fps: float = 30.0,
                    ground_truth: bool | None = None) -> dict:
    """Evaluate one results folder.

    Args:
        dataset_dir: the dataset (its ``ground_truth/``, its recordings' ``meta.json``); may be
            None without ground truth.
        sdf_for_scene: ``scene -> sdf`` (e.g. ``lambda s: load_scene_sdf(dataset, s)``);
            None skips penetration, contact and SDF-based skating contact.
        ground_truth: True requires ``<dataset>/ground_truth/``, False ignores it, None (default)
            uses it when the folder exists, else evaluates the physical metrics only.

    Returns:
        {"summary": {...}, "per_frame": {rec: {frame: {...}}}, "sequences": {rec: {...}},
         "missing": ["rec/frame", ...], "errors": ["message", ...], "ground_truth": bool}
    """
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise InputError(results_dir, "results folder not found")
    gt_root = ground_truth_dir(dataset_dir) if dataset_dir is not None else None
    has_gt = gt_root is not None and gt_root.is_dir() and any(
        ground_truth_frames(dataset_dir, p.name) for p in gt_root.iterdir() if p.is_dir())
    if ground_truth and not has_gt:
        raise InputError(gt_root, "ground-truth folder not found")
    use_gt = has_gt if ground_truth is None else bool(ground_truth)
    if use_gt:
        recordings = sorted(p.name for p in gt_root.iterdir() if p.is_dir())
    else:
        recordings = result_recordings(results_dir)
        if not recordings:
            raise InputError(results_dir, "no <rec>/results/ folders with results")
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
        for frame in (ground_truth_frames(dataset_dir, rec) if use_gt else result_frames(results_dir, rec)):
            rpath = result_path(results_dir, rec, frame)
            if not rpath.is_file():
                missing.append(f"{rec}/{frame}")
                continue
            try:
                gt = read_ground_truth(gt_root / rec / f"{frame}.npz") if use_gt else None
                pred = read_frame_result(rpath, with_pkl=False)
                if not (np.all(np.isfinite(pred.vertices)) and np.all(np.isfinite(pred.keypoints))):
                    raise InputError(rpath, "result holds NaN or infinite values")
            except InputError as exc:
                errors.append(str(exc))
                continue
            per_frame.setdefault(rec, {})[frame] = evaluate_frame(pred, gt, sdf) if use_gt else physical_frame(pred, sdf)
            frames.append(frame)
            preds.append(pred)
            gts.append(gt)
        if frames:
            sequences[rec] = sequence_metrics(preds, gts if use_gt else None, frames, fps, sdf,
                                              still=recording_is_still(dataset_dir, rec))
    rows = [r for rec in per_frame.values() for r in rec.values()]
    pen_rows = [r for r in rows if r["pen_max_mm"] is not None]
    summary = {
        "n_frames": len(rows),
        "n_missing": len(missing),
        "n_errors": len(errors),
        **{key: _mean(r.get(key) for r in rows) for key in ("pje", "v2v", "p_pje", "p_v2v", "pen_mean_mm",
                                                              "contact_recall", "false_contact", "contact_share")},
        "pen_max_mm": max((r["pen_max_mm"] for r in pen_rows), default=None),
        "pen_deep_share": float(np.mean([r["pen_deep"] for r in pen_rows])) if pen_rows else None,
        "contact_frames": float(np.mean([r["in_contact"] for r in pen_rows])) if pen_rows else None,
        "jitter": _pooled(sequences, "jitter"),
        "jitter_note": _note(sequences, "jitter"),
        "gt_jitter": _pooled(sequences, "gt_jitter"),
        "skating": _pooled(sequences, "skating"),
        "skating_note": _note(sequences, "skating"),
    }
    summary["gt_jitter_note"] = summary["jitter_note"] if use_gt else None
    return {"summary": summary, "per_frame": per_frame, "sequences": sequences, "missing": missing, "errors": errors,
            "ground_truth": use_gt}


def evaluate(dataset_dir: str | Path | None, methods: dict[str, str | Path], use_scene: bool = True,
             fps: float = 30.0, ground_truth: bool | None = None) -> dict:
    """Evaluate several results folders; ``methods`` maps a display name to a folder.

    ``ground_truth``: see ``evaluate_method`` (None: use ``<dataset>/ground_truth/`` if present).
    """
    if use_scene and dataset_dir is None:
        raise InputError(None, "the scene metrics need the dataset (its sdf/ folder); pass --dataset or --no-scene")
    sdf_for_scene = (lambda scene: load_scene_sdf(dataset_dir, scene)) if use_scene else None
    return {
        "dataset": None if dataset_dir is None else str(dataset_dir),
        "fps": fps,
        "use_scene": use_scene,
        "methods": {name: {"results": str(path),
                           **evaluate_method(dataset_dir, path, sdf_for_scene, fps, ground_truth)}
                    for name, path in methods.items()},
    }


def markdown_table(report: dict) -> str:
    """One row per method with the summary metrics: the accuracy and physical columns when any
    method has ground truth, else the physical ones ("–" where not computed, the reason where
    frames are not consecutive)."""
    with_gt = any(m.get("ground_truth", True) for m in report["methods"].values())
    columns = SUMMARY_COLUMNS if with_gt else PHYSICAL_COLUMNS
    header = "| method | " + " | ".join(title for _, title, _ in columns) + " |"
    lines = [header, "|" + "---|" * (len(columns) + 1)]
    for name, method in report["methods"].items():
        s = method["summary"]
        cells = [(s.get(f"{key}_note") or "–") if s.get(key) is None else fmt.format(s[key])
                 for key, _, fmt in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
