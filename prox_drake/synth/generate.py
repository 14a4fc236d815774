"""Write a synthetic benchmark in the PROX layout, with ground truth.

::

    <out>/scenes/<Scene>.ply               scene mesh (W: metres, z-up)
    <out>/sdf/<Scene>.json, _sdf.npy       PROX SDF (SDFGrid.save_prox)
    <out>/cam2world/<Scene>.json           X_WC of the scene's (one) colour camera
    <out>/calibration/{Color,IR}.json      PROX colour intrinsics; Kinect-v2-like IR, D = IR
    <out>/keypoints/<rec>/<frame>_keypoints.json             OpenPose BODY_25 (pinhole frame)
    <out>/recordings/<rec>/{Color/*.jpg, Depth/*.png, BodyIndexColor/*.png}   mirrored on disk
    <out>/ground_truth/<rec>/<frame>.npz, meta.json

Recordings are ``<Scene>_<subject:05d>_<seq:02d>``; each is one subject (an adult ANNY shape).
A *still* recording holds independent interaction poses (one per frame) around the scene's
focus; a *sequence* recording is a 30 fps motion (walk, sit_down, stand_up).

GT npz keys: ``vertices`` (V, 3) float32, ``joints`` (163, 3), ``keypoints`` (25, 3) (all W,
metres), ``param_shape`` (6,), ``param_pose`` (163, 3), ``param_global_rotation`` (3,),
``param_translation`` (3,), ``model`` = "anny", ``contact`` (V,) bool (surface vertex with exact
signed distance < 1 cm), ``contact_parts`` (declared parts, all within 1 cm), plus
``keypoints_2d_clean`` (25, 2) exact projections and ``keypoints_occluded`` (25,) bool.

Determinism: every random draw comes from ``np.random.default_rng([seed, ...])`` streams keyed
by scene index and purpose, so the same seed gives identical arrays and JSON.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from prox_drake.io import Keypoints2D, write_calibration, write_cam2world, write_openpose_json
from prox_drake.io.images import write_color, write_depth_png, write_mask_png
from prox_drake.paths import atomic_save_npz, atomic_write_json
from prox_drake.synth import poses as P
from prox_drake.synth import render as R
from prox_drake.synth import sequences as S
from prox_drake.synth.keypoints import KeypointModel, NoiseConfig
from prox_drake.synth.placement import CONTACT_DIST, Placer, SceneQuery, _wall_dir
from prox_drake.synth.scenes import SCENE_NAMES, make_scene

SCENE_KINDS = tuple(SCENE_NAMES)
SEQUENCE_KINDS = ("walk", "sit_down", "stand_up")
FPS = 30
# Preferred scene per sequence (falls back to any selected scene that can host it).
SEQUENCE_SCENE = {"walk": "open_area", "sit_down": "living_room", "stand_up": "office"}
STILL_ACTIONS = {
    "living_room": ("sit", "lean", "stand", "wall"),
    "office": ("sit", "lean", "stand", "sit"),
    "bedroom": ("lie", "stand", "sit", "lie"),
    "open_area": ("stand", "walk_pose", "lean", "walk_pose"),
}


@dataclass
class SynthConfig:
    """Generation options (see ``programs/make_synthetic.py``)."""

    out: Path
    seed: int = 0
    scenes: tuple = SCENE_KINDS
    frames: int = 20  # per still recording (0 = none)
    sequences: tuple = SEQUENCE_KINDS
    sequence_frames: int = 60
    sdf_dim: int = 128
    image_scale: float = 0.25
    depth: bool = True
    spacing: float = 0.04  # scene triangle size (m)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    depth_sigma: float = 0.001  # m per m^2
    progress: bool = True
    workers: int = 1  # scenes generated in parallel processes
    keypoint_format: str = "body25"  # io.keypoint_formats.FORMATS (what a format lacks is dropped)

    @classmethod
    def quick(cls, out, seed: int = 0, **kw) -> "SynthConfig":
        """Tiny settings for tests: one scene, 2 still frames, short sequences, small SDF/images."""
        base = dict(scenes=("living_room",), frames=2, sequences=(), sequence_frames=8, sdf_dim=64,
                    image_scale=0.1, spacing=0.06)
        base.update(kw)
        return cls(Path(out), seed, **base)


def frame_name(i: int) -> str:
    """PROX-like name of 0-based frame ``i`` at 30 fps: ``s001_frame_00001__00.00.00.033``."""
    ms = int(round((i + 1) * 1000 / FPS))
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    s, ms = divmod(rem, 1000)
    return f"s001_frame_{i + 1:05d}__{h:02d}.{m:02d}.{s:02d}.{ms:03d}"


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *[int(k) for k in keys]])


# ------------------------------------------------------------------------------- still poses
def _focus(scene) -> np.ndarray:
    """xy the scene's still poses gather around (and the camera looks at)."""
    if scene.kind == "living_room":
        return 0.5 * (scene.pieces("sofa")[0].seat.center + scene.pieces("table")[0].top.center)
    if scene.kind == "office":
        return scene.pieces("chair")[0].seat.center
    if scene.kind == "bedroom":
        return scene.pieces("bed")[0].top.center
    return scene.size / 2


def _wall_distance(scene, w: int, xy: np.ndarray) -> float:
    """Distance (m) from xy to wall ``w``'s plane."""
    o, n = scene.walls[w]
    return float(np.dot(np.asarray(xy) - o[:2], n[:2]))


def _free_spot(scene, rng, center, radius, margin=0.45) -> np.ndarray | None:
    for _ in range(50):
        xy = center + rng.uniform(-radius, radius, 2)
        if scene.inside(xy, margin + 0.1)[0] and scene.clear_of_furniture(xy, margin)[0]:
            return xy
    return None


def _still(pl: Placer, scene, action: str, shape, rng) -> tuple[object, str] | None:
    """One still pose of ``action``; returns (Placed, action label) or None."""
    focus = _focus(scene)
    if action == "sit":
        seats = [f.seat for f in scene.furniture if f.seat is not None]
        seat = seats[rng.integers(len(seats))] if scene.kind != "office" else seats[0 if rng.random() < 0.7 else -1]
        res = pl.sitting(shape, seat, rng)
        return (res, f"sit_{'sofa' if seat.depth > 0.45 else 'chair'}") if res else None
    if action == "lie":
        res = pl.lying(shape, scene.pieces("bed")[0], rng)
        return (res, "lie_bed") if res else None
    if action == "lean":
        tops = [f.top for f in scene.furniture if f.kind in ("table", "desk")]
        top = tops[rng.integers(len(tops))]
        for side in rng.permutation([-1, 1]):
            # office: the right half of the desk front is free of the chair
            lateral = rng.uniform(0.2, 0.35) if scene.kind == "office" else rng.uniform(-0.2, 0.2) * (top.width - 0.6)
            stand = top.to_world([lateral, side * (top.depth / 2 + 0.35)])
            if not (scene.inside(stand, 0.3)[0] and scene.clear_of_furniture(stand, 0.15)[0]):
                continue
            res = pl.leaning(shape, top, int(side), rng, lateral=lateral)
            if res:
                return res, "lean_table"
        return None
    if action == "wall":
        walls = np.argsort([_wall_distance(scene, w, focus) for w in range(4)])
        for w in walls[:2]:
            o, n = scene.walls[w]
            along = rng.uniform(0.2, 0.8)
            length = scene.size[0] if w in (0, 2) else scene.size[1]
            spot = o[:2] + _wall_dir(w) * along * length + n[:2] * 0.5
            if w == scene.door[0] and abs(along * length - scene.door[1]) < 0.9:
                continue
            if not scene.clear_of_furniture(spot, 0.45)[0]:
                continue
            res = pl.touching_wall(shape, scene, int(w), along, rng)
            if res:
                return res, "touch_wall"
        return None
    # standing (or a single walking pose), facing roughly the room centre
    xy = _free_spot(scene, rng, focus, 1.4)
    if xy is None:
        return None
    to_c = scene.size / 2 - xy
    yaw = np.arctan2(-to_c[0], to_c[1]) + rng.uniform(-1.0, 1.0)  # forward = Rz(yaw)(0,-1,0) ~ to_c
    if action == "walk_pose":
        pose = P.walking(pl.kit, rng.uniform(0, 2 * np.pi), P.walk_style(rng))
        res = pl.standing(shape, pose, xy, yaw, required=(), optional=("L_Leg", "R_Leg"))
        if res is None or not res.contact_parts:  # at least the lower foot on the floor
            return None
        return res, "walk_pose"
    res = pl.standing(shape, P.standing(pl.kit, rng), xy, yaw)
    return (res, "stand") if res else None


def _subject(pl: Placer, scene, rng, need_seat: bool) -> np.ndarray:
    """An adult shape; for seated recordings one that fits the scene's first seat."""
    for _ in range(12):
        shape = P.sample_shape(pl.m, rng)
        if not need_seat:
            return shape
        seats = [f.seat for f in scene.furniture if f.seat is not None]
        if seats and pl.sitting(shape, seats[0], np.random.default_rng(rng.integers(1 << 31))) is not None:
            return shape
    return shape


# ------------------------------------------------------------------------------- camera
def place_camera(scene, query: SceneQuery, targets: np.ndarray, rng) -> np.ndarray:
    """X_WC of a Kinect-like camera: 1.5-2.2 m high, 2-4 m from the people, looking at them.

    Scores random candidates by the fraction of target points (N, 3) in the image and not
    hidden by the scene, with a penalty for distances outside [2, 4] m.
    """
    sub = targets[rng.choice(len(targets), size=min(len(targets), 300), replace=False)]
    centre = sub.mean(axis=0)
    look = np.array([centre[0], centre[1], max(0.7, min(1.1, centre[2]))])
    best, best_score = None, -np.inf
    for _ in range(150):
        ang = rng.uniform(0, 2 * np.pi)
        dist = rng.uniform(2.3, 3.6)
        eye_xy = centre[:2] + dist * np.array([np.cos(ang), np.sin(ang)])
        if not (scene.inside(eye_xy, 0.25)[0] and scene.clear_of_furniture(eye_xy, 0.25)[0]):
            continue
        eye = np.array([eye_xy[0], eye_xy[1], rng.uniform(1.5, 2.2)])
        cam = R.color_camera(np.eye(4)).look_at(eye, look)
        uv, z = cam.project(sub)
        inside = (z > 0.3) & (uv[:, 0] > 20) & (uv[:, 0] < cam.width - 20) & (uv[:, 1] > 20) & (uv[:, 1] < cam.height - 20)
        d = sub - eye
        L = np.linalg.norm(d, axis=1)
        loc, idx, _ = query.rays.intersects_location(np.tile(eye, (len(sub), 1)), d / L[:, None], multiple_hits=False)
        t = np.full(len(sub), np.inf)
        t[idx] = np.linalg.norm(loc - eye, axis=1)
        visible = inside & (t > L - 0.05)
        horiz = np.linalg.norm(d[:, :2], axis=1)
        score = visible.mean() + inside.mean() - 2.0 * np.mean((horiz < 2.0) | (horiz > 4.0))
        if score > best_score:
            best, best_score = cam.X_WC.copy(), score
    if best is None:
        raise RuntimeError(f"{scene.name}: no camera position found")
    return best


def _in_view(cam, placed, near: float = 1.8, far: float = 4.2) -> bool:
    """The person's root is ``near``-``far`` m from the camera (horizontally) and >= 90 % of the
    BODY_25 keypoints project inside the image."""
    d = np.linalg.norm(placed.out.joints[0, :2] - cam.p_WC[:2])
    uv, z = cam.project(placed.out.keypoints)
    inside = (z > 0.3) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return bool(near <= d <= far and inside.mean() >= 0.9)


# ------------------------------------------------------------------------------- writing
def _write_frame(cfg: SynthConfig, rec: str, i: int, placed, label: str, cam, renderer, kp_model, model, query, rng):
    name = frame_name(i)
    out = placed.out
    body = trimesh.Trimesh(out.vertices, model.faces, process=False)
    body_rays = RayMeshIntersector(body)  # one BVH per frame, shared by colour and depth
    kp, clean, occ, swapped = kp_model.detect(cam, out.keypoints, query.rays, rng)
    kp_path = cfg.out / "keypoints" / rec / f"{name}_keypoints.json"
    if cfg.keypoint_format == "body25":
        write_openpose_json(kp_path, [Keypoints2D(body=kp)])
    else:
        from prox_drake.io.keypoint_formats import write_keypoints

        write_keypoints(kp_path, [Keypoints2D(body=kp)], cfg.keypoint_format)
    rdir = cfg.out / "recordings" / rec
    bgr, mask = renderer.color_and_mask(cam, body, cfg.image_scale, body_rays)
    write_color(rdir / "Color" / f"{name}.jpg", bgr)
    write_mask_png(rdir / "BodyIndexColor" / f"{name}.png", mask)
    if cfg.depth:
        write_depth_png(rdir / "Depth" / f"{name}.png", renderer.depth(cam, body, rng, cfg.depth_sigma, body_rays))
    surf = np.asarray(model.surface_ids)
    d = query.signed(out.vertices[surf])
    contact = np.zeros(len(out.vertices), dtype=bool)
    contact[surf] = d < CONTACT_DIST
    p = placed.params
    atomic_save_npz(
        cfg.out / "ground_truth" / rec / f"{name}.npz",
        vertices=out.vertices.astype(np.float32), joints=out.joints.astype(np.float64),
        keypoints=out.keypoints.astype(np.float64), param_shape=np.asarray(p.shape, float),
        param_pose=np.asarray(p.pose, float), param_global_rotation=np.asarray(p.global_rotation, float),
        param_translation=np.asarray(p.translation, float), model=np.asarray("anny"), contact=contact,
        contact_parts=np.asarray(sorted(set(placed.contact_parts)), dtype=str),
        keypoints_2d_clean=clean, keypoints_occluded=occ,
    )
    return {"frame": name, "action": label, "contact_parts": sorted(set(placed.contact_parts)), "swapped": swapped,
            "penetration_mm": round(1000 * placed.penetration, 3), **placed.extra,
            "mask_pixels": int(mask.sum())}


def generate(cfg: SynthConfig) -> dict:
    """Generate the dataset described by ``cfg``; returns a summary dict (also printed by the CLI).

    Scenes are independent (own random streams, subject numbers fixed by the plan), so with
    ``cfg.workers > 1`` they run in parallel processes and the output is the same.
    """
    t_start = time.time()
    cfg.out = Path(cfg.out)
    write_calibration(cfg.out / "calibration" / "Color.json", R.COLOR_FX, R.COLOR_FY, R.COLOR_CX, R.COLOR_CY,
                      view_mtx=np.hstack([R.R_CD, R.P_CD[:, None]]))
    write_calibration(cfg.out / "calibration" / "IR.json", R.IR_FX, R.IR_FY, R.IR_CX, R.IR_CY)
    plan = _plan(cfg)
    jobs, subject = [], 0
    for si, kind in enumerate(cfg.scenes):
        jobs.append((cfg, si, kind, plan[kind], subject))
        subject += len(plan[kind])
    workers = max(1, min(cfg.workers, len(jobs)))
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(workers) as pool:
            parts = pool.starmap(_scene_job, jobs)
    else:
        parts = [_scene_job(*job) for job in jobs]
    summary = {"out": str(cfg.out), "seed": cfg.seed, "scenes": {}, "recordings": {}}
    for scenes, recs in parts:
        summary["scenes"].update(scenes)
        summary["recordings"].update(recs)
    summary["seconds"] = round(time.time() - t_start, 1)
    summary["n_recordings"] = len(summary["recordings"])
    summary["n_frames"] = sum(r["frames"] for r in summary["recordings"].values())
    return summary


def _scene_job(cfg: SynthConfig, si: int, kind: str, plan: list, subject0: int) -> tuple[dict, dict]:
    """Build scene ``si`` of ``kind``, its recordings (``plan``) and write all its files."""
    from prox_drake.body import load_body_model
    from prox_drake.scene import SDFGrid

    model = load_body_model("anny")
    scene = make_scene(kind, _rng(cfg.seed, si, 0), spacing=cfg.spacing)
    scene.mesh.export(_mk(cfg.out / "scenes" / f"{scene.name}.ply"))
    grid = SDFGrid.from_mesh(scene.mesh, dim=cfg.sdf_dim, padding=0.3, progress=False, cache=True)
    grid.save_prox(_mk(cfg.out / "sdf" / "x").parent, scene.name)
    query = SceneQuery(scene.mesh, grid)
    pl = Placer(model, query)
    bar = _bar(cfg, sum(n for _, n in plan), scene.name, si % max(cfg.workers, 1))
    recs = []  # (rec name, kind, frames [(Placed, label)], shape)
    for ri, (rkind, n) in enumerate(plan):
        rng = _rng(cfg.seed, si, 10 + ri)
        rec = f"{scene.name}_{subject0 + ri + 1:05d}_{ri + 1:02d}"
        shape = _subject(pl, scene, rng, need_seat=rkind in ("still", "sit_down", "stand_up") and kind != "open_area")
        frames = _make_recording(pl, scene, rkind, n, shape, rng)
        recs.append((rec, rkind, frames, shape))
    targets = np.concatenate([pd.out.keypoints for _, _, fr, _ in recs for pd, _ in fr])
    X_WC = place_camera(scene, query, targets, _rng(cfg.seed, si, 1))
    write_cam2world(cfg.out / "cam2world" / f"{scene.name}.json", X_WC)
    cam = R.color_camera(X_WC)
    # Still frames are independent: redraw those the camera sees badly (too close / far, or
    # mostly out of the image), so every still person is 1.8-4.2 m away and in view.
    for ri, (rec, rkind, frames, shape) in enumerate(recs):
        if rkind != "still":
            continue
        rng = _rng(cfg.seed, si, 50 + ri)
        actions = STILL_ACTIONS[scene.kind]
        for i, (placed, label) in enumerate(frames):
            for attempt in range(40):
                if _in_view(cam, placed):
                    break
                action = actions[(i + attempt) % len(actions)] if attempt < 30 else "stand"
                got = _still(pl, scene, action, shape, rng)
                if got is not None:
                    placed, label = got
            frames[i] = (placed, label)
    renderer = R.Renderer(scene.mesh, scene.face_colors, query.rays)
    scenes = {scene.name: {"kind": kind, "faces": int(len(scene.mesh.faces)), "sdf_dim": cfg.sdf_dim,
                           "camera_height": round(float(X_WC[2, 3]), 3)}}
    out = {}
    for ri, (rec, rkind, frames, shape) in enumerate(recs):
        rng = _rng(cfg.seed, si, 100 + ri)
        kp_model = KeypointModel(rng, cfg.noise)
        infos = []
        for i, (placed, label) in enumerate(frames):
            infos.append(_write_frame(cfg, rec, i, placed, label, cam, renderer, kp_model, model, query, rng))
            bar.update(1)
        meta = {"scene": scene.name, "scene_kind": kind, "recording": rec, "action": rkind, "fps": FPS,
                "seed": cfg.seed, "model": "anny", "shape": [float(v) for v in shape],
                "keypoint_noise": cfg.noise.as_dict(), "keypoint_offsets_px": kp_model.offsets.round(6).tolist(),
                "depth_sigma_per_m2": cfg.depth_sigma, "image_scale": cfg.image_scale,
                "camera_X_WC": X_WC.tolist(), "frames": infos}
        atomic_write_json(cfg.out / "ground_truth" / rec / "meta.json", meta)
        out[rec] = {"action": rkind, "frames": len(frames), "actions": sorted({f["action"] for f in infos})}
    bar.close()
    return scenes, out


def _mk(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _bar(cfg, total, desc, position):
    if cfg.progress:
        from tqdm import tqdm

        return tqdm(total=total, unit="frame", desc=desc, position=position, leave=cfg.workers <= 1)

    class _Null:
        def update(self, n):
            pass

        def close(self):
            pass

    return _Null()


def _plan(cfg: SynthConfig) -> dict:
    """{scene kind: [(recording kind, n frames)]}: a still recording per scene, sequences
    where they fit (walks anywhere, sitting where there is a seat)."""
    plan = {k: ([("still", cfg.frames)] if cfg.frames > 0 else []) for k in cfg.scenes}
    for seq in cfg.sequences:
        if seq not in SEQUENCE_KINDS:
            raise ValueError(f"unknown sequence {seq!r}; choose from {SEQUENCE_KINDS}")
        want = SEQUENCE_SCENE[seq]
        if want in plan:
            host = want
        else:
            ok = [k for k in cfg.scenes if seq == "walk" or k != "open_area"]
            host = (ok or list(cfg.scenes))[0]
        plan[host].append((seq, cfg.sequence_frames))
    return plan


def _make_recording(pl: Placer, scene, rkind: str, n: int, shape, rng) -> list:
    """[(Placed, label)] for one recording; resamples failed placements."""
    if rkind == "still":
        actions = STILL_ACTIONS[scene.kind]
        frames = []
        for i in range(n):
            got = None
            for attempt in range(30):
                action = actions[(i + attempt) % len(actions)] if attempt < 20 else "stand"
                got = _still(pl, scene, action, shape, rng)
                if got is not None:
                    break
            if got is None:
                raise RuntimeError(f"{scene.name}: could not place still frame {i}")
            frames.append(got)
        return frames
    for attempt in range(12):
        if rkind == "walk":
            res = _walk(pl, scene, shape, n, rng)
        else:
            seats = [f.seat for f in scene.furniture if f.seat is not None]
            seat = seats[attempt % len(seats)] if seats else None
            res = S.sit_down(pl, shape, seat, n, rng, reverse=rkind == "stand_up") if seat else None
        if res is not None:
            return [(p, rkind) for p in res]
        if attempt == 5:
            shape = P.sample_shape(pl.m, rng)  # this subject does not fit: try another
    raise RuntimeError(f"{scene.name}: could not generate a {rkind} sequence")


def _walk(pl: Placer, scene, shape, n: int, rng):
    length = 1.35 * n / FPS + 0.6  # upper bound on the distance walked
    centre = _focus(scene)
    for _ in range(30):
        yaw = rng.uniform(-np.pi, np.pi)
        fwd = np.array([np.sin(yaw), -np.cos(yaw)])
        start = centre - fwd * length / 2 + rng.uniform(-0.5, 0.5, 2)
        line = start + np.linspace(0, length, 12)[:, None] * fwd
        if scene.inside(line, 0.5).all() and scene.clear_of_furniture(line, 0.5).all():
            res = S.walk(pl, shape, start, yaw, n, rng)
            if res is not None:
                return res
    return None


def dumps(summary: dict) -> str:
    return json.dumps(summary, indent=2)
