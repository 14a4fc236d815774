"""What a review shows, gathered from a results folder (numpy only; no pydrake, no OpenCV).

A :class:`Review` holds, for one recording, the dataset's camera and scene, and per frame
the fitted body (and optionally the ground truth and a second method's body), the detected
2D keypoints and the fitted 3D keypoints.  Both the Meshcat view and the 2D overlays are
drawn from it.  Everything is in the world frame W (metres) unless stated.

Vertex states (per body vertex, from the scene SDF): ``PENETRATING`` if sdf < -1 cm,
``CONTACT`` if the vertex is one of the model's contact vertices and |sdf| < 2 cm, else
``FREE``.  Colours are deliberately unusual (saturated blue body, sand scene) so a screenshot
test can find them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prox_drake.errors import InputError
from prox_drake.io import ProxDataset, read_frame_result, read_ground_truth, result_frames

PENETRATION_SDF = -0.01  # m: sdf below this is drawn as penetration
CONTACT_SDF = 0.02  # m: contact vertices with |sdf| below this are drawn in contact

FREE, CONTACT, PENETRATING = 0, 1, 2

# RGB in [0, 1].  Body colours per method; state colours override the body colour.
COLORS = {
    "fit": (0.15, 0.40, 1.00),  # saturated blue
    "gt": (0.10, 0.80, 0.75),  # teal
    "compare": (0.60, 0.15, 0.95),  # purple
    "scene": (0.86, 0.72, 0.45),  # sand
    "penetrating": (1.00, 0.05, 0.05),  # red
    "contact": (0.10, 0.95, 0.20),  # green
    "frustum": (0.10, 0.10, 0.10),
    "ray_detected": (0.95, 0.85, 0.05),  # yellow: camera -> detected 2D keypoint
    "ray_fitted": (0.90, 0.10, 0.85),  # magenta: fitted 3D keypoint
}


@dataclass
class ReviewFrame:
    """One frame of a review.

    Attributes:
        name: frame name (PROX's ``s001_frame_00001__...``).
        vertices: (V, 3) fitted body, W, metres.
        keypoints3d: (25, 3) fitted BODY_25 keypoints, W, metres.
        keypoints2d: (25, 3) detected BODY_25 (x px, y px, confidence), or None.
        gt_vertices: (V, 3) ground-truth body (synthetic data), or None.
        compare_vertices: (V', 3) the second method's body, or None.
        compare_keypoints3d: (25, 3) the second method's keypoints, or None.
    """

    name: str
    vertices: np.ndarray
    keypoints3d: np.ndarray
    keypoints2d: np.ndarray | None = None
    gt_vertices: np.ndarray | None = None
    compare_vertices: np.ndarray | None = None
    compare_keypoints3d: np.ndarray | None = None


@dataclass
class Review:
    """A recording's results with their context.

    Attributes:
        recording: recording name; scene: scene name.
        dataset: the dataset reader (None if the dataset folder is gone).
        camera: the colour camera (``X_WC``, intrinsics), or None.
        scene_mesh_path: the scan's path, or None.
        faces: (F, 3) body faces (fit); compare_faces likewise for the second method;
            gt_faces those of the ground truth when it is another body model (an SMPL-X fit of
            ANNY ground truth), else None (the fit's faces).
        contact_mask: (V,) bool, the model's contact vertices (PROX's body segments).
        frames: the frames, in order.
        sdf: callable (N, 3) -> (N,) signed distance in metres, or None (no scene states).
    """

    recording: str
    scene: str
    dataset: ProxDataset | None
    camera: object | None
    scene_mesh_path: Path | None
    faces: np.ndarray
    contact_mask: np.ndarray
    frames: list[ReviewFrame] = field(default_factory=list)
    compare_faces: np.ndarray | None = None
    gt_faces: np.ndarray | None = None
    sdf: object | None = None

    def vertex_states(self, vertices: np.ndarray, contact_mask: np.ndarray | None = None) -> np.ndarray:
        """(V, 3) body vertices -> (V,) int states (FREE / CONTACT / PENETRATING)."""
        return vertex_states(self.sdf(vertices) if self.sdf is not None else None,
                             self.contact_mask if contact_mask is None else contact_mask, len(vertices))


def vertex_states(sdf_values: np.ndarray | None, contact_mask: np.ndarray, n: int) -> np.ndarray:
    """Per-vertex states from sdf values (N,) metres (None: all FREE) and the contact mask (N,)."""
    states = np.full(n, FREE, dtype=np.int8)
    if sdf_values is None:
        return states
    d = np.asarray(sdf_values, dtype=float)
    states[np.asarray(contact_mask, dtype=bool) & (np.abs(d) < CONTACT_SDF)] = CONTACT
    states[d < PENETRATION_SDF] = PENETRATING  # penetration wins over contact
    return states


def state_colors(states: np.ndarray, base: tuple[float, float, float]) -> np.ndarray:
    """(N,) states -> (N, 3) RGB in [0, 1]: ``base`` for FREE, green/red for contact/penetration."""
    cols = np.tile(np.asarray(base, dtype=float), (len(states), 1))
    cols[states == CONTACT] = COLORS["contact"]
    cols[states == PENETRATING] = COLORS["penetrating"]
    return cols


def resolve_results(results: str | os.PathLike, recording: str | None = None) -> tuple[Path, str]:
    """``OUT/REC`` or ``(OUT, REC)`` -> (OUT, REC).  With ``OUT`` alone it must hold one recording."""
    results = Path(results)
    if recording:
        if not (results / recording / "results").is_dir():
            raise InputError(results / recording, "no results/ folder for this recording")
        return results, recording
    if (results / "results").is_dir():
        return results.parent, results.name
    recs = sorted(p.name for p in results.iterdir() if (p / "results").is_dir()) if results.is_dir() else []
    if len(recs) == 1:
        return results, recs[0]
    if not recs:
        raise InputError(results, "not a results folder (no results/ inside, nor OUT/<rec>/results)")
    raise InputError(results, f"holds {len(recs)} recordings; pick one with --recording ({', '.join(recs)})")


def parse_frames(spec: str | None, n: int) -> range:
    """``'a:b[:step]'`` (0-based, Python slice semantics) -> a range over ``n`` frames."""
    if not spec:
        return range(n)
    parts = [int(p) if p else None for p in spec.split(":")]
    if len(parts) == 1:
        return range(n)[parts[0]:parts[0] + 1]
    return range(n)[slice(*parts)]


def _run_dataset(out: Path, rec: str) -> Path | None:
    config = out / rec / "config.json"
    if config.is_file():
        try:
            value = json.loads(config.read_text()).get("dataset")
        except (OSError, ValueError):
            return None
        return Path(value) if value else None
    return None


def load_review(results: str | os.PathLike, recording: str | None = None, frames: str | None = None,
                gt: bool = False, compare: str | os.PathLike | None = None,
                dataset: str | os.PathLike | None = None, with_sdf: bool = True) -> Review:
    """Gather a recording's results for viewing.

    Args:
        results: ``OUT/REC`` or ``OUT`` (then ``recording`` names the recording).
        frames: ``'a:b[:step]'`` over the recording's result frames (default: all).
        gt: also read ``<dataset>/ground_truth/<rec>/<frame>.npz`` (synthetic data).
        compare: a second results folder (``OTHER`` or ``OTHER/REC``) with the same recording.
        dataset: the dataset folder (default: ``config.json``'s ``"dataset"``).
        with_sdf: load the scene SDF for the penetration/contact colours.

    Raises:
        InputError naming the folder/file if something needed is missing.
    """
    from prox_drake.body import load_body_model  # the body model only for faces/contact sets

    out, rec = resolve_results(results, recording)
    names = result_frames(out, rec)
    if not names:
        raise InputError(out / rec, "no fitted frames")
    names = [names[i] for i in parse_frames(frames, len(names))]
    if not names:
        raise InputError(out / rec, f"--frames {frames!r} selects no frame")
    root = Path(dataset) if dataset else _run_dataset(out, rec)
    ds = ProxDataset(root) if root is not None and root.is_dir() else None
    if gt and ds is None:
        raise InputError(out / rec / "config.json", "--gt needs the dataset folder (none recorded or missing)")

    first = read_frame_result(out, rec, names[0])
    # SMPL-X needs the user's file, which results do not name: its faces travel in the result,
    # and it has no contact sets without PROX's body_segments, so it is not loaded here.
    model = load_body_model("anny") if (first.model or "anny") == "anny" else None
    if first.faces is None and model is None:
        raise InputError(out / rec, f"the results hold no faces and the {first.model!r} body model cannot be "
                         "loaded without its file")
    faces = np.asarray(first.faces if first.faces is not None else model.faces)
    contact_mask = np.zeros(len(first.vertices), dtype=bool)
    if model is not None and len(first.vertices) == model.n_vertices:
        for idx in model.contact_sets.values():
            contact_mask[np.asarray(idx)] = True

    cmp_out = cmp_rec = None
    compare_faces = None
    if compare is not None:
        cmp_out, cmp_rec = resolve_results(compare, rec if (Path(compare) / rec).is_dir() else None)

    scene = ds.scene_of(rec) if ds is not None else rec.split("_")[0]
    review = Review(recording=rec, scene=scene, dataset=ds, camera=ds.camera(scene) if ds else None,
                    scene_mesh_path=ds.scene_mesh_path(scene) if ds else None, faces=faces,
                    contact_mask=contact_mask)
    for name in names:
        res = first if name == names[0] else read_frame_result(out, rec, name)
        frame = ReviewFrame(name=name, vertices=res.vertices, keypoints3d=res.keypoints)
        if ds is not None:
            try:
                frame.keypoints2d = ds.keypoints(rec, name).body
            except Exception:  # a frame without detections still shows its body
                frame.keypoints2d = None
        if gt:
            path = root / "ground_truth" / rec / f"{name}.npz"
            truth = read_ground_truth(path)
            frame.gt_vertices = truth.vertices
            if len(truth.vertices) != len(res.vertices) and review.gt_faces is None:
                review.gt_faces = np.asarray(load_body_model(truth.model or "anny").faces)
        if cmp_out is not None:
            other = read_frame_result(cmp_out, cmp_rec, name)
            frame.compare_vertices, frame.compare_keypoints3d = other.vertices, other.keypoints
            if compare_faces is None:
                compare_faces = np.asarray(other.faces if other.faces is not None else faces)
        review.frames.append(frame)
    review.compare_faces = compare_faces
    if with_sdf and ds is not None:
        review.sdf = _scene_sdf(ds, scene)
    return review


def _scene_sdf(ds: ProxDataset, scene: str):
    """The scene's PROX-format SDF as a callable, or None if it has none on disk (not built here)."""
    from prox_drake.scene import SDFGrid

    if not (ds.sdf_dir / f"{scene}.json").is_file():
        return None
    grid = SDFGrid.load_prox(ds.sdf_dir, scene)
    return lambda p: grid.query(np.asarray(p, dtype=float))
